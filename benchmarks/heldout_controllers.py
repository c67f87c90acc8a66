"""Held-out scripted controllers for Fetch Push, PickAndPlace and Slide (issue 23).

Each controller here was written and tuned on Gymnasium-Robotics' MuJoCo
``FetchPush-v4``, ``FetchPickAndPlace-v4`` and ``FetchSlide-v4`` only, on the tuning seeds
``TUNING_SEEDS``, and then frozen before it was run on the PyBullet envs; their constants
(heights, standoffs, closing speeds, Slide's strike tables) are Fetch-v4 measurements or
choices checked there. They are a second opinion on ``benchmarks/fidelity.py``'s one
controller per task: the physics was fit until that controller agreed, these were never
used for fitting.

They need nothing but numpy and read only the observation dict both envs share (the
Fetch-v4 layout): grip 0:3, object 3:6, object - grip 6:9, finger positions 9:11. Each is
a callable ``obs -> action`` (4,) in [-1, 1] with per-episode state cleared by
``reset()``. Action semantics (Fetch-v4): ``a[:3] * 0.05`` m moves the weld's target, and
``a[3]`` moves each finger's position target by ``a[3]`` m from where the finger is
(clipped to 0..0.05 m), so any ``a[3] <= -0.05`` closes at full speed and a small one
closes ``|a[3]|`` per step.
"""
from __future__ import annotations

import math

import numpy as np

TUNING_SEEDS = range(100_000, 100_200)   # the only seeds the constants were tuned on
CUBE_HALF = 0.025
FINGERTIP_BELOW_GRIP = 0.0185            # fingertips below the grip site (Fetch-v4 MJCF)
PAD = (0.0135, 0.0149)                   # closed fingers from above, half extents x, y
PUCK_RADIUS = 0.025


def _toward(pos, target, gain=10.0, cap=1.0):
    """Proportional move of ``pos`` to ``target`` (gain: action per metre), its largest
    component scaled down to ``cap``."""
    v = gain * (np.asarray(target, dtype=np.float64) - pos)
    m = float(np.abs(v).max())
    return v * (cap / m) if m > cap else v


def _action(move, fingers):
    a = np.zeros(4, dtype=np.float32)
    a[:3] = np.clip(move, -1.0, 1.0)
    a[3] = fingers
    return a


def _line(obj, goal):
    """Unit direction object -> goal (xy), its normal, and the distance."""
    d = np.asarray(goal[:2], dtype=np.float64) - obj[:2]
    dist = math.hypot(d[0], d[1])
    u = d / dist if dist > 1e-9 else np.array([1.0, 0.0])
    return u, np.array([-u[1], u[0]]), dist


def _extent(u, half):
    """Half extent along the unit xy direction ``u`` of an axis-aligned box of xy half
    extents ``half``."""
    return abs(u[0]) * half[0] + abs(u[1]) * half[1]


class Controller:
    """A policy ``obs -> action`` with per-episode state (``reset()`` before each)."""

    style = ""

    def reset(self):
        pass

    def __call__(self, obs):
        raise NotImplementedError


# ==========================================================================
# Push
# ==========================================================================
class PushBehindLow(Controller):
    """From behind: hover to a spot far behind the cube on the goal line, lower the fingers
    till the fingertips are just over the table, and push slowly (action capped at
    ``CAP``) until the cube is within ``STOP`` of the goal. Out of line by more than
    ``REALIGN`` it rises and starts over."""

    style = "behind, low and slow"
    STANDOFF = 0.075   # grip behind the cube centre when lowering
    HOVER = 0.08       # above the cube centre while travelling
    Z = -0.004         # grip height while pushing, from the cube centre (tips 2 mm over table)
    CAP = 0.5          # pushing action cap
    STOP = 0.015       # cube distance to goal where it stops pushing
    REALIGN = 0.025

    def reset(self):
        self.pushing = False

    def __call__(self, obs):
        o = obs["observation"]
        grip, obj, goal = o[:3], o[3:6], obs["desired_goal"]
        u, n, dist = _line(obj, goal)
        rel = grip[:2] - obj[:2]
        along, lateral = float(rel @ u), float(rel @ n)
        low = grip[2] < obj[2] + 0.015
        if dist < self.STOP:
            self.pushing = False
            return _action(np.zeros(3), -1.0)
        if self.pushing and (abs(lateral) > self.REALIGN or along > -0.02 or not low):
            self.pushing = False
        if self.pushing:
            target = np.array([*(goal[:2] - u * (self.STANDOFF - 0.03)), obj[2] + self.Z])
            move = _toward(grip, target, 10.0, self.CAP)
            move[:2] -= 12.0 * lateral * n
            return _action(move, -1.0)
        spot = obj[:2] - u * self.STANDOFF
        if low and math.dist(grip[:2], spot) < 0.01:
            self.pushing = True
            return self(obs)
        if math.dist(grip[:2], spot) < 0.01:
            return _action(_toward(grip, [*spot, obj[2] + self.Z]), -1.0)   # lower
        hover = obj[2] + self.HOVER
        if grip[2] < hover - 0.015 and math.dist(grip[:2], obj[:2]) < 0.11:
            return _action(_toward(grip, [*grip[:2], hover]), -1.0)       # rise clear first
        return _action(_toward(grip, [*spot, hover]), -1.0)


