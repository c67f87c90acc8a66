"""Envs you can trust (issue 9): closed envs refuse to run, copies and pickles are refused,
the PlayGround robot does not roll over, objects that leave the open arena's floor end the
episode, and PyBullet's start-up banner stays out of the user's output.

The 100,000-step roll-over fuzz runs with ``--runslow``.
"""
import copy
import gc
import math
import os
import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pybullet
import pytest

import bullet_envs
from bullet_envs.playground import PlayGroundEnv
from bullet_envs.playground.scene import FELL_OFF_DEPTH, FLOOR_HALF
from bullet_envs.quiet import quiet_fds, quiet_output

PG = bullet_envs.PLAYGROUND_IDS


def world_state(cid):
    """Every body's pose and velocity, and every joint's state, in client ``cid``."""
    out = []
    for i in range(pybullet.getNumBodies(physicsClientId=cid)):
        body = pybullet.getBodyUniqueId(i, physicsClientId=cid)
        out.append(pybullet.getBasePositionAndOrientation(body, physicsClientId=cid))
        out.append(pybullet.getBaseVelocity(body, physicsClientId=cid))
        n = pybullet.getNumJoints(body, physicsClientId=cid)
        if n:
            out.append([s[:2] for s in pybullet.getJointStates(body, range(n),
                                                               physicsClientId=cid)])
    return out


# ------------------------------------------------------------------- closed envs
@pytest.mark.parametrize("env_id", bullet_envs.ALL_IDS)
def test_closed_env_raises_and_leaves_newer_env_alone(env_id):
    a = gym.make(env_id, render_mode="rgb_array")
    a.reset(seed=0)
    a.step(a.action_space.sample())
    a.close()
    a.close()  # twice is fine
    b = gym.make(env_id, render_mode="rgb_array")
    b.reset(seed=1)
    b.step(np.zeros(b.action_space.shape, np.float32))
    cid = b.unwrapped._cid
    # the case that made this dangerous: PyBullet hands A's freed id to B
    assert a.unwrapped._cid == cid
    before = world_state(cid)
    for call in (lambda: a.step(a.action_space.sample()), lambda: a.reset(seed=0),
                 a.render, a.unwrapped.render):
        with pytest.raises(RuntimeError, match="is closed; make a new env"):
            call()
    assert world_state(cid) == before
    b.step(np.zeros(b.action_space.shape, np.float32))  # B still works
    b.close()


def test_closed_playground_helpers_raise():
    env = PlayGroundEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.close()
    for call in (env.render_overview, env.camera_image, env.render,
                 lambda: env.step(np.zeros(2, np.float32))):
        with pytest.raises(RuntimeError, match="PlayGroundEnv is closed"):
            call()
    env = PlayGroundEnv()
    env.sim.close()  # closing the sim alone counts too
    with pytest.raises(RuntimeError, match="closed"):
        env.reset(seed=0)


