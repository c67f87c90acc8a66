"""An episode replay buffer: whole fixed-length episodes in a ring of numpy arrays.

The original stores episodes, not transitions: every episode has the same length T (the
env's time limit) and is kept as ``T + 1`` states, ``T`` goals, ``T`` actions and ``T``
task rewards. Sampling a transition is then one episode index and one time index, and
sampling whole episodes for the MI estimator is a plain fancy index, with no
bookkeeping of episode boundaries.

Stored arrays (float32), capacity ``E = buffer_size // T`` episodes:

* ``obs``   (E, T + 1, D)  raw flat states (the env's ``obs_key`` vector, clipped to
  [-200, 200]); ``obs[:, T]`` is the raw terminal state
* ``goal``  (E, T, G)      the goal the policy saw (zeros for MISC pre-training); G may be 0
* ``acts``  (E, T, A)      actions in [-1, 1]
* ``rew``   (E, T)         task reward of the env (with the true goal)
* ``priority`` (E,)        MISC-p episode priority (0 unless a priority estimator is set)

Episode priority replay (MISC-p, ``prioritised=True``): an episode is drawn with
probability proportional to its dense rank minus one (the original: the lowest-priority
group is never replayed; all equal -> uniform), then a time step uniformly.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional, Tuple

import numpy as np

from misc.core.fsio import check_npz

FORMAT = "misc-lean-episodes-v1"


class EpisodeBuffer:
    def __init__(self, buffer_size: int, horizon: int, obs_dim: int, goal_dim: int,
                 act_dim: int, prioritised: bool = False):
        horizon = int(horizon)
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        cap = int(buffer_size) // horizon
        if cap < 1:
            raise ValueError(f"buffer_size {buffer_size} holds no episode of {horizon} steps")
        self.capacity, self.T = cap, horizon
        self.obs_dim, self.goal_dim, self.act_dim = int(obs_dim), int(goal_dim), int(act_dim)
        self.obs = np.zeros((cap, horizon + 1, self.obs_dim), np.float32)
        self.goal = np.zeros((cap, horizon, self.goal_dim), np.float32)
        self.acts = np.zeros((cap, horizon, self.act_dim), np.float32)
        self.rew = np.zeros((cap, horizon), np.float32)
        self.priority = np.zeros(cap, np.float64)
        self.prioritised = bool(prioritised)
        self.size = 0      # episodes held
        self.pos = 0       # next slot
        self.n_stored = 0  # episodes ever stored
        self._probs: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return self.size

    @property
    def n_transitions(self) -> int:
        return self.size * self.T

    def store(self, obs, goal, acts, rew, priority=None) -> np.ndarray:
        """Store a batch of B episodes: obs (B, T+1, D), goal (B, T, G), acts (B, T, A),
        rew (B, T), priority (B,) or None. Returns the slots written."""
        obs = np.asarray(obs, np.float32)
        b = obs.shape[0]
        want = {"obs": (b, self.T + 1, self.obs_dim), "goal": (b, self.T, self.goal_dim),
                "acts": (b, self.T, self.act_dim), "rew": (b, self.T)}
        got = {"obs": obs.shape, "goal": np.shape(goal), "acts": np.shape(acts), "rew": np.shape(rew)}
        for k in want:
            if tuple(got[k]) != want[k]:
                raise ValueError(f"EpisodeBuffer.store: {k} has shape {tuple(got[k])}, expected {want[k]}")
        slots = (self.pos + np.arange(b)) % self.capacity
        self.obs[slots] = obs
        self.goal[slots] = goal
        self.acts[slots] = acts
        self.rew[slots] = rew
        self.priority[slots] = 0.0 if priority is None else np.asarray(priority, np.float64)
        self.pos = int((self.pos + b) % self.capacity)
        self.size = int(min(self.size + b, self.capacity))
        self.n_stored += b
        self._probs = None
        return slots

    # ------------------------------------------------------------------ sampling
    def _episode_probs(self) -> Optional[np.ndarray]:
        if not self.prioritised:
            return None
        if self._probs is None:
            _, dense = np.unique(self.priority[:self.size], return_inverse=True)
            ranks = dense.astype(np.float64)
            total = ranks.sum()
            self._probs = ranks / total if total > 0 else None
        return self._probs

    def sample_indices(self, n: int, rng: np.random.Generator) -> Tuple[np.ndarray, np.ndarray]:
        """``(episodes (n,), steps (n,))`` of n transitions."""
        if self.size == 0:
            raise RuntimeError("EpisodeBuffer: nothing stored yet")
        probs = self._episode_probs()
        if probs is None:
            ep = rng.integers(0, self.size, size=n)
        else:
            ep = rng.choice(self.size, size=n, p=probs)
        return ep, rng.integers(0, self.T, size=n)

    def transitions(self, ep: np.ndarray, t: np.ndarray) -> Dict[str, np.ndarray]:
        """Arrays of transitions ``(ep, t)``: obs, next_obs, goal, next_goal, acts, rew."""
        t1 = np.minimum(t + 1, self.T - 1)
        return {"obs": self.obs[ep, t], "next_obs": self.obs[ep, t + 1],
                "goal": self.goal[ep, t], "next_goal": self.goal[ep, t1],
                "acts": self.acts[ep, t], "rew": self.rew[ep, t]}

    def sample_episodes(self, n: int, rng: np.random.Generator, goals: bool = False):
        """``n`` whole episodes drawn uniformly with replacement: states (n, T+1, D) and
        actions (n, T, A) (copies); with ``goals``, also their goals (n, T, G)."""
        if self.size == 0:
            raise RuntimeError("EpisodeBuffer: nothing stored yet")
        ep = rng.integers(0, self.size, size=n)
        if goals:
            return self.obs[ep], self.acts[ep], self.goal[ep]
        return self.obs[ep], self.acts[ep]

    def recent(self, n: int, goals: bool = False):
        """The ``n`` most recently stored episodes: states and actions (and, with
        ``goals``, their goals)."""
        n = min(int(n), self.size)
        slots = (self.pos - 1 - np.arange(n)) % self.capacity
        if goals:
            return self.obs[slots[::-1]], self.acts[slots[::-1]], self.goal[slots[::-1]]
        return self.obs[slots[::-1]], self.acts[slots[::-1]]

    # ------------------------------------------------------------------ saving
    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in (self.obs, self.goal, self.acts, self.rew, self.priority)))

    def save(self, path) -> None:
        """The filled part as an uncompressed ``.npz`` (no pickled objects)."""
        n = self.size
        with open(path, "wb") as f:
            np.savez(f, format=np.array(FORMAT), meta=np.array(
                [self.capacity, self.T, self.obs_dim, self.goal_dim, self.act_dim, self.size,
                 self.pos, self.n_stored, int(self.prioritised)], np.int64),
                obs=self.obs[:n], goal=self.goal[:n], acts=self.acts[:n], rew=self.rew[:n],
                priority=self.priority[:n], **self._extra_arrays())

    def _extra_arrays(self) -> Dict[str, np.ndarray]:
        """More arrays for :meth:`save` to write (a subclass's, e.g. PER priorities)."""
        return {}

    def _array_limits(self) -> Dict[str, int]:
        """The most bytes each array of a saved buffer may take (this buffer's own)."""
        return {k: getattr(self, k).nbytes for k in ("obs", "goal", "acts", "rew", "priority")}

    def load(self, path) -> None:
        """Restore what :meth:`save` wrote into this (same-shaped) buffer."""
        path = Path(path)
        check_npz(path, self._array_limits(), "replay buffer")  # before any array is read
        try:
            with np.load(path, allow_pickle=False) as z:
                fmt = str(z["format"])
                meta = [int(v) for v in z["meta"]]
                arrays = {k: z[k] for k in ("obs", "goal", "acts", "rew", "priority")}
        except Exception as e:  # truncated, not an npz, pickled objects, missing arrays
            raise ValueError(f"corrupt replay buffer file {path} (or not a lean episode "
                             f"buffer): {type(e).__name__}: {e}") from None
        if fmt != FORMAT:
            raise ValueError(f"replay buffer file {path} has format {fmt!r}, expected {FORMAT!r}")
        cap, T, D, G, A, size, pos, n_stored, _ = meta
        if (T, D, G, A) != (self.T, self.obs_dim, self.goal_dim, self.act_dim):
            raise ValueError(f"replay buffer file {path}: saved episodes (T={T}, D={D}, G={G}, "
                             f"A={A}) do not fit (T={self.T}, D={self.obs_dim}, "
                             f"G={self.goal_dim}, A={self.act_dim})")
        if cap != self.capacity or not 0 <= size <= cap or any(len(v) != size for v in arrays.values()):
            raise ValueError(f"replay buffer file {path}: saved capacity {cap} / size {size} "
                             f"do not fit this buffer of {self.capacity} episodes")
        for k, v in arrays.items():
            getattr(self, k)[:size] = v
        self.size, self.pos, self.n_stored = size, pos, n_stored
        self._probs = None


__all__ = ["EpisodeBuffer"]
