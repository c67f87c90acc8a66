"""PlayGround env: robot model, wheel control, physics, task, ids, API contracts.

Slow statistics (100,000 random steps, 100 scripted episodes) run with ``--runslow``.
"""
import math
import xml.etree.ElementTree as ET

import gymnasium as gym
import numpy as np
import pybullet
import pytest

import bullet_envs  # noqa: F401  (registers the ids)
from bullet_envs.sim import asset_path
from bullet_envs.playground import BALL, DISTRACTIONS, ROBOT, TASK, PlayGroundEnv
from bullet_envs.playground.scripted import ScriptedReacher, success_rate

IDS = ("bullet_envs/PlayGround-v1", "bullet_envs/PlayGroundTwoBalls-v1",
       "bullet_envs/PlayGroundImage-v1")
ALL_DISTRACTIONS = tuple(DISTRACTIONS)


def make(**kwargs):
    env = PlayGroundEnv(**kwargs)
    env.reset(seed=0)
    return env


def put(env, body, xy, z=None):
    """Teleport a body (at rest) to (x, y) on the floor."""
    z = BALL.radius if z is None else z
    pybullet.resetBasePositionAndOrientation(body, (xy[0], xy[1], z), (0, 0, 0, 1),
                                             physicsClientId=env._cid)
    pybullet.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0), physicsClientId=env._cid)


def body_pos(env, body):
    return np.array(pybullet.getBasePositionAndOrientation(body, physicsClientId=env._cid)[0])


def run(env, action, steps):
    obs = None
    for _ in range(steps):
        obs, *_ = env.step(np.asarray(action, dtype=np.float32))
    return obs


# ------------------------------------------------------------------ ids and spaces
def test_registered_ids_spaces_and_layouts():
    env = gym.make(IDS[0])
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    assert env.spec.max_episode_steps == 200
    assert obs.shape == (21,) and obs.dtype == np.float32
    assert u.obs_key is None
    assert u.obs_layout.fields == (("ball_pos", 3), ("robot_pos", 3), ("robot_rpy", 3),
                                   ("robot_vel", 3), ("robot_angvel", 3), ("left_wheel", 3),
                                   ("right_wheel", 3))
    assert env.action_space.shape == (2,)
    assert set(info) >= {"is_success", "distance", "initial_distance"}
    env.close()

    env = gym.make(IDS[1])
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    assert obs.shape == (24,) and u.obs_layout.names[:3] == ("ball_pos", "blue_ball_pos",
                                                             "robot_pos")
    np.testing.assert_allclose(u.obs_layout.get(obs, "blue_ball_pos"),
                               body_pos(u, u.blue), atol=1e-6)
    np.testing.assert_allclose(u.obs_layout.get(obs, "ball_pos"), body_pos(u, u.ball),
                               atol=1e-6)
    env.close()

    env = gym.make(IDS[2])
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["states"].shape == (6,) and obs["states"].dtype == np.float32
    assert u.obs_key == "states"
    assert u.obs_layout.fields == (("left_wheel", 3), ("right_wheel", 3))
    env.close()


def test_state_layout_matches_simulator():
    env = make(blue_ball=True)
    obs = run(env, [0.6, 0.2], 8)
    L = env.obs_layout
    pos, orn = env.robot.pose()
    vel, angvel = env.robot.velocity()
    (ql, vl), (qr, vr) = env.robot.wheel_states()
    np.testing.assert_allclose(L.get(obs, "robot_pos"), pos, atol=1e-6)
    np.testing.assert_allclose(L.get(obs, "robot_rpy"), pybullet.getEulerFromQuaternion(orn),
                               atol=1e-6)
    np.testing.assert_allclose(L.get(obs, "robot_vel"), vel, atol=1e-5)
    np.testing.assert_allclose(L.get(obs, "robot_angvel"), angvel, atol=1e-5)
    np.testing.assert_allclose(L.get(obs, "left_wheel"), [math.sin(ql), math.cos(ql), vl],
                               atol=1e-5)
    np.testing.assert_allclose(L.get(obs, "right_wheel"), [math.sin(qr), math.cos(qr), vr],
                               atol=1e-5)
    assert L.get(obs, "robot_pos")[2] == pytest.approx(0.16, abs=0.01)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_check_env(env_id):
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check
    env = gym.make(env_id)
    gym_check(env.unwrapped, skip_render_check=True)
    sb3_check(env.unwrapped, warn=True)
    env.close()
    env = gym.make(env_id, render_mode="rgb_array")
    gym_check(env.unwrapped)
    env.close()


