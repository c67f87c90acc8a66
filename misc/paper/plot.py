"""Learning curves of several runs and seeds: mean with a 95% confidence band.

Inputs are run directories written by :func:`misc.run.train.train` (each holds ``eval.csv``
and ``config.yaml``). Runs are grouped by a label -- by default the run's reward mode and
algorithm from its config (e.g. ``misc/ddpg``, ``task+her/ddpg``) -- and the seeds of one
group are pooled: at every evaluation step the curve is the mean over seeds and the band
is a two-sided 95% Student-t interval, ``mean +- t_{0.975, n-1} * s / sqrt(n)`` with ``s``
the sample standard deviation (ddof=1) of the ``n`` seeds (``band="range"``: lowest to
highest seed; ``"none"``). A group of one seed is drawn without a band, and the title
says which band is drawn: none when every group has one seed (:func:`band_note`). The
band of a rate (success_rate) is drawn clipped to [0, 1] (the t-interval of
:func:`mean_band` itself is not clipped). Seeds evaluated at different steps are linearly
interpolated onto the union of their steps, cut to the range every seed covers.

The figure is drawn with matplotlib's Agg backend (no display needed).
"""
from __future__ import annotations

import csv
import glob
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from misc.core.fsio import atomic_open
from misc.paper.stats import t_quantile_975

EVAL_FILE = "eval.csv"
CONFIG_FILE = "config.yaml"


@dataclass
class RunCurves:
    """One run: its directory, group label, seed and the columns of its eval.csv."""

    run_dir: Path
    label: str
    seed: Optional[int]
    columns: Dict[str, np.ndarray]  # column name -> float64 array (NaN where empty)

    def curve(self, metric: str) -> Tuple[np.ndarray, np.ndarray]:
        """``(steps, values)`` of ``metric`` with NaN rows dropped, sorted by step."""
        if metric not in self.columns:
            raise ValueError(f"{self.run_dir / EVAL_FILE} has no column {metric!r}; "
                             f"columns: {', '.join(self.columns)}")
        steps, values = self.columns["step"], self.columns[metric]
        keep = np.isfinite(steps) & np.isfinite(values)
        order = np.argsort(steps[keep], kind="stable")
        return steps[keep][order], values[keep][order]


def read_eval_csv(path) -> Dict[str, np.ndarray]:
    """Read an eval.csv into ``{column: float64 array}``; empty or non-numeric cells
    become NaN. A file without a ``step`` column is a ValueError."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no evaluation log at {path}")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValueError(f"{path} is empty")
    header = [h.strip() for h in rows[0]]
    if "step" not in header:
        raise ValueError(f"{path} has no 'step' column (header: {','.join(header)})")

    def num(cell: str) -> float:
        try:
            return float(cell)
        except ValueError:
            return math.nan

    body = [r for r in rows[1:] if r]
    table = np.full((len(body), len(header)), np.nan)
    for i, row in enumerate(body):
        for j, cell in enumerate(row[: len(header)]):
            table[i, j] = num(cell)
    return {name: table[:, j] for j, name in enumerate(header)}


def _read_config(run_dir: Path) -> dict:
    path = run_dir / CONFIG_FILE
    if not path.is_file():
        return {}
    from misc.configuration.config import read_config_file  # safe, bounded, no anchors or aliases

    try:
        return read_config_file(path)
    except ValueError as exc:
        if "must hold a mapping" in str(exc):
            return {}
        raise


def default_label(config: dict) -> str:
    """Group label of a run from its config: ``reward[+her]/algo`` (``run`` if unknown)."""
    reward = config.get("reward")
    algo = config.get("algo")
    if reward is None and algo is None:
        return "run"
    label = str(reward or "?")
    if config.get("her"):
        label += "+her"
    return f"{label}/{algo or '?'}"


def find_runs(patterns: Sequence[str]) -> List[List[Path]]:
    """Expand each pattern (a run directory, a glob of run directories, or a directory
    holding run directories) into the run directories it names (those with an eval.csv).
    Returns one list per pattern; a pattern that matches no run is a FileNotFoundError."""
    out = []
    for pattern in patterns:
        matches = sorted(glob.glob(os.path.expanduser(str(pattern)))) or [str(pattern)]
        runs: List[Path] = []
        for m in matches:
            p = Path(m)
            if p.is_file() and p.name == EVAL_FILE:
                p = p.parent
            if (p / EVAL_FILE).is_file():
                runs.append(p)
            elif p.is_dir():  # a folder of runs (one level down)
                runs.extend(sorted(q.parent for q in p.glob(f"*/{EVAL_FILE}")))
        if not runs:
            raise FileNotFoundError(f"no run directory with an {EVAL_FILE} matches {pattern!r}")
        out.append(runs)
    return out


def load_runs(patterns: Sequence[str], labels: Optional[Sequence[str]] = None) -> List[RunCurves]:
    """Load every run the patterns name. ``labels`` (one per pattern) overrides the group
    label of all runs of that pattern; otherwise :func:`default_label` of its config."""
    if labels and len(labels) != len(patterns):
        raise ValueError(f"give one --label per run pattern: {len(labels)} labels for "
                         f"{len(patterns)} patterns")
    runs, seen = [], set()
    for i, dirs in enumerate(find_runs(patterns)):
        for d in dirs:
            key = d.resolve()
            if key in seen:
                continue
            seen.add(key)
            cfg = _read_config(d)
            label = labels[i] if labels else default_label(cfg)
            seed = cfg.get("seed")
            runs.append(RunCurves(d, label, None if seed is None else int(seed),
                                  read_eval_csv(d / EVAL_FILE)))
    return runs


@dataclass
class Band:
    """Mean curve over seeds and a band round it (``BANDS``: the 95% t-interval by
    default). ``steps``, ``mean``, ``low``, ``high`` have shape (len(steps),); ``seeds``
    holds each seed's curve on those steps, shape (n, len(steps))."""

    steps: np.ndarray
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n: int
    seeds: Optional[np.ndarray] = None


