"""Aggregate statistics over seeds, as current practice for few-seed RL recommends
(Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"): the
interquartile mean (IQM) with a stratified-bootstrap 95% confidence interval, and
performance profiles (the fraction of runs scoring above each threshold, with a band).
The bootstrap and the profiles come from the ``rliable`` library, the reference
implementation (``pip install ".[stats]"``); the mean +- std that the paper reports is
given beside them.

Scores are arrays ``(n_runs, n_tasks)`` per method: one row per seed, one column per task
(a single task is one column).

**Few seeds.** A percentile bootstrap over 2-4 values cannot leave the range of the data:
over 3 seeds its "95% interval" is at most the lowest to the highest seed, however far
apart they are, and covers the true mean far less often than 95%. So one function,
:func:`summarise`, decides what a set of per-seed values is reported as, and every table
and report of this package prints its :meth:`Summary.text`:

* one seed: the value only, named "one seed";
* 2 to 4 seeds (fewer than :data:`MIN_BOOTSTRAP_SEEDS`): each seed's value, the mean (and
  std, as the paper reports it), the two-sided 95% Student-t interval of the mean (``mean +- t_{0.975, n-1} s / sqrt(n)``,
  named "t-interval, n=3") and the range beside it (named "range");
* 5 seeds or more: the interquartile mean with its 95% stratified-bootstrap interval
  (rliable, :func:`aggregate`), and mean +- std beside it.
"""
from __future__ import annotations

import math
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


# ------------------------------------------------------------------ few seeds
#: the fewest seeds whose stratified-bootstrap interval is reported as a 95% interval
MIN_BOOTSTRAP_SEEDS = 5

ONE_SEED, T_INTERVAL, IQM_BOOTSTRAP = "one seed", "t-interval", "iqm-bootstrap"

# Two-sided 95% Student-t quantiles t_{0.975, df} for df = 1..30 (standard tables);
# used when scipy is not installed.
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
         2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
         2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def t_quantile_975(df: int) -> float:
    """The 0.975 quantile of Student's t with ``df`` degrees of freedom (df >= 1)."""
    if df < 1:
        raise ValueError(f"degrees of freedom must be >= 1, got {df}")
    try:
        from scipy.special import stdtrit   # = scipy.stats.t.ppf, without scipy.stats' import
        return float(stdtrit(df, 0.975))
    except ImportError:  # pragma: no cover - scipy is a dev dependency only
        if df <= len(_T975):
            return _T975[df - 1]
        # Cornish-Fisher expansion around the normal quantile; error < 1e-3 for df > 30.
        z = 1.959964
        return z + (z ** 3 + z) / (4 * df) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * df ** 2)


