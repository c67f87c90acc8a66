"""The PyBullet Fetch envs pass Gymnasium's and SB3's env checkers, are bit-for-bit
deterministic per seed, run in vector envs and side by side, free their client on close,
and render the Fetch default camera headless."""
import warnings

import gymnasium as gym
import numpy as np
import pybullet
import pytest

import bullet_envs
from bullet_envs.fetch import FetchPickAndPlaceEnv, FetchPushEnv, FetchReachEnv
from bullet_envs.fetch.scripted import pick_and_place_policy
from bullet_envs.video import read_mp4, record_rollout


@pytest.mark.parametrize("env_id", bullet_envs.FETCH_IDS)
def test_gymnasium_and_sb3_env_checkers_pass(env_id):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, width=64, height=64)
    with warnings.catch_warnings():
        # Any checker warning fails the test, except for the unbounded observation boxes
        # (Fetch-v4 declares them too). Filters added later take precedence.
        warnings.filterwarnings("error", module="gymnasium.*")
        warnings.filterwarnings("ignore", message=".*infinity.*")
        check_env(env.unwrapped)
        sb3_check_env(env.unwrapped, warn=True)
    env.close()


def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [np.concatenate([obs["observation"], obs["desired_goal"]])]
    rewards = []
    for a in actions:
        obs, r, _, _, info = env.step(a)
        out.append(np.concatenate([obs["observation"], obs["desired_goal"]]))
        rewards.append((r, info["is_success"]))
    return np.array(out), rewards


@pytest.mark.parametrize("task", ["Reach", "Push", "PickAndPlace", "Slide"])
def test_same_seed_gives_bit_identical_rollouts(task):
    rng = np.random.default_rng(7)
    actions = rng.uniform(-1, 1, size=(120, 4))
    env = gym.make(f"bullet_envs/Fetch{task}-v1", max_episode_steps=200)
    first, r1 = _rollout(env, 11, actions)
    _rollout(env, 12, actions[::-1])          # something else in between
    again, r2 = _rollout(env, 11, actions)
    fresh_env = gym.make(f"bullet_envs/Fetch{task}-v1", max_episode_steps=200)
    fresh, r3 = _rollout(fresh_env, 11, actions)
    assert np.array_equal(first, again) and np.array_equal(first, fresh)
    assert r1 == r2 == r3
    other, _ = _rollout(env, 12, actions)
    assert not np.array_equal(first, other)
    env.close()
    fresh_env.close()


def test_scripted_episode_is_deterministic():
    env = FetchPickAndPlaceEnv()
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=5)
        traj = [obs["observation"]]
        for _ in range(50):
            obs = env.step(pick_and_place_policy(obs))[0]
            traj.append(obs["observation"])
        runs.append(np.array(traj))
    assert np.array_equal(runs[0], runs[1])
    env.close()


def test_several_envs_in_one_process_are_independent():
    a, b = FetchPushEnv(), FetchPushEnv()
    assert a.sim.client._client != b.sim.client._client
    a.reset(seed=0)
    ob, _ = b.reset(seed=0)
    for _ in range(10):
        a.step(np.array([1.0, 1.0, 0.0, 0.0]))
    ob2 = b._get_obs()[0]
    np.testing.assert_array_equal(ob["observation"], ob2["observation"])
    a.close()
    b.close()


def test_close_frees_the_client():
    env = FetchReachEnv()
    env.reset(seed=0)
    cid = env.sim.client._client
    assert pybullet.getConnectionInfo(physicsClientId=cid)["isConnected"] == 1
    env.close()
    assert pybullet.getConnectionInfo(physicsClientId=cid)["isConnected"] == 0
    env.close()  # idempotent


def test_sb3_subproc_vec_env():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # "module:id" makes the spawned workers import bullet_envs (and so register the ids).
    venv = make_vec_env("bullet_envs:bullet_envs/FetchPush-v1", n_envs=2, seed=0,
                        vec_env_cls=SubprocVecEnv, vec_env_kwargs={"start_method": "spawn"})
    obs = venv.reset()
    assert obs["observation"].shape == (2, 25)
    for _ in range(60):  # across an episode boundary
        obs, rewards, dones, infos = venv.step(np.random.uniform(-1, 1, (2, 4)))
    assert rewards.shape == (2,) and "is_success" in infos[0]
    assert np.all(np.isfinite(obs["observation"]))
    venv.close()


def test_gymnasium_async_vector_env():
    envs = gym.vector.AsyncVectorEnv(
        [lambda: gym.make("bullet_envs:bullet_envs/FetchPickAndPlace-v1")] * 2,
        context="spawn")
    obs, _ = envs.reset(seed=[1, 2])
    assert obs["observation"].shape == (2, 25)
    single = gym.make("bullet_envs/FetchPickAndPlace-v1")
    o1, _ = single.reset(seed=1)
    np.testing.assert_array_equal(obs["observation"][0], o1["observation"])
    for _ in range(5):
        obs, r, term, trunc, info = envs.step(envs.action_space.sample())
    assert r.shape == (2,) and not term.any()
    envs.close()
    single.close()


def _red_pixels(img):
    img = img.astype(int)
    return int(np.sum((img[..., 0] > 150) & (img[..., 1] < 60) & (img[..., 2] < 60)))


def test_render_default_camera_and_size():
    env = gym.make("bullet_envs/FetchPickAndPlace-v1", render_mode="rgb_array",
                   renderer="tiny")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (480, 480, 3) and img.dtype == np.uint8
    assert _red_pixels(img) > 20                 # the target sphere is visible
    assert img.std() > 20                        # a scene, not a blank frame
    env.close()
    small = FetchReachEnv(render_mode="rgb_array", width=96, height=64, renderer="tiny")
    small.reset(seed=0)
    frame = small.render()
    assert frame.shape == (64, 96, 3)
    # The arm moves with the gripper: frames differ after moving the gripper.
    for _ in range(8):
        small.step(np.array([0.0, -1.0, 1.0, 0.0]))
    assert np.abs(small.render().astype(int) - frame.astype(int)).sum() > 0
    small.close()
    assert FetchReachEnv().render() is None


def test_record_rollout_writes_mp4(tmp_path):
    env = gym.make("bullet_envs/FetchPickAndPlace-v1", render_mode="rgb_array",
                   width=96, height=96, renderer="tiny")
    path = record_rollout(env, pick_and_place_policy, str(tmp_path / "pnp.mp4"), seed=0)
    frames = read_mp4(path)
    assert frames.shape == (51, 96, 96, 3)
    env.close()
