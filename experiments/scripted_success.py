"""Success rates of the scripted controllers (they read only the observation).

Fetch: success = info["is_success"] at the last of 50 steps; PlayGround: the robot got
within 0.5 m of the ball at some step of the 200-step episode. Seeds 0..N-1.

    python experiments/scripted_success.py --episodes 100 --out docs/results/scripted_success.md
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import bullet_envs  # noqa: F401  (registers the ids)
from bullet_envs.record import scripted_policy

IDS = ("bullet_envs/FetchReach-v1", "bullet_envs/FetchPush-v1",
       "bullet_envs/FetchPickAndPlace-v1", "bullet_envs/FetchSlide-v1",
       "bullet_envs/PlayGround-v1", "bullet_envs/PlayGroundTwoBalls-v1")


def success_rate(env_id: str, episodes: int) -> float:
    env = gym.make(env_id)
    policy = scripted_policy(env)
    wins = []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        reached, done = False, False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            reached = reached or bool(info["is_success"])
            done = terminated or truncated
        wins.append(reached if "PlayGround" in env_id else bool(info["is_success"]))
    env.close()
    return float(np.mean(wins))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    lines = [f"Scripted controllers, {args.episodes} seeded episodes each (seeds 0.."
             f"{args.episodes - 1}).", "",
             "| id | success rate | criterion |", "|---|---:|---|"]
    for env_id in IDS:
        t = time.perf_counter()
        rate = success_rate(env_id, args.episodes)
        crit = ("reached the ball within 200 steps" if "PlayGround" in env_id
                else "is_success at the last step")
        lines.append(f"| `{env_id}` | {rate * 100:.0f}% | {crit} |")
        print(lines[-1], f"({time.perf_counter() - t:.0f} s)", flush=True)
    lines += ["", "Command: `python experiments/scripted_success.py " + " ".join(argv or sys.argv[1:]) + "`"]
    if args.out:
        Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
