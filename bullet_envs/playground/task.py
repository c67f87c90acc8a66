"""SocialBot's GoalTask: reach the red ball.

Success: the robot origin (chassis centre) is within ``success_distance`` (planar) of the
ball centre, optionally also facing it within ``facing_angle_deg``. Distances in metres.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

REWARD_TYPES = ("sparse", "dense")
ON_SUCCESS = ("continue", "respawn", "terminate")


@dataclass(frozen=True)
class GoalTaskConstants:
    success_distance: float = 0.5
    facing_angle_deg: float = 45.0
    original_failure_distance: float = 2.0  # the original: distance grew by > 2 m -> failure
    uniform_half: float = 2.5               # MISC-era placement: uniform in [-2.5, 2.5]^2
    polar_range: float = 5.0                # later placement: radius uniform in [0, 5)
    min_gap: float = 0.5                    # ball at least 0.5 m from the robot (and others)


TASK = GoalTaskConstants()


def planar_distance(ax: float, ay: float, bx: float, by: float) -> float:
    return math.hypot(ax - bx, ay - by)


def facing_error(x: float, y: float, yaw: float, tx: float, ty: float) -> float:
    """Absolute angle (rad, in [0, pi]) between the robot's heading and the direction
    from (x, y) to the target (tx, ty)."""
    err = math.atan2(ty - y, tx - x) - yaw
    return abs(math.atan2(math.sin(err), math.cos(err)))
