"""Why the MISC reward is weak on PlayGround: the measurements behind the navigation runs.

A full-budget MISC navigation run earned an MI reward of about 0.01 per step, against
about 0.5 on FetchPush after MISC pre-training. This script takes the signal apart on data
it collects itself, so that any PlayGround setting changed for MISC follows from a
measurement rather than from a task result:

1. **Motion.** For a random policy, the scripted ball-chaser and a policy that stands
   still (``--episodes`` each): how far the robot and the ball move per step, on how many
   steps the ball moves at all (> 1 mm), on how many both move together, and how many
   steps the robot spends within reach of the ball (the task reward). The random policy
   runs once more with the env's success stop switched off (the robot's velocities are
   zeroed on every step within 0.5 m of the ball, before its bumper reaches the ball at
   about 0.35 m): a diagnosis of what keeps a random explorer from moving the ball, not
   a setting of the env.
2. **Estimator training budget.** A MISC estimator with the paper's settings (MINE,
   128 hidden units, Adam 1e-3, alpha 5000, clip [0, 1], objective ``robot_pos:ball_pos``)
   is trained on a fixed mix of those episodes (``--chaser-share`` of them the chaser's,
   the rest random: 0.5 by default; a small share stands for an early policy that
   seldom meets the ball) for each of
   ``--updates`` steps in mini-batches of ``--batch`` episodes, and after each budget the
   reward per step is measured on held-out episodes of every policy: its mean, the
   fraction of steps with a positive reward, the fraction at the clip's top (1), and the
   mean over the steps on which the ball moves. The number of estimator steps a PPO run
   gives the estimator is printed beside it (``misc.sb3.onpolicy``: ``mi_epochs`` passes
   over each rollout's completed episodes in batches of ``mi_batch_episodes``).
3. **Fetch for scale** (``--fetch-estimator``, a FetchPush MISC run's ``estimator.pt``):
   the same reward statistics on FetchPush for a random policy and the scripted pusher.

    OMP_NUM_THREADS=1 python experiments/playground_mi_signal.py
    OMP_NUM_THREADS=1 python experiments/playground_mi_signal.py --updates 500 5000 \\
        --fetch-estimator docs/results/push_runs/2026-12-18/push-misc-s0/checkpoints/step_0004000000/estimator.pt

Prints markdown tables and the command; writes nothing unless ``--out`` is given.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

from bullet_envs.playground import PlayGroundEnv
from bullet_envs.playground.scripted import ScriptedReacher
from misc.estimators.objective import Objective
from misc.rewards.misc_reward import MISCReward

MOVE_EPS = 1e-3  # metres per step that count as "moved"
POLICIES = ("random", "chaser", "still")


@contextlib.contextmanager
def no_success_stop():
    """Diagnosis only: the env's rule that zeroes the robot's velocities on every step
    within reach of the ball (``on_success="continue"``, as the original) switched off."""
    from bullet_envs.playground import robot as robot_module

    saved = robot_module.Pioneer.stop
    robot_module.Pioneer.stop = lambda self: None
    try:
        yield
    finally:
        robot_module.Pioneer.stop = saved


def collect(policy: str, episodes: int, seed0: int, control: str = "velocity"):
    """Episodes of ``policy``: states (E, T+1, D), actions (E, T, 2), dist (E, T)."""
    env = PlayGroundEnv(control=control)
    lay = env.obs_layout
    chaser = ScriptedReacher(lay)
    rng = np.random.default_rng(seed0)
    S, A, Dist = [], [], []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed0 + ep)
        states, acts, dists = [obs], [], []
        for _ in range(200):
            if policy == "random":
                a = rng.uniform(-1, 1, 2).astype(np.float32)
            elif policy == "chaser":
                a = chaser(obs)
            else:
                a = np.zeros(2, np.float32)
            obs, _, terminated, truncated, info = env.step(a)
            states.append(obs)
            acts.append(a)
            dists.append(info.get("distance", np.nan))
            if terminated:
                break
        if len(acts) == 200:  # the open arena can end an episode early; keep whole ones
            S.append(np.array(states))
            A.append(np.array(acts))
            Dist.append(np.array(dists, dtype=np.float64))
    env.close()
    return np.array(S), np.array(A), np.array(Dist), lay


def motion_stats(S, Dist, lay):
    robot = S[:, :, lay.slice("robot_pos")][:, :, :2]
    ball = S[:, :, lay.slice("ball_pos")][:, :, :2]
    dr = np.linalg.norm(np.diff(robot, axis=1), axis=-1)
    db = np.linalg.norm(np.diff(ball, axis=1), axis=-1)
    near = np.linalg.norm(robot[:, 1:] - ball[:, 1:], axis=-1) < 0.5
    stats = {
        "robot step (cm), median": 100 * np.median(dr),
        "ball step (cm), median": 100 * np.median(db),
        "ball moves (% of steps)": 100 * np.mean(db > MOVE_EPS),
        "both move (% of steps)": 100 * np.mean((db > MOVE_EPS) & (dr > MOVE_EPS)),
        "steps within 0.5 m, per episode": near.sum(axis=1).mean(),
        "ball path per episode (m)": db.sum(axis=1).mean(),
        "robot path per episode (m)": dr.sum(axis=1).mean(),
        "episodes that move the ball (%)": 100 * np.mean((db > MOVE_EPS).any(axis=1)),
    }
    return {k: float(v) for k, v in stats.items()}, db


def reward_stats(est, S, A, db, clip_high: float):
    E, T1, D = S.shape
    r = est.reward(S[:, :-1].reshape(-1, D), S[:, 1:].reshape(-1, D),
                   A.reshape(-1, A.shape[-1])).reshape(E, T1 - 1)
    moving = db > MOVE_EPS
    return {
        "reward per step": float(r.mean()),
        "> 0 (%)": 100 * float(np.mean(r > 1e-9)),
        "at clip top (%)": 100 * float(np.mean(r >= clip_high - 1e-6)),
        "mean where ball moves": float(r[moving].mean()) if moving.any() else float("nan"),
        "mean where ball still": float(r[~moving].mean()) if (~moving).any() else float("nan"),
    }


def table(rows, cols, first="policy"):
    out = [f"| {first} | " + " | ".join(cols) + " |",
           "|---|" + "---:|" * len(cols)]
    for name, vals in rows:
        out.append(f"| {name} | " + " | ".join(
            f"{vals[c]:.3g}" if isinstance(vals[c], float) else str(vals[c]) for c in cols)
            + " |")
    return out


def ppo_estimator_steps(n_envs=3, n_steps=1024, iterations=500, horizon=200,
                        mi_epochs=1, mi_batch_episodes=64):
    """Estimator steps of a PPO run: per iteration, the episodes completed in its rollout
    (n_envs * n_steps / horizon) in batches of mi_batch_episodes, mi_epochs times."""
    eps = n_envs * n_steps / horizon
    return iterations * mi_epochs * int(np.ceil(eps / mi_batch_episodes)), eps


def fetch_section(path: Path, episodes: int):
    import gymnasium as gym

    import bullet_envs  # noqa: F401
    from bullet_envs.fetch.scripted import push_policy

    env = gym.make("bullet_envs/FetchPush-v1")
    lay = env.unwrapped.obs_layout
    est = MISCReward.load(path, lay, 4)
    est.freeze()
    rows = []
    rng = np.random.default_rng(0)
    for name in ("random", "scripted push"):
        S, A = [], []
        for ep in range(episodes):
            obs, _ = env.reset(seed=10_000 + ep)
            states, acts = [obs["observation"]], []
            for _ in range(50):
                a = (rng.uniform(-1, 1, 4) if name == "random" else push_policy(obs))
                a = np.asarray(a, np.float32)
                obs, *_ = env.step(a)
                states.append(obs["observation"])
                acts.append(a)
            S.append(states)
            A.append(acts)
        S, A = np.array(S), np.array(A)
        obj = S[:, :, lay.slice("object_pos")]
        db = np.linalg.norm(np.diff(obj, axis=1), axis=-1)
        stats = reward_stats(est, S, A, db, est.clip[1] if est.clip else np.inf)
        stats["object moves (% of steps)"] = 100 * float(np.mean(db > MOVE_EPS))
        rows.append((name, stats))
    env.close()
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=40, help="episodes per policy and split")
    p.add_argument("--updates", type=int, nargs="+", default=[100, 500, 2000, 10000],
                   help="estimator training budgets (cumulative steps) to measure at")
    p.add_argument("--chaser-share", type=float, default=0.5,
                   help="share of the chaser's episodes in the estimator's training set")
    p.add_argument("--batch", type=int, default=64, help="episodes per estimator step")
    p.add_argument("--control", default="velocity", choices=("velocity", "torque"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fetch-estimator", type=Path, help="a FetchPush MISC estimator.pt")
    p.add_argument("--out", type=Path, help="also write the report here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.perf_counter()

    lines = [f"Command: `OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '')} python "
             f"experiments/playground_mi_signal.py "
             f"{shlex.join(argv if argv is not None else sys.argv[1:])}`", ""]
    train, test = {}, {}
    for i, pol in enumerate(POLICIES):
        train[pol] = collect(pol, args.episodes, 1000 * (i + 1), args.control)
        test[pol] = collect(pol, args.episodes, 100_000 + 1000 * (i + 1), args.control)
    lay = train["random"][3]

    lines += [f"## Motion ({args.episodes} held-out episodes per policy, control "
              f"`{args.control}`)", ""]
    rows, dbs = [], {}
    for pol in POLICIES:
        stats, dbs[pol] = motion_stats(test[pol][0], test[pol][2], lay)
        rows.append((pol, stats))
    with no_success_stop():  # what the success stop does to a random explorer
        S, _, D, _ = collect("random", args.episodes, 100_000 + 1000, args.control)
    rows.append(("random, success stop off (diagnosis)", motion_stats(S, D, lay)[0]))
    lines += table(rows, list(rows[0][1]))

    steps, eps = ppo_estimator_steps()
    share = min(max(args.chaser_share, 0.0), 1.0)
    if share <= 0.5:  # every random episode, and as many chasers as the share asks
        n_rand = args.episodes
        n_chase = int(round(share / (1 - share) * n_rand))
    else:
        n_chase = args.episodes
        n_rand = int(round((1 - share) / share * n_chase))
    data = np.concatenate([train["random"][0][:n_rand], train["chaser"][0][:n_chase]])
    acts = np.concatenate([train["random"][1][:n_rand], train["chaser"][1][:n_chase]])
    lines += ["", "## Estimator training budget", "",
              f"A PPO run at the paper's settings (3 envs x 1,024 steps, 500 iterations) "
              f"completes {eps:.2f} episodes per iteration; with `mi_epochs=1` and "
              f"`mi_batch_episodes=64` its estimator takes {steps} steps in the whole run "
              f"(the policy takes 20 per iteration, {20 * 500:,}).", "",
              f"Estimator trained on {len(data)} episodes ({n_chase} of them the chaser's, "
              f"the rest random), {args.batch} episodes per step; rewards on held-out "
              f"episodes:", ""]
    obj = Objective.parse("robot_pos:ball_pos", lay)
    est = MISCReward(obj, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    done = 0
    cols = ["reward per step", "> 0 (%)", "at clip top (%)", "mean where ball moves",
            "mean where ball still"]
    rows = []
    for budget in sorted(args.updates):
        bound = []
        while done < budget:
            idx = rng.choice(len(data), size=min(args.batch, len(data)), replace=False)
            stats = est.update(data[idx], acts[idx]) or {}
            bound.append(stats.get("mi_estimate", np.nan))
            done += 1
        for pol in POLICIES:
            S, A = test[pol][0], test[pol][1]
            r = reward_stats(est, S, A, dbs[pol], est.clip[1])
            rows.append((f"{budget} steps, {pol}", r))
        rows.append((f"{budget} steps, DV bound on training batches (last 50)",
                     {c: "" for c in cols} | {"reward per step": float(np.nanmean(bound[-50:]))
                                               if bound else float("nan")}))
    lines += table(rows, cols, first="estimator steps, policy")

    if args.fetch_estimator:
        lines += ["", f"## FetchPush for scale ({args.fetch_estimator}, "
                      f"{args.episodes} episodes of 50 steps)", ""]
        rows = fetch_section(args.fetch_estimator, args.episodes)
        lines += table(rows, cols + ["object moves (% of steps)"])
    lines += ["", f"Wall time: {time.perf_counter() - t0:.0f} s"]
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
