"""Interface of the PyBullet Fetch envs: spaces, layout, reset values against recorded
Fetch-v4 data and the spec's sampling procedure, compute_reward, bad input."""
import json
import math
import os
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding

import bullet_envs
from bullet_envs.fetch import TASKS, FetchPushEnv, FetchReachEnv
from bullet_envs.fetch.base import quat_to_euler_xyz

REFERENCE = os.path.join(os.path.dirname(__file__), "data", "fetch_v4_reference.json")
SPARSE_IDS = [i for i in bullet_envs.FETCH_IDS if "Dense" not in i]


def _task(env_id):
    return env_id.split("Fetch")[1].split("-")[0].replace("Dense", "")


@pytest.fixture(scope="module")
def reference():
    with open(REFERENCE) as fh:
        return json.load(fh)


@pytest.fixture(scope="module")
def envs():
    made = {i: gym.make(i) for i in bullet_envs.FETCH_IDS}
    yield made
    for e in made.values():
        e.close()


@pytest.mark.parametrize("env_id", bullet_envs.FETCH_IDS)
def test_spaces_layout_and_metadata(envs, env_id):
    env = envs[env_id]
    n = 10 if "Reach" in env_id else 25
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    space = env.observation_space
    assert set(space.spaces) == {"observation", "achieved_goal", "desired_goal"}
    assert space["observation"].shape == (n,) and space["observation"].dtype == np.float64
    assert space["achieved_goal"].shape == (3,) and space["desired_goal"].dtype == np.float64
    assert env.metadata["render_fps"] == 25
    assert env.spec.max_episode_steps == 50
    u = env.unwrapped
    assert u.obs_key == "observation" and u.obs_layout.size == n
    expected = (["grip_pos", "gripper_state", "grip_velp", "gripper_vel"] if n == 10 else
                ["grip_pos", "object_pos", "object_rel_pos", "gripper_state", "object_rot",
                 "object_velp", "object_velr", "grip_velp", "gripper_vel"])
    assert list(u.obs_layout.names) == expected
    assert u.dt == pytest.approx(0.04)
    obs, info = env.reset(seed=1)
    assert info == {}
    assert obs in space
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs in space and isinstance(reward, float) and not terminated
    assert isinstance(info["is_success"], float) and info["is_success"] in (0.0, 1.0)
    lay = u.obs_layout
    np.testing.assert_array_equal(lay.get(obs["observation"], "grip_pos"),
                                  obs["observation"][:3])
    if n == 25:
        np.testing.assert_array_equal(obs["achieved_goal"], lay.get(obs["observation"],
                                                                    "object_pos"))
        np.testing.assert_allclose(lay.get(obs["observation"], "object_rel_pos"),
                                   obs["achieved_goal"] - obs["observation"][:3])
    else:
        np.testing.assert_array_equal(obs["achieved_goal"], obs["observation"][:3])


@pytest.mark.parametrize("env_id", SPARSE_IDS)
def test_reset_matches_recorded_fetch_v4(envs, reference, env_id):
    env, task = envs[env_id], _task(env_id)
    for rec in reference["resets"][task]:
        obs, _ = env.reset(seed=rec["seed"])
        np.testing.assert_allclose(obs["desired_goal"], rec["desired_goal"], atol=2e-5,
                                   err_msg=f"{task} seed {rec['seed']}")
        ref_obs = np.asarray(rec["observation"])
        # Grip position: Fetch-v4's set-up position, also in Push/Slide, where it leaves
        # the fingertips pressed into the table.
        np.testing.assert_allclose(obs["observation"][:3], ref_obs[:3], atol=1e-4)
        if task != "Reach":
            np.testing.assert_allclose(obs["achieved_goal"][:2], rec["achieved_goal"][:2],
                                       atol=2e-5, err_msg=f"{task} seed {rec['seed']}")
            assert obs["achieved_goal"][2] == pytest.approx(rec["achieved_goal"][2], abs=2e-5)
            np.testing.assert_allclose(obs["observation"][11:14], 0.0, atol=1e-9)  # upright
        np.testing.assert_allclose(obs["observation"][9:11], 0.0, atol=1e-3)  # fingers closed


