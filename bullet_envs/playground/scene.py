"""Arena, balls and distractions of the PlayGround, and where they are placed.

All lengths in metres, masses in kg. The arena URDFs are in ``assets/playground/``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Sequence, Tuple

import numpy as np
import pybullet

from bullet_envs.sim import asset_path

ARENAS: Dict[str, str] = {
    "open": "playground/arena_open.urdf",      # the original U: open on the +x side
    "closed": "playground/arena_closed.urdf",  # the later proposal: closed on all sides
}
FLOOR_BASE_Z = -0.05   # the arena URDF's floor link centre (its top face is z = 0)
FLOOR_HALF = 15.0      # the floor box is 30 x 30 m (both arena URDFs)
FELL_OFF_DEPTH = 0.5   # a body this far below the floor's top has fallen off it
PLACEMENT_LIMIT = 5.0  # objects are placed inside |x|, |y| <= 5
PLACEMENTS = ("uniform", "polar")


@dataclass(frozen=True)
class BallConstants:
    urdf: str = "playground/ball.urdf"
    radius: float = 0.127
    mass: float = 0.15
    restitution: float = 0.6
    red: Tuple[float, float, float, float] = (0.85, 0.05, 0.05, 1.0)
    blue: Tuple[float, float, float, float] = (0.10, 0.25, 0.90, 1.0)


BALL = BallConstants()


@dataclass(frozen=True)
class Shape:
    """A simple stand-in for one of the original's distraction models.

    ``kind``: "cylinder" (dims = radius, height; axis vertical), "box" (dims = full x, y, z
    sizes) or "table" (dims = top x, y, height). ``footprint``: radius of a circle that holds
    the object seen from above, used to keep placements apart.
    """

    kind: str
    dims: Tuple[float, ...]
    mass: float
    rgba: Tuple[float, float, float, float]

    @property
    def footprint(self) -> float:
        if self.kind == "cylinder":
            return self.dims[0]
        return 0.5 * math.hypot(self.dims[0], self.dims[1])

    @property
    def rest_z(self) -> float:
        """Height of the body's base frame when standing on the floor."""
        if self.kind == "cylinder":
            return 0.5 * self.dims[1]
        if self.kind == "box":
            return 0.5 * self.dims[2]
        return 0.0  # table: frame on the floor between its legs


DISTRACTIONS: Dict[str, Shape] = {
    "can": Shape("cylinder", (0.033, 0.122), 0.35, (0.80, 0.10, 0.12, 1.0)),      # coke can
    "beer_can": Shape("cylinder", (0.033, 0.157), 0.40, (0.85, 0.72, 0.25, 1.0)),
    "cup": Shape("cylinder", (0.045, 0.10), 0.05, (0.95, 0.95, 0.92, 1.0)),       # plastic cup
    "car_wheel": Shape("cylinder", (0.30, 0.20), 8.0, (0.12, 0.12, 0.12, 1.0)),   # lying flat
    "table": Shape("table", (1.0, 0.6, 0.75), 10.0, (0.55, 0.38, 0.22, 1.0)),
}


# Collision filter bits. Bullet lets a pair collide when (group_a & mask_b) and
# (group_b & mask_a). PyBullet's defaults: dynamic bodies group 1 mask -1, fixed bodies
# group 2 (static) mask -3. The floor link adds FLOOR_GROUP; the robot's wheel spheres use
# group WHEEL_GROUP with mask FLOOR_GROUP, so they touch the floor and nothing else.
STATIC_GROUP, FLOOR_GROUP, WHEEL_GROUP = 2, 4, 8


def load_arena(client: int, arena: str) -> int:
    """Load the static arena (floor = base link, walls = fixed links) and return its id."""
    if arena not in ARENAS:
        raise ValueError(f"unknown arena {arena!r}; choose one of {tuple(ARENAS)}")
    body = pybullet.loadURDF(asset_path(ARENAS[arena]), [0, 0, FLOOR_BASE_Z], [0, 0, 0, 1],
                             useFixedBase=True, physicsClientId=client)
    pybullet.setCollisionFilterGroupMask(body, -1, STATIC_GROUP | FLOOR_GROUP, ~STATIC_GROUP,
                                         physicsClientId=client)
    return body