def test_subproc_vec_env():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv
    # "module:id" makes each worker import bullet_envs (workers start fresh)
    venv = make_vec_env("bullet_envs:" + IDS[0], n_envs=2, seed=3, vec_env_cls=SubprocVecEnv)
    try:
        obs = venv.reset()
        assert obs.shape == (2, 21)
        for _ in range(5):
            obs, rew, done, infos = venv.step(np.random.uniform(-1, 1, (2, 2)))
        assert obs.shape == (2, 21) and np.isfinite(obs).all()
        assert all("is_success" in i for i in infos)
    finally:
        venv.close()


# -------------------------------------------------------------------- robot model
def test_urdf_numbers():
    env = make()
    cid, body = env._cid, env.robot.body
    masses = [pybullet.getDynamicsInfo(body, j, physicsClientId=cid)[0]
              for j in [-1] + env.robot.wheels]
    assert masses == pytest.approx([5.67, 1.5, 1.5])
    assert sum(masses) == pytest.approx(8.67)
    # chassis frictionless (the caster must be); wheels grip
    assert pybullet.getDynamicsInfo(body, -1, physicsClientId=cid)[1] == 0.0
    for j in env.robot.wheels:
        assert pybullet.getDynamicsInfo(body, j, physicsClientId=cid)[1] > 0.5
    left, right = (pybullet.getJointInfo(body, j, physicsClientId=cid)
                   for j in env.robot.wheels)
    assert left[1] == b"left_wheel_joint" and right[1] == b"right_wheel_joint"
    assert left[10] == pytest.approx(1.0) and right[10] == pytest.approx(1.0)  # max force
    # joint frames relative to the chassis centre (z 0.16): x 0.1, y +-0.17, axle z 0.11.
    # PyBullet gives them relative to the chassis body's centre of mass, which the merged
    # drive_and_batteries link (4.5 of the 5.67 kg, 0.06 m below) puts 0.0476 m lower.
    com = np.array(env.robot._inertial[0])
    np.testing.assert_allclose(com, (0.0, 0.0, -4.5 * 0.06 / 5.67), atol=1e-6)
    np.testing.assert_allclose(np.add(left[14], com), (0.1, 0.17, -0.05), atol=1e-6)
    np.testing.assert_allclose(np.add(right[14], com), (0.1, -0.17, -0.05), atol=1e-6)
    np.testing.assert_allclose(left[13], (0, 1, 0))
    assert env.robot.camera_mount == pytest.approx((0.25, 0.0, 0.20))
    # box / wheel / caster sizes from the URDF text
    root = ET.parse(asset_path(ROBOT.urdf)).getroot()
    chassis = root.find("link[@name='chassis']")
    assert chassis.find("collision/geometry/box").get("size") == "0.445 0.277 0.17"
    caster = chassis.findall("collision")[1]
    assert caster.find("geometry/sphere").get("radius") == "0.04"
    assert caster.find("origin").get("xyz") == "-0.2 0 -0.12"
    wheel = root.find("link[@name='left_wheel']")
    assert wheel.find("visual/geometry/cylinder").get("radius") == "0.11"
    assert wheel.find("visual/geometry/cylinder").get("length") == "0.05"
    # at rest on the floor: chassis centre at 0.16, wheels and caster touch the ground
    run(env, [0, 0], 5)
    assert env.robot.pose()[0][2] == pytest.approx(0.16, abs=2e-3)
    cps = pybullet.getContactPoints(bodyA=body, bodyB=env.arena_body, physicsClientId=cid)
    assert {c[3] for c in cps} == {-1, 0, 1}  # caster (chassis link), both wheels
    env.close()


@pytest.mark.parametrize("control", ["velocity", "torque"])
def test_plugin_controller_equals_python_loop(control):
    """The in-sub-step plugin controller reproduces the per-sub-step Python controller
    clip(1.0 (30 a - omega), +-1) (or a * 1 N m) bit for bit."""
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1.2, 1.2, (25, 2))
    traj = []
    for use_plugin in (True, False):
        env = PlayGroundEnv(control=control, use_pd_plugin=use_plugin)
        env.reset(seed=4)
        assert env.robot.use_plugin is use_plugin
        traj.append(np.array([env.step(a)[0] for a in actions]))
        env.close()
    np.testing.assert_array_equal(traj[0], traj[1])


SUBSTEPS = pytest.mark.parametrize("substeps", [20, 40])  # default 5 ms, the spec's 2.5 ms


