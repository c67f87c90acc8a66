"""Reference levels of PlayGround's navigation metric: the mean task reward per episode
(the steps on which the robot is within 0.5 m of the red ball, over a 200-step episode)
of a uniform random policy, of a policy that stands still and of the scripted
ball-chaser, on the evaluation episodes of a training run and on more of them.

``misc train`` evaluates a run of seed S on episodes seeded ``1_000_000 + 1000 S + i``;
``--seed-base`` and ``--episodes`` choose them here (default: those of seed 0, 10 episodes,
as the navigation runs' evaluations, then 200 for a tighter figure).

    OMP_NUM_THREADS=1 python experiments/playground_baselines.py
    OMP_NUM_THREADS=1 python experiments/playground_baselines.py --env bullet_envs/PlayGroundTwoBalls-v1
"""
from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np

import bullet_envs  # noqa: F401  (registers the ids)
from bullet_envs.playground.scripted import ScriptedReacher

EVAL_SEED_BASE = 1_000_000  # misc.sb3.trainer's evaluation seeds


def mean_task_reward(env, policy: str, seeds, rng) -> np.ndarray:
    chaser = ScriptedReacher.for_env(env)
    out = []
    for s in seeds:
        obs, _ = env.reset(seed=int(s))
        total, done = 0.0, False
        while not done:
            if policy == "random":
                a = rng.uniform(-1, 1, 2).astype(np.float32)
            elif policy == "still":
                a = np.zeros(2, np.float32)
            else:
                a = chaser(obs)
            obs, r, terminated, truncated, _ = env.step(a)
            total += r
            done = terminated or truncated
        out.append(total)
    return np.array(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="bullet_envs/PlayGround-v1")
    p.add_argument("--run-seed", type=int, default=0, help="the training run's seed S")
    p.add_argument("--episodes", type=int, nargs="+", default=[10, 200])
    args = p.parse_args(argv)
    env = gym.make(args.env)
    base = EVAL_SEED_BASE + 1000 * args.run_seed
    print(f"{args.env}, evaluation episodes of run seed {args.run_seed} (seeds {base} + i)")
    print("| policy | " + " | ".join(f"{n} episodes" for n in args.episodes) + " |")
    print("|---|" + "---:|" * len(args.episodes))
    for policy in ("random", "still", "chaser"):
        cells = []
        for n in args.episodes:
            r = mean_task_reward(env, policy, range(base, base + n), np.random.default_rng(0))
            se = r.std(ddof=1) / math.sqrt(n) if n > 1 else float("nan")
            cells.append(f"{r.mean():.1f} +- {se:.1f}")
        print(f"| {policy} | " + " | ".join(cells) + " |")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
