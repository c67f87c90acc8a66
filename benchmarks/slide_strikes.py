"""Slide strikes in detail: why ``SlideV4`` succeeds less often on ours than on Fetch-v4.

``benchmarks/fidelity.py`` strikes a puck put at rest in front of the still fingers (its
"strike set"). ``SlideV4``'s own strikes start otherwise: the controller lowers the grip
onto the table beside the puck and strikes as soon as it is lined up, while the grip is
still coming down (about 0.13 m/s). This script measures, over ``SlideV4`` episodes on
the same seeds in both simulators:

- the puck's travel from the strike to the end of the episode, and its launch speed (the
  largest per-step speed along the strike);
- the same with the controller holding still for ``--hold`` steps before it strikes
  (the grip settled on the table, as in the strike set);
- the strike set's travel (``fidelity.strike_travel``);
- on ours, the number of contact points PyBullet's manifold holds between the fingers and
  the puck during the strike, and the launch by that number (each point is a spring of
  the task's ``finger_contact`` stiffness and damping).

``--finger-contact K D`` runs ours with another finger stiffness (N/m) and damping
(N s/m), to see how the figures move with it. ``--ours-only`` skips Fetch-v4 (no bench
extra needed; no ratios then). Needs the ``bench`` extra otherwise. Prints figures only.

``--fit-fingers K/D ...`` is how ``tasks.SLIDE_FINGER_CONTACT`` is chosen: the launch set
(``--launch-strikes`` strikes with random action 0.3-1.0, direction -0.6..0.6 rad, gap
12-28 mm and grip 6-12 mm above the puck's centre, the puck put at rest) is struck once on
Fetch-v4, then on ours with each finger contact given; each row is the launch speed
(largest per-step speed along the strike) over Fetch-v4's, per strike, and the travel
after 30 steps. The fit is the contact whose launch ratio is 1 with the smallest scatter.

``--fit-glide`` is how ``tasks.SLIDE_DECELERATION`` and ``tasks.SLIDE_FRICTION_GAIN`` are
chosen: two launch sets (seeds 11 and 12) struck on Fetch-v4 and followed for 45 steps;
on each, five fixed-point passes fit the creep law's shape and the cone's gain to
Fetch-v4's mean deceleration by speed (from ``START_LAW``); the two shapes are averaged,
and one factor on all of it makes the travel per strike match Fetch-v4's (geometric
mean 1 over the 400 strikes). Prints the passes and the constants.

    OMP_NUM_THREADS=1 python benchmarks/slide_strikes.py --episodes 60 --strikes 60
    OMP_NUM_THREADS=1 python benchmarks/slide_strikes.py --finger-contact 6000 60
    OMP_NUM_THREADS=1 python benchmarks/slide_strikes.py --fit-fingers 6000/80 8000/65
    OMP_NUM_THREADS=1 python benchmarks/slide_strikes.py --fit-glide
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _fidelity():
    spec = importlib.util.spec_from_file_location("fidelity", ROOT / "benchmarks" / "fidelity.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _command(argv) -> str:
    return "$ " + shlex.join(["python", "benchmarks/slide_strikes.py",
                              *(sys.argv[1:] if argv is None else argv)])


def set_slide_task(task) -> object:
    """Make ``bullet_envs/FetchSlide-v1`` (built after this call) use the ``FetchTask``
    ``task``; returns the one it replaces."""
    import bullet_envs.fetch as bf
    from bullet_envs.fetch import tasks
    old = tasks.SLIDE
    bf.SLIDE = tasks.SLIDE = tasks.TASKS["Slide"] = task
    return old


class _PointCounter:
    """Counts, over each env step, the largest number of contact points between our
    fingers and the puck (wraps the robot's sub-step call)."""

    def __init__(self, env):
        import pybullet
        u = env.unwrapped
        self._contacts, self._cid = pybullet.getContactPoints, u._cid
        self._body, self._obj = u.robot.body, u.object
        self._step = u.robot._step_sim
        u.robot._step_sim = self
        self.most = 0

    def __call__(self, **kw):
        self._step(**kw)
        n = len(self._contacts(self._body, self._obj, physicsClientId=self._cid))
        if n > self.most:
            self.most = n


def slide_episodes(F, sim, seeds, hold=0, after_reset=None, count_points=False):
    """``SlideV4`` on each seed. ``hold``: steps the controller stays still once lined up,
    before its strike; ``after_reset(env)``: applied after each reset; ``count_points``
    (ours only): count the finger-puck contact points. Returns a dict of arrays: ``won``,
    ``final`` (puck xy at the end, (n, 2)), ``travel`` (m from the strike, nan without
    one), ``launch`` (largest per-step speed along the strike, m/s), ``points`` (most
    contact points during the strike, 0 when not counted)."""
    env = F.make("Slide", sim)
    counter = _PointCounter(env) if count_points else None
    out = {k: [] for k in ("won", "final", "travel", "launch", "points")}
    for seed in seeds:
        pol = F.SlideV4()
        obs, _ = env.reset(seed=seed)
        if after_reset is not None:
            after_reset(env)
            obs = env.unwrapped._get_obs()
            obs = obs[0] if isinstance(obs, tuple) else obs
        held, start, prev, launch, most, info = 0, None, None, 0.0, 0, {}
        for _ in range(F.STEPS):
            a = pol(obs)
            if pol.strike is not None and held < hold:
                held += 1
                pol.strike = (pol.strike[0], pol.strike[1], F.SlideV4.STRIKE_STEPS)
                a = np.zeros(4)
            elif pol.strike is not None and start is None:
                start = prev = obs["observation"][3:5].copy()
                if counter is not None:
                    counter.most = 0
            obs, _, _, _, info = env.step(a)
            if start is not None:
                p = obs["observation"][3:5]
                launch = max(launch, float((p - prev) @ pol.strike[0]) / F.DT)
                prev = p.copy()
                if counter is not None:
                    most = counter.most
        final = obs["observation"][3:5].copy()
        out["won"].append(float(info["is_success"]))
        out["final"].append(final)
        out["travel"].append(math.nan if start is None else float(np.linalg.norm(final - start)))
        out["launch"].append(launch if start is not None else math.nan)
        out["points"].append(most)
    env.close()
    return {k: np.array(v) for k, v in out.items()}


def episode_strikes(F, sim, seeds, hold=0, count_points=False):
    """Per ``SlideV4`` episode: (travel m, launch m/s, won, most contact points or 0)."""
    r = slide_episodes(F, sim, seeds, hold=hold, count_points=count_points)
    return np.stack([r["travel"], r["launch"], r["won"], r["points"]], axis=1)


def gap_scan(F, sim, action, gaps, seed=1):
    """Puck travel (m) of a strike along +x at ``action`` from a puck put at rest ``gap``
    (m) in front of the still fingers, as in ``fidelity.strike_travel``, per gap."""
    env = F.make("Slide", sim)
    height = env.unwrapped.height_offset if sim == "v4" else env.unwrapped.task.height_offset
    out = []
    for gap in gaps:
        obs, _ = env.reset(seed=seed)
        for _ in range(F.SETTLE):
            obs = env.step(np.zeros(4))[0]
        grip = obs["observation"][:3]
        start = (grip[0] + F.FINGER_PAD[0] + F.PUCK_RADIUS + gap, grip[1] + F.FINGER_PAD[1])
        F.place_object(env, sim, (start[0], start[1], height))
        for t in range(F.STEPS - F.SETTLE):
            a = np.zeros(4) if t >= F.SlideV4.STRIKE_STEPS else np.array([action, 0.0, 0.0, 0.0])
            obs = env.step(a)[0]
        out.append(float(np.linalg.norm(obs["observation"][3:5] - np.array(start))))
    env.close()
    return np.array(out)


LAUNCH_STEPS = 30   # steps from the strike's start to the travel of a launch-set strike


def launch_set(n: int, seed: int = 7):
    """``n`` strikes (action, direction rad, gap m, grip height above the puck's centre
    m), drawn uniformly from 0.3-1.0, -0.6..0.6, 12-28 mm and 6-12 mm."""
    rng = np.random.default_rng(seed)
    return [(float(rng.uniform(0.3, 1.0)), float(rng.uniform(-0.6, 0.6)),
             float(rng.uniform(0.012, 0.028)), float(rng.uniform(0.006, 0.012)))
            for _ in range(n)]


def launch_traces(F, sim, strikes, steps=LAUNCH_STEPS):
    """Each strike of :func:`launch_set` on ``sim``: after ``F.SETTLE`` still steps from
    ``reset(seed=k)`` the grip is brought to its height (6 steps, then 3 still), the puck
    is put at rest ``gap`` in front of a corner of the fingers, and struck for
    ``SlideV4.STRIKE_STEPS`` steps. Returns the puck's xy from the strike on, (n, steps +
    1, 2), and the grip's height above the puck's centre at the strike (n,)."""
    env = F.make("Slide", sim)
    height = env.unwrapped.height_offset if sim == "v4" else env.unwrapped.task.height_offset
    paths, above = [], []
    for k, (s, phi, gap, dz) in enumerate(strikes):
        obs, _ = env.reset(seed=k)
        for _ in range(F.SETTLE):
            obs = env.step(np.zeros(4))[0]
        for _ in range(6):
            err = height + dz - obs["observation"][2]
            obs = env.step(np.array([0.0, 0.0, float(np.clip(err / 0.05, -1.0, 1.0)), 0.0]))[0]
        for _ in range(3):
            obs = env.step(np.zeros(4))[0]
        grip = obs["observation"][:3]
        u = np.array([math.cos(phi), math.sin(phi)])
        start = grip[:2] + F.finger_corner(u) + u * (F.PUCK_RADIUS + gap)
        obs = F.place_object(env, sim, (start[0], start[1], height))
        above.append(float(obs["observation"][2] - obs["observation"][5]))
        path = [obs["observation"][3:5].copy()]
        for t in range(steps):
            a = np.zeros(4) if t >= F.SlideV4.STRIKE_STEPS else np.array(
                [s * u[0], s * u[1], 0.0, 0.0])
            obs = env.step(a)[0]
            path.append(obs["observation"][3:5].copy())
        paths.append(np.array(path))
    env.close()
    return np.array(paths), np.array(above)


def launch_strikes(F, sim, strikes):
    """Per strike of :func:`launch_set` (see :func:`launch_traces`): launch (the largest
    per-step speed along the strike, m/s), travel after ``LAUNCH_STEPS`` steps (m) and the
    grip's height above the puck's centre (m), as an (n, 3) array."""
    paths, above = launch_traces(F, sim, strikes)
    u = np.array([[math.cos(phi), math.sin(phi)] for _, phi, _, _ in strikes])
    along = np.einsum("nti,ni->nt", paths, u)
    launch = np.diff(along, axis=1).max(axis=1) / F.DT
    travel = np.linalg.norm(paths[:, -1] - paths[:, 0], axis=1)
    return np.stack([launch, travel, above], axis=1)


# --------------------------------------------------------------------------- glide fit
GLIDE_STEPS = 45                  # the rest of a 50-step episode after the strike
GLIDE_SEEDS = (11, 12)            # launch-set draws the glide is fit on (200 strikes each)
LAW_KNOTS = (0.01, 0.03, 0.05, 0.07, 0.09, 0.115, 0.145, 0.18)   # m/s, below the creep speed
# Where the fit starts: the creep law fit before on 80 struck pucks of the strike set,
# (speed m/s, deceleration m/s^2), and no gain on the cone above the creep speed.
START_LAW = ((0.0, 0.0), (0.01, 0.005), (0.03, 0.02), (0.055, 0.04), (0.065, 0.09),
             (0.075, 0.24), (0.09, 0.37), (0.10, 0.43), (0.12, 0.53), (0.145, 0.67),
             (0.2, 0.73))


def glide_samples(paths, dt):
    """(speed m/s, deceleration m/s^2) of every step pair from two steps after a strike's
    fastest step on: the puck sliding free of the fingers."""
    v = np.linalg.norm(np.diff(paths, axis=1), axis=2) / dt
    speeds, decel = [], []
    for row in v:
        for t in range(int(row.argmax()) + 2, len(row) - 1):
            speeds.append(0.5 * (row[t] + row[t + 1]))
            decel.append((row[t] - row[t + 1]) / dt)
    return np.array(speeds), np.array(decel)


def _by_knot(speeds, decel, knots):
    idx = np.abs(speeds[:, None] - np.asarray(knots)[None, :]).argmin(axis=1)
    n = np.bincount(idx, minlength=len(knots))
    mean = np.array([decel[idx == j].mean() if n[j] > 20 else np.nan for j in range(len(knots))])
    return mean, n


def glide_task(base, law, gain):
    """``base`` with the creep law ``law`` (decelerations at ``LAW_KNOTS``, m/s^2) and the
    cone's gain ``gain`` above the creep speed."""
    points = ((0.0, 0.0),) + tuple((v, a / 9.81) for v, a in zip(LAW_KNOTS, law)) + (
        (0.2, law[-1] / 9.81),)
    return dataclasses.replace(base, table_friction_law=points,
                               table_friction_gain=((0.0, float(gain)),))


def fit_glide_shape(F, base, strikes, ref_paths, iterations=5, log=print):
    """Fixed-point fit of the creep law and one cone gain to Fetch-v4's mean deceleration
    by speed over a launch set (speeds grouped by their nearest knot: ``LAW_KNOTS`` and,
    above the creep speed, 0.25-1.1 m/s for the gain). Each pass multiplies every value by
    (Fetch-v4's mean / ours) ** 0.8, keeping the law non-decreasing in speed."""
    gain_knots = (0.25, 0.35, 0.45, 0.55, 0.7, 0.9, 1.1)
    knots = LAW_KNOTS + gain_knots
    ref_mean, ref_n = _by_knot(*glide_samples(ref_paths, F.DT), knots)
    law = list(np.interp(LAW_KNOTS, *zip(*START_LAW)))
    gain = 1.0
    nl = len(LAW_KNOTS)
    for it in range(iterations):
        set_slide_task(glide_task(base, law, gain))
        ours = launch_traces(F, "ours", strikes, GLIDE_STEPS)[0]
        mean, _ = _by_knot(*glide_samples(ours, F.DT), knots)
        ratio = ref_mean / mean
        log(f"  pass {it + 1}: Fetch-v4 / ours by knot {np.round(ratio, 3).tolist()}")
        r = np.where(np.isnan(ratio), 1.0, ratio) ** 0.8
        law = list(np.maximum.accumulate(np.array(law) * r[:nl]))
        ok = ~np.isnan(ref_mean[nl:]) & ~np.isnan(mean[nl:])
        w = ref_n[nl:][ok]
        gain *= float(np.sum(w * ref_mean[nl:][ok]) / np.sum(w * mean[nl:][ok])) ** 0.8
    set_slide_task(base)
    return law, gain


def fit_glide_scale(F, base, law, gain, sets, log=print):
    """One factor on the whole law and gain such that the per-strike travel over
    ``GLIDE_STEPS`` steps over Fetch-v4's has a geometric mean of 1 over ``sets`` (pairs
    of strikes and Fetch-v4's paths); secant steps from 1.0 and 0.93."""
    def log_ratio(scale):
        set_slide_task(glide_task(base, [scale * a for a in law], scale * gain))
        lr = []
        for strikes, ref in sets:
            ours = launch_traces(F, "ours", strikes, GLIDE_STEPS)[0]
            lr.append(np.log(np.linalg.norm(ours[:, -1] - ours[:, 0], axis=1)
                             / np.linalg.norm(ref[:, -1] - ref[:, 0], axis=1)))
        x = float(np.concatenate(lr).mean())
        log(f"  scale {scale:.4f}: travel per strike / Fetch-v4's {math.exp(x):.4f}")
        return x
    xs = [1.0, 0.93]
    ys = [log_ratio(x) for x in xs]
    for _ in range(3):
        if abs(ys[-1]) < 0.002:
            break
        xs.append(xs[-1] - ys[-1] * (xs[-1] - xs[-2]) / (ys[-1] - ys[-2]))
        ys.append(log_ratio(xs[-1]))
    set_slide_task(base)
    return xs[-1]


def nudge_puck(env, sim, dx: float) -> None:
    """Move the puck by ``dx`` m along x, keeping the rest of its state."""
    u = env.unwrapped
    if sim == "v4":
        import mujoco
        m, d = u.model, u.data
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object0:joint")
        d.qpos[m.jnt_qposadr[j]] += dx
        mujoco.mj_forward(m, d)
    else:
        p = u.sim.p
        pos, orn = p.getBasePositionAndOrientation(u.object)
        p.resetBasePositionAndOrientation(u.object, (pos[0] + dx, pos[1], pos[2]), orn)


def calm_puck(env, upright: bool) -> None:
    """Fetch-v4 only: zero the puck's velocity after reset (and, with ``upright``, its
    tilt), leaving its position."""
    import mujoco
    u = env.unwrapped
    m, d = u.model, u.data
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object0:joint")
    a, v = m.jnt_qposadr[j], m.jnt_dofadr[j]
    d.qvel[v:v + 6] = 0.0
    if upright:
        d.qpos[a + 3:a + 7] = (1.0, 0.0, 0.0, 0.0)
    mujoco.mj_forward(m, d)


def _reset_state(F, sims, args, argv, t0) -> int:
    """How Fetch-v4's ``SlideV4`` episodes depend on the puck's state after reset, and
    how far a 1e-12 m nudge of the puck carries (both simulators)."""
    seeds = range(args.episodes)
    lines = []
    for sim in sims:
        base = slide_episodes(F, sim, seeds)
        variants = [("as reset leaves it", base)]
        for dx in (1e-12, -1e-12):
            variants.append((f"nudged {dx:+g} m", slide_episodes(
                F, sim, seeds, after_reset=lambda env, dx=dx: nudge_puck(env, sim, dx))))
        if sim == "v4":
            variants.append(("velocity zeroed", slide_episodes(
                F, sim, seeds, after_reset=lambda env: calm_puck(env, False))))
            variants.append(("velocity zeroed, upright", slide_episodes(
                F, sim, seeds, after_reset=lambda env: calm_puck(env, True))))
        for name, r in variants:
            moved = np.linalg.norm(r["final"] - base["final"], axis=1)
            lines.append(f"| {sim} | {name} | {r['won'].mean() * 100:.1f}% | "
                         f"{int((r['won'] != base['won']).sum())} | "
                         f"{np.median(moved) * 100:.2f} cm | "
                         f"{np.nanmedian(r['travel']) * 100:.1f} cm | "
                         f"{np.nanmedian(r['launch']):.3f} m/s |")
    print(_command(argv))
    print(f"{args.episodes} SlideV4 episodes per row, {time.perf_counter() - t0:.0f} s\n")
    print("| sim | puck at the start | success | outcomes changed | final puck moved, median "
          "| travel, median | launch, median |")
    print("|---|---|---:|---:|---:|---:|---:|")
    print("\n".join(lines))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=60, help="SlideV4 episodes (seeds 0..N-1)")
    ap.add_argument("--strikes", type=int, default=60, help="strikes of fidelity's strike set")
    ap.add_argument("--hold", type=int, default=3,
                    help="still steps before the strike in the held variant")
    ap.add_argument("--finger-contact", type=float, nargs=2, metavar=("K", "C"),
                    help="our finger stiffness (N/m) and damping (N s/m)")
    ap.add_argument("--ours-only", action="store_true", help="skip Fetch-v4")
    ap.add_argument("--reset-state", action="store_true",
                    help="instead: SlideV4 with the puck nudged by 1e-12 m after reset, and "
                         "on Fetch-v4 with its velocity (and tilt) after reset zeroed")
    ap.add_argument("--gap-scan", type=float, metavar="ACTION",
                    help="instead: travel of strikes at ACTION from a puck at rest 8..30 mm "
                         "in front of the fingers, 1 mm apart")
    ap.add_argument("--fit-fingers", nargs="+", metavar="K/C",
                    help="instead: the launch set on Fetch-v4 and on ours with each finger "
                         "contact K/C (stiffness N/m / damping N s/m)")
    ap.add_argument("--launch-strikes", type=int, default=200,
                    help="strikes of the launch set (--fit-fingers)")
    ap.add_argument("--launch-seed", type=int, default=7,
                    help="seed of the launch set's draw (--fit-fingers)")
    ap.add_argument("--fit-glide", action="store_true",
                    help="instead: fit the puck's creep law and friction gain on Fetch-v4's "
                         "struck pucks (launch sets of seeds 11 and 12)")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.strikes < 0 or args.hold < 1 or args.launch_strikes < 1:
        ap.error("--episodes and --launch-strikes must be >= 1, --strikes >= 0 and "
                 "--hold >= 1")
    if args.finger_contact is not None and min(args.finger_contact) <= 0:
        ap.error("--finger-contact K C must both be positive")
    if args.fit_fingers is not None:
        try:
            args.fit_fingers = [tuple(float(x) for x in kc.split("/")) for kc in args.fit_fingers]
        except ValueError:
            ap.error("--fit-fingers takes K/C pairs of numbers, e.g. 8000/65")
        if any(len(kc) != 2 or min(kc) <= 0 for kc in args.fit_fingers):
            ap.error("--fit-fingers takes K/C pairs of positive numbers, e.g. 8000/65")
    from bullet_envs.fetch import tasks
    old = tasks.SLIDE
    if args.finger_contact is not None:
        set_slide_task(dataclasses.replace(old, finger_contact=tuple(args.finger_contact)))
    try:
        return _run(args, argv)
    finally:
        set_slide_task(old)


