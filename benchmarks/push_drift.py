"""The cube's sideways drift when pushed along +-y (issue 23, finding (c)); both sims.

Measures, changes nothing. Open loop, no controller: from ``FetchPush`` ``reset(seed=k)``
the cube is put at rest (upright) at ``CUBE`` and the closed fingers are brought behind it
on the push line at a standoff (the fingers' leading face ``--standoff`` from the cube's
face) and a height (fingertips ``--tip`` over the table), then driven along +y or -y at a
constant action (``--action``, no x or z command) for ``--steps`` steps. Recorded: the
cube's x change (+ away from the robot), its yaw, and the grip's own x change.
``--contacts`` prints, on ours, the finger-cube contact points of each push step.
``--controller NAME`` instead runs a held-out Push controller's episodes and gives, for
its pushes along +-y, the grip's x offset from the cube and the cube's x drift.

    OMP_NUM_THREADS=1 python benchmarks/push_drift.py --seeds 3 --standoff 0.075 --steps 12 --tip 0.013
    OMP_NUM_THREADS=1 python benchmarks/push_drift.py --controller PushBehindLow --episodes 200
"""
from __future__ import annotations

import argparse
import math
import shlex
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fidelity as fd  # noqa: E402

CUBE = (1.34, 0.75)
GAIN = 14.0


def split_finger_collisions(side):
    """One closed finger's collision box (27 x 14 x 77 mm) as two boxes side by side along
    x, the same outline (a diagnostic variant: each half keeps its own contact points)."""
    return "".join(f'<collision><origin xyz="{sx * 0.00675:.5f} 0 0.02" rpy="0 0 0"/><geometry>'
                   '<box size="0.0135 0.014 0.077"/></geometry></collision>' for sx in (1, -1))


def yaw(env, sim):
    u = env.unwrapped
    if sim == "ours":
        q = u.sim.p.getBasePositionAndOrientation(u.object)[1]
        x, y, z, w = q
    else:
        w, x, y, z = u._utils.get_joint_qpos(u.model, u.data, "object0:joint")[3:7]
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def push(env, sim, seed, sign, standoff, tip, action, steps, cube_xy=CUBE, contacts=False,
         offset=0.0, ax=0.0, az=0.0):
    obs, _ = env.reset(seed=seed)
    u = env.unwrapped
    height = u.height_offset if sim == "v4" else u.task.height_offset
    cube = np.array([cube_xy[0], cube_xy[1], height])
    spot = cube[:2] - sign * np.array([0.0, fd.CUBE_HALF + fd.FINGER_PAD[1] + standoff])
    spot[0] += offset
    z = height - fd.CUBE_HALF + fd.TIP_BELOW_GRIP + tip
    for _ in range(12):   # above the spot, then down to the height (the cube out of the way)
        g = obs["observation"][:3]
        tgt = np.array([*spot, max(z, height + 0.06)])
        obs = env.step(np.append(np.clip(GAIN * (tgt - g), -1, 1), -1).astype(np.float32))[0]
    for _ in range(8):
        g = obs["observation"][:3]
        obs = env.step(np.append(np.clip(GAIN * (np.array([*spot, z]) - g), -1, 1),
                                 -1).astype(np.float32))[0]
    obs = fd.place_object(env, sim, cube)
    g0, y0 = obs["observation"][:3].copy(), yaw(env, sim)
    for t in range(steps):
        obs = env.step(np.array([ax, sign * action, az, -1.0], dtype=np.float32))[0]
        if contacts and sim == "ours":
            cps = u.sim.p.getContactPoints(u.robot.body, u.object)
            print(f"    seed {seed} step {t}: yaw {math.degrees(yaw(env, sim) - y0):+.1f} deg; "
                  "finger-cube points (link, x from the cube centre mm, z, normal force N): "
                  + ", ".join(f"({c[3]}, {1000 * (c[5][0] - obs['observation'][3]):+.1f}, "
                              f"{c[5][2]:.4f}, {c[9]:.0f})" for c in cps))
    o = obs["observation"]
    return dict(cube_dx=float(o[3] - cube[0]), cube_dy=float(o[4] - cube[1]),
                yaw=float(yaw(env, sim) - y0), grip_dx=float(o[0] - g0[0]),
                grip_z=float(g0[2]))


