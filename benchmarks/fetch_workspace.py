"""The grip's reachable workspace, Fetch-v4 against ours (issue 23, finding (a)).

Measures, changes nothing. From ``FetchReach`` reset (no object to bump into; the table is
there) the grip is driven by the env's own actions, proportional to the remaining offset
(``GAIN`` action per metre, clipped to [-1, 1], fingers closed), towards each target of a
grid over and well beyond the region the tasks use, for ``STEPS`` steps. Recorded per
target: where the grip settles (its position at the last step), the step from which it
stays within ``SETTLE_TOL`` of that, and whether it got within ``REACHED_TOL`` of the
target. From those: the envelope of each simulator (per target height the settled x
range, per target x the settled y range, per target (x, y) the settled z range) and the
per-target difference between the two settled positions.

``--propose`` evaluates a reach model offline, without touching the env: the grip is moved
kinematically, ``g <- clip(g + 0.05 * a)`` with the same control law and the table rule
of ``FetchRobot.set_table``, under :func:`clip_to_reach` with the current parameters of
``bullet_envs/fetch/robot.py`` and with the proposed ones (``PROPOSED``), and the settled
points are compared with Fetch-v4's measured ones.

Needs the bench extra for the measurement (``--from-json`` re-reads a saved one). Prints
the figures and the command; writes ``--json PATH`` / ``--out PATH`` only when asked.

    OMP_NUM_THREADS=1 python benchmarks/fetch_workspace.py --json /tmp/ws.json
    OMP_NUM_THREADS=1 python benchmarks/fetch_workspace.py --from-json /tmp/ws.json --propose
"""
from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

GAIN = 10.0          # action per metre of remaining offset
STEPS = 40           # steps per target (the farthest grid corner is reached in under 25)
MOVE = 0.05          # Fetch's metres of target offset per unit action
SETTLE_TOL = 0.002   # m
REACHED_TOL = 0.005  # m
XS = tuple(round(v, 3) for v in np.arange(0.80, 1.9001, 0.05))
YS = tuple(round(v, 3) for v in np.arange(0.20, 1.3001, 0.10))
ZS = tuple(round(v, 3) for v in np.arange(0.30, 1.0001, 0.10))
# ``--grid wide``: coarser, from behind the robot base (x 0.69) to beyond the arm's reach
WIDE = (tuple(round(v, 3) for v in np.arange(0.40, 2.0001, 0.10)),
        tuple(round(v, 3) for v in np.arange(-0.10, 1.6001, 0.15)),
        tuple(round(v, 3) for v in np.arange(0.10, 1.3001, 0.15)))

# Our reach model (bullet_envs/fetch/robot.py, FetchReach/Push/... robot_base (0.6919,
# 0.7441, 0)); CURRENT mirrors its constants, PROPOSED is the change put forward.
BASE = (0.6919, 0.7441, 0.0)
TABLE = (1.3, 0.75, 0.27, 0.37, 0.4195)   # FetchRobot.table: cx, cy, half+margin x, y, pivot floor


def current_params():
    """The reach parameters of ``bullet_envs/fetch/robot.py`` as they are."""
    from bullet_envs.fetch import robot as r
    return dict(pan_axis=r.PAN_AXIS, shoulder_height=r.SHOULDER_HEIGHT,
                shoulder_radius=r.SHOULDER_RADIUS, torso_travel=r.TORSO_TRAVEL,
                reach=r.REACH, inner_reach=r.INNER_REACH, wrist_to_grip=r.WRIST_TO_GRIP,
                min_forward=r.MIN_FORWARD, max_height=r.MAX_HEIGHT, min_height=r.MIN_HEIGHT)


# The proposal: fit by ``--fit min_forward max_height min_height reach inner_reach`` on the
# wide grid's Fetch-v4 settled points (docs/results/fidelity.md, "The grip's workspace").
PROPOSED_CHANGES = {"min_forward": -0.265, "max_height": 1.245, "reach": 0.9556,
                    "inner_reach": 0.055}


def proposed_params():
    p = current_params()
    p.update(PROPOSED_CHANGES)
    return p


def use_proposed_reach():
    """A diagnostic variant: our envs built after this call use ``PROPOSED_CHANGES`` (the
    module constants of ``bullet_envs/fetch/robot.py`` are set in this process only; the
    file is not changed)."""
    from bullet_envs.fetch import robot as r
    for k, v in PROPOSED_CHANGES.items():
        setattr(r, k.upper(), v)


