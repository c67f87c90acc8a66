"""Prioritised experience replay, proportional variant (Schaul et al. 2016): the numpy
parts both engines share. Pure numpy (no torch), so the config can check settings
without importing a network library.

A transition ``i`` of the replay buffer has a priority ``p_i = |delta_i| + eps`` (its
latest TD error) and is drawn with probability ``P(i) = p_i^alpha / sum_k p_k^alpha``; its
critic loss is weighted by ``w_i = (N P(i))^-beta / max_j w_j`` (N transitions stored),
with ``beta`` annealed linearly from ``beta0`` to 1 over the run's steps
(:func:`beta_at`). New transitions get the largest priority seen so far, so each is
replayed at least about once before its TD error is known; after every gradient step the
sampled transitions get their new TD errors as priorities.

* :class:`SumTree`: a binary tree of sums over ``capacity`` leaves (the sampling masses
  ``p^alpha``), padded to a power of two; O(log N) batched updates and prefix-sum
  look-ups, vectorised over the batch with numpy (one pass per tree level).
* :class:`Priorities`: the raw priorities of a buffer's slots, the running maximum and the
  tree of their masses; stratified sampling (one draw per equal segment of the total mass,
  as in the paper), importance weights, updates from TD errors, and the arrays to save.
* :class:`PERSettings`: ``alpha``, ``beta0``, ``eps`` (recorded as ``per:`` in a run's
  config.yaml), checked with clear errors.

Choices that are ours (the paper leaves them open or the reference implementations differ):

* the weights are normalised by the largest weight *of the sampled batch* (as Dopamine
  does), so every batch has a weight of exactly 1; OpenAI baselines divides by the largest
  weight the whole buffer could give (needs a second, min-tree);
* the maximum priority for new transitions is the running maximum of every priority ever
  assigned (starting at 1, as in the paper's algorithm), not the maximum of those stored now;
* ``eps = 1e-6`` (the paper only says "a small positive constant");
* with several critics (TD3, SAC) a transition's TD error is the mean of the critics'
  ``|y - Q_k|`` (:mod:`misc.sb3.offpolicy`).
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any, Dict, Optional, Tuple

import numpy as np

#: the paper's settings (proportional variant) and our eps
DEFAULT_ALPHA, DEFAULT_BETA0, DEFAULT_EPS = 0.6, 0.4, 1e-6
#: the largest priority accepted (|TD error| beyond this means the critic diverged)
MAX_PRIORITY = 1e12


@dataclass
class PERSettings:
    """``alpha`` >= 0 (0: uniform replay), ``beta0`` in [0, 1] (importance-weight exponent
    at step 0, annealed to 1), ``eps`` > 0 (added to |TD error|)."""

    alpha: float = DEFAULT_ALPHA
    beta0: float = DEFAULT_BETA0
    eps: float = DEFAULT_EPS

    @classmethod
    def keys(cls):
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, d: Optional[Dict[str, Any]]) -> "PERSettings":
        """Settings from a ``per:`` mapping (missing keys: defaults); ValueError for an
        unknown key or a value out of range, naming it."""
        d = dict(d or {})
        unknown = sorted(set(d) - set(cls.keys()), key=str)
        if unknown:
            raise ValueError(f"per settings {unknown} are unknown; valid: {', '.join(cls.keys())}")
        s = cls(**d)
        s.check()
        return s

    def check(self) -> "PERSettings":
        for name in self.keys():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                raise ValueError(f"per setting {name} must be a finite number, got {v!r}")
        if self.alpha < 0:
            raise ValueError(f"per setting alpha must be >= 0 (0: uniform replay), got {self.alpha!r}")
        if not 0.0 <= self.beta0 <= 1.0:
            raise ValueError(f"per setting beta0 must be in [0, 1], got {self.beta0!r}")
        if not self.eps > 0:
            raise ValueError(f"per setting eps must be > 0 (a TD error of 0 would never be "
                             f"replayed again), got {self.eps!r}")
        self.alpha, self.beta0, self.eps = float(self.alpha), float(self.beta0), float(self.eps)
        return self

    def to_dict(self) -> Dict[str, float]:
        return dataclasses.asdict(self)


def beta_at(beta0: float, step: int, total_steps: int) -> float:
    """``beta`` after ``step`` of ``total_steps`` env steps: linear from ``beta0`` at step 0
    to 1 at ``total_steps`` (and after)."""
    if int(total_steps) <= 0:
        raise ValueError(f"total_steps must be positive, got {total_steps}")
    frac = min(max(float(step) / float(total_steps), 0.0), 1.0)
    return float(beta0) + (1.0 - float(beta0)) * frac


def importance_weights(probs: np.ndarray, n: int, beta: float) -> np.ndarray:
    """``w_i = (n P(i))^-beta / max_j w_j`` for the sampling probabilities ``probs`` of a
    batch (normalised by the batch's largest weight, module docstring)."""
    probs = np.asarray(probs, np.float64)
    if int(n) <= 0:
        raise ValueError(f"importance weights need n > 0 stored items, got {n}")
    if probs.size == 0:
        return probs.copy()
    if not (probs > 0).all():
        raise ValueError("importance weights: a sampling probability is not positive")
    # in logs: (n P)^-beta over- or underflows for extreme priorities
    logw = -float(beta) * (np.log(float(n)) + np.log(probs))
    return np.exp(logw - logw.max())


class SumTree:
    """Sums over ``capacity`` non-negative leaves (module docstring). ``tree[1]`` is the
    total, ``tree[P + i]`` leaf ``i`` (``P``: capacity rounded up to a power of two)."""

    def __init__(self, capacity: int):
        if isinstance(capacity, bool) or not isinstance(capacity, numbers.Integral) or capacity < 1:
            raise ValueError(f"SumTree capacity must be a positive integer, got {capacity!r}")
        self.capacity = int(capacity)
        self.n_base = 1 << max(0, (self.capacity - 1).bit_length())  # P
        self.depth = self.n_base.bit_length() - 1                    # levels below the root
        self.tree = np.zeros(2 * self.n_base, np.float64)

    # ------------------------------------------------------------------ access
    @property
    def total(self) -> float:
        return float(self.tree[1])

    @property
    def leaves(self) -> np.ndarray:
        """The ``capacity`` leaf values (a view: do not write into it)."""
        return self.tree[self.n_base:self.n_base + self.capacity]

    def _check_indices(self, idx) -> np.ndarray:
        idx = np.asarray(idx)
        if idx.dtype.kind not in "iu":
            if idx.size == 0:
                return idx.astype(np.int64).reshape(-1)
            raise ValueError(f"SumTree indices must be integers, got dtype {idx.dtype}")
        idx = idx.astype(np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= self.capacity):
            bad = idx[(idx < 0) | (idx >= self.capacity)][0]
            raise IndexError(f"SumTree index {int(bad)} out of range for capacity {self.capacity}")
        return idx

    def get(self, idx) -> np.ndarray:
        return self.tree[self.n_base + self._check_indices(idx)]

    # ------------------------------------------------------------------ updates
    def update(self, idx, values) -> None:
        """Set leaves ``idx`` to ``values`` (broadcast); a repeated index takes its last
        value. Every ancestor is recomputed from its two children, so the sums never
        drift from the leaves."""
        idx = self._check_indices(idx)
        values = np.asarray(values, np.float64)
        values = np.full(idx.shape, float(values)) if values.ndim == 0 else values.reshape(-1)
        if values.shape != idx.shape:
            raise ValueError(f"SumTree.update: {values.shape[0]} values for {idx.shape[0]} indices")
        if idx.size == 0:
            return
        if not np.isfinite(values).all() or (values < 0).any():
            raise ValueError("SumTree values must be finite and >= 0")
        if idx.size <= 4:  # a few leaves (one env step): plain Python beats numpy's overheads
            tree = self.tree
            for node, v in zip((idx + self.n_base).tolist(), values.tolist()):
                tree[node] = v
                node >>= 1
                while node:
                    tree[node] = tree[2 * node] + tree[2 * node + 1]
                    node >>= 1
            return
        if idx.size > 1 and not (values == values[0]).all():
            # keep the last occurrence of a repeated index
            rev_unique, rev_pos = np.unique(idx[::-1], return_index=True)
            idx, values = rev_unique, values[::-1][rev_pos]
        nodes = idx + self.n_base
        self.tree[nodes] = values
        for _ in range(self.depth):  # a node listed twice is recomputed twice, to the same sum
            nodes = nodes >> 1
            self.tree[nodes] = self.tree[2 * nodes] + self.tree[2 * nodes + 1]

    def set_all(self, values) -> None:
        """Replace every leaf at once (O(capacity)): ``values`` of length ``capacity``."""
        values = np.asarray(values, np.float64).reshape(-1)
        if values.shape != (self.capacity,):
            raise ValueError(f"SumTree.set_all needs {self.capacity} values, got {values.shape[0]}")
        if not np.isfinite(values).all() or (values < 0).any():
            raise ValueError("SumTree values must be finite and >= 0")
        self.tree[:] = 0.0
        self.tree[self.n_base:self.n_base + self.capacity] = values
        for level in range(self.depth - 1, -1, -1):
            lo, hi = 1 << level, 2 << level
            self.tree[lo:hi] = self.tree[2 * lo:2 * hi:2] + self.tree[2 * lo + 1:2 * hi:2]

    # ------------------------------------------------------------------ look-ups
    def find(self, mass) -> np.ndarray:
        """For each ``mass`` in [0, total): the leaf ``i`` with ``sum(leaves[:i]) <= mass <
        sum(leaves[:i+1])``. Never returns a leaf of value 0 (a subtree of zero sum is never
        entered, also where rounding makes ``mass`` reach past the total)."""
        u = np.array(mass, np.float64).reshape(-1)
        if self.total <= 0:
            raise ValueError("SumTree.find: the tree is empty (total 0)")
        if u.size and (not np.isfinite(u).all() or u.min() < 0):
            raise ValueError("SumTree.find: masses must be finite and >= 0")
        nodes = np.ones(u.shape, np.int64)
        for _ in range(self.depth):
            left = 2 * nodes
            lsum, rsum = self.tree[left], self.tree[left + 1]
            go_left = (u < lsum) | (rsum <= 0)
            u = np.where(go_left, u, u - lsum)
            nodes = np.where(go_left, left, left + 1)
        return nodes - self.n_base

    def sample_stratified(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` leaves, one drawn uniformly by mass inside each of ``n`` equal segments of
        the total (the paper's stratified sampling)."""
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
            raise ValueError(f"SumTree.sample_stratified: n must be a positive integer, got {n!r}")
        total = self.total
        if total <= 0:
            raise ValueError("SumTree.sample_stratified: nothing to sample (total 0)")
        seg = total / n
        u = (np.arange(n) + rng.random(n)) * seg
        return self.find(np.minimum(u, np.nextafter(total, 0.0)))


class Priorities:
    """Priorities of the ``capacity`` slots of a replay buffer (module docstring).

    ``priority[i]`` is slot i's raw priority ``|delta| + eps`` (0: empty), ``max_priority``
    (a 1-element array, so that a buffer can save it with its other arrays) the running
    maximum; the tree holds ``priority^alpha`` of the filled slots."""

    def __init__(self, capacity: int, alpha: float = DEFAULT_ALPHA, eps: float = DEFAULT_EPS):
        PERSettings(alpha=alpha, eps=eps).check()
        self.alpha, self.eps = float(alpha), float(eps)
        self.tree = SumTree(capacity)
        self.capacity = self.tree.capacity
        self.priority = np.zeros(self.capacity, np.float64)
        self.max_priority = np.ones(1, np.float64)

    def _mass(self, p: np.ndarray) -> np.ndarray:
        return np.power(p, self.alpha) if self.alpha != 1.0 else p

    def add(self, idx) -> None:
        """Slots ``idx`` were (over)written with new transitions: they get the max priority."""
        idx = self.tree._check_indices(idx)
        p = float(self.max_priority[0])
        self.priority[idx] = p
        self.tree.update(idx, self._mass(np.full(idx.shape, p)))

    def update(self, idx, td_errors) -> None:
        """New priorities ``|td_errors| + eps`` of slots ``idx`` (after a gradient step)."""
        idx = self.tree._check_indices(idx)
        td = np.abs(np.asarray(td_errors, np.float64).reshape(-1))
        if td.shape != idx.shape:
            raise ValueError(f"Priorities.update: {td.shape[0]} TD errors for {idx.shape[0]} slots")
        if not np.isfinite(td).all():
            raise ValueError("Priorities.update: a TD error is not finite (the critic diverged?)")
        if idx.size == 0:
            return
        p = np.minimum(td + self.eps, MAX_PRIORITY)
        empty = self.priority[idx] <= 0
        if empty.any():
            raise ValueError(f"Priorities.update: slot {int(idx[empty][0])} holds no transition")
        self.priority[idx] = p
        self.tree.update(idx, self._mass(p))
        self.max_priority[0] = max(float(self.max_priority[0]), float(p.max()))

    @property
    def n_filled(self) -> int:
        return int(np.count_nonzero(self.priority))

    def probabilities(self, idx) -> np.ndarray:
        """``P(i)`` of slots ``idx``."""
        return self.tree.get(idx) / self.tree.total

    def sample(self, n: int, rng: np.random.Generator, beta: float,
               n_filled: Optional[int] = None) -> Tuple[np.ndarray, np.ndarray]:
        """``(slots (n,), importance weights (n,))``, stratified (module docstring).
        ``n_filled``: the number N of stored transitions when the caller knows it (else
        counted, O(capacity))."""
        if not 0.0 <= float(beta) <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {beta!r}")
        if self.tree.total <= 0:
            raise ValueError("prioritised replay: no transition stored yet")
        idx = self.tree.sample_stratified(n, rng)
        w = importance_weights(self.probabilities(idx),
                               self.n_filled if n_filled is None else n_filled, beta)
        return idx, w

    def rebuild(self) -> None:
        """The tree and checks from ``priority`` (after it was loaded from a file)."""
        p = self.priority
        if not np.isfinite(p).all() or (p < 0).any():
            raise ValueError("saved priorities must be finite and >= 0")
        m = float(self.max_priority[0])
        if not (np.isfinite(m) and m > 0) or (p.size and m < float(p.max())):
            raise ValueError(f"saved max priority {m!r} is not a positive bound of the priorities")
        mass = np.where(p > 0, self._mass(np.where(p > 0, p, 1.0)), 0.0)
        self.tree.set_all(mass)

    def state(self, n: Optional[int] = None) -> Dict[str, np.ndarray]:
        """Arrays to save: the first ``n`` (default all) raw priorities and the max."""
        n = self.capacity if n is None else int(n)
        return {"per_priority": self.priority[:n].copy(), "per_max_priority": self.max_priority.copy()}

    def load_state(self, arrays: Dict[str, np.ndarray]) -> None:
        """Restore what :meth:`state` returned (a prefix of the slots), then rebuild."""
        try:
            p = np.asarray(arrays["per_priority"], np.float64).reshape(-1)
            m = np.asarray(arrays["per_max_priority"], np.float64).reshape(-1)
        except KeyError as e:
            raise ValueError(f"no saved PER priorities ({e.args[0]} missing)") from None
        if p.size > self.capacity or m.shape != (1,):
            raise ValueError(f"saved PER priorities ({p.size} slots, max of shape {m.shape}) do not "
                             f"fit {self.capacity} slots")
        self.priority[:] = 0.0
        self.priority[:p.size] = p
        self.max_priority[:] = m
        self.rebuild()


__all__ = ["SumTree", "Priorities", "PERSettings", "beta_at", "importance_weights",
           "DEFAULT_ALPHA", "DEFAULT_BETA0", "DEFAULT_EPS"]
