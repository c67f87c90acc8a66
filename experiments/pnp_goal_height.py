"""PickAndPlace success split by where the goal is: on the table or in the air.

Fetch-v4's FetchPickAndPlace puts half of its goals on the table and half up to 45 cm
above it. A policy that only pushes the cube can reach at most the table goals, so its
success stays near 50%. For each run directory, this rolls out its deterministic policy
on ``--episodes`` seeded episodes and reports success on each kind of goal and how often
the cube left the table (its centre more than ``LIFT`` above its resting height at some
step).

    python experiments/pnp_goal_height.py runs/repro/pnp-miscr-s0 --episodes 200
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

AIR = 0.01    # a goal more than this above the cube's resting height is "in the air" (m)
LIFT = 0.02   # the cube counts as lifted once its centre is this much above rest (m)


def rollout(env, policy, episodes: int, seed: int):
    """Per episode: (goal height above rest, success at the last step, highest lift)."""
    u = env.unwrapped
    rest = u.task.height_offset
    rows = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        goal_h = float(obs["desired_goal"][2]) - rest
        top, done, info = 0.0, False, {}
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            top = max(top, float(obs["achieved_goal"][2]) - rest)
            done = terminated or truncated
        rows.append((goal_h, float(info.get("is_success", 0.0)), top))
    return np.array(rows)


def _cell(rows, mask) -> str:
    """"n, success" of the episodes in ``mask``."""
    return f"{mask.sum()}, {rows[mask, 1].mean() * 100:.0f}%" if mask.any() else "0, -"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="run directories (misc train outputs)")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=10_000)
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be >= 1")

    from misc.run.runs import load_run

    lines = [f"{args.episodes} seeded episodes each (seeds {args.seed}.."
             f"{args.seed + args.episodes - 1}), deterministic policy, success at the last step.",
             "",
             "| run | step | success | goals on the table: n, success | goals in the air: n, "
             "success | episodes the cube was lifted > 2 cm |",
             "|---|---:|---:|---:|---:|---:|"]
    for run in args.runs:
        loaded = load_run(run)
        if "PickAndPlace" not in loaded.config.env_id:
            ap.error(f"{run}: env {loaded.config.env_id} is not a PickAndPlace env")
        env = loaded.make_env()
        r = rollout(env, loaded.policy(), args.episodes, args.seed)
        env.close()
        air = r[:, 0] > AIR
        table = ~air
        lines.append(f"| {Path(run).name} | {loaded.step:,} | {r[:, 1].mean() * 100:.0f}% | "
                     f"{_cell(r, table)} | {_cell(r, air)} | {(r[:, 2] > LIFT).mean() * 100:.0f}% |")
    lines += ["", "Command: `python experiments/pnp_goal_height.py "
              + " ".join(sys.argv[1:] if argv is None else argv) + "`"]
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