@pytest.mark.parametrize("env_id", [bullet_envs.FETCH_IDS[2], PG[0], PG[2]])
def test_copy_deepcopy_and_pickle_refused(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    cid = env.unwrapped._cid
    # (a shallow copy of a wrapper only shares the env, as any second reference does)
    attempts = [(copy.deepcopy, env), (pickle.dumps, env), (lambda e: pickle.dumps(e, 2), env),
                (copy.deepcopy, env.unwrapped), (copy.copy, env.unwrapped),
                (pickle.dumps, env.unwrapped)]
    for attempt, target in attempts:
        with pytest.raises(TypeError, match=r"cannot be copied or pickled.*gymnasium\.make"):
            attempt(target)
    with pytest.raises(TypeError, match="BulletSim cannot be copied"):
        copy.deepcopy(env.unwrapped.sim)
    gc.collect()  # no half-made copy disconnects the client when it is collected
    assert pybullet.getConnectionInfo(physicsClientId=cid)["isConnected"] == 1
    env.step(env.action_space.sample())
    env.close()


def test_refusal_names_a_direct_construction():
    env = PlayGroundEnv()
    with pytest.raises(TypeError, match=r"PlayGroundEnv\(\.\.\.\)"):
        copy.deepcopy(env)
    env.close()
    with pytest.raises(RuntimeError, match=r"make a new env with PlayGroundEnv\(\.\.\.\)"):
        env.reset()


# ---------------------------------------------------------------------- roll-over
def tilt_deg(env) -> float:
    """Angle (degrees) between the chassis' up axis and the world's."""
    m = pybullet.getMatrixFromQuaternion(env.robot.pose()[1])
    return math.degrees(math.acos(max(-1.0, min(1.0, m[8]))))


def test_full_speed_then_spin_does_not_flip():
    """The issue's repro: 10 steps full ahead, then hold a spin. The old model (uniform
    chassis box, wheel friction 2.0) tilted past 60 deg by step 23 and ended upside down."""
    env = gym.make(PG[0])
    env.reset(seed=0)
    u = env.unwrapped
    tilts = []
    for t in range(200):
        action = (1.0, 1.0) if t < 10 else (-1.0, 1.0)
        env.step(np.array(action, np.float32))
        tilts.append(tilt_deg(u))
    assert max(tilts) < 30.0, (max(tilts), int(np.argmax(tilts)))
    assert u.robot.pose()[0][2] == pytest.approx(0.16, abs=0.01)  # on its wheels
    env.close()


CORNERS = np.array([[1, 1], [-1, -1], [1, -1], [-1, 1]], np.float32)


def adversarial_actions(rng, steps):
    """Mixed worst cases: full-speed runs (ahead or back) followed by full spins, bang-bang
    between the four corners of the action box every 1-10 steps, and uniform random
    actions held 1-5 steps."""
    out = []
    while len(out) < steps:
        kind = rng.integers(3)
        if kind == 0:
            out += [CORNERS[rng.integers(2)]] * int(rng.integers(5, 16))
            out += [CORNERS[2 + rng.integers(2)]] * int(rng.integers(3, 21))
        elif kind == 1:
            for _ in range(int(rng.integers(2, 8))):
                out += [CORNERS[rng.integers(4)]] * int(rng.integers(1, 11))
        else:
            for _ in range(int(rng.integers(2, 8))):
                out += [rng.uniform(-1, 1, 2).astype(np.float32)] * int(rng.integers(1, 6))
    return out[:steps]


VARIANTS = {  # every registered PlayGround id, and torque control (with the open arena)
    "PlayGround": (PG[0], {}),
    "TwoBalls": (PG[1], {}),
    "Image": (PG[2], {"image_size": 16}),  # image size does not touch the physics
    "torque": (PG[0], {"control": "torque"}),
    "torque-open": (PG[0], {"control": "torque", "arena": "open"}),
}


def fuzz_no_flip(env_id, kwargs, steps, seed, limit=60.0):
    env = gym.make(env_id, max_episode_steps=200, **kwargs)
    u = env.unwrapped
    env.reset(seed=seed)
    worst, flipped = 0.0, 0
    for t, action in enumerate(adversarial_actions(np.random.default_rng(seed), steps)):
        _, _, terminated, truncated, info = env.step(action)
        x, y, _ = u.robot.pose()[0]
        if max(abs(x), abs(y)) < FLOOR_HALF - 0.5:  # not tipping over the open floor's edge
            tilt = tilt_deg(u)
            worst = max(worst, tilt)
            flipped += tilt > limit
        if u.arena == "closed":
            assert not info["fell_off"], t
        if terminated or truncated:
            env.reset()
    env.close()
    assert flipped == 0, f"{flipped} of {steps} steps tilted past {limit} deg (max {worst:.0f})"
    return worst


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_fuzz_never_flips(variant):
    env_id, kwargs = VARIANTS[variant]
    fuzz_no_flip(env_id, kwargs, steps=1200, seed=3)


@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_fuzz_never_flips_long(variant):
    env_id, kwargs = VARIANTS[variant]
    fuzz_no_flip(env_id, kwargs, steps=20_000, seed=4)  # 100,000 steps over the variants


def test_torque_control_tops_out_at_30_rad_s():
    """Torque control is a N m up to the motors' top speed; without that the wheels spun up
    to 100 rad/s and the robot spun out above 3.5 m/s."""
    env = PlayGroundEnv(control="torque", arena="open")
    env.reset(seed=0)
    for _ in range(40):
        env.step(np.array([1.0, 1.0], np.float32))
    (_, wl), (_, wr) = env.robot.wheel_states()
    assert 29.0 < wl < 30.01 and 29.0 < wr < 30.01  # (the old torque mode: > 40 rad/s)
    env.close()


# --------------------------------------------------------------------- fell off
def put(env, body, pos, vel=(0.0, 0.0, 0.0)):
    pybullet.resetBasePositionAndOrientation(body, pos, (0, 0, 0, 1), physicsClientId=env._cid)
    pybullet.resetBaseVelocity(body, vel, (0, 0, 0), physicsClientId=env._cid)


def test_floor_constants_match_the_arena_urdfs():
    for arena in ("open", "closed"):
        env = PlayGroundEnv(arena=arena)
        lo, hi = pybullet.getAABB(env.arena_body, -1, physicsClientId=env._cid)
        assert hi[0] == pytest.approx(FLOOR_HALF, abs=0.01)
        assert lo[1] == pytest.approx(-FLOOR_HALF, abs=0.01)
        assert hi[2] == pytest.approx(0.0, abs=0.01)
        env.close()


def test_robot_driving_off_the_open_arena_terminates():
    env = gym.make(PG[0], arena="open", max_episode_steps=1000)
    obs, info = env.reset(seed=0)
    assert info["fell_off"] is False
    u = env.unwrapped
    put(u, u.ball, (-3.0, 3.0, 0.127))  # out of the way
    for t in range(300):  # straight ahead through the open +x side
        obs, reward, terminated, truncated, info = env.step(np.array([1, 1], np.float32))
        if terminated:
            break
        assert not info["fell_off"]
    assert terminated and info["fell_off"] and not truncated
    x = u.obs_layout.get(obs, "robot_pos")[0]
    assert FLOOR_HALF < x < FLOOR_HALF + 0.5  # ended on the step it passed the edge
    env.close()


@pytest.mark.parametrize("where", ["edge", "below"])
def test_ball_leaving_the_floor_terminates(where):
    env = PlayGroundEnv(arena="open", blue_ball=True)
    env.reset(seed=0)
    if where == "edge":  # rolling towards the edge at 3 m/s
        put(env, env.blue, (FLOOR_HALF - 0.2, 0.0, 0.127), vel=(3.0, 0.0, 0.0))
    else:  # under the floor (as if it had tunnelled through it)
        put(env, env.ball, (1.0, 1.0, -FELL_OFF_DEPTH - 0.1))
    _, _, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert terminated and info["fell_off"]
    env.reset(seed=0)  # a fresh episode is fine again
    _, _, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert not terminated and not info["fell_off"]
    env.close()


def test_distraction_leaving_the_floor_terminates():
    env = PlayGroundEnv(arena="open", distractions=("can",))
    env.reset(seed=0)
    put(env, env.distraction_bodies[0], (0.0, -(FLOOR_HALF + 1.0), 0.1))
    assert env.step(np.zeros(2, np.float32))[4]["fell_off"]
    env.close()


# ------------------------------------------------------------------ start-up banner
def _run(code):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env.pop("BULLET_ENVS_VERBOSE", None)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=300)