def _spec_reset(task, seed):
    """The spec's reset procedure, written independently of the env."""
    t = TASKS[task]
    rng, _ = seeding.np_random(seed)
    home = np.array(t.initial_gripper_xpos)
    obj = None
    if t.has_object:
        xy = home[:2]
        while np.linalg.norm(xy - home[:2]) < 0.1:
            xy = home[:2] + rng.uniform(-t.obj_range, t.obj_range, size=2)
        obj = np.array([xy[0], xy[1], t.height_offset])
        g = home + rng.uniform(-t.target_range, t.target_range, size=3)
        g += np.array(t.target_offset)
        g[2] = t.height_offset
        if t.target_in_the_air and rng.uniform() < 0.5:
            g[2] += rng.uniform(0, 0.45)
    else:
        g = home + rng.uniform(-0.15, 0.15, size=3)
    return obj, g


@pytest.mark.parametrize("task", ["Reach", "Push", "PickAndPlace", "Slide"])
def test_reset_follows_spec_procedure(envs, task):
    env = envs[f"bullet_envs/Fetch{task}-v1"]
    for seed in range(100, 140):
        obs, _ = env.reset(seed=seed)
        obj, goal = _spec_reset(task, seed)
        np.testing.assert_array_equal(obs["desired_goal"], goal)
        if obj is not None:
            np.testing.assert_allclose(obs["achieved_goal"], obj, atol=1e-9)


def test_compute_reward_vectorised_and_consistent(envs):
    sparse = envs["bullet_envs/FetchPush-v1"].unwrapped
    dense = envs["bullet_envs/FetchPushDense-v1"].unwrapped
    rng = np.random.default_rng(0)
    a = rng.normal(size=(64, 3)) * 0.05
    b = rng.normal(size=(64, 3)) * 0.05
    infos = [{"is_success": 0.0}] * 64
    rs = sparse.compute_reward(a, b, infos)
    rd = dense.compute_reward(a, b, np.array(infos))
    d = np.linalg.norm(a - b, axis=-1)
    assert rs.shape == (64,) and rs.dtype == np.float32
    np.testing.assert_array_equal(rs, -(d > 0.05).astype(np.float32))
    assert rd.shape == (64,)
    np.testing.assert_allclose(rd, -d, rtol=1e-12)
    # Leading batch dims of any rank, and single goals.
    assert sparse.compute_reward(a.reshape(8, 8, 3), b.reshape(8, 8, 3), None).shape == (8, 8)
    assert float(sparse.compute_reward(a[0], a[0], {})) == 0.0
    with pytest.raises(ValueError, match="last dimension of 3"):
        sparse.compute_reward(a[:, :2], b[:, :2], None)
    # The step reward is compute_reward on the returned goals, bit for bit.
    for env in (sparse, dense):
        obs, _ = env.reset(seed=3)
        for _ in range(5):
            obs, r, _, _, info = env.step(env.action_space.sample())
            assert r == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
            dist = np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])
            assert info["is_success"] == float(dist < 0.05)


def test_success_when_goal_reached():
    env = FetchReachEnv()
    obs, _ = env.reset(seed=0)
    env.goal = obs["observation"][:3].copy()  # put the goal at the grip
    env._goal_t = tuple(env.goal)
    _, r, _, _, info = env.step(np.zeros(4))
    assert r == 0.0 and info["is_success"] == 1.0
    env.close()