def _run(args, argv) -> int:
    t0 = time.perf_counter()
    F = _fidelity()
    sims = ("ours",) if args.ours_only else ("v4", "ours")
    if not args.ours_only:
        F.load_fetch_v4()
    if args.gap_scan is not None:
        return _scan(F, sims, args, argv, t0)
    if args.reset_state:
        return _reset_state(F, sims, args, argv, t0)
    if args.fit_fingers is not None:
        return _fit(F, sims, args, argv, t0)
    if args.fit_glide:
        if args.ours_only:
            raise SystemExit("--fit-glide needs Fetch-v4 (drop --ours-only)")
        return _fit_glide(F, args, argv, t0)
    seeds = range(args.episodes)
    res = {}
    for sim in sims:
        res[sim] = {
            "strike": episode_strikes(F, sim, seeds, 0, count_points=sim == "ours"),
            "held": episode_strikes(F, sim, seeds, args.hold),
            "set": F.strike_travel(sim, args.strikes) if args.strikes else np.zeros(0)}
    from bullet_envs.fetch import tasks
    print(_command(argv))
    print(f"finger contact on ours: {tasks.SLIDE.finger_contact}; {args.episodes} SlideV4 "
          f"episodes, {args.strikes} strike-set strikes, {time.perf_counter() - t0:.0f} s")
    print("\n| strikes | sim | travel, median | launch, median | won |")
    print("|---|---|---:|---:|---:|")
    labels = {"strike": "SlideV4, as it strikes",
              "held": f"SlideV4, held {args.hold} steps first"}
    for key, label in labels.items():
        for sim in sims:
            r = res[sim][key]
            print(f"| {label} | {sim} | {np.nanmedian(r[:, 0]) * 100:.1f} cm | "
                  f"{np.nanmedian(r[:, 1]):.3f} m/s | {np.mean(r[:, 2]) * 100:.1f}% |")
    if args.strikes:
        for sim in sims:
            print(f"| strike set (puck put at rest) | {sim} | "
                  f"{np.median(res[sim]['set']) * 100:.1f} cm | - | - |")
    if not args.ours_only:
        print("\nours / Fetch-v4, per seed (10th, 50th, 90th percentile):")
        for key, label in labels.items():
            ratio = res["ours"][key][:, 0] / res["v4"][key][:, 0]
            lr = res["ours"][key][:, 1] / res["v4"][key][:, 1]
            print(f"  {label}: travel {np.round(np.nanpercentile(ratio, [10, 50, 90]), 3)}, "
                  f"launch {np.round(np.nanpercentile(lr, [10, 50, 90]), 3)}")
        if args.strikes:
            a, b = res["v4"]["set"], res["ours"]["set"]
            print(f"  strike set: median travel {np.median(b) / np.median(a):.3f}, per strike "
                  f"{np.round(np.percentile(b / a, [10, 50, 90]), 3)}, geometric mean "
                  f"{math.exp(float(np.mean(np.log(b / a)))):.3f}")
            print("\nstrike set by action (medians):\n\n| action | strikes | travel, Fetch-v4 "
                  "| travel, ours | per strike, ours / Fetch-v4 |\n|---|---:|---:|---:|---:|")
            acts = np.array([s for s, _ in F.strike_set(args.strikes)])
            for lo in np.arange(0.3, 1.0, 0.1):
                m = (acts >= lo - 1e-9) & (acts < lo + 0.1 - 1e-9)
                if m.any():
                    print(f"| {lo:.1f}-{lo + 0.1:.1f} | {m.sum()} | {np.median(a[m]) * 100:.1f} cm | "
                          f"{np.median(b[m]) * 100:.1f} cm | {np.median(b[m] / a[m]):.3f} |")
    r = res["ours"]["strike"]
    print("\nours, SlideV4 strikes by the most finger-puck contact points during the strike:")
    for n in sorted(set(int(x) for x in r[:, 3])):
        m = r[:, 3] == n
        extra = ""
        if not args.ours_only:
            lr = r[m, 1] / res["v4"]["strike"][m, 1]
            extra = f", launch / Fetch-v4's {np.nanmedian(lr):.3f}"
        print(f"  {n} points: {m.sum()} strikes, launch median {np.nanmedian(r[m, 1]):.3f} m/s"
              + extra)
    return 0


