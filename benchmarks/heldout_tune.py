"""Tune the held-out controllers of ``benchmarks/heldout_controllers.py`` on MuJoCo Fetch-v4.

Runs Gymnasium-Robotics' ``Fetch{Push,PickAndPlace,Slide}-v4`` only (it does not import
``bullet_envs``), on the tuning seeds ``heldout_controllers.TUNING_SEEDS`` (100000-...),
never on the held-out seeds that ``benchmarks/fidelity.py --controllers heldout`` measures
(0-...). Needs the bench extra.

    OMP_NUM_THREADS=1 python benchmarks/heldout_tune.py success --episodes 100
    OMP_NUM_THREADS=1 python benchmarks/heldout_tune.py calibrate SlideFastFlick --episodes 40
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import heldout_controllers as hc  # noqa: E402

STEPS = 50


def make_v4(task):
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(f"Fetch{task}-v4")


def episode(env, policy, seed):
    """(success, observations (51,), the puck/cube position when the strike started or
    None)."""
    obs, _ = env.reset(seed=seed)
    policy.reset()
    trace, start = [obs], None
    info = {}
    for _ in range(STEPS):
        a = policy(obs)
        if start is None and getattr(policy, "strike", None) is not None:
            start = obs["observation"][3:6].copy()
        obs, _, _, _, info = env.step(a)
        trace.append(obs)
    return float(info["is_success"]), trace, start


def success(tasks, names, episodes, first, sets=()):
    for task in tasks:
        env = make_v4(task)
        for name, cls in hc.HELDOUT[task].items():
            if names and name not in names:
                continue
            if sets:   # trial values of class constants, "NAME=VALUE"
                cls = type(name, (cls,), {k: float(v) for k, v in (x.split("=") for x in sets)})
            t0 = time.perf_counter()
            wins, fails = [], []
            for k in range(episodes):
                seed = hc.TUNING_SEEDS[first + k]
                w, trace, _ = episode(env, cls(), seed)
                wins.append(w)
                if not w:
                    o = trace[-1]
                    d = np.linalg.norm(o["achieved_goal"] - o["desired_goal"])
                    fails.append(f"{seed}:{100 * d:.1f}cm")
            print(f"{task} {name}: {100 * np.mean(wins):.1f}% of {episodes} "
                  f"({time.perf_counter() - t0:.0f} s); fails {' '.join(fails[:12])}",
                  flush=True)
        env.close()


def calibrate(name, episodes, speeds):
    """Median puck travel of strikes at fixed actions (the controller's own strike)."""
    cls = hc.HELDOUT["Slide"][name]
    env = make_v4("Slide")
    rows = []
    for s in speeds:
        travel = []
        for k in range(episodes):
            _, trace, start = episode(env, cls(speed=s), hc.TUNING_SEEDS[k])
            if start is not None:
                travel.append(float(np.linalg.norm(trace[-1]["observation"][3:5] - start[:2])))
        rows.append((s, float(np.median(travel)), len(travel)))
        print(f"  s={s:.3f}: travel median {100 * rows[-1][1]:.1f} cm "
              f"(10-90%: {100 * np.percentile(travel, 10):.1f}-"
              f"{100 * np.percentile(travel, 90):.1f}), {len(travel)} strikes", flush=True)
    print("S =", tuple(round(s, 3) for s, _, _ in rows))
    print("TRAVEL =", tuple(round(t, 3) for _, t, _ in rows))
    env.close()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("success")
    s.add_argument("--tasks", nargs="*", default=list(hc.HELDOUT))
    s.add_argument("--names", nargs="*", default=None)
    s.add_argument("--episodes", type=int, default=100)
    s.add_argument("--first", type=int, default=0, help="offset into the tuning seeds")
    s.add_argument("--set", nargs="*", default=(), metavar="NAME=VALUE",
                   help="trial values of the controllers' class constants")
    c = sub.add_parser("calibrate")
    c.add_argument("name", choices=list(hc.HELDOUT["Slide"]))
    c.add_argument("--episodes", type=int, default=40)
    c.add_argument("--speeds", type=float, nargs="*",
                   default=[0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    args = ap.parse_args(argv)
    if args.cmd == "success":
        success(args.tasks, args.names, args.episodes, args.first, args.set)
    else:
        calibrate(args.name, args.episodes, args.speeds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
