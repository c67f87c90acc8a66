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

    OMP_NUM_THREADS=1 python benchmarks/slide_strikes.py --episodes 60 --strikes 60
    OMP_NUM_THREADS=1 python benchmarks/slide_strikes.py --finger-contact 6000 60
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
    """Make ``bullet_envs/FetchSlide-v0`` (built after this call) use the ``FetchTask``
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
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.strikes < 0 or args.hold < 1:
        ap.error("--episodes must be >= 1, --strikes >= 0 and --hold >= 1")
    if args.finger_contact is not None and min(args.finger_contact) <= 0:
        ap.error("--finger-contact K C must both be positive")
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
                  f"{np.round(np.percentile(b / a, [10, 50, 90]), 3)}")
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