@SUBSTEPS
def test_straight_line_drive(substeps):
    env = make(substeps=substeps)
    obs = run(env, [1, 1], 20)  # 2 s: reaches ~3.5 m
    L = env.obs_layout
    x, y, _ = L.get(obs, "robot_pos")
    assert x > 3.0
    assert abs(y) < 0.02 and abs(L.get(obs, "robot_rpy")[2]) < 0.01
    env.close()


@SUBSTEPS
def test_acceleration_limited_by_torque(substeps):
    """1 N m per wheel: a = 2 tau / (r m_eff), m_eff = 8.67 + 2 I_wheel / r^2 (~1.79 m/s^2),
    so both control modes accelerate alike at full command and velocity control tops
    out at 30 rad/s * 0.11 m = 3.3 m/s."""
    m_eff = 8.67 + 2 * 0.009075 / 0.11 ** 2
    accel = 2 * 1.0 / (0.11 * m_eff)
    for control in ("velocity", "torque"):
        env = make(control=control, substeps=substeps)
        obs = run(env, [1, 1], 5)
        speed = np.linalg.norm(env.obs_layout.get(obs, "robot_vel")[:2])
        assert speed == pytest.approx(accel * 0.5, rel=0.02)
        env.close()
    env = make(control="velocity", substeps=substeps)
    obs = run(env, [0.3, 0.3], 25)
    assert env.obs_layout.get(obs, "left_wheel")[2] == pytest.approx(9.0, abs=0.1)
    assert np.linalg.norm(env.obs_layout.get(obs, "robot_vel")[:2]) == pytest.approx(
        0.99, abs=0.02)
    env.close()
    env = make(control="torque", substeps=substeps)  # half torque, half acceleration
    obs = run(env, [0.5, 0.5], 5)
    assert np.linalg.norm(env.obs_layout.get(obs, "robot_vel")[:2]) == pytest.approx(
        accel * 0.25, rel=0.02)
    env.close()


@SUBSTEPS
def test_turn_in_place_and_yaw_rate(substeps):
    env = make(substeps=substeps)
    L = env.obs_layout
    yaws = [L.get(run(env, [-0.25, 0.25], 1), "robot_rpy")[2] for _ in range(15)]
    obs = run(env, [-0.25, 0.25], 1)
    assert np.linalg.norm(L.get(obs, "robot_pos")[:2]) < 0.1
    assert np.unwrap(yaws)[-1] > 3.0  # turned left (right wheel forward) by > 3 rad
    assert L.get(obs, "robot_angvel")[2] > 0
    env.close()
    # yaw rate = (v_right - v_left) / 0.34 with v = omega * 0.11
    for action in ([0.2, 0.6], [0.5, 0.1], [-0.3, 0.3], [0.4, 0.45]):
        env = make(substeps=substeps)
        for _ in range(12):
            obs, *_ = env.step(np.array(action, dtype=np.float32))
            v_l = L.get(obs, "left_wheel")[2] * ROBOT.wheel_radius
            v_r = L.get(obs, "right_wheel")[2] * ROBOT.wheel_radius
            assert L.get(obs, "robot_angvel")[2] == pytest.approx((v_r - v_l) / ROBOT.track,
                                                                  rel=0.05, abs=0.05)
        env.close()


@pytest.mark.parametrize("which", ["red", "blue"])
def test_ball_rolls_when_hit_and_stays_in_arena(which, monkeypatch):
    # success (which stops the robot) off, so that the robot can ram the red ball
    import dataclasses
    import bullet_envs.playground.env as env_module
    monkeypatch.setattr(env_module, "TASK", dataclasses.replace(TASK, success_distance=0.0))
    env = make(blue_ball=True)
    ball = env.ball if which == "red" else env.blue
    put(env, env.ball if which == "blue" else env.blue, (-3.0, 3.0))
    put(env, ball, (1.2, 0.0))
    for _ in range(15):
        env.step(np.array([1.0, 1.0], dtype=np.float32))
    ball_v = pybullet.getBaseVelocity(ball, physicsClientId=env._cid)
    speed, spin = np.linalg.norm(ball_v[0][:2]), np.linalg.norm(ball_v[1])
    assert body_pos(env, ball)[0] > 1.5 and speed > 0.5
    assert spin == pytest.approx(speed / BALL.radius, rel=0.3)  # rolling, not sliding
    # keep pushing it into the east wall and along it: it never leaves the arena
    for t in range(150):
        obs, *_ = env.step(np.array([1.0, 1.0 if t < 60 else 0.7], dtype=np.float32))
        p = body_pos(env, ball)
        assert abs(p[0]) < 5.6 and abs(p[1]) < 5.6 and 0.1 < p[2] < 1.0
    env.close()