def load_ball(client: int, rgba: Sequence[float]) -> int:
    """A ball (rigid body, maximal coordinates) parked below the floor until placed."""
    body = pybullet.loadURDF(asset_path(BALL.urdf), [0, 0, -10], [0, 0, 0, 1],
                             useMaximalCoordinates=True, physicsClientId=client)
    pybullet.changeVisualShape(body, -1, rgbaColor=list(rgba), physicsClientId=client)
    return body


def load_distraction(client: int, name: str) -> int:
    """Create one distraction from :data:`DISTRACTIONS` and return its body id."""
    shape = DISTRACTIONS[name]
    cid = client
    if shape.kind == "cylinder":
        r, h = shape.dims
        col = pybullet.createCollisionShape(pybullet.GEOM_CYLINDER, radius=r, height=h,
                                            physicsClientId=cid)
        vis = pybullet.createVisualShape(pybullet.GEOM_CYLINDER, radius=r, length=h,
                                         rgbaColor=list(shape.rgba), physicsClientId=cid)
        return pybullet.createMultiBody(shape.mass, col, vis, [0, 0, -10],
                                        useMaximalCoordinates=True, physicsClientId=cid)
    if shape.kind == "box":
        half = [0.5 * d for d in shape.dims]
        col = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half,
                                            physicsClientId=cid)
        vis = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=half,
                                         rgbaColor=list(shape.rgba), physicsClientId=cid)
        return pybullet.createMultiBody(shape.mass, col, vis, [0, 0, -10],
                                        useMaximalCoordinates=True, physicsClientId=cid)
    # table: a top and four legs as one compound body
    sx, sy, height = shape.dims
    top_t, leg = 0.04, 0.04
    leg_h = height - top_t
    halves = [[sx / 2, sy / 2, top_t / 2]] + [[leg / 2, leg / 2, leg_h / 2]] * 4
    lx, ly = sx / 2 - leg, sy / 2 - leg
    offsets = [[0, 0, height - top_t / 2]] + [[x, y, leg_h / 2] for x in (lx, -lx)
                                              for y in (ly, -ly)]
    col = pybullet.createCollisionShapeArray([pybullet.GEOM_BOX] * 5, halfExtents=halves,
                                             collisionFramePositions=offsets,
                                             physicsClientId=cid)
    vis = pybullet.createVisualShapeArray([pybullet.GEOM_BOX] * 5, halfExtents=halves,
                                          visualFramePositions=offsets,
                                          rgbaColors=[list(shape.rgba)] * 5,
                                          physicsClientId=cid)
    return pybullet.createMultiBody(shape.mass, col, vis, [0, 0, -10], physicsClientId=cid)


def sample_position(rng: np.random.Generator, placement: str, centre: Tuple[float, float],
                    footprint: float, occupied: List[Tuple[float, float, float]],
                    uniform_half: float, polar_range: float, min_gap: float,
                    max_tries: int = 1000) -> Tuple[float, float]:
    """Sample a free (x, y) for an object of radius ``footprint``.

    "uniform": uniform in ``[-uniform_half, uniform_half]^2``; "polar": radius uniform in
    ``[0, polar_range)`` at a uniform angle around ``centre`` (the robot). Both reject
    points outside ``|x|, |y| <= PLACEMENT_LIMIT`` and points closer than
    ``max(min_gap, footprint + r_other + 0.05)`` to any ``(x, y, r_other)`` in ``occupied``
    (which includes the robot).
    """
    lim = PLACEMENT_LIMIT - footprint
    for _ in range(max_tries):
        if placement == "uniform":
            x, y = rng.uniform(-uniform_half, uniform_half, size=2)
        else:
            radius = rng.uniform(0.0, polar_range)
            angle = rng.uniform(-math.pi, math.pi)
            x, y = centre[0] + radius * math.cos(angle), centre[1] + radius * math.sin(angle)
        if abs(x) > lim or abs(y) > lim:
            continue
        if all(math.hypot(x - ox, y - oy) >= max(min_gap, footprint + orad + 0.05)
               for ox, oy, orad in occupied):
            return float(x), float(y)
    raise RuntimeError(f"could not place an object of radius {footprint} m after {max_tries} "
                       f"tries ({placement} placement); too many objects for the area")