def controller_pushes(name, episodes, log=print):
    """``name`` (a held-out Push controller) on seeds 0.. in both sims: for the episodes
    pushing along +-y (45..135 deg from +x either way), while the cube is 1-10 cm along its
    start-goal line: the grip's x offset from the cube centre and the cube's x drift (cm),
    medians over the episodes of their medians."""
    hc = fd.load_heldout()
    traces = []
    fd.controllers_and_replay("Push", episodes, 0, 0, log=lambda *a: None,
                              controller=hc.HELDOUT["Push"][name], traces=traces)
    for label, lo, hi in (("+y", 45, 135), ("-y", -135, -45)):
        row = []
        for sim in ("v4", "ours"):
            offs, drifts, zs = [], [], []
            for _, t in traces:
                grip, obj, goal, _ = t[sim]
                d0 = goal[:2] - obj[0, :2]
                ang = math.degrees(math.atan2(d0[1], d0[0]))
                if not lo <= ang < hi:
                    continue
                u = d0 / np.linalg.norm(d0)
                along = (obj[:, :2] - obj[0, :2]) @ u
                k = np.nonzero((along > 0.01) & (along < 0.10))[0]
                if len(k) < 2:
                    continue
                offs.append(np.median(grip[k, 0] - obj[k, 0]))
                drifts.append(obj[k[-1], 0] - obj[k[0], 0])
                zs.append(np.median(grip[k, 2]))
            row.append(f"{'Fetch-v4' if sim == 'v4' else 'ours'} ({len(offs)}): grip x - cube x "
                       f"{100 * np.median(offs):+.2f} cm, cube x drift {100 * np.median(drifts):+.2f}"
                       f" cm, grip z {np.median(zs):.4f}")
        log(f"{name}, push {label}, cube 1-10 cm along its line: " + "; ".join(row))