def test_arena_variants():
    for arena, hits_east in (("closed", True), ("open", False)):
        env = make(arena=arena)
        ray = pybullet.rayTest((4.0, 0.0, 0.2), (7.0, 0.0, 0.2), physicsClientId=env._cid)[0]
        assert (ray[0] == env.arena_body) is hits_east
        for y in (5.0, -5.0):  # side walls along y = +-5.7 near x = -2 in both
            ray = pybullet.rayTest((-2.0, 0.0, 0.2), (-2.0, 2 * y, 0.2),
                                   physicsClientId=env._cid)[0]
            assert ray[0] == env.arena_body
            assert abs(ray[3][1]) == pytest.approx(5.6, abs=1e-3)
        env.close()


def _random_rollout(env, steps, seed):
    rng = np.random.default_rng(seed)
    bodies = [env.ball] + ([env.blue] if env.blue is not None else []) \
        + env.distraction_bodies
    obs, _ = env.reset(seed=seed)
    action = np.zeros(2, dtype=np.float32)
    for t in range(steps):
        if t % 5 == 0:
            action = rng.uniform(-1, 1, 2).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        assert np.isfinite(obs).all() and np.isfinite(reward)
        z = env.obs_layout.get(obs, "robot_pos")[2]
        roll, pitch, _ = env.obs_layout.get(obs, "robot_rpy")
        assert 0.1 < z < 0.35, f"robot z {z} at step {t}"
        assert abs(roll) < 0.6 and abs(pitch) < 0.6, f"robot tipped at step {t}"
        for b in bodies:
            p = body_pos(env, b)
            assert p[2] > -0.01 and abs(p[0]) < 5.6 and abs(p[1]) < 5.6, (t, b, p)
        if (t + 1) % 200 == 0:
            obs, _ = env.reset()


def test_random_steps_stay_sane():
    env = PlayGroundEnv(blue_ball=True, distractions=ALL_DISTRACTIONS)
    _random_rollout(env, 1500, seed=11)
    env.close()


@pytest.mark.slow
def test_random_steps_stay_sane_long():
    env = PlayGroundEnv(blue_ball=True, distractions=ALL_DISTRACTIONS)
    _random_rollout(env, 100_000, seed=12)
    env.close()


# ---------------------------------------------------------------------------- task
def test_success_continue_zeroes_velocity_and_keeps_ball():
    env = make()
    run(env, [0.5, 0.5], 5)
    x, y, _ = env.robot.pose()[0]
    put(env, env.ball, (x, y + 0.45))  # beside the robot, out of its way
    obs, reward, terminated, truncated, info = env.step(np.array([0.5, 0.5], np.float32))
    assert info["is_success"] and reward == 1.0 and not terminated
    L = env.obs_layout  # the observation already shows the stopped robot
    for name in ("robot_vel", "robot_angvel"):
        assert np.abs(L.get(obs, name)).max() < 1e-6
    assert L.get(obs, "left_wheel")[2] == 0.0 and L.get(obs, "right_wheel")[2] == 0.0
    vel, angvel = env.robot.velocity()
    assert np.abs(vel).max() < 1e-9 and np.abs(angvel).max() < 1e-9
    assert all(abs(v) < 1e-9 for _, v in env.robot.wheel_states())
    np.testing.assert_allclose(body_pos(env, env.ball)[:2], (x, y + 0.45), atol=0.02)
    env.close()


def test_failure_timeout_and_sparse_rewards():
    env = make()
    obs, r, term, trunc, info = env.step(np.zeros(2, np.float32))
    assert r == 0.0 and not info["is_success"] and not term
    env.close()
    env = make(failure_distance=2.0)
    d0 = env._initial_distance
    put(env, env.ball, (-(d0 + 1.9), 0.0) if d0 + 1.9 < 5 else (0.0, d0 + 1.9))
    obs, r, term, _, info = env.step(np.zeros(2, np.float32))
    assert not term and r == 0.0
    put(env, env.ball, (-4.9, -4.9))
    if math.hypot(4.9, 4.9) > d0 + 2.0:
        obs, r, term, _, info = env.step(np.zeros(2, np.float32))
        assert term and r == -1.0 and info["is_failure"]
    env.close()
    env = make(timeout_reward=-1.0, timeout_steps=4)
    rewards = [env.step(np.zeros(2, np.float32))[1] for _ in range(4)]
    assert rewards == [0.0, 0.0, 0.0, -1.0]
    env.close()
    env = gym.make(IDS[0], timeout_reward=-1.0)
    assert env.unwrapped.timeout_steps == 200


