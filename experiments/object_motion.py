"""How far does a policy move the object? MISC pre-training against a random policy.

For each run directory given (and for a uniform random policy), roll out ``--episodes``
seeded episodes of the run's env (with the run's wrappers, e.g. zeroed goals) and report
per episode: the object's path length (sum of |delta object_pos| over steps), its net
displacement |object_pos_T - object_pos_0|, the fraction of episodes where it moved more
than 1 cm, and the mean per-step MI reward the run's own estimator gives.

    python experiments/object_motion.py runs/push-misc-s0 --episodes 50 \
        --out docs/results/misc_object_motion.md
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def rollout_stats(env, policy, episodes: int, seed: int, layout, obs_key, intrinsic=None):
    path_len, net, mi = [], [], []
    sl = layout.slice("object_pos")
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        states, done = [np.asarray(obs[obs_key] if obs_key else obs, dtype=np.float64)], False
        actions = []
        while not done:
            action = policy(obs)
            obs, _, terminated, truncated, _ = env.step(action)
            actions.append(np.asarray(action, dtype=np.float32))
            states.append(np.asarray(obs[obs_key] if obs_key else obs, dtype=np.float64))
            done = terminated or truncated
        s = np.stack(states)
        pos = s[:, sl]
        path_len.append(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum())
        net.append(np.linalg.norm(pos[-1] - pos[0]))
        if intrinsic is not None:
            r = intrinsic.reward(s[:-1].astype(np.float32), s[1:].astype(np.float32),
                                 np.stack(actions))
            mi.append(float(np.mean(r)))
    return np.array(path_len), np.array(net), (np.array(mi) if mi else None)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="run directories (misc train outputs)")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=10_000)
    ap.add_argument("--out", default=None, help="markdown file to write the table to")
    args = ap.parse_args(argv)

    from misc.run.runs import load_run

    rows = []
    first = None
    for run in args.runs:
        loaded = load_run(run)
        env = loaded.make_env()
        u = env.unwrapped
        if first is None:
            first = loaded
        pl, net, mi = rollout_stats(env, loaded.policy(), args.episodes, args.seed,
                                    u.obs_layout, u.obs_key, loaded.intrinsic)
        rows.append((f"{Path(run).name} (step {loaded.step})", pl, net, mi))
        env.close()
    # random policy on the first run's env, scored by the first run's estimator
    env = first.make_env()
    u = env.unwrapped
    env.action_space.seed(args.seed)
    pl, net, mi = rollout_stats(env, lambda o: env.action_space.sample(), args.episodes,
                                args.seed, u.obs_layout, u.obs_key, first.intrinsic)
    rows.append(("uniform random policy", pl, net, mi))
    env.close()

    lines = [
        f"Object motion per episode over {args.episodes} seeded episodes "
        f"(seeds {args.seed}..{args.seed + args.episodes - 1}), env {first.config.env_id}.",
        "",
        "| policy | path length (m), mean +- sd | net displacement (m), mean | episodes moved > 1 cm | mean MI reward per step |",
        "|---|---|---|---|---|",
    ]
    for name, pl, net, mi in rows:
        mi_s = "-" if mi is None else f"{mi.mean():.3f}"
        lines.append(f"| {name} | {pl.mean():.3f} +- {pl.std():.3f} | {net.mean():.3f} | "
                     f"{(net > 0.01).mean() * 100:.0f}% | {mi_s} |")
    lines += ["", "Command: `python experiments/object_motion.py " + " ".join(argv or sys.argv[1:]) + "`"]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