def clip_to_reach(x, y, z, p, base=BASE):
    """``FetchRobot.clip_to_reach`` as a pure function of the parameters ``p`` (the
    module constants of ``bullet_envs/fetch/robot.py``, lower-cased) and the base."""
    bx, by, bz = base
    if x < bx + p["min_forward"]:
        x = bx + p["min_forward"]
    if z > bz + p["max_height"]:
        z = bz + p["max_height"]
    elif z < bz + p["min_height"]:
        z = bz + p["min_height"]
    px, py = bx + p["pan_axis"][0], by + p["pan_axis"][1]
    sz = bz + p["shoulder_height"]
    wz = z + p["wrist_to_grip"]
    cz = min(max(wz, sz), sz + p["torso_travel"])
    hx, hy = x - px, y - py
    h = math.sqrt(hx * hx + hy * hy)
    r, dz = h - p["shoulder_radius"], wz - cz
    d2 = r * r + dz * dz
    reach, inner = p["reach"], p["inner_reach"]
    if d2 > reach * reach or d2 < inner * inner:
        s = (reach if d2 > reach * reach else inner) / math.sqrt(d2)
        hs = (p["shoulder_radius"] + r * s) / h
        x, y, z = px + hx * hs, py + hy * hs, cz + dz * s - p["wrist_to_grip"]
    return x, y, z


def clip_to_reach_np(g, p, base=BASE):
    """:func:`clip_to_reach` on an (n, 3) array of targets at once."""
    g = np.array(g, float)
    bx, by, bz = base
    x = np.maximum(g[:, 0], bx + p["min_forward"])
    y = g[:, 1]
    z = np.clip(g[:, 2], bz + p["min_height"], bz + p["max_height"])
    px, py = bx + p["pan_axis"][0], by + p["pan_axis"][1]
    sz = bz + p["shoulder_height"]
    wz = z + p["wrist_to_grip"]
    cz = np.clip(wz, sz, sz + p["torso_travel"])
    hx, hy = x - px, y - py
    h = np.sqrt(hx * hx + hy * hy)
    r, dz = h - p["shoulder_radius"], wz - cz
    d2 = r * r + dz * dz
    reach, inner = p["reach"], p["inner_reach"]
    out = (d2 > reach * reach) | (d2 < inner * inner)
    s = np.where(d2 > reach * reach, reach, inner) / np.sqrt(np.maximum(d2, 1e-18))
    hs = (p["shoulder_radius"] + r * s) / np.maximum(h, 1e-12)
    x = np.where(out, px + hx * hs, x)
    y = np.where(out, py + hy * hs, y)
    z = np.where(out, cz + dz * s - p["wrist_to_grip"], z)
    return np.stack([x, y, z], axis=1)


def kinematic_settle_np(start, targets, p, steps=STEPS, table=TABLE):
    """:func:`kinematic_settle` for an (n, 3) array of targets at once."""
    t = np.asarray(targets, float)
    g = np.repeat(np.asarray(start, float)[None], len(t), axis=0)
    for _ in range(steps):
        nxt = clip_to_reach_np(g + MOVE * np.clip(GAIN * (t - g), -1.0, 1.0), p)
        if table is not None:
            over = ((nxt[:, 2] < table[4]) & (abs(nxt[:, 0] - table[0]) < table[2])
                    & (abs(nxt[:, 1] - table[1]) < table[3]))
            nxt[over, 2] = table[4]
        g = nxt
    return g


def fit(start, targets, settled, p0, names, steps=STEPS, rounds=4, log=print):
    """Coordinate search of the parameters ``names`` (scalars) so that the kinematic
    settled points match ``settled``: the median distance plus the mean (m)."""
    def cost(p):
        d = np.linalg.norm(kinematic_settle_np(start, targets, p, steps) - settled, axis=1)
        return float(np.median(d) + d.mean())
    p, best = dict(p0), cost(p0)
    for rnd in range(rounds):
        for k in names:
            step = 0.04 / (2 ** rnd)
            for _ in range(12):
                moved = False
                for sgn in (1, -1):
                    q = dict(p, **{k: p[k] + sgn * step})
                    c = cost(q)
                    if c < best - 1e-6:
                        p, best, moved = q, c, True
                        break
                if not moved:
                    break
        log(f"  fit round {rnd + 1}: cost {100 * best:.2f} cm; "
            + ", ".join(f"{k} {p[k]:.4f}" for k in names))
    return p