def test_require_facing():
    for facing, expect in ((False, True), (True, False)):
        env = make(require_facing=facing)
        put(env, env.ball, (0.0, 0.45))  # 90 deg to the left
        info = env.step(np.zeros(2, np.float32))[4]
        assert info["is_success"] is expect
        env.close()
    env = make(require_facing=True)
    put(env, env.ball, (0.42, 0.1))  # ahead, 13 deg off
    assert env.step(np.zeros(2, np.float32))[4]["is_success"]
    env.close()


def test_on_success_respawn_and_terminate():
    env = make(on_success="respawn")
    put(env, env.ball, (0.0, 0.45))
    obs, r, term, _, info = env.step(np.zeros(2, np.float32))
    assert r == 1.0 and not term and info["is_success"]
    new = env.obs_layout.get(obs, "ball_pos")
    assert np.hypot(*new[:2]) >= 0.5 and np.abs(new[:2]).max() <= 2.5
    assert info["initial_distance"] == pytest.approx(np.hypot(*new[:2]), abs=0.01)
    assert not env.step(np.zeros(2, np.float32))[4]["is_success"]
    env.close()
    env = make(on_success="terminate")
    put(env, env.ball, (0.0, 0.45))
    obs, r, term, _, info = env.step(np.zeros(2, np.float32))
    assert term and r == 1.0 and info["is_success"]
    env.close()


def test_dense_shaping_uses_ball_distance_with_distractions():
    """The original's defect: with distractions its initial distance (failure test and
    shaping reference) was the last distraction's. Here it is the ball's."""
    env = PlayGroundEnv(reward_type="dense", distractions=ALL_DISTRACTIONS,
                        failure_distance=2.0)
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        ball, robot = env.obs_layout.get(obs, "ball_pos"), env.obs_layout.get(obs, "robot_pos")
        assert info["initial_distance"] == pytest.approx(
            float(np.hypot(*(ball[:2] - robot[:2]))), abs=1e-5)
        d0 = info["initial_distance"]
        total, prev = 0.0, d0
        for _ in range(10):
            obs, r, term, _, info = env.step(np.array([0.4, 0.3], np.float32))
            assert r == pytest.approx((prev - info["distance"]) / d0, abs=1e-9) \
                or info["is_success"]
            if info["is_success"] or term:
                break
            total += r
            prev = info["distance"]
        else:
            assert total == pytest.approx((d0 - info["distance"]) / d0, abs=1e-9)
    # the failure test refers to the ball too: > 2 m beyond its initial distance
    obs, info = env.reset(seed=3)
    d0 = info["initial_distance"]
    far = [(x, y) for x in (-4.9, 4.9) for y in (-4.9, 4.9)
           if math.hypot(x, y) > d0 + 2.05]
    put(env, env.ball, far[0])
    obs, r, term, _, info = env.step(np.zeros(2, np.float32))
    assert term and info["is_failure"] and r == -1.0
    env.close()


def test_ball_properties_and_bounce():
    env = make()
    mass = pybullet.getDynamicsInfo(env.ball, -1, physicsClientId=env._cid)[0]
    assert mass == pytest.approx(BALL.mass)
    lo, hi = pybullet.getAABB(env.ball, physicsClientId=env._cid)
    assert np.subtract(hi, lo) == pytest.approx([2 * BALL.radius] * 3, abs=0.01)
    # dropped from 1 m (bottom), it bounces back to about 0.6^2 of the height
    put(env, env.ball, (-2.0, 2.0), z=1.0 + BALL.radius)
    peak, falling, bounced = 0.0, True, False
    for _ in range(400):
        pybullet.stepSimulation(physicsClientId=env._cid)
        z = body_pos(env, env.ball)[2] - BALL.radius
        vz = pybullet.getBaseVelocity(env.ball, physicsClientId=env._cid)[0][2]
        if falling and vz > 0:
            falling, bounced = False, True
        if bounced:
            peak = max(peak, z)
            if vz < 0:
                break
    assert peak == pytest.approx(0.36, abs=0.06)
    env.close()


