"""Episodes of a policy in one gymnasium env, as flat states and actions: what evaluation
(:func:`misc.run.evaluate.goal_blind_figures`) and the paper's analyses
(:mod:`misc.paper.analyses`) measure the MI reward and the object's path on.

* :func:`collect_rollouts` -- ``episodes`` episodes of a policy (uniform random actions by
  default), cut to a common length, as a :class:`Rollouts`;
* :func:`layout_of` -- an env's named state layout and observation key;
* :func:`flat_states` -- the flat state vector(s) of an observation (``obs[obs_key]`` for
  Dict observations);
* :func:`int_arg` -- an integer argument checked against its bounds.

Numpy only (gymnasium envs are passed in), so importing it is light.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, List, Optional

import numpy as np

MAX_STEPS = 1000        # episode cap for envs without a time limit


def int_arg(value, name: str, lo: int, hi: Optional[int] = None) -> int:
    """``value`` as an int in ``[lo, hi]`` (no upper bound when ``hi`` is None); ValueError
    naming ``name`` otherwise (booleans are refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
            or value < lo or (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{name} must be an integer {rng}, got {value!r}")
    return int(value)


def flat_states(obs, obs_key: Optional[str]) -> np.ndarray:
    """The flat state vector(s) of an observation (Dict obs: ``obs[obs_key]``), float32."""
    if isinstance(obs, dict):
        if obs_key is None:
            raise ValueError("Dict observations need obs_key to pick the state vector")
        obs = obs[obs_key]
    return np.asarray(obs, dtype=np.float32)


def layout_of(env):
    """The flat-state layout and obs key of ``env`` (the outermost wrapper's, else the
    unwrapped env's); ValueError when the env publishes no ``obs_layout``."""
    try:
        layout = env.get_wrapper_attr("obs_layout")
    except AttributeError:
        layout = getattr(env.unwrapped, "obs_layout", None)
    try:
        key = env.get_wrapper_attr("obs_key")
    except AttributeError:
        key = getattr(env.unwrapped, "obs_key", None)
    if layout is None:
        spec = getattr(env, "spec", None)
        raise ValueError(f"env {getattr(spec, 'id', env)!r} has no obs_layout (named state "
                         f"slices), so its state cannot be analysed by name")
    return layout, key


@dataclass
class Rollouts:
    """Episodes of equal length: ``states (B, T+1, obs_dim)`` float32 flat states (the
    layout's vector, ``obs[obs_key]``), ``actions (B, T, act_dim)`` float32, ``seeds``
    (the reset seed of each episode)."""

    states: np.ndarray
    actions: np.ndarray
    layout: Any
    seeds: List[int]

    @property
    def episodes(self) -> int:
        return int(self.states.shape[0])


def collect_rollouts(env, episodes: int, seed: int = 0,
                     policy: Optional[Callable[[Any], np.ndarray]] = None,
                     max_steps: Optional[int] = None,
                     on_episode: Optional[Callable[[int], None]] = None) -> Rollouts:
    """``episodes`` episodes of ``policy(obs) -> action`` (None: uniform random actions
    from ``env.action_space``, seeded with ``seed``) in a single gymnasium env; episode
    ``i`` starts from ``env.reset(seed=seed + i)``. Episodes that end at different times
    are cut to the shortest (the MI bound batches whole episodes of one length).
    ``on_episode(n)`` is called after each episode with the number done so far."""
    episodes = int_arg(episodes, "episodes", 1)
    seed = int_arg(seed, "seed", 0)
    layout, key = layout_of(env)
    limit = int(max_steps or getattr(getattr(env, "spec", None), "max_episode_steps", None)
                or MAX_STEPS)
    if policy is None:
        env.action_space.seed(seed)

        def policy(_obs):
            return env.action_space.sample()
    all_s, all_a = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        states, actions = [flat_states(obs, key).reshape(-1)], []
        for _ in range(limit):
            action = np.asarray(policy(obs), dtype=np.float32).reshape(-1)
            obs, _r, terminated, truncated, _info = env.step(action)
            states.append(flat_states(obs, key).reshape(-1))
            actions.append(action)
            if terminated or truncated:
                break
        all_s.append(np.stack(states))
        all_a.append(np.stack(actions))
        if on_episode is not None:
            on_episode(i + 1)
    length = min(len(a) for a in all_a)
    if length < 2:
        raise ValueError(f"episodes of {length} step(s) are too short for the MI bound "
                         f"(at least 2 steps)")
    return Rollouts(np.stack([s[:length + 1] for s in all_s]),
                    np.stack([a[:length] for a in all_a]), layout,
                    [seed + i for i in range(episodes)])


__all__ = ["Rollouts", "collect_rollouts", "layout_of", "flat_states", "int_arg", "MAX_STEPS"]
