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
deterministic policy, success at the last step). "Steps reached" gives each run's last
evaluated step, so a run that stopped early shows. Prints a markdown table.

The tables of docs/results/ are re-made by ``misc tables`` from docs/results/tables.yaml
(kind ``methods``: the same rows as this script); this script is for run directories that
are not registered there.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def summarise_runs(pattern: str):
    """The runs matching ``pattern`` with a finite success rate (misc.paper.tables)."""
    from misc.paper.tables import metric_runs

    return metric_runs(pattern, "success_rate")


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
    from misc.paper.tables import METHODS_ALIGN, METHODS_HEADER, markdown_table, method_row

    rows = [method_row(label, summarise_runs(pattern), paper + "%" if paper else "", args.reps)
            for pattern, label, paper in zip(args.patterns, labels, papers)]
    print("\n".join(markdown_table(METHODS_HEADER, rows, METHODS_ALIGN)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