#: the bands ``mean_band`` draws round the mean: what each is, for the figure's title
BANDS = {"t95": "95% t-interval", "range": "band: lowest to highest seed", "none": ""}


def mean_band(curves: Sequence[Tuple[np.ndarray, np.ndarray]], band: str = "t95") -> Band:
    """Mean and band of several ``(steps, values)`` curves (one per seed): ``band`` is
    ``"t95"`` (95% Student-t interval of the mean), ``"range"`` (lowest to highest seed)
    or ``"none"``.

    Curves are interpolated onto the union of their steps within the range covered by
    all of them. With one curve the band collapses onto the mean."""
    if band not in BANDS:
        raise ValueError(f"band must be one of {sorted(BANDS)}, got {band!r}")
    curves = [(np.asarray(s, float), np.asarray(v, float)) for s, v in curves if len(s)]
    if not curves:
        raise ValueError("no data points to plot")
    lo = max(s[0] for s, _ in curves)
    hi = min(s[-1] for s, _ in curves)
    if lo > hi:
        raise ValueError("the seeds' evaluation steps do not overlap")
    steps = np.unique(np.concatenate([s for s, _ in curves]))
    steps = steps[(steps >= lo) & (steps <= hi)]
    values = np.stack([np.interp(steps, s, v) for s, v in curves])  # (n_seeds, n_steps)
    n = values.shape[0]
    mean = values.mean(axis=0)
    if n == 1 or band == "none":
        return Band(steps, mean, mean.copy(), mean.copy(), n, values)
    if band == "range":
        return Band(steps, mean, values.min(axis=0), values.max(axis=0), n, values)
    half = t_quantile_975(n - 1) * values.std(axis=0, ddof=1) / math.sqrt(n)
    return Band(steps, mean, mean - half, mean + half, n, values)


def group_bands(runs: Sequence[RunCurves], metric: str, band: str = "t95") -> Dict[str, Band]:
    """``{label: Band}`` of ``metric``, seeds of each label pooled, labels in first-seen
    order. Runs without any value of the metric are left out."""
    groups: Dict[str, list] = {}
    for run in runs:
        steps, values = run.curve(metric)
        if len(steps):
            groups.setdefault(run.label, []).append((steps, values))
    return {label: mean_band(curves, band) for label, curves in groups.items()}


#: metrics that are fractions: their drawn band is clipped to [0, 1]
BOUNDED_METRICS = ("success_rate", "fresh_success")

METRIC_TITLES = {
    "success_rate": "success rate",
    "mean_task_reward": "mean task reward per episode",
    "mi_estimate": "MI estimate (nats)",
    "mi_reward_mean": "mean MI reward",
    "object_motion": "object path per episode (m)",
    "fresh_success": "success rate, fresh episodes",
}

#: a metric ``m`` with a column ``random_m`` (lean runs: the same figure for uniformly
#: random episodes) gets that baseline drawn as a dashed line beside its curve
BASELINE_PREFIX = "random_"


