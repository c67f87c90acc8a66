"""Bounds of the Bellman target, shared by every off-policy engine.

The original implementation clips the critic target ``y = r + gamma * Q'(s', pi'(s'))`` to
``[-clip_return, 0]`` with ``clip_return = n_terms / (1 - gamma)``: each of its ``n_terms``
reward terms lies in ``[-1, 0]`` (the task reward is -1/0 and the MI term enters as
``clip(alpha * mi, 0, 1) - 1``), so a return can never be positive.

Here the MI term lies in ``[0, 1]`` (the paper's statement), i.e. it is the original term
plus one. A reward that is shifted by a constant ``c`` per step shifts every return by
``c / (1 - gamma)``, so the equivalent clip range is the original one shifted by the
offset of the intrinsic terms::

    hi = w_intrinsic * n_intrinsic_terms / (1 - gamma)      (0 for the task reward alone)
    lo = hi - clip_return
    clip_return = n_terms / (1 - gamma),  n_terms = [w_task != 0] + n_intrinsic_terms * [w_intrinsic != 0]

We chose this *shifted* form (not "clip to the range the rewards can reach"): for the task
reward alone it is exactly the original ``[-1 / (1 - gamma), 0]``, and for MISC it keeps the
original's upper bound (an episode of maximal MI reward) while the lower bound is as loose
as the original's. With ``gamma = 0.98``: task ``[-50, 0]``, MISC (one goal state)
``[0, 50]``, MISC-r ``[-50, 50]``.

A task reward whose best value is not 0 (``task_high``, e.g. 1 for a 0/1 reward) shifts
``hi`` by ``w_task * task_high / (1 - gamma)`` in the same way. Callers that do not know the
task reward's range should not clip (the lean engine clips automatically only on the Fetch
envs, whose rewards are -1/0 or -distance, and on intrinsic-only runs).

An estimator whose own clip is not ``[0, 1]`` (``term_range = (a, b)`` per term, e.g.
MISC with ``clip: [0, 2]``) moves the bounds with it: each intrinsic term adds
``w_intrinsic * b / (1 - gamma)`` to ``hi`` and ``(b - a) / (1 - gamma)`` to the width
(for ``[0, 1]`` exactly the formula above); an unclipped estimator (``clip: null``) has
no known range and is not clipped automatically (:func:`term_range`,
:func:`auto_target_clip`).
"""
from __future__ import annotations

from typing import Optional, Tuple


def target_clip(gamma: float, w_task: float, w_intrinsic: float, n_intrinsic_terms: int,
                clip_return: Optional[float] = None, task_high: float = 0.0,
                term_range: Tuple[float, float] = (0.0, 1.0)) -> Tuple[float, float]:
    """``(lo, hi)`` of the Bellman target (module docstring). ``clip_return`` overrides the
    width ``n_terms / (1 - gamma)``; ``term_range``: the range of each intrinsic term."""
    gamma = float(gamma)
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    n_intr = int(n_intrinsic_terms) if w_intrinsic else 0
    if n_intr < 0:
        raise ValueError(f"n_intrinsic_terms must be >= 0, got {n_intrinsic_terms}")
    low, high = float(term_range[0]), float(term_range[1])
    if not low <= high:
        raise ValueError(f"term_range must be (low, high) with low <= high, got {term_range}")
    horizon = 1.0 / (1.0 - gamma)
    hi = float(w_intrinsic) * n_intr * high * horizon if n_intr else 0.0
    hi += float(w_task) * float(task_high) * horizon
    if clip_return is None:
        width = (1 if w_task else 0) + n_intr * (high - low)
        clip_return = (width if width > 0 else 1) * horizon
    if not float(clip_return) > 0:
        raise ValueError(f"clip_return must be positive, got {clip_return}")
    return hi - float(clip_return), hi


def unit_terms(intrinsic) -> bool:
    """Whether each term of ``intrinsic`` is known to lie in [0, 1], as the bounds above
    assume: MISC-style estimators (a ``clip`` attribute; callers check its value), rewards
    with a ``reward_range`` inside [0, 1], or no intrinsic reward. Methods with unbounded
    rewards (ICM's prediction error, empowerment's bound) are not clipped automatically."""
    if intrinsic is None or hasattr(intrinsic, "clip"):
        return True
    rng = getattr(intrinsic, "reward_range", None)
    return rng is not None and 0.0 <= float(rng[0]) and float(rng[1]) <= 1.0


def term_range(intrinsic) -> Optional[Tuple[float, float]]:
    """The range of each intrinsic term of ``intrinsic`` for the bounds above, from the
    estimator's own clip: ``clip`` (MISC-style estimators, per goal state; ``None``:
    unclipped, no known range -> None); a reward without one whose ``reward_range`` lies
    inside [0, 1] (or no intrinsic reward): ``(0, 1)``; anything else: None (unknown)."""
    if intrinsic is None:
        return (0.0, 1.0)
    if hasattr(intrinsic, "clip"):
        clip = intrinsic.clip
        return None if clip is None else (float(clip[0]), float(clip[1]))
    return (0.0, 1.0) if unit_terms(intrinsic) else None


def auto_target_clip(setting, gamma: float, w_task: float, w_intrinsic: float, intrinsic,
                     task_high: Optional[float]) -> Optional[Tuple[float, float]]:
    """The Bellman target clip of an engine setting ``setting``: ``(lo, hi)`` as given,
    None (no clip), or ``"auto"``: :func:`target_clip` for the reward's estimator
    ``intrinsic`` (its number of goal states ``n_goals`` and its own clip,
    :func:`term_range`) and the task reward's best value ``task_high``. ``auto`` does not
    clip when a range is unknown: the task reward's (``task_high`` None, with ``w_task``)
    or the estimator's."""
    if setting is None:
        return None
    if setting != "auto":
        return float(setting[0]), float(setting[1])
    terms = term_range(intrinsic)
    if terms is None or (task_high is None and w_task):
        return None
    n_terms = int(getattr(intrinsic, "n_goals", 1)) if intrinsic is not None else 0
    return target_clip(gamma, w_task, w_intrinsic if intrinsic is not None else 0.0, n_terms,
                       task_high=task_high or 0.0, term_range=terms)


__all__ = ["target_clip", "unit_terms", "term_range", "auto_target_clip"]