def control(grip, target):
    """The driving law: proportional, ``GAIN`` per metre, clipped to [-1, 1]."""
    return np.clip(GAIN * (np.asarray(target, float) - np.asarray(grip, float)), -1.0, 1.0)


def kinematic_settle(start, target, p, steps=STEPS, table=TABLE):
    """Where the grip ends under the reach model ``p`` if it went all the way to each
    step's clipped target (and the pivot stayed above the table top over the table)."""
    g = np.array(start, float)
    for _ in range(steps):
        a = control(g, target)
        t = np.array(clip_to_reach(*(g + MOVE * a), p))
        if (table is not None and t[2] < table[4] and abs(t[0] - table[0]) < table[2]
                and abs(t[1] - table[1]) < table[3]):
            t[2] = table[4]
        g = t
    return g


def settle_step(traj, tol=SETTLE_TOL):
    """The first step from which the grip stays within ``tol`` of its last position."""
    traj = np.asarray(traj, float)
    far = np.nonzero(np.linalg.norm(traj - traj[-1], axis=1) > tol)[0]
    return int(far[-1] + 1) if len(far) else 0


def grid(xs=XS, ys=YS, zs=ZS):
    return np.array([(x, y, z) for z in zs for x in xs for y in ys], float)


def envelope(targets, settled):
    """Per target z: settled x min/max; per target x: settled y min/max; per target
    (x, y): settled z min/max. Returns dicts keyed by rounded target coordinates."""
    t, s = np.round(np.asarray(targets, float), 3), np.asarray(settled, float)
    out = {"x_by_z": {}, "y_by_x": {}, "z_by_xy": {}}
    for z in np.unique(t[:, 2]):
        k = t[:, 2] == z
        out["x_by_z"][float(z)] = (float(s[k, 0].min()), float(s[k, 0].max()))
    for x in np.unique(t[:, 0]):
        k = t[:, 0] == x
        out["y_by_x"][float(x)] = (float(s[k, 1].min()), float(s[k, 1].max()))
    for x, y in np.unique(t[:, :2], axis=0):
        k = (t[:, 0] == x) & (t[:, 1] == y)
        out["z_by_xy"][(float(x), float(y))] = (float(s[k, 2].min()), float(s[k, 2].max()))
    return out


# ---------------------------------------------------------------------- measurement
def _quat(env, sim):
    """The gripper's orientation (w, x, y, z)."""
    u = env.unwrapped
    if sim == "v4":
        return np.array(u.data.body("robot0:gripper_link").xquat, float)
    x, y, z, w = u.sim.p.getBasePositionAndOrientation(u.robot.body)[1]
    return np.array([w, x, y, z])


def quat_angle(q0, q1):
    """The rotation angle (rad) between two unit quaternions (w, x, y, z)."""
    d = abs(float(np.dot(q0, q1)))
    return 2.0 * math.acos(min(1.0, d))


def measure(sim, targets, steps=STEPS, log=print):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import fidelity as fd
    if sim == "v4":
        fd.load_fetch_v4()
    env = fd.make("Reach", sim)
    settled, n_steps, tilts, start = [], [], [], None
    t0 = time.perf_counter()
    for i, target in enumerate(targets):
        obs, _ = env.reset(seed=0)
        q0 = _quat(env, sim)
        g = obs["observation"][:3].copy()
        start = g if start is None else start
        traj = [g]
        for _ in range(steps):
            a = np.append(control(g, target), -1.0).astype(np.float32)
            obs = env.step(a)[0]
            g = obs["observation"][:3].copy()
            traj.append(g)
        settled.append(g)
        n_steps.append(settle_step(traj))
        tilts.append(quat_angle(q0, _quat(env, sim)))
        if (i + 1) % 400 == 0:
            log(f"  {sim}: {i + 1}/{len(targets)} targets, {time.perf_counter() - t0:.0f} s",
                flush=True)
    env.close()
    return dict(start=np.asarray(start).tolist(), settled=np.array(settled).tolist(),
                steps=n_steps, tilt=tilts, seconds=time.perf_counter() - t0)


# ---------------------------------------------------------------------- report
def _fmt_range(lo, hi):
    return f"{lo:.3f}..{hi:.3f}"