def t_interval(values: Sequence[float]) -> Tuple[float, float]:
    """The two-sided 95% Student-t interval of the mean of ``values`` (2 or more):
    ``mean +- t_{0.975, n-1} * s / sqrt(n)``, ``s`` the sample std (ddof 1)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size < 2:
        raise ValueError(f"a t-interval needs 2 or more values, got {v.size}")
    half = t_quantile_975(v.size - 1) * float(np.std(v, ddof=1)) / math.sqrt(v.size)
    m = float(v.mean())
    return m - half, m + half


@dataclass(frozen=True)
class Summary:
    """What one set of per-seed values is reported as (:func:`summarise` decides).

    ``method``: :data:`ONE_SEED`, :data:`T_INTERVAL` (2 to 4 seeds) or
    :data:`IQM_BOOTSTRAP` (5 or more); ``point``: the value shown first (the value, the
    mean, the IQM); ``interval``: the t-interval of the mean or the IQM's 95%
    stratified-bootstrap interval (None for one seed), clipped to ``bounds`` when given
    (a rate's interval lies in [0, 1]); ``values``: each seed's value, in the order given."""

    values: Tuple[float, ...]
    method: str
    point: float
    interval: Optional[Tuple[float, float]]
    mean: float
    std: float
    bounds: Optional[Tuple[float, float]] = None

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def range(self) -> Tuple[float, float]:
        return min(self.values), max(self.values)

    @property
    def label(self) -> str:
        """The interval's name: "one seed", "t-interval, n=3", "IQM, 95% stratified-bootstrap
        CI, n=5"."""
        if self.method == ONE_SEED:
            return "one seed"
        if self.method == T_INTERVAL:
            return f"t-interval, n={self.n}"
        return f"IQM, 95% stratified-bootstrap CI, n={self.n}"

    def text(self, pct: bool = False, digits: int = 1) -> str:
        """One line (a markdown cell): ``pct`` prints fractions as percent with ``digits``
        decimals, else numbers with 3 significant digits.

        * one seed: ``55.0% (one seed)``
        * 2-4 seeds: ``62.0% +- 10.1% (seeds 64.0%, 51.0%, 71.0%; t-interval, n=3:
          [36.8%, 87.2%]; range [51.0%, 71.0%])``: the mean and std (ddof 1) first
        * 5 or more: ``IQM 62.0% [51.0%, 71.0%] (IQM, 95% stratified-bootstrap CI, n=5);
          mean 60.0% +- 9.0%``"""
        def f(x: float) -> str:
            if not np.isfinite(x):
                return "-"
            return f"{100 * x:.{digits}f}%" if pct else f"{x:.3g}"

        def sd(x: float) -> str:
            return f"{100 * x:.{digits}f}%" if pct else f"{x:.3g}"

        if self.method == ONE_SEED:
            return f"{f(self.point)} (one seed)"
        lo, hi = self.interval
        if self.method == T_INTERVAL:
            seeds = ", ".join(f(v) for v in self.values)
            r0, r1 = self.range
            return (f"{f(self.mean)} +- {sd(self.std)} (seeds {seeds}; {self.label}: "
                    f"[{f(lo)}, {f(hi)}]; range [{f(r0)}, {f(r1)}])")
        return (f"IQM {f(self.point)} [{f(lo)}, {f(hi)}] ({self.label}); "
                f"mean {f(self.mean)} +- {sd(self.std)}")


def summarise(values: Sequence[float], *, bounds: Optional[Tuple[float, float]] = None,
              reps: int = 2000, seed: int = 0) -> Summary:
    """The summary of one method's per-seed values (one task): the rule of the module
    docstring. ``bounds``: clip the interval to them (``(0, 1)`` for a rate). ``reps`` and
    ``seed``: the stratified bootstrap of 5 or more seeds (:func:`aggregate`)."""
    v = as_scores(values)
    if v.shape[1] != 1:
        raise ValueError(f"summarise takes one value per seed, got shape {v.shape}")
    flat = tuple(float(x) for x in v[:, 0])
    n = len(flat)
    mean = float(np.mean(flat))
    std = float(np.std(flat, ddof=1)) if n > 1 else float("nan")

    def clip(iv: Tuple[float, float]) -> Tuple[float, float]:
        if bounds is None:
            return iv
        return max(iv[0], bounds[0]), min(iv[1], bounds[1])

    if n == 1:
        return Summary(flat, ONE_SEED, flat[0], None, mean, std, bounds)
    if n < MIN_BOOTSTRAP_SEEDS:
        return Summary(flat, T_INTERVAL, mean, clip(t_interval(flat)), mean, std, bounds)
    a = aggregate({"x": flat}, reps=reps, seed=seed)["x"]
    return Summary(flat, IQM_BOOTSTRAP, a.iqm, clip(a.iqm_ci), mean, std, bounds)


def summary_legend(pct: bool = False) -> str:
    """One sentence for a report: how its :meth:`Summary.text` cells read."""
    clip = " (clipped to 0-100%)" if pct else ""
    return (f"One seed: its value. 2-{MIN_BOOTSTRAP_SEEDS - 1} seeds: the mean +- std "
            f"(ddof 1), each seed's value, the 95% Student-t interval of the mean (\"t-interval, n=N\"){clip} and "
            f"the range (a bootstrap over so few seeds cannot leave their range and is not "
            f"reported as a 95% interval). {MIN_BOOTSTRAP_SEEDS} seeds or more: the "
            f"interquartile mean with its 95% stratified-bootstrap interval (rliable), "
            f"and mean +- std (ddof 1).")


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
                  xlabel: str = "success rate threshold", bands: bool = True) -> None:
    """Performance profiles, one line per method, with their bootstrap bands (``bands``;
    leave them out when a method has fewer than :data:`MIN_BOOTSTRAP_SEEDS` runs), to
    ``out`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    taus = np.asarray(taus, dtype=np.float64)
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for name, (p, band) in profiles.items():
        line, = ax.plot(taus, p, label=name)
        if bands:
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
           "fmt_pct", "plot_profiles", "Summary", "summarise", "summary_legend", "t_interval",
           "t_quantile_975", "MIN_BOOTSTRAP_SEEDS"]