class PushAboveBeside(Controller):
    """From above: travel high, come down vertically with closed fingers right beside the
    cube on its far side from the goal (the fingers' near face ``CLEAR`` from the cube's
    face along the push line), then push the cube to the goal at full speed, steering out
    sideways offset."""

    style = "from above, closed fingers lowered beside the cube"
    HOVER = 0.10
    CLEAR = 0.006     # fingers' face to the cube's face along the push line, m
    Z = 0.0           # grip height while pushing, from the cube centre
    AIM = 0.03        # grip stops this far short of the goal (plus the contact offset)
    DONE = 0.012      # cube this close to the goal: hold still

    def reset(self):
        self.down = False

    def __call__(self, obs):
        o = obs["observation"]
        grip, obj, goal = o[:3], o[3:6], obs["desired_goal"]
        u, n, dist = _line(obj, goal)
        if dist < self.DONE:
            return _action(np.zeros(3), -1.0)
        standoff = _extent(u, (CUBE_HALF, CUBE_HALF)) + _extent(u, PAD) + self.CLEAR
        rel = grip[:2] - obj[:2]
        along, lateral = float(rel @ u), float(rel @ n)
        if self.down and grip[2] < obj[2] + 0.02 and along < -0.015 and abs(lateral) < 0.03:
            target = np.array([*(goal[:2] - u * (standoff - self.AIM + 0.02)), obj[2] + self.Z])
            move = _toward(grip, target, 12.0)
            move[:2] -= 12.0 * lateral * n
            return _action(move, -1.0)
        self.down = False
        spot = obj[:2] - u * standoff
        if math.dist(grip[:2], spot) < 0.006:
            if grip[2] < obj[2] + 0.005:
                self.down = True
            return _action(_toward(grip, [*spot, obj[2] + self.Z], 14.0), -1.0)   # straight down
        hover = obj[2] + self.HOVER
        if grip[2] < hover - 0.02 and math.dist(grip[:2], obj[:2]) < 0.09:
            return _action(_toward(grip, [*grip[:2], hover]), -1.0)              # rise clear first
        if grip[2] < hover - 0.02:
            return _action(_toward(grip, [*spot, hover]), -1.0)
        return _action(_toward(grip, [*spot, hover], 14.0), -1.0)


class PushAboveFixed(PushAboveBeside):
    """As :class:`PushAboveBeside`, with the standoff written the simple way: a fixed
    ``STANDOFF`` from the cube centre along the push line (cube half-width + the fingers'
    half-length + 6.5 mm), whatever the push direction (so along a diagonal the fingers come
    down over the cube's corner)."""

    style = "from above beside the cube, fixed 4.5 cm standoff (ignores the diagonal)"
    STANDOFF = 0.045
    DONE = 0.025      # Fetch-v4 tuning: 0.012 gave 95% (re-approaches after small misses)

    def __call__(self, obs):
        o = obs["observation"]
        u, _, _ = _line(o[3:6], obs["desired_goal"])
        self.CLEAR = self.STANDOFF - _extent(u, (CUBE_HALF, CUBE_HALF)) - _extent(u, PAD)
        return super().__call__(obs)


