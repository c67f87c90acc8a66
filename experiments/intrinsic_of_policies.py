"""What a navigation run's own intrinsic reward pays for: its final estimator (MISC,
empowerment or ICM, whichever the run trained with) scores episodes of fixed reference
policies and of the run's own final policy on the same seeded PlayGround episodes.

For each policy: the mean intrinsic reward per step, split into the steps on which the
robot is within reach of the red ball (the task reward's 0.5 m) and the others; the mean
task reward per episode; and how far the robot and the ball travel. If a reference policy
that never reaches the ball earns more intrinsic reward than the chaser, the method's
reward steers PPO away from the ball, whatever PPO does with it.

    OMP_NUM_THREADS=1 python experiments/intrinsic_of_policies.py \\
        docs/results/navigation_runs/2026-12-22/nav-empowerment-s0 --episodes 20

Reference policies: standing still, uniform random actions, driving straight at 0.8,
turning in place, and the scripted ball-chaser (``bullet_envs.playground.scripted``).
Episodes are seeded ``--seed + i``, the same seeds for every policy. Prints a markdown
table and the command; writes nothing.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import bullet_envs  # noqa: E402,F401  (registers the ids)
from bullet_envs.playground.scripted import ScriptedReacher  # noqa: E402

REACH = 0.5  # m: the task reward's radius (PlayGround's success distance)


def reference_policies(env, rng):
    chaser = ScriptedReacher.for_env(env)
    return {
        "standing still": lambda o: np.zeros(2, np.float32),
        "uniform random": lambda o: rng.uniform(-1, 1, 2).astype(np.float32),
        "straight [0.8, 0.8]": lambda o: np.full(2, 0.8, np.float32),
        "turn in place [-0.5, 0.5]": lambda o: np.array([-0.5, 0.5], np.float32),
        "scripted chaser": chaser,
    }


def rollout(env, act, seed, steps):
    """One seeded episode of ``act(obs) -> action`` (the run's own wrappers, if ``env`` is
    the run's env); states (T+1, d), actions (T, a), task reward per step (T,)."""
    obs, _ = env.reset(seed=int(seed))
    S, A, R = [obs], [], []
    for _ in range(steps):
        a = np.asarray(act(obs), np.float32)
        obs, r, terminated, truncated, _ = env.step(a)
        S.append(obs)
        A.append(a)
        R.append(float(r))
        if terminated or truncated:
            break
    return np.asarray(S, np.float32), np.asarray(A, np.float32), np.asarray(R)


def score(est, lay, S, A):
    r = np.asarray(est.reward(S[:-1], S[1:], A), np.float64)
    robot = S[1:, lay.slice("robot_pos")][:, :2]
    ball = S[1:, lay.slice("ball_pos")][:, :2]
    near = np.linalg.norm(robot - ball, axis=1) < REACH
    robot_path = np.linalg.norm(np.diff(S[:, lay.slice("robot_pos")][:, :2], axis=0), axis=1).sum()
    ball_path = np.linalg.norm(np.diff(S[:, lay.slice("ball_pos")][:, :2], axis=0), axis=1).sum()
    return r, near, robot_path, ball_path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run_dir", help="a PlayGround run with an intrinsic reward (its latest checkpoint)")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=1_000_000, help="seed of the first episode")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be at least 1")
    from misc.run.runs import load_run

    run = load_run(args.run_dir)
    est = run.intrinsic
    if est is None:
        p.error(f"{args.run_dir} has no intrinsic reward to score with")
    env = run.make_env()
    base = env.unwrapped
    lay = base.obs_layout
    steps = int(getattr(base, "max_episode_steps", None) or 200)
    rng = np.random.default_rng(0)
    rows = list(reference_policies(base, rng).items()) + [("the run's final policy", run.predict)]
    print(f"$ python experiments/intrinsic_of_policies.py {shlex.join(sys.argv[1:] if argv is None else argv)}")
    print(f"estimator of {args.run_dir} ({type(est).__name__}, {run.checkpoint.name}); "
          f"{args.episodes} episodes per policy, seeds {args.seed}..{args.seed + args.episodes - 1}")
    print()
    print("| policy | intrinsic reward per step | within 0.5 m of the ball | elsewhere | "
          "steps within reach per episode (task reward) | robot path (m) | ball path (m) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, act in rows:
        rs, nears, task, rp, bp = [], [], [], [], []
        for i in range(args.episodes):
            # the run's policy sees the run's (normalised) observations through ``run.predict``;
            # the reference policies read the raw state, which every wrapper here passes on
            S, A, R = rollout(env, act, args.seed + i, steps)
            r, near, robot_path, ball_path = score(est, lay, S, A)
            rs.append(r)
            nears.append(near)
            task.append(R.sum())
            rp.append(robot_path)
            bp.append(ball_path)
        r, near = np.concatenate(rs), np.concatenate(nears)
        at = f"{r[near].mean():.4f}" if near.any() else "-"
        away = f"{r[~near].mean():.4f}" if (~near).any() else "-"
        se = np.std([x.mean() for x in rs], ddof=1) / np.sqrt(len(rs)) if len(rs) > 1 else 0.0
        print(f"| {name} | {r.mean():.4f} +- {se:.4f} | {at} | {away} | {np.mean(task):.1f} | "
              f"{np.mean(rp):.1f} | {np.mean(bp):.2f} |")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
