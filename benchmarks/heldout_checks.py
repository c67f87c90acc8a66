"""Two follow-up measurements of the held-out controllers' failures (issue 23); both sims.

``drift``: a Push controller on the same seeds in both sims; for each episode, the cube's
sideways deviation from its start-goal line once it has moved 10 cm along it, by push
direction (paired seeds). ``calm``: the Slide controllers on Fetch-v4 as reset leaves the
puck, on Fetch-v4 with the puck put upright and at rest at its reset position
(``fidelity.place_object``, as ours starts), and on ours; success and the median distance
of the final puck from the start-goal line. ``reach``: how near the robot base the grip
gets at a few heights. Needs the bench extra. Prints only.

    OMP_NUM_THREADS=1 python benchmarks/heldout_checks.py drift PushBehindLow --episodes 200
    OMP_NUM_THREADS=1 python benchmarks/heldout_checks.py calm --episodes 300
    OMP_NUM_THREADS=1 python benchmarks/heldout_checks.py reach
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fidelity as fd  # noqa: E402

BINS = ((-180, -135), (-135, -45), (-45, 45), (45, 135), (135, 180))


def drift(name, episodes, sets=()):
    hc = fd.load_heldout()
    cls = hc.HELDOUT["Push"][name]
    if sets:   # a diagnostic variant (class constants "NAME=VALUE"), not a held-out controller
        cls = type(name, (cls,), {k: float(v) for k, v in (x.split("=") for x in sets)})
        name += " (" + ", ".join(sets) + ")"
    traces = []
    fd.controllers_and_replay("Push", episodes, 0, 0, log=lambda *a: None,
                              controller=cls, traces=traces)
    rows = []
    for _, t in traces:
        dev = {}
        for sim in ("v4", "ours"):
            _, obj, goal, _ = t[sim]
            d0 = goal[:2] - obj[0, :2]
            u = d0 / np.linalg.norm(d0)
            k = np.nonzero((obj[:, :2] - obj[0, :2]) @ u > 0.10)[0]
            dev[sim] = float((obj[k[0], :2] - obj[0, :2]) @ [-u[1], u[0]]) if len(k) else np.nan
        _, obj, goal, _ = t["v4"]
        d = goal[:2] - obj[0, :2]
        rows.append((np.degrees(np.arctan2(d[1], d[0])), dev["v4"], dev["ours"]))
    print(f"{name}, {episodes} seeds: the cube's sideways deviation (cm, + to the left of the "
          "push) once it has moved 10 cm along its start-goal line")
    for lo, hi in BINS:
        sel = np.array([(v, o) for a, v, o in rows if lo <= a < hi
                        and not (np.isnan(v) or np.isnan(o))])
        if not len(sel):
            continue
        v, o = sel.T
        print(f"  push direction {lo:+4d}..{hi:+4d} deg, {len(sel):3d} episodes: Fetch-v4 median "
              f"{100 * np.median(v):+.2f} (|.| {100 * np.median(abs(v)):.2f}), ours "
              f"{100 * np.median(o):+.2f} (|.| {100 * np.median(abs(o)):.2f}), paired "
              f"difference median {100 * np.median(o - v):+.2f}")


def calm(episodes):
    hc = fd.load_heldout()
    envs = {"v4": fd.make("Slide", "v4"), "ours": fd.make("Slide", "ours")}
    for name, cls in hc.HELDOUT["Slide"].items():
        wins = {"v4": [], "v4 calm": [], "ours": []}
        across = {k: [] for k in wins}
        t0 = time.perf_counter()
        for seed in range(episodes):
            for label, sim, still in (("v4", "v4", False), ("v4 calm", "v4", True),
                                      ("ours", "ours", False)):
                env, pol = envs[sim], cls()
                obs, _ = env.reset(seed=seed)
                pol.reset()
                if still:
                    obs = fd.place_object(env, sim, obs["observation"][3:6].copy())
                o0, g = obs["observation"][3:5].copy(), obs["desired_goal"][:2].copy()
                info = {}
                for _ in range(fd.STEPS):
                    obs, _, _, _, info = env.step(pol(obs))
                wins[label].append(info["is_success"])
                u = (g - o0) / np.linalg.norm(g - o0)
                across[label].append(abs((obs["observation"][3:5] - g) @ [-u[1], u[0]]))
        f = fd.success_figures(wins["v4 calm"], wins["ours"])
        print(f"{name} ({episodes} seeds, {time.perf_counter() - t0:.0f} s): Fetch-v4 "
              f"{100 * np.mean(wins['v4']):.1f}%, Fetch-v4 with the puck upright and at rest "
              f"{100 * f['v4']:.1f}%, ours {100 * f['ours']:.1f}% (ours - calm "
              f"{100 * (f['ours'] - f['v4']):+.1f} +- {100 * f['diff_se']:.1f}); final puck "
              "off the start-goal line, median (cm): "
              + ", ".join(f"{k} {100 * np.median(v):.2f}" for k, v in across.items()),
              flush=True)


def reach(heights=(0.43, 0.46, 0.50, 0.55)):
    """How close to the robot base (smallest x) the grip gets, driven at full action towards
    x = 1.0 at a fixed height for 30 steps from the Push start, in both sims."""
    for sim in ("v4", "ours"):
        env = fd.make("Push", sim)
        row = []
        for z in heights:
            obs, _ = env.reset(seed=0)
            for _ in range(30):
                g = obs["observation"][:3]
                a = np.clip([10 * (1.0 - g[0]), 10 * (0.75 - g[1]), 10 * (z - g[2]), -1], -1, 1)
                obs = env.step(a.astype(np.float32))[0]
            g = obs["observation"][:3]
            row.append(f"z {z:.2f}: x {g[0]:.3f} (z {g[2]:.3f})")
        env.close()
        print(f"{'Fetch-v4' if sim == 'v4' else 'ours'}: grip's nearest x at y 0.75, " + "; ".join(row))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("drift")
    d.add_argument("name")
    d.add_argument("--episodes", type=int, default=200)
    d.add_argument("--set", nargs="*", default=(), metavar="NAME=VALUE",
                   help="diagnostic variants of the controller's class constants")
    c = sub.add_parser("calm")
    c.add_argument("--episodes", type=int, default=300)
    sub.add_parser("reach")
    args = ap.parse_args(argv)
    fd.load_fetch_v4()
    if args.cmd == "drift":
        drift(args.name, args.episodes, args.set)
    elif args.cmd == "reach":
        reach()
    else:
        calm(args.episodes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
