"""Headless PyBullet re-creations of the Fetch manipulation tasks and SocialBot's PlayGround.

Importing this package registers every env id with gymnasium::

    import gymnasium as gym
    import bullet_envs  # noqa: F401
    env = gym.make("bullet_envs/FetchPush-v0")

or without an explicit import: ``gym.make("bullet_envs:bullet_envs/FetchPush-v0")``.
"""
from gymnasium.envs.registration import register, registry

from bullet_envs.quiet import quiet_output

with quiet_output():  # PyBullet prints a "pybullet build time" banner from C on import
    import pybullet  # noqa: F401

from bullet_envs.layout import ObsLayout  # noqa: E402

__version__ = "0.1.0"

FETCH_TASKS = ("Reach", "Push", "PickAndPlace", "Slide")
FETCH_IDS = tuple(f"bullet_envs/Fetch{t}{d}-v0" for t in FETCH_TASKS for d in ("", "Dense"))
PLAYGROUND_IDS = (
    "bullet_envs/PlayGround-v0",
    "bullet_envs/PlayGroundTwoBalls-v0",
    "bullet_envs/PlayGroundImage-v0",
)
ALL_IDS = FETCH_IDS + PLAYGROUND_IDS


def _register(env_id, entry_point, max_episode_steps, kwargs):
    if env_id not in registry:
        register(id=env_id, entry_point=entry_point, max_episode_steps=max_episode_steps,
                 kwargs=kwargs)


for _task in FETCH_TASKS:
    for _suffix, _reward in (("", "sparse"), ("Dense", "dense")):
        _register(f"bullet_envs/Fetch{_task}{_suffix}-v0", f"bullet_envs.fetch:Fetch{_task}Env",
                  50, {"reward_type": _reward})

_register("bullet_envs/PlayGround-v0", "bullet_envs.playground:PlayGroundEnv", 200, {})
_register("bullet_envs/PlayGroundTwoBalls-v0", "bullet_envs.playground:PlayGroundEnv", 200,
          {"blue_ball": True})
_register("bullet_envs/PlayGroundImage-v0", "bullet_envs.playground:PlayGroundEnv", 200,
          {"observation": "image"})

__all__ = ["ObsLayout", "FETCH_IDS", "PLAYGROUND_IDS", "ALL_IDS"]
