"""SocialBot's PlayGround navigation task (Pioneer 2DX robot, red ball) in headless PyBullet.

See :class:`PlayGroundEnv` for the observation layout and options, and
:mod:`bullet_envs.playground.scripted` for a scripted reach-the-ball controller.
"""
from bullet_envs.playground.env import (DEFAULT_SUBSTEPS, SPEC_SUBSTEPS, STATE_FIELDS,
                                        PlayGroundEnv)
from bullet_envs.playground.robot import ROBOT
from bullet_envs.playground.scene import BALL, DISTRACTIONS
from bullet_envs.playground.task import TASK

__all__ = ["PlayGroundEnv", "ROBOT", "BALL", "DISTRACTIONS", "TASK", "STATE_FIELDS",
           "DEFAULT_SUBSTEPS", "SPEC_SUBSTEPS"]
