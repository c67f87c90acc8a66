"""The run's env wrappers (every engine's envs, :mod:`misc.run.envs`), and the raw states of
a VecEnv step. Here since the run layer builds the envs; ``misc.sb3.wrappers`` is its old
name (misc.MOVED).

* :class:`ZeroGoalWrapper` -- unsupervised MISC pre-training: the policy sees zeros in
  place of ``desired_goal``; the env's own reward, ``info["is_success"]`` and
  ``compute_reward`` keep using the true goal.
* :class:`ClipObservation` -- the paper clips raw observations to [-200, 200] before the
  running mean/std normalisation. Put it *inside* (below) the VecNormalize, so that the
  replay buffer stores clipped raw observations and the intrinsic reward sees raw values.
* :class:`RawTerminalObservation` -- keeps the raw terminal observation of each episode
  (``infos[i]["raw_terminal_observation"]``) for the buffers, under a VecNormalize.
* :class:`FlooredVecNormalize` -- SB3's VecNormalize with the original normaliser's std
  floor: ``(obs - mean) / max(std, std_floor)``, ``std_floor = 0.01`` (baselines'
  ``norm_eps``), clipped to ``clip_obs``. SB3 divides by ``sqrt(var + 1e-8)``, which turns
  a near-constant feature (e.g. the object's position while nothing touches it: std ~1e-4)
  into noise of up to +-5, the clip.
* :func:`raw_step_states` -- the raw flat states after a VecEnv step (through the
  VecNormalize and :class:`RawTerminalObservation`'s record), for the callbacks that
  record episodes (:mod:`misc.run.metrics`, :mod:`misc.sb3.onpolicy`).
"""
from __future__ import annotations

from typing import Any, Dict, Optional, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

from misc.run.rollouts import flat_states

__all__ = ["ZeroGoalWrapper", "ClipObservation", "RawTerminalObservation", "FlooredVecNormalize",
           "STD_FLOOR", "raw_step_states"]

#: the original normaliser's std floor (baselines HER ``norm_eps``)
STD_FLOOR = 0.01


class ZeroGoalWrapper(gym.ObservationWrapper):
    """Replace ``obs[goal_key]`` (default ``"desired_goal"``) by zeros of the same shape.

    The reward returned by ``step`` comes from the wrapped env and so uses the true goal,
    as do ``info["is_success"]`` and ``compute_reward`` (forwarded unchanged: callers such
    as HER pass the goal explicitly). The true goal is kept in ``info["true_desired_goal"]``
    (``reset`` and ``step``). The observation space is unchanged (zeros lie inside it, or
    the space is widened to include 0 if its bounds exclude it).
    """

    def __init__(self, env: gym.Env, goal_key: str = "desired_goal"):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Dict) or goal_key not in space.spaces:
            keys = list(space.spaces) if isinstance(space, spaces.Dict) else None
            raise ValueError(f"ZeroGoalWrapper needs a Dict observation with key {goal_key!r}; "
                             f"got {type(space).__name__} with keys {keys}")
        goal_space = space.spaces[goal_key]
        if not isinstance(goal_space, spaces.Box):
            raise ValueError(f"observation[{goal_key!r}] must be a Box, got {type(goal_space).__name__}")
        self.goal_key = goal_key
        self._zeros = np.zeros(goal_space.shape, dtype=goal_space.dtype)
        if not goal_space.contains(self._zeros):
            low = np.minimum(goal_space.low, 0).astype(goal_space.dtype)
            high = np.maximum(goal_space.high, 0).astype(goal_space.dtype)
            new = dict(space.spaces)
            new[goal_key] = spaces.Box(low, high, dtype=goal_space.dtype)
            self.observation_space = spaces.Dict(new)
        self._true_goal: Optional[np.ndarray] = None

    def observation(self, observation: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
        self._true_goal = np.array(observation[self.goal_key], copy=True)
        out = dict(observation)
        out[self.goal_key] = self._zeros.copy()
        return out

    def reset(self, **kwargs) -> Tuple[Dict[str, np.ndarray], Dict[str, Any]]:
        obs, info = super().reset(**kwargs)
        info = dict(info)
        info["true_desired_goal"] = self._true_goal
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        info = dict(info)
        info["true_desired_goal"] = self._true_goal
        return obs, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info):
        return self.env.get_wrapper_attr("compute_reward")(achieved_goal, desired_goal, info)