def report(targets, runs, propose=False, steps=STEPS):
    t = np.asarray(targets, float)
    names = {"v4": "Fetch-v4", "ours": "ours"}
    s = {k: np.asarray(v["settled"], float) for k, v in runs.items()}
    env = {k: envelope(t, v) for k, v in s.items()}
    for k, v in runs.items():
        reached = np.linalg.norm(s[k] - t, axis=1) < REACHED_TOL
        st = np.asarray(v["steps"])
        print(f"{names[k]}: {len(t)} targets, {reached.sum()} reached within "
              f"{100 * REACHED_TOL:.1f} cm; settle step median {np.median(st):.0f}, p90 "
              f"{np.percentile(st, 90):.0f}, max {st.max()} (of {steps}); {v['seconds']:.0f} s"
              + (f"; gripper tilt from its reset orientation median {np.degrees(np.median(v['tilt'])):.1f} deg, p90 {np.degrees(np.percentile(v['tilt'], 90)):.1f}, max {np.degrees(np.max(v['tilt'])):.1f}" if 'tilt' in v else ""))
    both = [k for k in ("v4", "ours") if k in s]
    print("\nSettled x range per target height (over all target x, y):")
    for z in sorted(env[both[0]]["x_by_z"]):
        print(f"  z {z:.2f}: " + "; ".join(
            f"{names[k]} {_fmt_range(*env[k]['x_by_z'][z])}" for k in both))
    print("\nSettled y range per target x (over all target y, z):")
    for x in sorted(env[both[0]]["y_by_x"]):
        print(f"  x {x:.2f}: " + "; ".join(
            f"{names[k]} {_fmt_range(*env[k]['y_by_x'][x])}" for k in both))
    print("\nSettled z range per target x (over target y in 0.4..1.1 and all target z):")
    for x in np.unique(np.round(t[:, 0], 3)):
        row = []
        for k in both:
            m = (np.round(t[:, 0], 3) == x) & (t[:, 1] >= 0.4) & (t[:, 1] <= 1.1)
            row.append(f"{names[k]} {_fmt_range(s[k][m, 2].min(), s[k][m, 2].max())}")
        print(f"  x {x:.2f}: " + "; ".join(row))
    if len(both) == 2:
        d = np.linalg.norm(s["ours"] - s["v4"], axis=1)
        print(f"\nPer-target distance between the settled points, ours - Fetch-v4: median "
              f"{100 * np.median(d):.1f} cm, p90 {100 * np.percentile(d, 90):.1f}, max "
              f"{100 * d.max():.1f}; over 2 cm at {(d > 0.02).sum()} of {len(t)} targets")
        regions(t, s)
    if propose and "v4" in s:
        start = runs["v4"]["start"]
        for label, p in (("current model", current_params()),
                         ("proposed model", proposed_params())):
            pred = np.array([kinematic_settle(start, x, p, steps) for x in t])
            d = np.linalg.norm(pred - s["v4"], axis=1)
            extra = ""
            if label == "current model" and "ours" in s:
                dd = np.linalg.norm(pred - s["ours"], axis=1)
                extra = (f" (the offline model against ours as measured: median "
                         f"{100 * np.median(dd):.1f} cm, p90 {100 * np.percentile(dd, 90):.1f})")
            print(f"\n{label} ({'; '.join(f'{k} {v}' for k, v in PROPOSED_CHANGES.items()) if label.startswith('proposed') else 'as in robot.py'}),"
                  f" offline, against Fetch-v4's settled points: median {100 * np.median(d):.1f} cm,"
                  f" p90 {100 * np.percentile(d, 90):.1f}, max {100 * d.max():.1f}; over 2 cm at "
                  f"{(d > 0.02).sum()} of {len(t)}" + extra)
            regions(t, {"v4": s["v4"], "ours": pred}, label="    ")
    return env


