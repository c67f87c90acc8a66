"""Keep the small part of a finished run in the repository: its config, its evaluation log
and (for MISC runs) the estimator of its latest checkpoint, laid out as a run directory
that ``--estimator-from`` accepts. Policies, optimisers and replay buffers stay behind
(megabytes to gigabytes); ``misc eval`` / ``misc video`` need the full run.

    python experiments/export_run.py runs/repro/push-misc-s0 docs/results/push_runs/push-misc-s0
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def export(src: Path, dst: Path) -> Path:
    from misc.run import checkpoint as ck

    ckpt = ck.find_checkpoint(src, "latest")
    state = ck.read_state(ckpt)
    dst.mkdir(parents=True, exist_ok=True)
    for name in (ck.CONFIG_FILE, ck.EVAL_FILE):
        shutil.copy2(src / name, dst / name)
    files = {}
    epath = ck.checkpoint_file(ckpt, state, "estimator")
    out_ckpt = dst / ck.CKPT_DIR / ckpt.name
    out_ckpt.mkdir(parents=True, exist_ok=True)
    if epath is not None:
        shutil.copy2(epath, out_ckpt / epath.name)
        files["estimator"] = epath.name
    kept = dict(state, files=files, exported_from=str(src),
                note="exported: estimator only (no policy, optimiser or replay buffer)")
    (out_ckpt / ck.STATE_FILE).write_text(json.dumps(kept, indent=1))
    return dst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir")
    ap.add_argument("out_dir")
    args = ap.parse_args(argv)
    print(export(Path(args.run_dir), Path(args.out_dir)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