def _fit(F, sims, args, argv, t0) -> int:
    """The launch set on Fetch-v4 once, then on ours with each finger contact."""
    from bullet_envs.fetch import tasks
    strikes = launch_set(args.launch_strikes, args.launch_seed)
    ref = launch_strikes(F, "v4", strikes) if "v4" in sims else None
    base = tasks.SLIDE
    rows = []
    for k, c in args.fit_fingers:
        set_slide_task(dataclasses.replace(base, finger_contact=(k, c)))
        o = launch_strikes(F, "ours", strikes)
        if ref is None:
            rows.append(f"| {k:,.0f} / {c:g} | {np.median(o[:, 0]):.3f} m/s | "
                        f"{np.median(o[:, 1]) * 100:.1f} cm | - | - | - |")
            continue
        lr, tr = np.log(o[:, 0] / ref[:, 0]), np.log(o[:, 1] / ref[:, 1])
        rows.append(f"| {k:,.0f} / {c:g} | {np.median(o[:, 0]):.3f} m/s | "
                    f"{np.median(o[:, 1]) * 100:.1f} cm | {math.exp(lr.mean()):.3f} | "
                    f"{math.sqrt(float((lr ** 2).mean())):.3f} | {math.exp(np.median(tr)):.3f} |")
    set_slide_task(base)
    print(_command(argv))
    print(f"launch set: {args.launch_strikes} strikes (seed {args.launch_seed}), "
          f"{time.perf_counter() - t0:.0f} s")
    if ref is not None:
        print(f"Fetch-v4: launch median {np.median(ref[:, 0]):.3f} m/s, travel after "
              f"{LAUNCH_STEPS} steps median {np.median(ref[:, 1]) * 100:.1f} cm")
    print("\n| finger contact on ours (N/m / N s/m) | launch, median | travel, median "
          "| launch / Fetch-v4's (geometric mean) | its rms log | travel / Fetch-v4's "
          "(median) |")
    print("|---|---:|---:|---:|---:|---:|")
    print("\n".join(rows))
    return 0