class PushDiagonal(Controller):
    """A diagonal approach: from a point above and ``SIDE`` to one side of the push line,
    glide down in a straight slanted line (moving across and down together) to the contact
    spot behind the cube, then push with a proportional law to the goal."""

    style = "diagonal glide down from the side"
    STANDOFF = 0.06
    SIDE = 0.06       # pre-point offset across the push line (and as far further back)
    HEIGHT = 0.06     # pre-point above the cube centre
    Z = 0.002
    AIM = 0.03

    def reset(self):
        self.phase = "pre"
        self.side = 1.0
        self.last = None

    def __call__(self, obs):
        o = obs["observation"]
        grip, obj, goal = o[:3], o[3:6], obs["desired_goal"]
        u, n, dist = _line(obj, goal)
        if dist < 0.012:
            return _action(np.zeros(3), -1.0)
        rel = grip[:2] - obj[:2]
        along, lateral = float(rel @ u), float(rel @ n)
        contact = np.array([*(obj[:2] - u * self.STANDOFF), obj[2] + self.Z])
        if self.phase == "pre":
            self.side = 1.0 if lateral >= 0.0 else -1.0
        pre = np.array([*(obj[:2] - u * (self.STANDOFF + self.SIDE) + n * self.side * self.SIDE),
                        obj[2] + self.HEIGHT])
        if self.phase == "push":
            if grip[2] > obj[2] + 0.02 or along > -0.015 or abs(lateral) > 0.03:
                self.phase = "pre"
            else:
                target = np.array([*(goal[:2] - u * self.AIM), obj[2] + self.Z])
                move = _toward(grip, target, 10.0)
                move[:2] -= 15.0 * lateral * n
                return _action(move, -1.0)
        if self.phase == "glide":
            if np.linalg.norm(grip - contact) < 0.008:
                self.phase = "push"
                return self(obs)
            return _action(_toward(grip, contact, 12.0), -1.0)        # slanted straight line
        last, self.last = self.last, grip.copy()
        stalled = last is not None and np.linalg.norm(grip - last) < 0.002   # out of reach
        if np.linalg.norm(grip - pre) < 0.015 or (stalled and grip[2] > obj[2] + 0.03):
            self.phase = "glide"
            return self(obs)
        if grip[2] < obj[2] + self.HEIGHT - 0.02 and math.dist(grip[:2], obj[:2]) < 0.09:
            return _action(_toward(grip, [*grip[:2], pre[2]]), -1.0)   # rise clear first
        return _action(_toward(grip, pre, 12.0), -1.0)


# ==========================================================================
# PickAndPlace
# ==========================================================================
class PickAndPlaceGrasp(Controller):
    """Open above the cube, descend to grasp height ``DZ`` (grip from the cube centre),
    close with finger action ``CLOSE`` per step (Fetch-v4: each finger's target moves by
    that many metres; -1 is full speed), wait until the fingers have stopped closing
    (width steady to ``STEADY`` over a step) and then carry the cube: ``LIFT`` first, or
    straight for the goal when ``LIFT`` is 0. Lost on the way, it starts over."""

    style = ""
    DZ = 0.0
    CLOSE = -1.0
    LIFT = 0.03
    STEADY = 0.0015
    HOVER = 0.06

    def reset(self):
        self.width = None
        self.closing = 0
        self.holding = False

    def __call__(self, obs):
        o = obs["observation"]
        grip, obj, rel, goal = o[:3], o[3:6], o[6:9], obs["desired_goal"]
        width = float(o[9] + o[10])
        last, self.width = self.width, width
        xy = math.hypot(rel[0], rel[1])
        grasp_z = max(obj[2] + self.DZ, obj[2] - CUBE_HALF + FINGERTIP_BELOW_GRIP + 0.002)
        near = xy < 0.02 and abs(grip[2] - grasp_z) < 0.02
        if self.holding and not (near and 0.03 < width < 0.056):
            self.holding = False                                     # dropped it
            self.closing = 0
        if self.holding:
            target = np.array(goal, dtype=np.float64)
            if self.LIFT and math.dist(obj[:2], goal[:2]) > 0.03 and obj[2] < goal[2] + self.LIFT:
                target[2] = max(goal[2], obj[2] + self.LIFT)
            return _action(_toward(obj, target), self.CLOSE)
        if self.closing:
            self.closing += 1
            steady = last is not None and abs(width - last) < self.STEADY
            if steady and width < 0.056 and self.closing > 1:
                self.holding = True
                return self(obs)
            if width < 0.03 or self.closing > 12:                  # closed on nothing
                self.closing = 0
            else:
                return _action(np.zeros(3), self.CLOSE)
        if xy < 0.01 and abs(grip[2] - grasp_z) < 0.004:
            self.closing = 1
            return _action(np.zeros(3), self.CLOSE)
        if xy < 0.01:
            return _action(_toward(grip, [*obj[:2], grasp_z]), 1.0)  # descend, open
        target = np.array([*obj[:2], obj[2] + self.HOVER])
        if grip[2] < obj[2] + self.HOVER - 0.02 and xy < 0.05:
            target[:2] = grip[:2]                                    # rise clear first
        return _action(_toward(grip, target), 1.0)


class PickHighFast(PickAndPlaceGrasp):
    style = "high grasp (tips 6.5 mm below centre), full-speed close, lift first"
    DZ = 0.012
    CLOSE = -1.0
    LIFT = 0.03


class PickLowSlow(PickAndPlaceGrasp):
    style = "low grasp (tips 2 mm over the table), slow close (4 mm per step), lift first"
    DZ = -0.01
    CLOSE = -0.004
    LIFT = 0.04
    STEADY = 0.0008


class PickMidDirect(PickAndPlaceGrasp):
    style = "centre grasp, medium close (1 cm per step), straight to the goal (no lift)"
    DZ = 0.0
    CLOSE = -0.01
    LIFT = 0.0
    STEADY = 0.001


