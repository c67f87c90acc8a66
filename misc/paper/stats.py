"""Aggregate statistics over seeds, as current practice for few-seed RL recommends
(Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"): the
interquartile mean (IQM) with a stratified-bootstrap 95% confidence interval, and
performance profiles (the fraction of runs scoring above each threshold, with a band).
The bootstrap and the profiles come from the ``rliable`` library, the reference
implementation (``pip install ".[stats]"``); the mean +- std that the paper reports is
given beside them.

Scores are arrays ``(n_runs, n_tasks)`` per method: one row per seed, one column per task
(a single task is one column). With 3 seeds the IQM trims nothing and equals the mean;
its interval is still the honest one (a bootstrap over 3 values is wide).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Dict, Mapping, Optional, Sequence, Tuple

import numpy as np


def _rliable():
    try:
        from rliable import library as rly
        from rliable import metrics
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError("aggregate statistics need the rliable library: "
                          "pip install \".[stats]\" (or pip install rliable)") from e
    return rly, metrics


@dataclass(frozen=True)
class Aggregate:
    """One method's scores over seeds: ``n`` runs; the IQM and its 95% stratified-bootstrap
    interval ``iqm_ci``; the mean, the sample std (ddof 1; nan for one run) and the
    mean's own bootstrap interval ``mean_ci``."""

    n: int
    iqm: float
    iqm_ci: Tuple[float, float]
    mean: float
    std: float
    mean_ci: Tuple[float, float]


def as_scores(values) -> np.ndarray:
    """``(n_runs, n_tasks)`` float array from a list of per-run scores (one task) or a 2-D
    array; ValueError for empty, ragged or non-finite input."""
    a = np.asarray(values, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"scores must be (n_runs, n_tasks) with at least one run, got shape "
                         f"{a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("scores must be finite (a run without an evaluation has no score)")
    return a


def aggregate(scores: Mapping[str, Sequence], reps: int = 2000,
              seed: int = 0) -> Dict[str, Aggregate]:
    """IQM, mean and std per method, with 95% stratified-bootstrap intervals (``reps``
    bootstrap samples; the same ``seed`` gives the same intervals)."""
    rly, metrics = _rliable()
    arrays = {k: as_scores(v) for k, v in scores.items()}
    if not arrays:
        raise ValueError("aggregate: no methods given")
    if int(reps) < 1:
        raise ValueError(f"reps must be >= 1, got {reps}")

    def funcs(x):
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])

    # rliable hands arch a RandomState, but parts of the bootstrap also draw from numpy's
    # global generator: seed both, and give the caller's global state back afterwards
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():  # arch deprecates RandomState; rliable passes one
            warnings.simplefilter("ignore", FutureWarning)
            point, ci = rly.get_interval_estimates(arrays, funcs, reps=int(reps),
                                                   random_state=np.random.RandomState(seed))
    finally:
        np.random.set_state(saved)
    out = {}
    for k, a in arrays.items():
        flat = a.mean(axis=1)
        std = float(np.std(flat, ddof=1)) if len(flat) > 1 else float("nan")
        out[k] = Aggregate(n=a.shape[0], iqm=float(point[k][0]),
                           iqm_ci=(float(ci[k][0, 0]), float(ci[k][1, 0])),
                           mean=float(point[k][1]), std=std,
                           mean_ci=(float(ci[k][0, 1]), float(ci[k][1, 1])))
    return out


def performance_profiles(scores: Mapping[str, Sequence], taus: Sequence[float],
                         reps: int = 2000, seed: int = 0
                         ) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
    """Per method: the fraction of runs whose score exceeds each threshold in ``taus``
    (shape ``(len(taus),)``) and its 95% bootstrap band (``(2, len(taus))``)."""
    rly, _ = _rliable()
    arrays = {k: as_scores(v) for k, v in scores.items()}
    taus = np.asarray(taus, dtype=np.float64)
    if taus.ndim != 1 or taus.size == 0:
        raise ValueError("taus must be a non-empty 1-D sequence of thresholds")
    # rliable draws the profile's bootstrap from numpy's global generator: seed it, and
    # give the caller's state back afterwards
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            prof, bands = rly.create_performance_profile(arrays, taus, reps=int(reps))
    finally:
        np.random.set_state(saved)
    return {k: (np.asarray(prof[k]), np.asarray(bands[k])) for k in arrays}


def fmt_pct(x: float) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{100 * x:.1f}%"


def fmt_aggregate(a: Optional[Aggregate]) -> Tuple[str, str]:
    """Two markdown cells: ``IQM [lo, hi]`` and ``mean +- std`` (percent)."""
    if a is None:
        return "-", "-"
    iqm = f"{fmt_pct(a.iqm)} [{fmt_pct(a.iqm_ci[0])}, {fmt_pct(a.iqm_ci[1])}]"
    ms = fmt_pct(a.mean) if a.n < 2 else f"{fmt_pct(a.mean)} +- {100 * a.std:.1f}%"
    return iqm, ms


def plot_profiles(profiles: Mapping[str, Tuple[np.ndarray, np.ndarray]], taus, out,
                  xlabel: str = "success rate threshold") -> None:
    """Performance profiles with their bands, one line per method, to ``out`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    taus = np.asarray(taus, dtype=np.float64)
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for name, (p, band) in profiles.items():
        line, = ax.plot(taus, p, label=name)
        ax.fill_between(taus, band[0], band[1], color=line.get_color(), alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of runs above")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


__all__ = ["Aggregate", "aggregate", "performance_profiles", "as_scores", "fmt_aggregate",
           "fmt_pct", "plot_profiles"]