def test_bad_input_errors():
    env = FetchPushEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(np.zeros((1, 4)))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([np.inf, 0.0, 0.0, 0.0]))
    env.close()
    with pytest.raises(TypeError, match="colour"):
        FetchPushEnv(colour="red")
    with pytest.raises(TypeError, match="colour"):
        gym.make("bullet_envs/FetchSlide-v1", colour="red")
    with pytest.raises(ValueError, match="reward_type"):
        FetchPushEnv(reward_type="shaped")
    with pytest.raises(ValueError, match="render_mode"):
        FetchPushEnv(render_mode="human")
    with pytest.raises(ValueError, match="width"):
        FetchPushEnv(render_mode="rgb_array", width=0)
    with pytest.raises(ValueError, match="unknown renderer"):
        FetchPushEnv(renderer="opengl")


def test_out_of_range_actions_are_clipped():
    a, b = FetchPushEnv(), FetchPushEnv()
    a.reset(seed=4)
    b.reset(seed=4)
    rng = np.random.default_rng(1)
    for _ in range(10):
        act = rng.uniform(-3, 3, size=4)
        oa = a.step(act)[0]
        ob = b.step(np.clip(act, -1, 1))[0]
        np.testing.assert_array_equal(oa["observation"], ob["observation"])
    a.close()
    b.close()


def test_euler_xyz_matches_scipy():
    Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(500, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats = np.vstack([quats, [[0, 0, 0, 1], [0, math.sqrt(0.5), 0, math.sqrt(0.5)]]])
    ours = np.array([quat_to_euler_xyz(*q) for q in quats])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy warns about the gimbal-lock case
        ref = Rotation.from_quat(quats).as_euler("XYZ")
    # Compare as rotations (angle triples are not unique at gimbal lock).
    back = Rotation.from_euler("XYZ", ours)
    np.testing.assert_allclose((back.inv() * Rotation.from_quat(quats)).magnitude(), 0,
                               atol=1e-7)
    np.testing.assert_allclose(ours[:500], ref[:500], atol=1e-7)
    # At gimbal lock the first angle is 0, as Gymnasium-Robotics' mat2euler does.
    assert ours[-1][0] == 0.0 and ours[-1][1] == pytest.approx(math.pi / 2)


def test_object_rot_and_velocities_in_observation():
    Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    env = FetchPushEnv()
    env.reset(seed=0)
    p = env.sim.p
    q = Rotation.from_euler("XYZ", [0.3, -0.2, 0.5]).as_quat()
    pos = p.getBasePositionAndOrientation(env.object)[0]
    p.resetBasePositionAndOrientation(env.object, [pos[0], pos[1], pos[2] + 0.2], q)
    p.resetBaseVelocity(env.object, [0.1, -0.2, 0.3], [0.4, 0.5, -0.6])
    obs, _ = env._get_obs()
    o = obs["observation"]
    np.testing.assert_allclose(o[11:14], [0.3, -0.2, 0.5], atol=1e-9)
    np.testing.assert_allclose(o[17:20], np.array([0.4, 0.5, -0.6]) * 0.04, atol=1e-9)
    np.testing.assert_allclose(o[14:17], np.array([0.1, -0.2, 0.3]) * 0.04 - o[20:23],
                               atol=1e-9)
    # grip_velp is the grip's velocity at the end of the step times dt. The grip slows
    # down towards the end of each step (Fetch-v4's soft weld), so under a steady full
    # action it is 0.67-0.71 of the step's displacement on FetchPush-v4, not 1.
    env.reset(seed=0)
    ratios = []
    for _ in range(5):
        prev = env._get_obs()[0]["observation"][:3]
        o = env.step(np.array([0.0, 1.0, 0.0, 0.0]))[0]["observation"]
        ratios.append(o[21] / (o[1] - prev[1]))
    assert all(0.6 < r < 0.9 for r in ratios[1:]), ratios
    env.close()


def test_never_terminates():
    env = gym.make("bullet_envs/FetchReach-v1")
    env.reset(seed=0)
    for t in range(50):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
    assert truncated  # the TimeLimit of 50 steps
    env.close()
