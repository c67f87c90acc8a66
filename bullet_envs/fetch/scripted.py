"""Scripted controllers for the Fetch tasks (checks that the physics is learnable).

Each policy maps one observation dict (``observation``, ``achieved_goal``,
``desired_goal``, as the envs return it) to an action of shape (4,) in [-1, 1]. They are
stateless: the phase (approach, grasp, carry, push, release) is read from the observation,
so one function serves any number of episodes. They use only the observation layout of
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


SLIDE_MU_G = 0.981   # puck deceleration on the Slide table (friction 0.1 times g), m/s^2


SLIDE_SPEED_PER_ACTION = 0.8   # grip speed (m/s) per unit action in free space (0.032 m/step)
SLIDE_RAMP = 0.15              # speed-up per step while pushing the puck, m/s
SLIDE_KICK = 1.05               # puck speed / grip speed while pushed (contact springs back)


PAD_HALF = (0.0135, 0.0145)   # closed fingers seen from above: half extents x, y (m)
PUCK_RADIUS = 0.025


def slide_policy(obs) -> np.ndarray:
    """FetchSlide: put a vertical edge of the closed fingers behind the puck (a flat face
    would push it along the face normal, an edge pushes it towards the goal), touch it,
    speed up while pushing until its speed carries it to the goal (it decelerates at
    about ``SLIDE_MU_G``), then stop and let it slide."""
    o = obs["observation"]
    grip, obj = o[0:3], o[3:6]
    goal = obs["desired_goal"]
    v_grip = o[20:23] / DT
    v_obj = o[14:17] / DT + v_grip
    speed = float(math.hypot(v_obj[0], v_obj[1]))
    stop = _action(np.zeros(3), -1.0)
    d = goal[:2] - obj[:2]
    dist = float(math.hypot(d[0], d[1]))
    if dist < 0.02:
        return stop
    u = d / dist
    perp = np.array([-u[1], u[0]])
    corner = np.array([math.copysign(PAD_HALF[0], u[0]), math.copysign(PAD_HALF[1], u[1])])
    rel = grip[:2] + corner - obj[:2]          # leading edge of the fingers, from the puck
    along, lateral = float(rel @ u), float(rel @ perp)
    low = grip[2] < obj[2] + 0.02
    behind = low and along < -PUCK_RADIUS + 0.004 and abs(lateral) < 0.006
    touching = behind and along > -PUCK_RADIUS - 0.006
    v_need = math.sqrt(2.0 * SLIDE_MU_G * max(dist - 0.01, 0.0))
    if speed > 0.05 and not (touching and speed < v_need):
        return stop                            # the puck slides free (or fast enough)
    z_push = obj[2] + 0.006
    if behind:
        # Close in gently, then speed up in small steps while in contact (a fast hit
        # kicks the puck off unpredictably) until it moves at v_need.
        v_along = float(v_grip[:2] @ u)
        v_cmd = 0.2
        if touching:
            v_cmd = min(max(v_along, 0.2) + SLIDE_RAMP, v_need / SLIDE_KICK)
        move = np.zeros(3)
        move[:2] = u * (v_cmd / SLIDE_SPEED_PER_ACTION)
        move[:2] -= np.clip(GAIN * lateral * perp, -0.3, 0.3)
        move[2] = GAIN * (z_push - grip[2])
        m = float(np.abs(move).max())
        return _action(move / m if m > 1.0 else move, -1.0)
    spot = np.empty(3)
    spot[:2] = obj[:2] - u * (PUCK_RADIUS + 0.03) - corner
    spot[2] = z_push
    return _action(_approach(grip, obj, spot), -1.0)


POLICIES = {"Reach": reach_policy, "Push": push_policy, "PickAndPlace": pick_and_place_policy,
            "Slide": slide_policy}
