"""Summarise reproduction runs: per method, the best and the final evaluated success rate,
as mean +- std over seeds, beside the paper's figures.

    python experiments/reproduction_table.py "runs/repro/push-task-s*" "runs/repro/push-misc-s*" \
        "runs/repro/push-miscr-s*" --label "DDPG, task reward" --label "MISC pre-training" \
        --label "Task-r + MISC" --paper 11.65 --paper "" --paper 94.9

Each pattern is one method; its seeds are the run directories it matches. Each cell is
:func:`misc.paper.stats.summarise` of the per-seed values: one seed, its value; 2-4 seeds,
the mean +- std, each seed's value, the 95% Student-t interval of the mean and the range;
5 or more, the interquartile mean with its 95% stratified-bootstrap interval (rliable) and
mean +- std. "Best" is the
best evaluation of a run (the paper reports the best mean success over training), "final"
its last evaluation; both are averaged over the run's evaluation episodes (the
deterministic policy, success at the last step). A run that has not reached the longest
run's last step is marked partial with the step it reached. Prints a markdown table.
"""
from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def summarise_runs(pattern: str):
    from misc.paper.plot import read_eval_csv

    runs = []
    for d in sorted(glob.glob(pattern)):
        p = Path(d) / "eval.csv"
        if not p.is_file():
            continue
        cols = read_eval_csv(p)
        ok = np.isfinite(cols["success_rate"])
        if not ok.any():
            continue
        steps, succ = cols["step"][ok], cols["success_rate"][ok]
        runs.append({"dir": d, "steps": steps, "succ": succ, "best": float(succ.max()),
                     "final": float(succ[-1]), "last_step": int(steps[-1]),
                     "best_step": int(steps[int(np.argmax(succ))])})
    return runs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("patterns", nargs="+")
    ap.add_argument("--label", action="append", default=None)
    ap.add_argument("--paper", action="append", default=None, help="the paper's figure (%%) per method")
    ap.add_argument("--reps", type=int, default=2000,
                    help="bootstrap samples of the IQM intervals of 5 or more seeds "
                         "(misc.paper.stats, rliable)")
    args = ap.parse_args(argv)
    labels = args.label or args.patterns
    papers = args.paper or [""] * len(args.patterns)
    if len(labels) != len(args.patterns) or len(papers) != len(args.patterns):
        ap.error("give one --label and one --paper per pattern (or none)")
    from misc.paper.stats import summarise

    print("| method | seeds | steps reached | best success | final success | paper |")
    print("|---|---:|---|---:|---:|---:|")
    for pattern, label, paper in zip(args.patterns, labels, papers):
        runs = summarise_runs(pattern)
        if not runs:
            print(f"| {label} | 0 | - | - | - | {paper + '%' if paper else '-'} |")
            continue
        reached = ", ".join(f"{r['last_step'] / 1e6:.2f} M" for r in runs)
        cells = [summarise([r[k] for r in runs], bounds=(0.0, 1.0), reps=args.reps
                           ).text(pct=True) for k in ("best", "final")]
        print(f"| {label} | {len(runs)} | {reached} | {cells[0]} | {cells[1]} | "
              f"{paper + '%' if paper else '-'} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