def test_placement_uniform_and_polar():
    env = PlayGroundEnv(blue_ball=True)
    for seed in range(100):
        obs, _ = env.reset(seed=seed)
        for name in ("ball_pos", "blue_ball_pos"):
            p = env.obs_layout.get(obs, name)
            assert np.abs(p[:2]).max() <= 2.5 and np.hypot(*p[:2]) >= 0.5
            assert p[2] == pytest.approx(BALL.radius, abs=1e-6)
    env.close()
    env = PlayGroundEnv(placement="polar", blue_ball=True, distractions=("can", "cup"))
    far = 0
    for seed in range(100):
        env.reset(seed=seed)
        pts = [body_pos(env, b)[:2] for b in [env.ball, env.blue] + env.distraction_bodies]
        for i, p in enumerate(pts):
            assert np.abs(p).max() <= 5.0 and np.hypot(*p) >= 0.5
            for q in pts[:i]:
                assert np.hypot(*(p - q)) >= 0.5
        far += np.hypot(*pts[0]) > 2.5 * math.sqrt(2)
    assert far > 5  # polar placement reaches beyond the uniform box
    env.close()


def test_distractions_exist_and_bad_names_fail():
    env = make(distractions=ALL_DISTRACTIONS)
    assert len(env.distraction_bodies) == len(ALL_DISTRACTIONS)
    run(env, [0, 0], 5)
    for b in env.distraction_bodies:
        p = body_pos(env, b)
        assert np.abs(p[:2]).max() <= 2.5 and p[2] >= -0.01
    env.close()
    with pytest.raises(ValueError, match="unknown distraction 'piano'"):
        PlayGroundEnv(distractions=("can", "piano"))


# ---------------------------------------------------------------- API contracts
def test_seeded_resets_are_bit_identical():
    kwargs = dict(blue_ball=True, distractions=ALL_DISTRACTIONS)
    actions = np.random.default_rng(5).uniform(-1, 1, (60, 2)).astype(np.float32)

    def rollout(env, seed):
        out = [env.reset(seed=seed)[0]]
        out += [env.step(a)[0] for a in actions]
        return np.array(out)

    a, b = PlayGroundEnv(**kwargs), PlayGroundEnv(**kwargs)
    first = rollout(a, 7)
    rollout(a, 8)  # an unrelated episode in between
    np.testing.assert_array_equal(rollout(a, 7), first)
    np.testing.assert_array_equal(rollout(b, 7), first)
    assert not np.array_equal(rollout(b, 9), first)
    a.close(), b.close()


def test_bad_actions_raise_value_errors():
    env = make()
    for bad in (np.zeros(3), np.zeros((1, 2)), [0.1], np.array([np.nan, 0.0]),
                np.array([0.0, np.inf]), "ab", None):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    obs, *_ = env.step(np.array([5.0, -5.0]))  # finite out-of-range values are clipped
    assert np.isfinite(obs).all()
    env.close()


def test_bad_options_raise_clear_errors():
    with pytest.raises(TypeError, match="unexpected keyword argument 'colour'"):
        PlayGroundEnv(colour="red")
    for kwargs, match in ((dict(observation="pixels"), "unknown observation"),
                          (dict(control="pwm"), "unknown control"),
                          (dict(arena="round"), "unknown arena"),
                          (dict(placement="grid"), "unknown placement"),
                          (dict(reward_type="shaped"), "unknown reward_type"),
                          (dict(on_success="stop"), "unknown on_success"),
                          (dict(image_size=4), "image_size"),
                          (dict(substeps=0), "substeps"),
                          (dict(failure_distance=-1.0), "failure_distance"),
                          (dict(render_mode="human"), "render_mode"),
                          (dict(overview="top"), "unknown overview"),
                          (dict(width=4), "width"), (dict(height=1.5), "height")):
        with pytest.raises(ValueError, match=match):
            PlayGroundEnv(**kwargs)
    env = make()
    with pytest.raises(ValueError, match="reset options"):
        env.reset(options={"ball": (1, 1)})
    env.close()


# ----------------------------------------------------------------------- images
def test_render_and_camera_images():
    env = PlayGroundEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8 and frame.std() > 5
    assert PlayGroundEnv(render_mode="rgb_array", width=160, height=120).render_overview() \
        .shape == (120, 160, 3)
    assert PlayGroundEnv().render() is None
    # a red ball straight ahead fills the middle of the robot camera image with red
    put(env, env.ball, (1.0, 0.0))
    img = env.camera_image().astype(int)
    assert img.shape == (64, 64, 3)
    red = (img[..., 0] > 100) & (img[..., 1] < 60) & (img[..., 2] < 60)
    rows, cols = np.nonzero(red)
    assert red.sum() > 20
    assert cols.mean() == pytest.approx(31.5, abs=2) and rows.mean() > 32  # centred, low
    put(env, env.ball, (-1.0, 0.0))  # behind the robot: no red at all
    img = env.camera_image().astype(int)
    assert not ((img[..., 0] > 100) & (img[..., 1] < 60) & (img[..., 2] < 60)).any()
    env.close()


