"""Render scripted (or random) rollouts of any bullet_envs id to an MP4, headless.

    python -m bullet_envs.record bullet_envs/FetchPickAndPlace-v1 --out pick.mp4
    python -m bullet_envs.record bullet_envs/PlayGround-v1 --episodes 2 --out playground.mp4

The scripted controllers read only the observation: Fetch's reach / push / pick-and-place /
slide policies (bullet_envs.fetch.scripted) and PlayGround's turn-and-drive reacher
(bullet_envs.playground.scripted). ``--policy random`` samples the action space.
"""
from __future__ import annotations

import argparse
import sys

import gymnasium as gym

import bullet_envs
from bullet_envs.video import record_rollout


def scripted_policy(env):
    """The scripted controller for ``env`` (a gymnasium env made from a bullet_envs id)."""
    env_id = env.spec.id if env.spec is not None else ""
    name = env_id.split("/")[-1]
    if name.startswith("Fetch"):
        from bullet_envs.fetch.scripted import POLICIES

        for task, policy in POLICIES.items():
            if name.startswith(f"Fetch{task}"):
                return policy
    if name.startswith("PlayGround") and "Image" not in name:
        from bullet_envs.playground.scripted import ScriptedReacher

        return ScriptedReacher.for_env(env)
    raise ValueError(f"no scripted controller for {env_id!r}; use --policy random")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bullet_envs.record",
                                 description="Render rollouts of a bullet_envs id to MP4.")
    ap.add_argument("env_id", help=f"one of: {', '.join(bullet_envs.ALL_IDS)} (or a "
                                   "deprecated -v0 id)")
    ap.add_argument("--out", default=None, help="output MP4 (default: <EnvName>.mp4)")
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policy", choices=("scripted", "random"), default="scripted")
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=480)
    args = ap.parse_args(argv)
    if args.env_id not in bullet_envs.ALL_IDS + bullet_envs.DEPRECATED_IDS:
        print(f"error: unknown env id {args.env_id!r}; valid ids: {', '.join(bullet_envs.ALL_IDS)}",
              file=sys.stderr)
        return 2
    if args.episodes < 1:
        print("error: --episodes must be >= 1", file=sys.stderr)
        return 2
    env = gym.make(args.env_id, render_mode="rgb_array", width=args.width, height=args.height)
    try:
        if args.policy == "scripted":
            try:
                policy = scripted_policy(env)
            except ValueError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 2
        else:
            env.action_space.seed(args.seed)
            policy = lambda obs: env.action_space.sample()  # noqa: E731
        out = args.out or args.env_id.split("/")[-1] + ".mp4"
        record_rollout(env, policy, out, episodes=args.episodes, seed=args.seed)
    finally:
        env.close()
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
