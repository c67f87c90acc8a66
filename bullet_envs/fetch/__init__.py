"""PyBullet re-creations of Gymnasium-Robotics' Fetch{Reach,Push,PickAndPlace,Slide}-v4.

Registered as ``bullet_envs/Fetch{Task}-v1`` (sparse reward) and
``bullet_envs/Fetch{Task}Dense-v1`` (dense) with a 50-step TimeLimit. Each env class only
binds its task table (:mod:`bullet_envs.fetch.tasks`) to the shared
:class:`~bullet_envs.fetch.base.FetchEnv`.
"""
from typing import Optional

from bullet_envs.fetch.base import FetchEnv, FetchPhysics
from bullet_envs.fetch.tasks import PICK_AND_PLACE, PUSH, REACH, SLIDE, TASKS, FetchTask


class FetchReachEnv(FetchEnv):
    """Move the grip site to a goal in the air (10-number observation)."""

    def __init__(self, reward_type: str = "sparse", render_mode: Optional[str] = None,
                 width: int = 480, height: int = 480, renderer: str = "auto"):
        super().__init__(REACH, reward_type=reward_type, render_mode=render_mode,
                         width=width, height=height, renderer=renderer)


class FetchPushEnv(FetchEnv):
    """Push a 5 cm cube to a goal on the table (fingers blocked closed)."""

    def __init__(self, reward_type: str = "sparse", render_mode: Optional[str] = None,
                 width: int = 480, height: int = 480, renderer: str = "auto"):
        super().__init__(PUSH, reward_type=reward_type, render_mode=render_mode,
                         width=width, height=height, renderer=renderer)


class FetchPickAndPlaceEnv(FetchEnv):
    """Grasp a 5 cm cube and bring it to a goal on the table or in the air."""

    def __init__(self, reward_type: str = "sparse", render_mode: Optional[str] = None,
                 width: int = 480, height: int = 480, renderer: str = "auto"):
        super().__init__(PICK_AND_PLACE, reward_type=reward_type, render_mode=render_mode,
                         width=width, height=height, renderer=renderer)


class FetchSlideEnv(FetchEnv):
    """Hit a puck so that it slides to a goal on a long low-friction table."""

    def __init__(self, reward_type: str = "sparse", render_mode: Optional[str] = None,
                 width: int = 480, height: int = 480, renderer: str = "auto"):
        super().__init__(SLIDE, reward_type=reward_type, render_mode=render_mode,
                         width=width, height=height, renderer=renderer)


__all__ = ["FetchEnv", "FetchPhysics", "FetchTask", "TASKS", "FetchReachEnv", "FetchPushEnv",
           "FetchPickAndPlaceEnv", "FetchSlideEnv"]
