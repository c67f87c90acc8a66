"""Scripted controllers for the Fetch tasks (checks that the physics is learnable).

Each policy maps one observation dict (``observation``, ``achieved_goal``,
``desired_goal``, as the envs return it) to an action of shape (4,) in [-1, 1]. Reach, Push
and PickAndPlace are stateless: the phase (approach, grasp, carry, push, release) is read
from the observation, so one function serves any number of episodes. Slide's strike is a
commitment over a few steps, so :class:`SlidePolicy` keeps that state and starts over by
itself after each reset (one instance per env). They use only the observation layout of
Fetch-v4 (grip_pos 0:3, object_pos 3:6, object_rel_pos 6:9, gripper_state 9:11,
object_velp 14:17, grip_velp 20:23), so they also run on the MuJoCo Fetch-v4 envs.
"""
from __future__ import annotations

import math

import numpy as np

DT = 0.04          # control period of the Fetch envs, s
GAIN = 10.0        # action per metre of position error (a = 1 at 10 cm)
CUBE_HALF = 0.025
TRAVEL_CLEARANCE = 0.06   # grip height above the object centre while moving over it


def _move(grip, target, gain: float = GAIN) -> np.ndarray:
    """Proportional move towards ``target``, scaled down (direction kept) into [-1, 1]."""
    v = gain * (np.asarray(target, dtype=np.float64) - grip)
    m = float(np.abs(v).max())
    return v / m if m > 1.0 else v


def _action(move, gripper: float) -> np.ndarray:
    a = np.empty(4, dtype=np.float32)
    a[:3] = move
    a[3] = gripper
    return a


def reach_policy(obs) -> np.ndarray:
    """FetchReach: move the grip site straight to the goal."""
    grip = obs["observation"][0:3]
    return _action(_move(grip, obs["desired_goal"]), 0.0)


def pick_and_place_policy(obs) -> np.ndarray:
    """FetchPickAndPlace: open above the cube, descend, close, carry it to the goal."""
    o = obs["observation"]
    grip, obj, rel = o[0:3], o[3:6], o[6:9]
    fingers = o[9] + o[10]
    goal = obs["desired_goal"]
    xy_err = math.hypot(rel[0], rel[1])
    held = xy_err < 0.03 and abs(rel[2]) < 0.025 and 0.02 < fingers < 0.07
    if held and fingers < 0.056:
        # Closed on the cube: carry it (a small lift first keeps it off the table).
        target = np.array(goal, dtype=np.float64)
        if obj[2] < goal[2] + 0.01 and math.dist(obj[:2], goal[:2]) > 0.02:
            target[2] = max(goal[2], obj[2] + 0.02)
        return _action(_move(obj, target), -1.0)
    if xy_err < 0.012 and abs(rel[2]) < 0.008:
        return _action(np.zeros(3), -1.0)             # in place: close
    if xy_err < 0.012:
        target = obj.copy()                            # above it: descend, fingers open
        return _action(_move(grip, target), 1.0)
    target = obj.copy()                                # travel above it, open
    target[2] = obj[2] + TRAVEL_CLEARANCE
    if grip[2] < obj[2] + TRAVEL_CLEARANCE - 0.02 and xy_err > 0.03:
        target[:2] = grip[:2]                          # first rise clear of the cube
    return _action(_move(grip, target), 1.0)


def _push_geometry(grip, obj, goal):
    """Unit push direction ``u`` (object to goal, xy), the object-goal distance (m), and the
    grip's offset from the object along ``u`` and across it (m)."""
    d = goal[:2] - obj[:2]
    dist = float(math.hypot(d[0], d[1]))
    u = d / dist if dist > 1e-6 else np.array([1.0, 0.0])
    rel = grip[:2] - obj[:2]
    along = float(rel[0] * u[0] + rel[1] * u[1])
    lateral = float(-rel[0] * u[1] + rel[1] * u[0])
    return u, dist, along, lateral


def _approach(grip, obj, spot) -> np.ndarray:
    """Move the grip to ``spot`` (3,) next to the object: over the object at travel
    height, then straight down."""
    spot = np.array(spot, dtype=np.float64)
    if math.dist(grip[:2], spot[:2]) > 0.012:
        spot[2] = obj[2] + TRAVEL_CLEARANCE              # travel over the object
        if grip[2] < obj[2] + TRAVEL_CLEARANCE - 0.02 and math.dist(grip[:2], obj[:2]) < 0.09:
            spot[:2] = grip[:2]                          # rise first when near it
    return _move(grip, spot)


# Closed fingers push with a pad of about 2.7 x 2.9 cm: contact is reached at about
# object half-size + 0.02 m along the push direction (more along a diagonal).
PUSH_CONTACT = CUBE_HALF + 0.02
PUSH_SPOT = 0.065


