"""Envs you can trust (issue 9): objects that leave the open arena's floor end the
episode.
"""
import gymnasium as gym
import numpy as np
import pybullet
import pytest

import bullet_envs
from bullet_envs.playground import PlayGroundEnv
from bullet_envs.playground.scene import FELL_OFF_DEPTH, FLOOR_HALF

PG = bullet_envs.PLAYGROUND_IDS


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