def test_image_observation_size_and_content():
    env = gym.make(IDS[2], image_size=48)
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (48, 48, 3)
    assert env.observation_space.contains(obs)
    first = obs["image"].copy()
    for _ in range(5):
        obs, *_ = env.step(np.array([-0.5, 0.5], np.float32))
    assert not np.array_equal(first, obs["image"])  # the view turns with the robot
    u = env.unwrapped
    np.testing.assert_array_equal(obs["image"], u.camera_image())
    np.testing.assert_allclose(obs["states"][2], u.robot.wheel_states()[0][1], atol=1e-5)
    x, y, _ = u.robot.pose()[0]
    put(u, u.ball, (x + 0.1, y + 0.45))
    obs, r, *_, info = env.step(np.array([0.5, 0.5], np.float32))
    assert info["is_success"] and r == 1.0
    assert obs["states"][2] == 0.0 and obs["states"][5] == 0.0  # stopped
    assert env.observation_space.contains(obs)
    env.close()


def whole_scene(u):
    """The robot camera frame as TinyRenderer draws it with the floor and the robot shown
    (how the camera rendered before it filled the floor in itself)."""
    side = u.image_size
    with u.camera.visuals_shown():
        _, _, rgba, _, _ = pybullet.getCameraImage(
            side, side, viewMatrix=u.robot.camera_matrices(*u.robot.pose()),
            projectionMatrix=u.camera.projection, renderer=pybullet.ER_TINY_RENDERER,
            shadow=0, flags=pybullet.ER_NO_SEGMENTATION_MASK, physicsClientId=u._cid)
    return np.asarray(rgba, np.uint8).reshape(side, side, 4)[:, :, :3]


def place_robot(u, x, y, yaw):
    orn = pybullet.getQuaternionFromEuler((0, 0, yaw))
    com = pybullet.multiplyTransforms((x, y, ROBOT.spawn_pos[2]), orn, *u.robot._inertial)
    pybullet.resetBasePositionAndOrientation(u.robot.body, *com, physicsClientId=u._cid)


@pytest.mark.parametrize("arena", ["closed", "open"])
def test_camera_floor_fill_equals_whole_scene_render(arena):
    """The camera fills the floor in itself; its frames equal TinyRenderer's frames of the
    whole scene pixel for pixel, along a random rollout and where the floor's edge or the
    far plane shows. The whole-scene render returns some frames all black (here at step
    274, and by the floor's edge at (14.9, -3)); without the floor it does not, and the
    camera must not either."""
    env = gym.make(IDS[2], arena=arena, **({} if arena == "closed" else {"blue_ball": True}))
    u = env.unwrapped
    env.reset(seed=7)
    rng = np.random.default_rng(123)
    compared = black = 0
    for k, a in enumerate(rng.uniform(-1.2, 1.2, (280, 2)).astype(np.float32)):
        obs, _, terminated, truncated, _ = env.step(a)
        assert obs["image"].any(), f"all-black camera frame at step {k}"
        ref = whole_scene(u)
        if not ref.any():
            black += 1
            continue
        np.testing.assert_array_equal(obs["image"], ref, err_msg=f"step {k}")
        compared += 1
        if terminated or truncated:
            env.reset(seed=1000 + k)
    assert compared >= 270, (compared, black)
    for x, y, yaw in ((12.0, 0.0, 0.0), (13.5, 13.5, math.pi / 4), (-10.0, 3.0, math.pi),
                      (0.0, -14.0, -math.pi / 2), (4.8, 4.8, math.pi / 4),
                      (-5.3, 0.0, 2.0), (14.9, -3.0, -0.3)):
        place_robot(u, x, y, yaw)
        img, ref = u.camera_image(), whole_scene(u)
        assert img.any(), (x, y)
        if ref.any():
            np.testing.assert_array_equal(img, ref, err_msg=str((x, y)))
            compared += 1
    assert compared >= 275, (compared, black)
    env.close()