def push_policy(obs) -> np.ndarray:
    """FetchPush: get behind the cube (passing over it) and push it to the goal."""
    o = obs["observation"]
    grip, obj = o[0:3], o[3:6]
    goal = obs["desired_goal"]
    u, dist, along, lateral = _push_geometry(grip, obj, goal)
    behind = along < -0.03 and abs(lateral) < 0.015 and grip[2] < obj[2] + 0.02
    if dist < 0.01:
        return _action(np.zeros(3), -1.0)
    if behind:
        # Push: drive to where the grip is when the cube sits on the goal; re-aim each
        # step (u follows the cube), and pull in any sideways offset.
        target = np.array([goal[0] - u[0] * PUSH_CONTACT, goal[1] - u[1] * PUSH_CONTACT,
                           obj[2]])
        move = _move(grip, target)
        move[:2] -= np.clip(GAIN * lateral * np.array([-u[1], u[0]]), -0.5, 0.5)
        m = float(np.abs(move).max())
        return _action(move / m if m > 1.0 else move, -1.0)
    spot = np.array([obj[0] - u[0] * PUSH_SPOT, obj[1] - u[1] * PUSH_SPOT, obj[2]])
    return _action(_approach(grip, obj, spot), -1.0)


PUCK_RADIUS = 0.025
PAD_HALF = (0.0135, 0.0149)   # closed fingers seen from above: half extents x, y (Fetch-v4 MJCF)
SLIDE_GAP = 0.02              # finger edge to puck rim before the strike, m
SLIDE_STRIKE_STEPS = 4
# Puck travel (m, median along the aim) per strike action, measured on Fetch-v4 over 250
# seeded episodes of this strike (benchmarks/fidelity.py's SlideV4 uses the same table).
SLIDE_STRIKE = (0.287, 0.363, 0.438, 0.512, 0.588, 0.662, 0.738, 0.812, 0.887, 0.962)
SLIDE_TRAVEL = (0.124, 0.167, 0.174, 0.217, 0.305, 0.405, 0.488, 0.611, 0.729, 0.808)
SLIDE_START = (0.99273, 0.74904, 0.41266)   # Fetch-v4's grip after set-up in Slide


class SlidePolicy:
    """FetchSlide: line a vertical edge of the closed fingers up ``SLIDE_GAP`` behind the
    puck on the puck-goal line (an edge pushes through the puck's centre, a flat face
    along its own normal), strike along the line for ``SLIDE_STRIKE_STEPS`` steps at the
    action that Fetch-v4's measured travel table gives for the distance, then hold still.

    The one policy with state (whether it has struck): it starts over when the goal
    changes or the grip is back at the set-up position, i.e. after every ``reset()``.
    Use one instance per env."""

    def __init__(self):
        self._goal = None
        self._strike = None   # (direction, action, steps left) once committed

    def __call__(self, obs) -> np.ndarray:
        o = obs["observation"]
        grip, obj = o[0:3], o[3:6]
        goal = obs["desired_goal"]
        if (self._goal is None or not np.array_equal(goal, self._goal)
                or np.abs(grip - SLIDE_START).max() < 1e-4):
            self._goal, self._strike = np.array(goal), None
        if self._strike is not None:
            u, s, left = self._strike
            if left == 0:
                return _action(np.zeros(3), -1.0)
            self._strike = (u, s, left - 1)
            return _action(np.array([s * u[0], s * u[1], 0.0]), -1.0)
        d = goal[:2] - obj[:2]
        dist = float(math.hypot(d[0], d[1]))
        if dist < 0.02:
            return _action(np.zeros(3), -1.0)
        u = d / dist
        n = np.array([-u[1], u[0]])
        corner = np.array([math.copysign(PAD_HALF[0], u[0]), math.copysign(PAD_HALF[1], u[1])])
        spot = obj[:2] - u * (PUCK_RADIUS + SLIDE_GAP) - corner
        err = grip[:2] - spot
        if grip[2] < obj[2] + 0.012 and abs(err @ n) < 0.0015 and abs(err @ u) < 0.004:
            s = float(np.interp(dist, SLIDE_TRAVEL, SLIDE_STRIKE))
            self._strike = (u, s, SLIDE_STRIKE_STEPS)
            return self(obs)
        if math.dist(grip[:2], spot) < 0.008:
            return _action(_move(grip, np.array([spot[0], spot[1], obj[2]])), -1.0)
        hover = obj[2] + 0.05
        if grip[2] < hover - 0.015:   # rise clear of the puck first
            return _action(_move(grip, np.array([grip[0], grip[1], hover])), -1.0)
        return _action(_move(grip, np.array([spot[0], spot[1], hover])), -1.0)


slide_policy = SlidePolicy()


POLICIES = {"Reach": reach_policy, "Push": push_policy, "PickAndPlace": pick_and_place_policy,
            "Slide": slide_policy}