class ClipObservation(gym.ObservationWrapper):
    """Clip every Box entry of the observation (all keys of a Dict) to ``[low, high]``.

    The paper's set-up: raw observations clipped to [-200, 200], then (by a VecNormalize
    above this wrapper) normalised with a running mean/std and clipped to [-5, 5].
    """

    def __init__(self, env: gym.Env, low: float = -200.0, high: float = 200.0):
        super().__init__(env)
        if not low < high:
            raise ValueError(f"need low < high, got {low}, {high}")
        self.low, self.high = float(low), float(high)
        space = env.observation_space
        if isinstance(space, spaces.Dict):
            bad = [k for k, s in space.spaces.items() if not isinstance(s, spaces.Box)]
            if bad:
                raise ValueError(f"ClipObservation supports Box entries only; non-Box keys: {bad}")
            self.observation_space = spaces.Dict({k: self._clip_space(s) for k, s in space.spaces.items()})
        elif isinstance(space, spaces.Box):
            self.observation_space = self._clip_space(space)
        else:
            raise ValueError(f"ClipObservation supports Box or Dict-of-Box spaces, got {type(space).__name__}")

    def _clip_space(self, s: spaces.Box) -> spaces.Box:
        low = np.clip(s.low, self.low, self.high).astype(s.dtype)
        high = np.clip(s.high, self.low, self.high).astype(s.dtype)
        return spaces.Box(low, high, shape=s.shape, dtype=s.dtype)

    def observation(self, observation):
        if isinstance(observation, dict):
            return {k: np.clip(v, self.low, self.high) for k, v in observation.items()}
        return np.clip(observation, self.low, self.high)

    def compute_reward(self, achieved_goal, desired_goal, info):
        return self.env.get_wrapper_attr("compute_reward")(achieved_goal, desired_goal, info)


class RawTerminalObservation(VecEnvWrapper):
    """Copies ``infos[i]["terminal_observation"]`` to ``infos[i]["raw_terminal_observation"]``.

    Put it *under* VecNormalize: VecNormalize replaces ``terminal_observation`` by its
    normalised (and clipped) copy, so un-normalising later loses whatever was clipped.
    """

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):
            term = infos[i].get("terminal_observation")
            if term is not None:
                infos[i]["raw_terminal_observation"] = term
        return obs, rewards, dones, infos


class FlooredVecNormalize(VecNormalize):
    """VecNormalize whose observation std is floored: ``std = max(sqrt(var), std_floor)``
    (= baselines' ``sqrt(max(norm_eps**2, var))``), obs normalised as
    ``clip((obs - mean) / std, -clip_obs, clip_obs)`` and un-normalised with the same std.
    Everything else (running statistics, reward normalisation with SB3's ``epsilon``,
    saving) is SB3's; it pickles by class reference, so ``VecNormalize.load`` and
    ``pickle.load`` give back a FlooredVecNormalize with its ``std_floor``.
    """

    def __init__(self, venv, *args, std_floor: float = STD_FLOOR, **kwargs):
        try:
            floor = float(std_floor)
        except (TypeError, ValueError):
            raise ValueError(f"std_floor must be a positive number, got {std_floor!r}") from None
        if not (np.isfinite(floor) and floor > 0.0):
            raise ValueError(f"std_floor must be a positive number, got {std_floor!r}")
        self.std_floor = floor
        super().__init__(venv, *args, **kwargs)

    def __setstate__(self, state: Dict[str, Any]) -> None:
        state = dict(state)
        state.setdefault("std_floor", STD_FLOOR)
        super().__setstate__(state)

    def obs_std(self, obs_rms: RunningMeanStd) -> np.ndarray:
        """The std used for ``obs_rms``: ``max(sqrt(var), std_floor)``."""
        return np.maximum(np.sqrt(obs_rms.var), self.std_floor)

    def _normalize_obs(self, obs: np.ndarray, obs_rms: RunningMeanStd) -> np.ndarray:
        return np.clip((obs - obs_rms.mean) / self.obs_std(obs_rms), -self.clip_obs, self.clip_obs)

    def _unnormalize_obs(self, obs: np.ndarray, obs_rms: RunningMeanStd) -> np.ndarray:
        return obs * self.obs_std(obs_rms) + obs_rms.mean


def raw_step_states(vec_normalize, new_obs, dones, infos, obs_key: Optional[str],
                    n_envs: int) -> Tuple[np.ndarray, np.ndarray]:
    """Raw flat states after a VecEnv step, inside an SB3 callback's ``on_step``.

    Returns ``(raw_new, raw_next)``, both (n_envs, D) float32: ``raw_new`` is what the
    envs show now (the reset state where an episode just ended), ``raw_next`` the state
    each transition ended in (the terminal observation where an episode ended: taken
    from ``raw_terminal_observation`` (see :class:`RawTerminalObservation`), else from
    ``terminal_observation``, un-normalised -- lossy where VecNormalize clipped).
    """
    obs = vec_normalize.get_original_obs() if vec_normalize is not None else new_obs
    raw_new = flat_states(obs, obs_key).reshape(n_envs, -1).copy()
    raw_next = raw_new.copy()
    for i in np.flatnonzero(dones):
        info = infos[i]
        if "raw_terminal_observation" in info:
            term = info["raw_terminal_observation"]
        elif "terminal_observation" in info:
            term = info["terminal_observation"]
            if vec_normalize is not None:
                term = vec_normalize.unnormalize_obs(term)
        else:
            continue
        raw_next[i] = flat_states(term, obs_key).reshape(-1)
    return raw_new, raw_next