def test_image_shows_balls_walls_and_floor():
    env = PlayGroundEnv(observation="image", blue_ball=True)
    env.reset(seed=0)
    put(env, env.ball, (0.8, 0.25))   # ahead, to the left (+y)
    put(env, env.blue, (0.8, -0.25))  # ahead, to the right
    img = env.camera_image().astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    red = (r > 100) & (g < 60) & (b < 60)
    blue = (b > 100) & (r < 60) & (g < 100)
    assert red.sum() > 40 and blue.sum() > 40
    assert np.nonzero(red)[1].mean() < 28 and np.nonzero(blue)[1].mean() > 36
    floor = (img == env.camera.floor_rgb).all(-1)
    assert floor[40:].mean() > 0.8 and not floor[:28].any()  # floor below the horizon only
    wall = (b > r + 8) & (r > 70) & (r < 160) & ~blue          # grey-blue walls
    assert wall[:32].sum() > 50
    assert (img[0] == 255).all()  # sky (TinyRenderer's white background) above the walls
    obs, *_ = env.step(np.zeros(2, np.float32))
    np.testing.assert_array_equal(obs["image"], env.camera_image())
    env.close()


def test_rendering_leaves_physics_bit_identical():
    """Hiding and showing visuals (robot camera, overview renders) never moves the physics:
    an image env that also renders overviews steps exactly as a state env that renders
    nothing."""
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (60, 2)).astype(np.float32)
    plain = PlayGroundEnv()
    seen = PlayGroundEnv(observation="image", render_mode="rgb_array", width=32, height=32,
                         overview="follow")
    plain.reset(seed=4)
    seen.reset(seed=4)
    for k, a in enumerate(actions):
        o1, r1, t1, _, i1 = plain.step(a)
        o2, r2, t2, _, i2 = seen.step(a)
        if k % 7 == 0:
            seen.render()
        assert (r1, t1, i1) == (r2, t2, i2)
        assert o1[-6:].tobytes() == o2["states"].tobytes()
        for env_a, env_b, body_a, body_b in ((plain, seen, plain.robot.body, seen.robot.body),
                                             (plain, seen, plain.ball, seen.ball)):
            assert pybullet.getBasePositionAndOrientation(body_a, physicsClientId=env_a._cid) \
                == pybullet.getBasePositionAndOrientation(body_b, physicsClientId=env_b._cid)
            assert pybullet.getBaseVelocity(body_a, physicsClientId=env_a._cid) \
                == pybullet.getBaseVelocity(body_b, physicsClientId=env_b._cid)
    plain.close()
    seen.close()


def test_overview_follow_frames_robot_and_ball():
    counts = {}
    for mode in ("arena", "follow"):
        env = PlayGroundEnv(observation="image", render_mode="rgb_array", overview=mode,
                            width=160, height=120)
        env.reset(seed=5)
        before = env.camera_image()
        frame = env.render().astype(int)
        assert frame.shape == (120, 160, 3)
        np.testing.assert_array_equal(env.camera_image(), before)  # hidden again
        r, g, b = frame[..., 0], frame[..., 1], frame[..., 2]
        orange = (r > 150) & (g > 70) & (g < 170) & (b < 80)  # the robot's chassis
        red = (r > 100) & (g < 60) & (b < 60)
        floor = (frame == env.camera.floor_rgb).all(-1)
        counts[mode] = orange.sum(), red.sum(), floor.mean()
        env.close()
    assert min(counts["arena"][:2]) > 0 and counts["arena"][2] > 0.3
    assert counts["follow"][0] > 10 * counts["arena"][0]
    assert counts["follow"][1] > 10 * counts["arena"][1] and counts["follow"][2] > 0.5


# --------------------------------------------------------------------- scripted
def test_scripted_controller_reaches_ball():
    env = gym.make(IDS[0])
    assert success_rate(env, episodes=20, seed=100) >= 0.9
    env.close()
    with pytest.raises(ValueError, match="flat state observation"):
        ScriptedReacher.for_env(gym.make(IDS[2]))


@pytest.mark.slow
def test_scripted_controller_reaches_ball_95_of_100():
    env = gym.make(IDS[0])
    rate = success_rate(env, episodes=100, seed=0)
    env.close()
    assert rate >= 0.95, rate


def test_substeps_option_keeps_behaviour():
    """20 x 5 ms (default) vs the spec's 40 x 2.5 ms: the same drive within 1 cm."""
    rng = np.random.default_rng(2)
    actions = np.repeat(rng.uniform(-1, 1, (6, 2)), 5, axis=0).astype(np.float32)
    ends = []
    for substeps in (20, 40):
        env = PlayGroundEnv(substeps=substeps)
        env.reset(seed=3)
        ends.append(run_actions(env, actions))
        env.close()
    diff = np.abs(ends[0] - ends[1])
    assert diff[3:5].max() < 0.01 and diff[8] < 0.02  # robot x, y (m), yaw (rad)


def run_actions(env, actions):
    obs = None
    for a in actions:
        obs, *_ = env.step(a)
    return obs