def _fit_glide(F, args, argv, t0) -> int:
    """The creep law's shape from each launch set, averaged; then one overall scale."""
    from bullet_envs.fetch import tasks
    base = tasks.SLIDE
    print(_command(argv))
    print(f"finger contact on ours: {base.finger_contact}; launch sets of seeds "
          f"{GLIDE_SEEDS}, {args.launch_strikes} strikes each, {GLIDE_STEPS} steps")
    sets, shapes = [], []
    for seed in GLIDE_SEEDS:
        strikes = launch_set(args.launch_strikes, seed)
        ref = launch_traces(F, "v4", strikes, GLIDE_STEPS)[0]
        sets.append((strikes, ref))
        print(f"shape on seed {seed}:")
        shapes.append(fit_glide_shape(F, base, strikes, ref))
        print(f"  law {np.round(shapes[-1][0], 3).tolist()}, gain {shapes[-1][1]:.3f}")
    law = list(np.maximum.accumulate(np.mean([sh[0] for sh in shapes], axis=0)))
    gain = float(np.mean([sh[1] for sh in shapes]))
    print("scale:")
    scale = fit_glide_scale(F, base, law, gain, sets)
    points = [(0.0, 0.0)] + [(v, round(float(scale * a), 3)) for v, a in zip(LAW_KNOTS, law)]
    points.append((0.2, points[-1][1]))
    print(f"\nSLIDE_DECELERATION = {tuple(points)}")
    print(f"SLIDE_FRICTION_GAIN = {scale * gain:.3f}")
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


