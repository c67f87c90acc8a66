"""Envs you can trust (issue 9): the PlayGround robot does not roll over, and objects that
leave the open arena's floor end the episode.

The 100,000-step roll-over fuzz runs with ``--runslow``.
"""
import math

import gymnasium as gym
import numpy as np
import pybullet
import pytest

import bullet_envs
from bullet_envs.playground import PlayGroundEnv
from bullet_envs.playground.scene import FELL_OFF_DEPTH, FLOOR_HALF

PG = bullet_envs.PLAYGROUND_IDS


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
