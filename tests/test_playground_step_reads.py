"""PlayGround reads each body's state once per step: the reads it reuses must be current.

The state observation takes the robot's pose and velocity from one read of its base state
(``Pioneer.pose_velocity``), and ``_fell_off`` reuses the robot's and the red ball's
positions that the observation has just read. Both must equal fresh reads after every step,
in every success branch (continue stops the robot, respawn moves the ball)."""
import numpy as np
import pybullet
import pytest

from bullet_envs.playground import PlayGroundEnv
from bullet_envs.playground.scripted import ScriptedReacher


def test_pose_velocity_is_pose_and_velocity():
    env = PlayGroundEnv()
    env.reset(seed=2)
    rng = np.random.default_rng(2)
    for a in rng.uniform(-1, 1, (30, 2)).astype(np.float32):
        env.step(a)
        pose, vel = env.robot.pose_velocity()
        assert pose == env.robot.pose() and vel == env.robot.velocity()  # bit for bit
    env.close()


@pytest.mark.parametrize("on_success", ["continue", "respawn", "terminate"])
def test_cached_positions_are_current_after_every_step(on_success):
    env = PlayGroundEnv(on_success=on_success, blue_ball=True)
    obs, _ = env.reset(seed=3)
    ctrl = ScriptedReacher.for_env(env)
    successes = 0
    for _ in range(150):
        obs, _, terminated, _, info = env.step(ctrl(obs))
        cid = env._cid
        assert env._ball_pos == pybullet.getBasePositionAndOrientation(env.ball, cid)[0]
        assert env._robot_pose == env.robot.pose()
        np.testing.assert_array_equal(env.obs_layout.get(obs, "ball_pos"),
                                      np.float32(env._ball_pos))
        successes += info["is_success"]
        if terminated:
            obs, _ = env.reset()
    assert successes > 0  # the success branches ran
    env.close()
