"""Headless PyBullet re-creations of the Fetch manipulation tasks and SocialBot's PlayGround.

Importing this package registers every env id with gymnasium::

    import gymnasium as gym
    import bullet_envs  # noqa: F401
    env = gym.make("bullet_envs/FetchPush-v1")

or without an explicit import: ``gym.make("bullet_envs:bullet_envs/FetchPush-v1")``.

The ``-vN`` of an id is its physics version (:mod:`bullet_envs.versions`): a change that
alters rollouts bumps it. :data:`ALL_IDS` lists the current ids; the ``-v0`` ids of
:data:`DEPRECATED_IDS` still work for one release, build the ``-v1`` physics and warn
(``-v0`` named several physics versions). ``physics_version(env_id)`` and
``env.unwrapped.physics_version`` give the version.
"""
from bullet_envs.quiet import quiet_output

with quiet_output():  # PyBullet prints a "pybullet build time" banner from C on import
    import pybullet  # noqa: F401

from bullet_envs.layout import ObsLayout  # noqa: E402

__version__ = "0.1.0"

from bullet_envs.versions import (  # noqa: E402
    DEPRECATED_ALIASES,
    PHYSICS_VERSIONS,
    EnvIdDeprecationWarning,
    PhysicsVersion,
    canonical_id,
    physics_info,
    physics_version,
    register_all,
)

FETCH_TASKS = ("Reach", "Push", "PickAndPlace", "Slide")
#: the current ids (each builds the physics PHYSICS_VERSIONS names)
FETCH_IDS = tuple(f"bullet_envs/Fetch{t}{d}-v{physics_version(f'bullet_envs/Fetch{t}{d}')}"
                  for t in FETCH_TASKS for d in ("", "Dense"))
PLAYGROUND_IDS = tuple(f"bullet_envs/{n}-v{physics_version(f'bullet_envs/{n}')}"
                       for n in ("PlayGround", "PlayGroundTwoBalls", "PlayGroundImage"))
ALL_IDS = FETCH_IDS + PLAYGROUND_IDS
#: the deprecated aliases, registered for one release (``-v0``: each builds its ``-v1``
#: and warns with an :class:`EnvIdDeprecationWarning`)
DEPRECATED_IDS = tuple(DEPRECATED_ALIASES)

_SPECS = {f"bullet_envs/Fetch{t}{d}": (f"bullet_envs.fetch:Fetch{t}Env", 50, {"reward_type": r})
          for t in FETCH_TASKS for d, r in (("", "sparse"), ("Dense", "dense"))}
_SPECS.update({
    "bullet_envs/PlayGround": ("bullet_envs.playground:PlayGroundEnv", 200, {}),
    "bullet_envs/PlayGroundTwoBalls": ("bullet_envs.playground:PlayGroundEnv", 200,
                                       {"blue_ball": True}),
    "bullet_envs/PlayGroundImage": ("bullet_envs.playground:PlayGroundEnv", 200,
                                    {"observation": "image"}),
})
register_all(_SPECS)

__all__ = ["ObsLayout", "FETCH_IDS", "PLAYGROUND_IDS", "ALL_IDS", "DEPRECATED_IDS",
           "PHYSICS_VERSIONS", "DEPRECATED_ALIASES", "PhysicsVersion", "EnvIdDeprecationWarning",
           "physics_version", "physics_info", "canonical_id"]
