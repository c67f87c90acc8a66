"""Smoke tests of the analysis scripts in experiments/ (they are scripts, not a package)."""
import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np

import bullet_envs  # noqa: F401

ROOT = Path(__file__).resolve().parents[1]


def load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_object_motion_measures_the_pushed_object():
    om = load("object_motion")
    from bullet_envs.fetch.scripted import push_policy

    env = gym.make("bullet_envs/FetchPush-v0")
    u = env.unwrapped
    still = om.rollout_stats(env, lambda o: np.zeros(4, np.float32), 2, 0, u.obs_layout, u.obs_key)
    pushed = om.rollout_stats(env, push_policy, 2, 0, u.obs_layout, u.obs_key)
    env.close()
    assert still[2] is None  # no estimator given
    assert np.all(still[0] < 1e-3) and np.all(still[1] < 1e-3)  # nothing touched the cube
    assert np.all(pushed[1] > 0.05)  # the scripted pusher moved it
    assert np.all(pushed[0] >= pushed[1] - 1e-9)  # a path is never shorter than its chord


def test_scripted_success_rate():
    ss = load("scripted_success")
    assert ss.success_rate("bullet_envs/FetchReach-v0", 3) == 1.0
