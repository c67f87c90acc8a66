"""A scripted reach-the-ball controller that reads only the observation.

It turns towards the red ball and drives at it: the heading error ``e`` (rad) between the
robot's yaw and the direction to the ball, damped by the measured yaw rate ``w`` (rad/s),
sets the turn command ``k_turn * e - k_damp * w``; the forward command shrinks as ``|e|``
grows, so the robot turns (nearly) in place first and then drives. A full turn command
(+-1) would spin the robot at up to ~19 rad/s, hence the small gains. Works on any state
observation with an :class:`~bullet_envs.layout.ObsLayout` that has ``ball_pos``,
``robot_pos``, ``robot_rpy`` and ``robot_angvel`` (PlayGround-v1, PlayGroundTwoBalls-v1).
"""
from __future__ import annotations

import math

import numpy as np

from bullet_envs.layout import ObsLayout


class ScriptedReacher:
    """``action = controller(obs)``: (2,) float32 [left, right] in [-1, 1].

    Args:
        layout: the env's ``obs_layout``.
        forward: forward command when facing the ball.
        k_turn: turn command per radian of heading error.
        k_damp: turn command per rad/s of yaw rate (damping).
        slow_down: distance (m) below which the forward command shrinks linearly, so the
            robot does not overshoot and punt the ball away.
    """

    def __init__(self, layout: ObsLayout, forward: float = 0.7, k_turn: float = 0.15,
                 k_damp: float = 0.03, slow_down: float = 0.8):
        for name in ("ball_pos", "robot_pos", "robot_rpy", "robot_angvel"):
            layout.slice(name)  # KeyError naming the valid fields if missing
        self._ball = layout.slice("ball_pos")
        self._pos = layout.slice("robot_pos")
        self._rpy = layout.slice("robot_rpy")
        self._angvel = layout.slice("robot_angvel")
        self.forward, self.k_turn, self.k_damp = forward, k_turn, k_damp
        self.slow_down = slow_down

    @classmethod
    def for_env(cls, env, **kwargs) -> "ScriptedReacher":
        base = env.unwrapped
        if base.obs_key is not None:
            raise ValueError("ScriptedReacher needs a flat state observation (obs_key None); "
                             f"this env's observation is a Dict indexed by {base.obs_key!r}")
        return cls(base.obs_layout, **kwargs)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        bx, by = float(obs[self._ball][0]), float(obs[self._ball][1])
        x, y = float(obs[self._pos][0]), float(obs[self._pos][1])
        yaw = float(obs[self._rpy][2])
        yaw_rate = float(obs[self._angvel][2])
        err = math.atan2(by - y, bx - x) - yaw
        err = math.atan2(math.sin(err), math.cos(err))  # wrap to [-pi, pi]
        dist = math.hypot(bx - x, by - y)
        turn = max(-1.0, min(1.0, self.k_turn * err - self.k_damp * yaw_rate))
        fwd = self.forward * max(0.0, math.cos(err)) ** 4
        fwd *= min(1.0, 0.3 + dist / self.slow_down)
        left, right = fwd - turn, fwd + turn
        scale = max(1.0, abs(left), abs(right))
        return np.array([left / scale, right / scale], dtype=np.float32)


def success_rate(env, episodes: int = 100, seed: int = 0, controller=None) -> float:
    """Fraction of ``episodes`` (seeds ``seed, seed+1, ...``) in which the scripted
    controller reaches the ball (``info["is_success"]``) before the episode ends."""
    controller = controller or ScriptedReacher.for_env(env)
    hits = 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        while True:
            obs, _, terminated, truncated, info = env.step(controller(obs))
            if info["is_success"]:
                hits += 1
                break
            if terminated or truncated:
                break
    return hits / episodes