# ==========================================================================
# Slide
# ==========================================================================
class SlideStrike(Controller):
    """Line a vertical corner of the closed fingers up ``GAP`` behind the puck on the
    puck-goal line at grip height ``DZ`` over the puck's centre, then strike: action ``s``
    along the line for ``STEPS`` steps, then hold still. ``s`` is read off the controller's
    own strike table (``S`` against the puck's travel ``TRAVEL``, medians measured on
    Fetch-v4 over the tuning seeds); ``DEFLECT`` turns the aim by ``-DEFLECT sin(4 phi)``
    against the puck's pull towards the diagonals (Fetch-v4's pyramidal friction)."""

    style = ""
    GAP = 0.02
    DZ = 0.01
    STEPS = 4
    S = (0.3, 1.0)
    TRAVEL = (0.1, 0.8)
    DEFLECT = 0.18   # Fetch-v4, tuning seeds 100000-100099: 0 gave 31-34%, 0.18 41-49%, 0.25 32-36%
    HOVER = 0.05

    def __init__(self, speed=None):
        self.speed = speed   # fixed strike action (calibration), else from the table
        self.reset()

    def reset(self):
        self.strike = None

    def __call__(self, obs):
        if self.strike is not None:
            u, s, left = self.strike
            if left > 0:
                self.strike = (u, s, left - 1)
                return _action([s * u[0], s * u[1], 0.0], 0.0)
            return _action(np.zeros(3), 0.0)
        o = obs["observation"]
        grip, obj, goal = o[:3], o[3:6], obs["desired_goal"]
        _, _, dist = _line(obj, goal)
        d = np.asarray(goal[:2]) - obj[:2]
        phi = math.atan2(d[1], d[0])
        phi -= self.DEFLECT * math.sin(4.0 * phi)
        u = np.array([math.cos(phi), math.sin(phi)])
        n = np.array([-u[1], u[0]])
        corner = np.array([math.copysign(PAD[0], u[0]), math.copysign(PAD[1], u[1])])
        spot = obj[:2] - u * (PUCK_RADIUS + self.GAP) - corner
        err = grip[:2] - spot
        z = obj[2] + self.DZ
        if abs(grip[2] - z) < 0.004 and abs(err @ n) < 0.0015 and abs(err @ u) < 0.004:
            s = self.speed if self.speed is not None else float(
                np.interp(dist, self.TRAVEL, self.S))
            self.strike = (u, s, self.STEPS)
            return self(obs)
        if math.dist(grip[:2], spot) < 0.008:
            return _action(_toward(grip, [*spot, z]), 0.0)
        hover = obj[2] + self.HOVER
        if grip[2] < hover - 0.015:
            return _action(_toward(grip, [*grip[:2], hover]), 0.0)    # rise clear first
        return _action(_toward(grip, [*spot, hover]), 0.0)


class SlideSlowPush(SlideStrike):
    style = "slow strike: from 5 mm, 8 steps at a low action, grip 8 mm over the centre"
    GAP = 0.005
    DZ = 0.008
    STEPS = 8
    S = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)        # Fetch-v4, 36 strikes each
    TRAVEL = (0.093, 0.134, 0.198, 0.253, 0.32, 0.41, 0.522, 0.6, 0.712)


class SlideFastFlick(SlideStrike):
    style = "fast strike: from 4 cm, 3 steps at a high action, grip 1.5 cm over the centre"
    GAP = 0.04
    DZ = 0.015
    STEPS = 3
    S = (0.5, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0)   # Fetch-v4, 40 strikes each
    TRAVEL = (0.172, 0.311, 0.374, 0.455, 0.499, 0.562, 0.586, 0.605, 0.622, 0.648)


class SlideHighStrike(SlideStrike):
    style = "high strike: tips 6.5 mm over the centre (grip 2.5 cm), 4 steps from 2 cm"
    GAP = 0.02
    DZ = 0.025
    STEPS = 4
    S = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)        # Fetch-v4, 40 strikes each
    TRAVEL = (0.077, 0.123, 0.16, 0.203, 0.31, 0.431, 0.558, 0.708, 0.843)


HELDOUT = {
    "Push": {"PushBehindLow": PushBehindLow, "PushAboveBeside": PushAboveBeside,
             "PushDiagonal": PushDiagonal, "PushAboveFixed": PushAboveFixed},
    "PickAndPlace": {"PickHighFast": PickHighFast, "PickLowSlow": PickLowSlow,
                     "PickMidDirect": PickMidDirect},
    "Slide": {"SlideSlowPush": SlideSlowPush, "SlideFastFlick": SlideFastFlick,
              "SlideHighStrike": SlideHighStrike},
}
