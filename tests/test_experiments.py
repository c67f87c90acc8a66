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

    env = gym.make("bullet_envs/FetchPush-v1")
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
    assert ss.success_rate("bullet_envs/FetchReach-v1", 3) == 1.0


def test_export_run_and_reproduction_table(tmp_path, capsys):
    """An exported MISC run (experiments/export_run.py: misc export) serves as
    --estimator-from; the table reads best/final success."""
    import tiny_goal_env  # noqa: F401
    from misc.run.train import train
    from tiny_goal_env import tiny_config

    src = train(tiny_config(tmp_path / "runs" / "m-s0", engine="lean", total_steps=40,
                            eval_every=20, checkpoint_every=0), progress=False)
    out = load("export_run").export(src, tmp_path / "kept" / "m-s0")
    assert sorted(p.name for p in out.rglob("*") if p.is_file()) == \
        ["agent.pt", "config.yaml", "estimator.pt", "eval.csv", "state.json"]
    cfg = tiny_config(tmp_path / "r", engine="lean", reward="misc-r", estimator_from=str(out),
                      total_steps=20, eval_every=0, checkpoint_every=0)
    train(cfg, progress=False)   # the exported estimator loads, frozen
    load("reproduction_table").main([str(tmp_path / "runs" / "m-s*"), "--label", "tiny MISC",
                                     "--paper", "1.0"])
    table = capsys.readouterr().out
    assert "| tiny MISC | 1 | 0.00 M" in table and "| 1.0% |" in table


def test_pnp_goal_height_splits_goals_and_sees_the_lift():
    gh = load("pnp_goal_height")
    from bullet_envs.fetch.scripted import pick_and_place_policy

    env = gym.make("bullet_envs/FetchPickAndPlace-v1")
    still = gh.rollout(env, lambda o: np.zeros(4, np.float32), 6, 0)
    carried = gh.rollout(env, pick_and_place_policy, 6, 0)
    env.close()
    assert np.array_equal(still[:, 0], carried[:, 0])          # same seeds, same goals
    air = still[:, 0] > gh.AIR
    assert air.any() and (~air).any()                          # both kinds among seeds 0-5
    assert np.all(still[air, 1] == 0.0) and np.all(still[:, 2] < gh.LIFT)
    assert np.all(carried[air, 2] > gh.LIFT)                   # lifted to reach the air goals
    assert carried[:, 1].mean() > still[:, 1].mean()
