"""The short MISC demo that ``misc train`` runs when given no arguments.

It trains MISC (intrinsic MI reward only, goals hidden from the policy) with DDPG on
``bullet_envs/FetchPush-v1`` under the ``demo`` preset of :mod:`misc.configuration.config` (its budget
is set there) and then writes into the run directory

* ``plot.png``: the mean MI reward per step and the object's path length per episode over
  training, each beside the same figure for uniformly random episodes (from eval.csv);
* ``video.mp4``: rollouts of the trained deterministic policy with the per-step MI reward
  drawn in a strip under each frame.

A demo run directory that already holds a finished run is resumed, i.e. only the plot and
the video are made again.

The budget is the paper's DDPG schedule for 240k steps (see the ``demo`` preset): by then
the policy pushes the cube in most episodes (docs/results/demo.md has the measured figures
and wall time).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Dict, Optional

DEMO_ENV = "bullet_envs/FetchPush-v1"
DEMO_RUN_DIR = Path("runs") / "demo-fetchpush-misc"
#: what the demo's plot shows: the MI reward and the object's path per episode, each beside
#: the same figure for uniformly random episodes (dashed)
REPORT_METRICS = ("mi_reward_mean", "object_motion")


def demo_config(run_dir=None):
    """The resolved TrainConfig of the demo: MISC on FetchPush under preset ``demo``."""
    return demo_plan(run_dir).config


def demo_plan(run_dir=None):
    """The run plan of the demo (:func:`misc.configuration.plan.make_plan`)."""
    from misc.configuration.config import TrainConfig
    from misc.configuration.plan import make_plan

    cfg = TrainConfig.from_dict({"env_id": DEMO_ENV, "reward": "misc", "preset": "demo",
                                 "run_dir": str(run_dir or DEMO_RUN_DIR)})
    return make_plan(cfg)


def report_metrics(run_dir):
    """REPORT_METRICS when the run logged them (lean engine), else success rate and MI
    estimate."""
    import numpy as np

    from misc.paper.plot import read_eval_csv

    cols = read_eval_csv(Path(run_dir) / "eval.csv")
    if all(m in cols and np.isfinite(cols[m]).any() for m in REPORT_METRICS):
        return REPORT_METRICS
    return ("success_rate", "mi_estimate")


def write_report(run_dir, video_episodes: int = 2, progress: bool = True,
           echo: bool = True) -> Dict[str, Path]:
    """Write ``plot.png`` (:func:`report_metrics` over training) and ``video.mp4``
    (policy rollouts with the MI strip) into ``run_dir``; print and return their paths."""
    from misc.paper.plot import plot_runs
    from misc.commands.video import video_from_run

    run_dir = Path(run_dir)
    plot = plot_runs([str(run_dir)], run_dir / "plot.png", metrics=report_metrics(run_dir))
    if echo:
        print(f"plot:  {plot}")
    res = video_from_run(run_dir, out=run_dir / "video.mp4", episodes=video_episodes,
                         mi_strip=True, progress=progress)
    if echo:
        print(f"video: {res.path}  (success in {sum(res.successes)}/{len(res.successes)} "
              "filmed episodes)")
    return {"plot": plot, "video": res.path}


def run_demo(run_dir=None, progress: bool = True, report: bool = True,
             restart: bool = False) -> Dict[str, Path]:
    """Train the demo, then (``report``) write its plot and video. Returns the paths."""
    from misc.run.train import train

    plan = demo_plan(run_dir)
    cfg = plan.config
    start = time.perf_counter()
    print(f"MISC demo: {cfg.algo} on {cfg.env_id}, intrinsic MI reward only, "
          f"{cfg.total_steps} steps -> {cfg.run_dir}")
    out_dir = Path(train(plan, progress=progress, restart=restart))
    print(f"run directory: {out_dir}")
    paths = write_report(out_dir, progress=progress) if report else {}
    paths["run_dir"] = out_dir
    print(f"demo finished in {time.perf_counter() - start:.0f} s")
    return paths


def main(argv: Optional[list] = None) -> int:  # pragma: no cover - convenience
    run_demo()
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
