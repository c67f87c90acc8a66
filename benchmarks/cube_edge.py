"""The cube's edge (issue 23): closed fingers lowered onto the cube's top edge, both sims.

Measures, does not fit. On ``Fetch{Push}`` (fingers held closed) in Fetch-v4 and in ours:
from ``reset(seed=k)`` the grip rises to ``HOVER`` over the cube's centre height, the cube
is put at rest (upright) beside it so that the fingers' leading face overlaps the cube's
top face by ``o`` along one axis (``o < 0``: a clear gap), centred on the other axis; then
the grip is driven down towards the cube's centre height (the held-out push controllers'
law: proportional, gain ``GAIN`` action per metre, capped at ``speed``) for ``LOWER`` steps,
with no sideways command. Recorded at the end: the grip's height and how far it moved
sideways, how far the cube moved (xy) and whether it tipped, and the step at which the
grip came to rest. Overlaps run across the edge from 4 mm clear to 26 mm over the top
(the closed fingers are 27 mm long along x, 30 mm along y).

Needs the bench extra. Prints the figures and the command; writes them to ``--out PATH``
only when asked (nothing tracked by default).

    OMP_NUM_THREADS=1 python benchmarks/cube_edge.py
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fidelity as fd  # noqa: E402

HOVER = 0.075        # grip over the cube centre before lowering, m
LOWER = 20           # lowering steps
GAIN = 14.0
CUBE_HALF = 0.025
OVERLAPS = tuple(round(x, 3) for x in np.arange(-0.004, 0.0261, 0.002))
SIDES = {"x": (1.0, 0.0), "y": (0.0, 1.0)}   # the cube lies this way from the grip


def strike(env, sim, seed, side, overlap, speed):
    """One lowering; returns a dict of what happened (m, rad)."""
    obs, _ = env.reset(seed=seed)
    u = env.unwrapped
    height = u.height_offset if sim == "v4" else u.task.height_offset
    for _ in range(8):   # rise off the table to the hover height
        g = obs["observation"][:3]
        obs = env.step(np.array([0, 0, np.clip(GAIN * (height + HOVER - g[2]), -1, 1), 0],
                                dtype=np.float32))[0]
    grip = obs["observation"][:3].copy()
    ax = np.array(SIDES[side])
    reach = CUBE_HALF + (fd.FINGER_PAD[0] if side == "x" else fd.FINGER_PAD[1]) - overlap
    start = np.array([*(grip[:2] + ax * reach), height])
    obs = fd.place_object(env, sim, start)
    grips, objs = [obs["observation"][:3].copy()], [obs["observation"][3:6].copy()]
    rot0 = obs["observation"][11:14].copy()
    for _ in range(LOWER):
        g = obs["observation"][:3]
        dz = float(np.clip(GAIN * (height - g[2]), -speed, speed))
        obs = env.step(np.array([0.0, 0.0, dz, -1.0], dtype=np.float32))[0]
        grips.append(obs["observation"][:3].copy())
        objs.append(obs["observation"][3:6].copy())
    grips, objs = np.array(grips), np.array(objs)
    moving = np.abs(np.diff(grips[:, 2])) > 0.001
    rest = int(np.nonzero(moving)[0][-1] + 1) if moving.any() else 0
    tilt = float(np.abs(obs["observation"][11:13] - rot0[:2]).max())
    return {"grip_z": float(grips[-1, 2]), "tip_over_top": float(
                grips[-1, 2] - fd.TIP_BELOW_GRIP - (objs[-1, 2] + CUBE_HALF)),
            "grip_side": float(np.linalg.norm(grips[-1, :2] - grips[0, :2])),
            "cube_xy": float(np.linalg.norm(objs[-1, :2] - objs[0, :2])),
            "cube_along": float((objs[-1, :2] - objs[0, :2]) @ ax),
            "cube_dz": float(objs[-1, 2] - objs[0, 2]), "tilt": tilt, "rest_step": rest,
            "grip_to_cube_xy": float(np.linalg.norm(grips[-1, :2] - objs[-1, :2]))}


def measure(sims, seeds, speeds):
    out = {}
    for sim in sims:
        env = fd.make("Push", sim)
        for side in SIDES:
            for speed in speeds:
                for o in OVERLAPS:
                    rows = [strike(env, sim, s, side, o, speed) for s in seeds]
                    out[f"{sim}|{side}|{speed}|{o}"] = {
                        k: float(np.median([r[k] for r in rows])) for k in rows[0]}
        env.close()
    return out


def report(fig, argv, speeds):
    command = "OMP_NUM_THREADS=1 python " + shlex.join(["benchmarks/cube_edge.py"] + argv)
    lines = ["# The cube's edge: closed fingers lowered onto it", "",
             f"Command: `{command}` ({datetime.date.today().isoformat()}, "
             f"{os.cpu_count()} CPUs)", "",
             "Overlap: how far the fingers' leading face is over the cube's top face (negative: "
             "a clear gap). After lowering: the grip's height, the fingertips' height over the "
             "cube's top (negative: sunk below it, i.e. beside the cube), the grip's sideways "
             "drift, the cube's displacement (along the axis away from the grip) and tilt. "
             "Medians over the seeds.", ""]
    for side in SIDES:
        for speed in speeds:
            lines += [f"## Cube along +{side} from the grip, lowering capped at action {speed}",
                      "", "| overlap (mm) | grip z, Fetch-v4 | ours | tips over top (mm), "
                      "Fetch-v4 | ours | grip drift (mm), Fetch-v4 | ours | cube moved (mm), "
                      "Fetch-v4 | ours | cube tilt (rad), Fetch-v4 | ours | rest step, "
                      "Fetch-v4 | ours |",
                      "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
            for o in OVERLAPS:
                v, b = fig.get(f"v4|{side}|{speed}|{o}"), fig.get(f"ours|{side}|{speed}|{o}")
                if v is None or b is None:
                    continue
                lines.append(
                    f"| {1000 * o:+.0f} | {v['grip_z']:.4f} | {b['grip_z']:.4f} | "
                    f"{1000 * v['tip_over_top']:+.1f} | {1000 * b['tip_over_top']:+.1f} | "
                    f"{1000 * v['grip_side']:.1f} | {1000 * b['grip_side']:.1f} | "
                    f"{1000 * v['cube_along']:+.1f} | {1000 * b['cube_along']:+.1f} | "
                    f"{v['tilt']:.3f} | {b['tilt']:.3f} | {v['rest_step']:.0f} | "
                    f"{b['rest_step']:.0f} |")
            lines.append("")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds per strike (medians)")
    ap.add_argument("--speeds", type=float, nargs="*", default=[1.0, 0.3],
                    help="caps on the lowering action")
    ap.add_argument("--out", type=Path, default=None, metavar="PATH")
    ap.add_argument("--json", type=Path, default=None, metavar="PATH")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = ap.parse_args(argv)
    try:
        fd.load_fetch_v4()
    except ImportError:
        ap.error("needs the bench extra (gymnasium-robotics, mujoco<3.4)")
    fig = measure(("v4", "ours"), range(args.seeds), args.speeds)
    text = report(fig, argv, args.speeds)
    print(text, end="")
    if args.json:
        args.json.write_text(json.dumps(fig, indent=1) + "\n")
    if args.out:
        args.out.write_text(text)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