def regions(t, s, label="  "):
    """The settled-point difference by region of the target grid."""
    d = np.linalg.norm(s["ours"] - s["v4"], axis=1)
    dx = s["ours"][:, 0] - s["v4"][:, 0]
    areas = {
        "near the base (target x < 1.10)": t[:, 0] < 1.10,
        "over the table (x 1.05..1.55, y 0.40..1.10)": (t[:, 0] >= 1.05) & (t[:, 0] <= 1.55)
        & (t[:, 1] >= 0.40) & (t[:, 1] <= 1.10),
        "far (target x > 1.55)": t[:, 0] > 1.55,
        "to the sides (y < 0.4 or > 1.1)": (t[:, 1] < 0.4) | (t[:, 1] > 1.1),
        "high (target z >= 0.8)": t[:, 2] >= 0.8,
        "low (target z <= 0.4)": t[:, 2] <= 0.4,
    }
    for name, m in areas.items():
        if m.any():
            print(f"{label}{name}: {m.sum()} targets, distance median {100 * np.median(d[m]):.1f}"
                  f" cm, p90 {100 * np.percentile(d[m], 90):.1f}, max {100 * d[m].max():.1f};"
                  f" x (ours - Fetch-v4) median {100 * np.median(dx[m]):+.1f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sims", nargs="+", default=["v4", "ours"], choices=["v4", "ours"])
    ap.add_argument("--grid", choices=["task", "wide"], default="task",
                    help="task: x 0.8..1.9, y 0.2..1.3, z 0.3..1.0 every 5/10/10 cm; wide: x "
                         "0.4..2.0, y -0.1..1.6, z 0.1..1.3 every 10/15/15 cm")
    ap.add_argument("--steps", type=int, default=STEPS)
    ap.add_argument("--v4-from", metavar="JSON",
                    help="take Fetch-v4's run from this saved measurement of the same grid "
                         "and steps (measure ours only)")
    ap.add_argument("--ours-proposed", action="store_true",
                    help="a diagnostic variant: measure ours with the proposed reach constants "
                         "(set in this process; robot.py is not changed)")
    ap.add_argument("--from-json", nargs="+",
                    help="re-read saved measurements (several: their targets are pooled)")
    ap.add_argument("--fit", nargs="+", metavar="PARAM",
                    help="fit these reach parameters (lower-case names of robot.py's "
                         "constants, e.g. min_forward max_height reach) to Fetch-v4's settled "
                         "points by coordinate search, from the current values")
    ap.add_argument("--json", help="save the measurement here")
    ap.add_argument("--propose", action="store_true",
                    help="evaluate the current and the proposed reach model offline")
    args = ap.parse_args(argv)
    print("command: OMP_NUM_THREADS=1 python benchmarks/fetch_workspace.py "
          + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])))
    if args.from_json:
        sets = [json.loads(Path(f).read_text()) for f in args.from_json]
        data = sets[0]
        if len({d["steps"] for d in sets}) > 1:
            ap.error("--from-json: measurements of different --steps cannot be pooled")
        targets = np.concatenate([np.array(d["targets"]) for d in sets])
        runs = {k: {"start": data["runs"][k]["start"],
                    "settled": sum((d["runs"][k]["settled"] for d in sets), []),
                    "steps": sum((d["runs"][k]["steps"] for d in sets), []),
                    "seconds": sum(d["runs"][k]["seconds"] for d in sets)}
                for k in data["runs"] if all(k in d["runs"] for d in sets)}
        for k in runs:
            if all("tilt" in d["runs"][k] for d in sets):
                runs[k]["tilt"] = sum((d["runs"][k]["tilt"] for d in sets), [])
    else:
        xs, ys, zs = (XS, YS, ZS) if args.grid == "task" else WIDE
        targets = grid(xs, ys, zs)
        print(f"{len(targets)} targets: x {xs[0]}..{xs[-1]}, y {ys[0]}..{ys[-1]}, z "
              f"{zs[0]}..{zs[-1]}; {args.steps} steps each", flush=True)
        if args.ours_proposed:
            use_proposed_reach()
            print(f"ours with the proposed reach constants {PROPOSED_CHANGES} (diagnostic)")
        sims = ["ours"] if args.v4_from else args.sims
        runs = {sim: measure(sim, targets, args.steps) for sim in sims}
        if args.v4_from:
            saved = json.loads(Path(args.v4_from).read_text())
            if (saved["steps"] != args.steps
                    or not np.allclose(np.array(saved["targets"]), targets)):
                ap.error("--v4-from: that measurement is of another grid or --steps")
            runs = {"v4": saved["runs"]["v4"], **runs}
        if args.json:
            Path(args.json).write_text(json.dumps(
                {"command": "benchmarks/fetch_workspace.py", "gain": GAIN, "steps": args.steps,
                 "targets": targets.tolist(), "runs": runs}))
            print(f"wrote {args.json}")
    steps = data["steps"] if args.from_json else args.steps
    if args.fit:
        print(f"fitting {', '.join(args.fit)} to Fetch-v4's {len(targets)} settled points")
        fit(runs["v4"]["start"], targets, np.array(runs["v4"]["settled"]), current_params(),
            args.fit, steps)
    report(targets, runs, propose=args.propose, steps=steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
