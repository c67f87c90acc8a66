"""Kept for old commands: ``misc export RUN_DIR OUT_DIR`` does this now
(:func:`misc.run.export.export_run`: config, eval log, and one checkpoint with the policy,
the observation normaliser and the estimator, no replay buffer or optimiser states;
``misc eval`` / ``misc video`` / ``--estimator-from`` read it).

    python experiments/export_run.py runs/repro/push-misc-s0 docs/results/push_runs/push-misc-s0
    # is
    misc export runs/repro/push-misc-s0 docs/results/push_runs/push-misc-s0
"""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def export(src: Path, dst: Path, **kw) -> Path:
    """:func:`misc.run.export.export_run`; returns the export's directory."""
    from misc.run.export import export_run

    return export_run(src, dst, **kw).out_dir


def main(argv=None) -> int:
    from misc.commands.cli import main as cli

    return cli(["export", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())
