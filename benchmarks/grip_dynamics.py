"""The grip's motion inside a control step, Fetch-v4 against ours (needs the ``bench``
extra: Gymnasium-Robotics on MuJoCo).

Fetch-v4 moves its mocap target to ``grip + 0.05 a`` at the start of a step and lets a
soft weld pull the arm there over 20 MuJoCo sub-steps of 2 ms. This script

1. fits ``x'' = omega^2 (target - x) - damping x'`` to Fetch-v4's grip-site trajectory at
   every MuJoCo sub-step (random free-space actions on FetchReach-v4, per axis), the
   spring that ``FetchPhysics.weld_omega`` / ``weld_damping`` take;
2. prints, for constant actions along +x, the grip's speed inside each step on Fetch-v4
   and on ours (at our 5 ms sub-steps), and the per-step and per-sub-step position
   residuals of ours on random actions;
3. with ``--write``, records Fetch-v4's constant-action sub-step profiles to
   ``tests/data/fetch_v4_grip_substeps.json`` (the data ``tests/test_fetch_control.py``
   checks ours against without MuJoCo).

    OMP_NUM_THREADS=1 python benchmarks/grip_dynamics.py [--episodes 6] [--write]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import warnings

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, "..", "tests", "data", "fetch_v4_grip_substeps.json")
AMPLITUDES = (0.3, 0.6, 1.0)
MOVE_STEPS, STOP_STEPS = 6, 3


def v4_trace(task: str, actions, seed: int = 0):
    """Fetch-v4's grip-site position after set-up and after every MuJoCo sub-step of
    ``actions`` (as ``env.step`` runs them), with the sub-step length and count."""
    import gymnasium as gym
    import gymnasium_robotics
    import mujoco

    gym.register_envs(gymnasium_robotics)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(f"Fetch{task}-v4")
    env.reset(seed=seed)
    u = env.unwrapped
    m, d = u.model, u.data
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
    out = [d.site_xpos[site].copy()]
    for a in actions:
        u._set_action(np.clip(np.asarray(a, dtype=float), -1.0, 1.0))
        for _ in range(u.n_substeps):
            mujoco.mj_step(m, d)
            out.append(d.site_xpos[site].copy())
        u._step_callback()
    env.close()
    return np.array(out), float(m.opt.timestep), int(u.n_substeps)


def ours_trace(task: str, actions, seed: int = 0, physics=None):
    """The same on ours, at our physics sub-steps."""
    from bullet_envs.fetch import tasks
    from bullet_envs.fetch.base import FetchEnv

    env = FetchEnv(tasks.TASKS[task], physics=physics)
    env.reset(seed=seed)
    r = env.robot
    out = [np.array(r.read()[0])]
    real = r._step_sim

    def record(**kw):
        real(**kw)
        out.append(np.array(r._base_state(r.body, physicsClientId=r.cid)[0]))

    r._step_sim = record
    for a in actions:
        env.step(np.asarray(a, dtype=float))
    env.close()
    return np.array(out), float(env.sim.timestep), int(env.sim.substeps)


def random_actions(rng, steps: int):
    a = rng.uniform(-1.0, 1.0, size=(steps, 4))
    a[:, 3] = 0.0
    a[rng.random(steps) < 0.2, :3] = 0.0     # some stops
    return a


def fit_spring(episodes: int, steps: int = 25, seed: int = 0):
    """Least-squares (omega^2, damping) per axis from Fetch-v4's sub-step trajectories:
    acceleration = omega^2 (target - x) - damping v, by central differences."""
    rng = np.random.default_rng(seed)
    rows = []
    for ep in range(episodes):
        acts = random_actions(rng, steps)
        tr, h, n = v4_trace("Reach", acts, seed=ep)
        for ax in range(3):
            x = tr[:, ax]
            for s in range(steps):
                target = x[s * n] + 0.05 * acts[s, ax]
                for i in range(1, n - 1):
                    j = s * n + i
                    rows.append((ax, target - x[j], (x[j + 1] - x[j - 1]) / (2 * h),
                                 (x[j + 1] - 2 * x[j] + x[j - 1]) / h ** 2))
    R = np.array(rows)
    fits = []
    for ax in range(3):
        r = R[R[:, 0] == ax]
        A = np.c_[r[:, 1], -r[:, 2]]
        (w2, c), *_ = np.linalg.lstsq(A, r[:, 3], rcond=None)
        res = r[:, 3] - A @ np.array([w2, c])
        fits.append((float(np.sqrt(w2)), float(c), float(res.std() / r[:, 3].std())))
    return fits


def constant_profiles():
    """{amplitude: positions (x, y, z) after set-up and every sub-step} on Fetch-v4 for
    ``MOVE_STEPS`` steps of +x action then ``STOP_STEPS`` zero steps."""
    out = {}
    for amp in AMPLITUDES:
        acts = [[amp, 0, 0, 0]] * MOVE_STEPS + [[0, 0, 0, 0]] * STOP_STEPS
        tr, h, n = v4_trace("Reach", acts)
        out[amp] = (tr, h, n)
    return out


def speeds_at(trace, h, times):
    """x-speed (m/s) between consecutive ``times`` (s) of a sub-step trace."""
    t = np.arange(len(trace)) * h
    x = np.interp(times, t, trace[:, 0])
    return np.diff(x) / np.diff(times)


def residuals(episodes: int, steps: int = 25, seed: int = 1, physics=None):
    """Ours against Fetch-v4 on random actions: per-step displacement residual (m) and
    position error at every one of our sub-steps (m)."""
    rng = np.random.default_rng(seed)
    step_err, sub_err = [], []
    for ep in range(episodes):
        acts = random_actions(rng, steps)
        tv, hv, _ = v4_trace("Reach", acts, seed=ep)
        to, ho, no = ours_trace("Reach", acts, seed=ep, physics=physics)
        tv, to = tv - tv[0], to - to[0]
        t = np.arange(len(to)) * ho
        iv = np.stack([np.interp(t, np.arange(len(tv)) * hv, tv[:, k]) for k in range(3)], 1)
        sub_err.append(np.linalg.norm(iv - to, axis=1))
        step_err.append(np.linalg.norm(np.diff(iv[::no], axis=0) - np.diff(to[::no], axis=0),
                                       axis=1))
    return np.concatenate(step_err), np.concatenate(sub_err)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=6, help="random free-space episodes")
    ap.add_argument("--write", action="store_true",
                    help=f"record the constant-action profiles to {os.path.relpath(DATA)}")
    args = ap.parse_args(argv)
    print("command: OMP_NUM_THREADS=1 python benchmarks/grip_dynamics.py "
          + " ".join(sys.argv[1:] if argv is None else argv))

    print("\n1. spring fit to Fetch-v4 (per axis): omega (1/s), damping (1/s), "
          "residual / acceleration rms")
    for ax, (w, c, rel) in zip("xyz", fit_spring(args.episodes)):
        print(f"   {ax}: omega {w:.1f}  damping {c:.1f}  (damping ratio {c / 2 / w:.2f})  "
              f"residual {rel:.3f}")

    from bullet_envs.fetch.base import FetchPhysics
    ph = FetchPhysics()
    print(f"\n2. x-speed inside each step (m/s) at our sub-steps; ours: weld_omega "
          f"{ph.weld_omega}, weld_damping {ph.weld_damping}")
    prof = constant_profiles()
    for amp, (tr, hv, nv) in prof.items():
        acts = [[amp, 0, 0, 0]] * MOVE_STEPS + [[0, 0, 0, 0]] * STOP_STEPS
        to, ho, no = ours_trace("Reach", acts)
        times = np.arange(len(to)) * ho
        sv, so = speeds_at(tr - tr[0], hv, times), np.diff(to[:, 0]) / ho
        print(f"   action {amp}:")
        for s in (0, 1, MOVE_STEPS - 1, MOVE_STEPS):
            seg = slice(s * no, (s + 1) * no)
            print(f"     step {s}  v4  " + " ".join(f"{v:+.2f}" for v in sv[seg]))
            print("             ours " + " ".join(f"{v:+.2f}" for v in so[seg]))
    step_err, sub_err = residuals(args.episodes)
    print(f"\n   random actions, {args.episodes} episodes: per-step displacement residual "
          f"median {1000 * np.median(step_err):.2f} mm (90th pct "
          f"{1000 * np.percentile(step_err, 90):.2f}); position error at every sub-step "
          f"median {1000 * np.median(sub_err):.2f} mm")

    if args.write:
        data = {"about": "Fetch-v4 (Gymnasium-Robotics FetchReach-v4 on MuJoCo) grip-site "
                         "position after set-up and after every MuJoCo sub-step, for "
                         f"{MOVE_STEPS} steps of action (a, 0, 0, 0) then {STOP_STEPS} "
                         "zero steps; recorded by benchmarks/grip_dynamics.py --write",
                "substep_s": next(iter(prof.values()))[1],
                "substeps_per_step": next(iter(prof.values()))[2],
                "profiles": {str(a): tr.round(7).tolist() for a, (tr, _, _) in prof.items()}}
        from misc.core.fsio import atomic_open

        with atomic_open(DATA, "w") as f:
            json.dump(data, f)
        print(f"\nwrote {os.path.relpath(DATA)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