def _scan(F, sims, args, argv, t0) -> int:
    from bullet_envs.fetch import tasks
    if not 0.0 < args.gap_scan <= 1.0:
        raise SystemExit("--gap-scan ACTION must be in (0, 1]")
    gaps = np.arange(8, 31) / 1000.0
    travel = {sim: gap_scan(F, sim, args.gap_scan, gaps) for sim in sims}
    print(_command(argv))
    print(f"finger contact on ours: {tasks.SLIDE.finger_contact}; strikes at action "
          f"{args.gap_scan} along +x, {time.perf_counter() - t0:.0f} s\n")
    print("| gap | " + " | ".join(f"travel, {sim}" for sim in sims) + " |")
    print("|---:|" + "---:|" * len(sims))
    for i, gap in enumerate(gaps):
        print(f"| {gap * 1000:.0f} mm | " + " | ".join(f"{travel[s][i] * 100:.1f} cm" for s in sims)
              + " |")
    for sim in sims:
        x = travel[sim]
        step = np.abs(np.diff(x)) / x[:-1]
        mid = x[(gaps >= 0.016) & (gaps <= 0.024)].mean()
        print(f"{sim}: change from one mm to the next, median {np.median(step) * 100:.1f}%, "
              f"largest {step.max() * 100:.1f}%; mean travel 8-30 mm {x.mean() * 100:.1f} cm, "
              f"16-24 mm {mid * 100:.1f} cm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