def controller_yaw(name, episodes, log=print):
    """``name``'s episodes on seeds 0.. in both sims, recording the cube's yaw: for its
    pushes along +-y, the cube's yaw change and x drift while it moves 1-10 cm along its
    line, and the share of the drift made before it has moved 3 cm (the first impact)."""
    hc = fd.load_heldout()
    envs = {sim: fd.make("Push", sim) for sim in ("v4", "ours")}
    rows = {("+y", s): [] for s in envs} | {("-y", s): [] for s in envs}
    for seed in range(episodes):
        for sim, env in envs.items():
            pol = hc.HELDOUT["Push"][name]()
            obs, _ = env.reset(seed=seed)
            pol.reset()
            goal = obs["desired_goal"][:2].copy()
            objs, yaws = [obs["observation"][3:5].copy()], [yaw(env, sim)]
            for _ in range(fd.STEPS):
                obs = env.step(pol(obs))[0]
                objs.append(obs["observation"][3:5].copy())
                yaws.append(yaw(env, sim))
            objs, yaws = np.array(objs), np.unwrap(np.array(yaws))
            d0 = goal - objs[0]
            ang = math.degrees(math.atan2(d0[1], d0[0]))
            label = "+y" if 45 <= ang < 135 else "-y" if -135 <= ang < -45 else None
            if label is None:
                continue
            u = d0 / np.linalg.norm(d0)
            along = (objs - objs[0]) @ u
            k = np.nonzero((along > 0.01) & (along < 0.10))[0]
            k3 = np.nonzero(along > 0.03)[0]
            if len(k) < 2 or not len(k3):
                continue
            drift = objs[k[-1], 0] - objs[0, 0]
            rows[(label, sim)].append((math.degrees(yaws[k[-1]] - yaws[0]), drift,
                                       objs[k3[0], 0] - objs[0, 0]))
    for label in ("+y", "-y"):
        cells = []
        for sim in envs:
            r = np.array(rows[(label, sim)])
            cells.append(f"{'Fetch-v4' if sim == 'v4' else 'ours'} ({len(r)}): yaw change median "
                         f"{np.median(r[:, 0]):+.1f} deg (|.| {np.median(abs(r[:, 0])):.1f}), x "
                         f"drift {100 * np.median(r[:, 1]):+.2f} cm, of it by 3 cm along "
                         f"{100 * np.median(r[:, 2]):+.2f}")
        log(f"{name}, push {label}: " + "; ".join(cells))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--standoff", type=float, nargs="+", default=[0.075, 0.005])
    ap.add_argument("--tip", type=float, default=0.002)
    ap.add_argument("--action", type=float, default=0.5)
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--cube", nargs=2, type=float, default=CUBE, metavar=("X", "Y"))
    ap.add_argument("--offset", type=float, default=0.0,
                    help="the grip's x offset from the cube's centre line (m)")
    ap.add_argument("--ax", type=float, default=0.0,
                    help="a sideways (x) action added to the push, as a controller's steering")
    ap.add_argument("--az", type=float, default=0.0,
                    help="a vertical action added to the push (the grip sinking while it pushes)")
    ap.add_argument("--engine", nargs="*", default=(), metavar="KEY=VALUE",
                    help="a diagnostic variant: PyBullet engine parameters set on ours' live env "
                         "(setPhysicsEngineParameter)")
    ap.add_argument("--split-fingers", action="store_true",
                    help="a diagnostic variant: ours with each finger's collision box split in "
                         "two along x (a temporary copy of the gripper URDF)")
    ap.add_argument("--contacts", action="store_true",
                    help="print ours' finger-cube contact points at each push step")
    ap.add_argument("--controller", help="instead: this held-out Push controller's episodes")
    ap.add_argument("--episodes", type=int, default=200)
    args = ap.parse_args(argv)
    print("command: OMP_NUM_THREADS=1 python benchmarks/push_drift.py "
          + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])))
    fd.load_fetch_v4()
    if args.split_fingers:
        import slide_lateral
        print("ours with split finger boxes (diagnostic variant): "
              f"{slide_lateral.use_finger_collisions(split_finger_collisions, 'split')}")
    if args.controller:
        controller_pushes(args.controller, args.episodes)
        controller_yaw(args.controller, args.episodes)
        return 0
    envs = {sim: fd.make("Push", sim) for sim in ("v4", "ours")}
    if args.engine:
        kw = {k: float(v) for k, v in (x.split("=") for x in args.engine)}
        envs["ours"].unwrapped.sim.p.setPhysicsEngineParameter(**kw)
        print(f"ours with engine parameters {kw} (diagnostic variant)")
    for standoff in args.standoff:
        for sign in (1, -1):
            row = []
            for sim, env in envs.items():
                r = [push(env, sim, k, sign, standoff, args.tip, args.action, args.steps,
                          args.cube, args.contacts, args.offset, args.ax, args.az)
                     for k in range(args.seeds)]
                med = {key: np.median([x[key] for x in r]) for key in r[0]}
                row.append(f"{'Fetch-v4' if sim == 'v4' else 'ours'}: cube dx "
                           f"{100 * med['cube_dx']:+.2f} cm, dy {100 * med['cube_dy']:+.1f}, "
                           f"yaw {math.degrees(med['yaw']):+.1f} deg, grip dx "
                           f"{100 * med['grip_dx']:+.2f} cm (grip z {med['grip_z']:.3f})")
            print(f"cube at {args.cube}, grip x offset {100 * args.offset:+.1f} cm, x action "
                  f"{args.ax:+.2f}, z action {args.az:+.2f}, push "
                  f"{'+y' if sign > 0 else '-y'}, standoff {100 * standoff:.1f} cm, "
                  f"tips {1000 * args.tip:.0f} mm over the table, action {args.action}, "
                  f"{args.steps} steps, median of {args.seeds} seeds:\n  " + "\n  ".join(row),
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
