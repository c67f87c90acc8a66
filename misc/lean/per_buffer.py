"""The lean engine's episode buffer with prioritised experience replay (reward ``per``).

:class:`PEREpisodeBuffer` stores whole episodes as :class:`~misc.lean.buffer.EpisodeBuffer`
does and keeps one priority per transition slot ``(episode slot e, step t)``, leaf
``e * T + t`` of a sum-tree (:class:`misc.estimators.per.Priorities`). Stored episodes' transitions
get the current maximum priority; :meth:`sample_prioritised` draws transitions by
priority (stratified) with their importance weights, and the trainer hands the TD errors
of each gradient step back to :meth:`update_priorities`. Whole episodes for an estimator
(:meth:`sample_episodes`) are still drawn uniformly.

The priorities are saved with the episodes in ``replay_buffer.npz`` (arrays
``per_priority``: raw priorities of the filled slots, ``per_max_priority``; no pickle), so
a resumed run replays as the interrupted one would have.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Tuple

import numpy as np

from misc.lean.buffer import EpisodeBuffer
from misc.estimators.per import PERSettings, Priorities


class PEREpisodeBuffer(EpisodeBuffer):
    def __init__(self, buffer_size: int, horizon: int, obs_dim: int, goal_dim: int,
                 act_dim: int, settings: PERSettings):
        super().__init__(buffer_size, horizon, obs_dim, goal_dim, act_dim, prioritised=False)
        self.settings = settings.check()
        self.per = Priorities(self.capacity * self.T, settings.alpha, settings.eps)

    def store(self, obs, goal, acts, rew, priority=None) -> np.ndarray:
        slots = super().store(obs, goal, acts, rew, priority)
        self.per.add((slots[:, None] * self.T + np.arange(self.T)[None, :]).reshape(-1))
        return slots

    def sample_prioritised(self, n: int, rng: np.random.Generator,
                           beta: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(episodes (n,), steps (n,), importance weights (n,) float32)``."""
        if self.size == 0:
            raise RuntimeError("EpisodeBuffer: nothing stored yet")
        leaf, w = self.per.sample(n, rng, beta, n_filled=self.n_transitions)
        return leaf // self.T, leaf % self.T, w.astype(np.float32)

    def update_priorities(self, ep: np.ndarray, t: np.ndarray, td_errors: np.ndarray) -> None:
        """New priorities ``|td| + eps`` of the transitions ``(ep, t)``."""
        ep, t = np.asarray(ep, np.int64), np.asarray(t, np.int64)
        if ep.size and (ep.min() < 0 or ep.max() >= self.size or t.min() < 0 or t.max() >= self.T):
            raise IndexError(f"update_priorities: a transition outside the {self.size} stored "
                             f"episodes of {self.T} steps")
        self.per.update(ep * self.T + t, td_errors)

    def priorities(self, ep, t) -> np.ndarray:
        """Raw priorities of transitions ``(ep, t)``."""
        return self.per.priority[np.asarray(ep) * self.T + np.asarray(t)]

    # ------------------------------------------------------------------ saving
    def _extra_arrays(self) -> Dict[str, np.ndarray]:
        return self.per.state(self.size * self.T)

    def _array_limits(self) -> Dict[str, int]:
        limits = super()._array_limits()
        limits["per_priority"] = self.per.priority.nbytes
        limits["per_max_priority"] = self.per.max_priority.nbytes
        return limits

    def load(self, path) -> None:
        super().load(path)
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in ("per_priority", "per_max_priority") if k in z.files}
        except Exception as e:
            raise ValueError(f"corrupt replay buffer file {path}: {type(e).__name__}: {e}") from None
        if len(arrays) < 2:
            raise ValueError(f"replay buffer file {path} holds no PER priorities (written by a "
                             "run without reward 'per'?)")
        if arrays["per_priority"].shape != (self.size * self.T,):
            raise ValueError(f"replay buffer file {path}: {arrays['per_priority'].shape} PER "
                             f"priorities for {self.size} episodes of {self.T} steps")
        if self.size and not (arrays["per_priority"] > 0).all():
            raise ValueError(f"replay buffer file {path}: a stored transition has no PER priority")
        try:
            self.per.load_state(arrays)
        except ValueError as e:
            raise ValueError(f"replay buffer file {path}: {e}") from None


__all__ = ["PEREpisodeBuffer"]