def test_no_pybullet_banner_on_stdout_or_stderr():
    code = ("print('before', flush=True)\n"
            "import gymnasium, bullet_envs\n"
            "for i in bullet_envs.ALL_IDS:  # the Fetch envs load the EGL plugin if it loads\n"
            "    e = gymnasium.make(i, render_mode='rgb_array'); e.reset(seed=0)\n"
            "    e.step(e.action_space.sample()); e.render(); e.render(); e.close()\n"
            "print('after')\n")
    res = _run(code)
    assert res.returncode == 0, res.stderr
    assert res.stdout == "before\nafter\n"  # nothing from PyBullet, user output intact
    for banner in ("pybullet build time", "argv[0]", "EGL", "GL_VENDOR"):
        assert banner not in res.stderr, res.stderr


def test_silencing_does_not_swallow_errors():
    res = _run("import gymnasium, bullet_envs\n"
               "gymnasium.make('bullet_envs/PlayGround-v1', arena='round')\n")
    assert res.returncode != 0
    assert res.stdout == ""
    assert res.stderr.lstrip().startswith("Traceback") and "unknown arena" in res.stderr


def test_quiet_fds_restores_descriptors():
    before = [os.fstat(fd).st_ino for fd in (1, 2)]
    with pytest.raises(ZeroDivisionError):
        with quiet_output():
            with quiet_fds((1,)):  # nesting is fine
                assert os.fstat(1).st_ino == os.stat(os.devnull).st_ino
                1 / 0
    assert [os.fstat(fd).st_ino for fd in (1, 2)] == before