def baseline_bands(runs: Sequence[RunCurves], metric: str) -> Dict[str, Band]:
    """The ``random_<metric>`` bands of the groups whose runs have that column."""
    col = BASELINE_PREFIX + metric
    with_col = [r for r in runs if col in r.columns and np.isfinite(r.columns[col]).any()]
    return group_bands(with_col, col) if with_col else {}


def plot_runs(patterns: Sequence[str], out, metrics: Sequence[str] = ("success_rate",),
              labels: Optional[Sequence[str]] = None, title: Optional[str] = None,
              width: float = 6.4, height: float = 4.0, dpi: int = 100,
              band: str = "t95", seeds: bool = False) -> Path:
    """Plot the ``metrics`` of the runs ``patterns`` name, one panel per metric stacked
    vertically, and save a PNG of ``width x (height * len(metrics))`` inches at ``dpi``
    to ``out``. ``band``: see :func:`mean_band`; ``seeds`` also draws each seed's curve
    as a thin line. Returns the path written."""
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    if not metrics:
        raise ValueError("give at least one metric")
    if band not in BANDS:
        raise ValueError(f"band must be one of {sorted(BANDS)}, got {band!r}")
    runs = load_runs(patterns, labels)
    for metric in metrics:  # every metric must be a column of every run
        for run in runs:
            run.curve(metric)
    fig, axes = plt.subplots(len(metrics), 1, figsize=(width, height * len(metrics)),
                             dpi=dpi, squeeze=False, sharex=True)
    env_ids = sorted({str(_read_config(r.run_dir).get("env_id", "")) for r in runs} - {""})
    try:
        seed_counts: Dict[str, int] = {}   # label -> n of the groups drawn, for the title
        for ax, metric in zip(axes[:, 0], metrics):
            bands = group_bands(runs, metric, band)
            for label, b in bands.items():
                seed_counts[label] = max(b.n, seed_counts.get(label, 0))
            for i, (label, b) in enumerate(bands.items()):
                color = f"C{i % 10}"
                name = f"{label} (n={b.n})"
                ax.plot(b.steps, b.mean, color=color, label=name, lw=1.8)
                if seeds and b.n > 1:
                    for curve in b.seeds:
                        ax.plot(b.steps, curve, color=color, lw=0.7, alpha=0.6)
                if b.n > 1 and band != "none":
                    low, high = b.low, b.high
                    if metric in BOUNDED_METRICS:  # a rate's band is drawn inside [0, 1]
                        low, high = np.clip(low, 0.0, 1.0), np.clip(high, 0.0, 1.0)
                    ax.fill_between(b.steps, low, high, color=color, alpha=0.25, lw=0)
            for label, b in baseline_bands(runs, metric).items():
                ax.plot(b.steps, b.mean, color=f"C{list(bands).index(label) % 10}"
                        if label in bands else "gray", ls="--", lw=1.2,
                        label=f"{label}: random policy")
            ax.set_ylabel(METRIC_TITLES.get(metric, metric))
            if metric in BOUNDED_METRICS:
                ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
            if not bands:
                ax.text(0.5, 0.5, f"no {metric} values", ha="center", va="center",
                        transform=ax.transAxes)
            else:
                ax.legend(loc="best", fontsize="small")
        axes[-1, 0].set_xlabel("environment steps")
        head = title or (", ".join(env_ids) if env_ids else "")
        what = band_note(band, list(seed_counts.values()), seeds)
        sep = "\n" if len(head) + len(what) > 60 else "  "   # a long title takes two lines
        head = (head + sep if head else "") + f"({what})"
        axes[0, 0].set_title(head, fontsize="medium")
        fig.tight_layout()
        out = Path(out)
        with atomic_open(out) as f:
            fig.savefig(f, format="png")
    finally:
        plt.close(fig)
    return out


def band_note(band: str, counts: Sequence[int], seeds: bool = False) -> str:
    """What the figure shows, for its title: the mean over seeds and the band, as far as
    the seed ``counts`` of the groups (one per label) let it be drawn. A group of one seed has no band (and no
    mean over seeds): with only such groups the title says so instead of naming a band."""
    if counts and max(counts) == 1:
        return "one seed" + (" per group" if len(counts) > 1 else "") + ", no band"
    what = "mean over seeds" + (", thin lines: seeds" if seeds else "")
    if BANDS[band]:
        what += f", {BANDS[band]}"
        if 1 in counts:
            what += " (none for n=1)"
    return what


def metrics_arg(values: Iterable[str]) -> List[str]:
    """Flatten ``["a,b", "c"]`` into ``["a", "b", "c"]`` (for repeated or comma lists)."""
    out = []
    for v in values:
        out.extend(x.strip() for x in str(v).split(",") if x.strip())
    return out
