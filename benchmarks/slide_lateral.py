"""Why the held-out Slide controllers land closer to the line on ours (issue 23, finding (b)).

Measures, changes nothing. The strikes of the three held-out Slide controllers
(``heldout_controllers.SlideSlowPush``, ``SlideFastFlick``, ``SlideHighStrike``: their own
gap, grip height and strike steps) are made from a controlled start in both simulators,
as ``slide_strikes.launch_traces`` does: after ``SETTLE`` still steps from
``reset(seed=k)`` the grip is brought to the controller's height over the puck's centre,
the puck is put at rest ``GAP`` in front of the leading corner of the closed fingers on
the strike line (direction ``phi``), and struck at action ``s`` for ``STEPS`` steps, then
left until the 50th step. Strikes: ``s`` over the controller's table range, ``phi`` in
-0.6..0.6 rad (a golden-ratio walk), the same strikes in both simulators.

Recorded at every physics sub-step (by wrapping the sub-step call; the physics is not
changed): the finger-puck contacts and their force (world frame), so the contact's
duration, the impulse and its direction against the strike line, and the contact point's
offset from the line through the puck's centre. At every env step: the puck's position,
tilt and angular velocity, and the grip's position. Per strike, from those:

- ``lateral``: the puck's final offset from the strike line (+ to the left), cm;
- ``launch``: the angle of the puck's velocity to the strike line at the end of the
  contact, mrad, and ``glide``: the final offset less the launch line's (the bend of the
  glide), cm;
- ``spin``: the puck's angular velocity about z after the contact, rad/s; ``tilt``: its
  largest tilt, mrad;
- ``impulse``: its angle to the strike line (mrad) and magnitude (N s); ``contact``: the
  number of sub-steps in contact; ``offset``: the impulse-weighted contact point's offset
  from the puck's centre line, mm; ``grip``: the grip's largest sideways departure from the
  strike line during the strike, mm.

``--episodes N`` also runs the controllers' own episodes (seeds 0..N-1) recorded the same
way from their strike, with each quantity split by the puck-goal direction into a
systematic part and the scatter about it, and a table by the strike's own direction.
Diagnostic variants of ours (nothing in ``bullet_envs`` or ``assets`` is changed; the
gripper variants load a temporary copy of its URDF): ``--grow-fingers G`` (finger boxes
grown outwards by G), ``--round-fingers R`` (outer vertical edges rounded to R),
``--finger-contact K D`` and ``--finger-margin M``.

Needs the bench extra. Prints the figures and the command; ``--json PATH`` saves them.

    OMP_NUM_THREADS=1 python benchmarks/slide_lateral.py --strikes 60
    OMP_NUM_THREADS=1 python benchmarks/slide_lateral.py --no-strikes --episodes 300
    OMP_NUM_THREADS=1 python benchmarks/slide_lateral.py --no-strikes --episodes 300 \
        --controllers SlideFastFlick --grow-fingers 0.001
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fidelity as fd  # noqa: E402

SETTLE = 5
STEPS = 50
PHI = 0.6


def strike_list(cls, n, seed=0):
    """``n`` (action, direction) pairs: actions over the controller's table, directions
    -PHI..PHI, a golden-ratio walk (any prefix is spread out)."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    lo, hi = min(cls.S), max(cls.S)
    return [(lo + (hi - lo) * (((k + seed) * g) % 1.0),
             -PHI + 2 * PHI * (((k + seed) * g * g + 0.5) % 1.0)) for k in range(n)]


def signed_offset(points, origin, u):
    """Offsets of ``points`` (n, 2) from the line through ``origin`` along unit ``u``, +
    to the left."""
    d = np.asarray(points, float) - np.asarray(origin, float)
    return d @ np.array([-u[1], u[0]])


def angle_to(v, u):
    """Angle (rad) of the vector ``v`` to the unit ``u``, + to the left."""
    return math.atan2(u[0] * v[1] - u[1] * v[0], u[0] * v[0] + u[1] * v[1])


class _Recorder:
    """Per sub-step: the finger-puck contact force (world, on the puck) and point."""

    def __init__(self):
        self.rows = []   # (step, force xyz, point xyz, normal xyz, depth, points) per sub-step

    def add(self, step, force, point, normal=(np.nan,) * 3, depth=np.nan, points=0,
            vel=(np.nan,) * 2):
        self.rows.append((step, *force, *point, *normal, depth, points, *vel))


def _hook_v4(env, rec, state):
    import mujoco
    u = env.unwrapped
    m, d = u.model, u.data
    fingers = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in (
        "robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link")}
    puck = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object0")
    qv = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object0:joint")]
    f6 = np.zeros(6)

    def step(action):
        for _ in range(u.n_substeps):
            mujoco.mj_step(m, d)
            tot, pt, w, nrm, depth, npts = np.zeros(3), np.zeros(3), 0.0, np.zeros(3), 0.0, 0
            for i in range(d.ncon):
                c = d.contact[i]
                pair = {c.geom1, c.geom2}
                if puck in pair and pair & fingers:
                    mujoco.mj_contactForce(m, d, i, f6)
                    sign = -1.0 if c.geom1 == puck else 1.0   # the puck's force, normal into it
                    f = sign * (c.frame.reshape(3, 3).T @ f6[:3])
                    tot += f
                    pt += c.pos * np.linalg.norm(f)
                    w += np.linalg.norm(f)
                    nrm += sign * np.array(c.frame[:3]) * max(f6[0], 0.0)
                    depth = max(depth, -c.dist)
                    npts += 1
            if w > 0:
                rec.add(state["step"], tot, pt / w, nrm, depth, npts, d.qvel[qv:qv + 2].copy())
    u._mujoco_step = step
    return m.opt.timestep


def _hook_ours(env, rec, state):
    import pybullet
    u = env.unwrapped
    robot, obj, cid = u.robot, u.object, u.robot.cid
    plain = robot._step_sim

    def step(**kw):
        plain(**kw)
        tot, pt, w, nrm, depth, npts = np.zeros(3), np.zeros(3), 0.0, np.zeros(3), 0.0, 0
        for c in pybullet.getContactPoints(robot.body, obj, physicsClientId=cid):
            n = np.array(c[7])   # normal on B (the puck), from B to A
            f = -n * c[9] - np.array(c[11]) * c[10] - np.array(c[13]) * c[12]
            tot += f
            pt += np.array(c[6]) * np.linalg.norm(f)
            w += np.linalg.norm(f)
            nrm += -n * c[9]
            depth = max(depth, -c[8])
            npts += 1
        if w > 0:
            rec.add(state["step"], tot, pt / w, nrm, depth, npts,
                    pybullet.getBaseVelocity(obj, physicsClientId=cid)[0][:2])
    robot._step_sim = step
    return u.sim.timestep


def puck_state(env, sim):
    """(position (3,), quaternion xyzw, angular velocity (3,), world) of the puck."""
    u = env.unwrapped
    if sim == "ours":
        pos, q = u.sim.p.getBasePositionAndOrientation(u.object)
        _, w = u.sim.p.getBaseVelocity(u.object)
        return np.array(pos), np.array(q), np.array(w)
    import mujoco
    bid = mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_BODY, "object0")
    v = np.zeros(6)
    mujoco.mj_objectVelocity(u.model, u.data, mujoco.mjtObj.mjOBJ_BODY, bid, v, 0)
    qw = u.data.xquat[bid]
    return u.data.xpos[bid].copy(), np.array([qw[1], qw[2], qw[3], qw[0]]), v[:3].copy()


def tilt(q):
    """Angle (rad) between the body's z axis and the world's, from a quaternion xyzw."""
    x, y, _, _ = q
    return 2.0 * math.asin(min(1.0, math.sqrt(x * x + y * y)))


def one_strike(env, sim, k, s, phi, cls, rec, state, dt):
    height = env.unwrapped.height_offset if sim == "v4" else env.unwrapped.task.height_offset
    obs, _ = env.reset(seed=k)
    state["step"] = -1
    for _ in range(SETTLE):
        obs = env.step(np.zeros(4))[0]
    for _ in range(6):
        err = height + cls.DZ - obs["observation"][2]
        obs = env.step(np.array([0.0, 0.0, float(np.clip(err / 0.05, -1.0, 1.0)), 0.0]))[0]
    for _ in range(3):
        obs = env.step(np.zeros(4))[0]
    grip = obs["observation"][:3].copy()
    u = np.array([math.cos(phi), math.sin(phi)])
    start = grip[:2] + fd.finger_corner(u) + u * (fd.PUCK_RADIUS + cls.GAP)
    obs = fd.place_object(env, sim, (start[0], start[1], height))
    rec.rows = []
    puck, grips, spins, tilts = [start.copy()], [grip[:2].copy()], [], []
    for t in range(STEPS - SETTLE - 9):
        state["step"] = t
        a = np.array([s * u[0], s * u[1], 0.0, 0.0]) if t < cls.STEPS else np.zeros(4)
        obs = env.step(a)[0]
        p, q, w = puck_state(env, sim)
        puck.append(p[:2].copy())
        grips.append(obs["observation"][:2].copy())
        spins.append(w)
        tilts.append(tilt(q))
    out = analyse(puck, grips, spins, tilts, rec.rows, u, cls.STEPS, dt)
    out.update(s=s, phi=phi)
    return out


def analyse(puck, grips, spins, tilts, rows, u, strike_steps, dt):
    """The per-strike figures (see the module doc) from the puck's xy path (from the
    strike's start), the grip's xy, the puck's angular velocity and tilt per step, and the
    contact rows (step, force xyz, point xyz) with steps counted from the strike's start."""
    puck, grips, spins = np.array(puck), np.array(grips), np.array(spins)
    start, grip = puck[0], grips[0]
    lat = signed_offset(puck, start, u)
    rows = np.array(rows) if len(rows) else np.zeros((0, 14))
    out = dict(travel=float(np.linalg.norm(puck[-1] - start)), lateral=float(lat[-1]),
               contact=int(len(rows)))
    end = int(rows[:, 0].max()) + 1 if len(rows) else strike_steps   # step after the last contact
    end = min(end, len(puck) - 4)
    v = puck[end + 3] - puck[end]
    n = np.array([-u[1], u[0]])
    if len(rows) and np.linalg.norm(rows[-1, 12:14]) > 1e-4:
        out["launch"] = angle_to(rows[-1, 12:14], u)   # the puck's velocity as contact ends
    else:
        out["launch"] = float("nan")
    if np.linalg.norm(v) > 1e-4:
        out["launch_3"] = angle_to(v, u)
        e = v / np.linalg.norm(v)
        out["glide"] = float(lat[-1] - (lat[end] + np.linalg.norm(puck[-1] - puck[end]) * (e @ n)))
    else:
        out["launch_3"] = out["glide"] = float("nan")
    out["spin"] = float(spins[min(end, len(spins) - 1), 2])
    out["spin_mid"] = float(spins[min(end + 10, len(spins) - 1), 2])
    out["tilt"] = float(max(tilts))
    out["tilt_rate"] = float(np.abs(spins[:, :2]).max())
    if len(rows):
        imp = rows[:, 1:3].sum(axis=0) * dt
        out["impulse"] = float(np.linalg.norm(imp))
        out["impulse_angle"] = angle_to(imp, u)
        wts = np.linalg.norm(rows[:, 1:3], axis=1)
        pk = puck[np.clip(rows[:, 0].astype(int), 0, len(puck) - 1)]
        out["offset_rel"] = float(np.average(signed_offset(rows[:, 4:6], 0, u)
                                             - signed_offset(pk, 0, u), weights=wts))
        nsum = rows[:, 7:9].sum(axis=0)
        out["normal_angle"] = angle_to(nsum, u) if np.linalg.norm(nsum) > 0 else float("nan")
        out["depth"] = float(rows[:, 10].max())
        out["points"] = float(rows[:, 11].max())
        out["friction_share"] = float(np.linalg.norm(rows[:, 1:3].sum(axis=0) - nsum)
                                      / max(np.linalg.norm(rows[:, 1:3].sum(axis=0)), 1e-12))
    else:
        out.update(impulse=0.0, impulse_angle=float("nan"), offset_rel=float("nan"),
                   normal_angle=float("nan"), depth=float("nan"), points=0.0,
                   friction_share=float("nan"))
    dev = signed_offset(grips[:strike_steps + 2], grip, u)
    out["grip"] = float(np.abs(dev).max())
    out["grip_dev"] = float(dev[np.argmax(np.abs(dev))])
    return out


def run(sim, cls, strikes, seed0=0):
    env = fd.make("Slide", sim)
    if sim == "ours" and FINGER_MARGIN is not None:
        _set_finger_margin(env)
    rec, state = _Recorder(), {"step": -1}
    dt = (_hook_v4 if sim == "v4" else _hook_ours)(env, rec, state)
    out = [one_strike(env, sim, seed0 + k, s, phi, cls, rec, state, dt)
           for k, (s, phi) in enumerate(strikes)]
    env.close()
    return out


def episode(env, sim, seed, cls, rec, state, dt):
    """One controller episode from ``reset(seed)``, recorded from the strike's start:
    :func:`analyse`'s figures against the strike's own line, plus the final offset from
    the start-goal line (``goal_lateral``), success, the aim's turn from the puck-goal
    direction (``aim``) and the grip's state when the strike starts (``lineup``: sideways
    error from the strike's spot, mm-scale in m; ``grip_speed``: m/s)."""
    pol = cls()
    obs, _ = env.reset(seed=seed)
    pol.reset()
    o0, goal = obs["observation"][3:5].copy(), obs["desired_goal"][:2].copy()
    state["step"] = -1
    t0, info, rec.rows = None, {}, []
    puck, grips, spins, tilts, extra = [], [], [], [], {}
    for t in range(STEPS):
        a = pol(obs)
        if t0 is None and pol.strike is not None:
            t0 = t
            u = pol.strike[0]
            extra["s"] = pol.strike[1]
            o = obs["observation"]
            d = goal - o[3:5]
            extra["aim"] = angle_to(u, d / np.linalg.norm(d))
            extra["grip_speed"] = float(np.linalg.norm(o[20:22]) / fd.DT)
            extra["grip_speed_z"] = float(o[22] / fd.DT)
            extra["above"] = float(o[2] - o[5])
            corner = fd.finger_corner(u)
            spot = o[3:5] - u * (fd.PUCK_RADIUS + cls.GAP) - corner
            extra["lineup"] = float((o[:2] - spot) @ np.array([-u[1], u[0]]))
            extra["puck_speed"] = float(np.linalg.norm(o[14:16] + o[20:22]) / fd.DT)
            p, q, w = puck_state(env, sim)
            extra["spin0"] = float(w[2])
            extra["tilt0"] = tilt(q)
            puck.append(p[:2].copy())
            grips.append(o[:2].copy())
            rec.rows = []
        if t0 is not None:
            state["step"] = t - t0
        obs, _, _, _, info = env.step(a)
        if t0 is not None:
            p, q, w = puck_state(env, sim)
            puck.append(p[:2].copy())
            grips.append(obs["observation"][:2].copy())
            spins.append(w)
            tilts.append(tilt(q))
    d0 = goal - o0
    g = d0 / np.linalg.norm(d0)
    out = dict(seed=seed, success=float(info["is_success"]), phi_goal=math.atan2(g[1], g[0]),
               goal_lateral=float(signed_offset(obs["observation"][3:5][None], o0, g)[0]),
               goal_along=float((obs["observation"][3:5] - goal) @ g))
    if t0 is None or len(puck) < 6:
        out["struck"] = False
        return out
    out.update(analyse(puck, grips, spins, tilts, rec.rows, pol.strike[0], cls.STEPS, dt))
    out.update(extra, struck=True, t0=t0)
    return out


FINGER_MARGIN = None   # --finger-margin: a diagnostic collision margin of ours' finger links


def _set_finger_margin(env):
    u = env.unwrapped
    for link in (0, 1):
        u.sim.p.changeDynamics(u.robot.body, link, collisionMargin=FINGER_MARGIN)


def run_episodes(sim, cls, seeds):
    env = fd.make("Slide", sim)
    if sim == "ours" and FINGER_MARGIN is not None:
        _set_finger_margin(env)
    rec, state = _Recorder(), {"step": -1}
    dt = (_hook_v4 if sim == "v4" else _hook_ours)(env, rec, state)
    out = [episode(env, sim, k, cls, rec, state, dt) for k in seeds]
    env.close()
    return out


EPISODE_FIELDS = (("goal_lateral", "final offset from the start-goal line, cm", 100, 2),
                  ("aim", "aim turned from the puck-goal direction, mrad", 1000, 1),
                  ("lineup", "grip's sideways line-up error at the strike, mm", 1000, 2),
                  ("grip_speed", "grip speed (xy) at the strike, m/s", 1, 3),
                  ("grip_speed_z", "grip vertical speed at the strike, m/s", 1, 3),
                  ("above", "grip over the puck centre at the strike, mm", 1000, 1),
                  ("puck_speed", "puck speed at the strike, m/s", 1, 3),
                  ("spin0", "puck spin at the strike, rad/s", 1, 2),
                  ("tilt0", "puck tilt at the strike, mrad", 1000, 1))


BINS = 8   # bins of the puck-goal direction for the systematic part


def decompose(pairs):
    """Each simulator's quantities split into a systematic part (the median within a bin
    of the puck-goal direction, ``BINS`` bins of equal count) and the scatter about it
    (the sd of the rest); per metre of travel where the quantity is an offset."""
    phi = np.array([a["phi_goal"] for a, _ in pairs])
    edges = np.quantile(phi, np.linspace(0, 1, BINS + 1))
    k = np.clip(np.searchsorted(edges, phi, side="right") - 1, 0, BINS - 1)
    print(f"  split by the puck-goal direction ({BINS} bins of "
          f"{len(phi) // BINS}): systematic part (sd over bins of the bin medians) and the "
          "scatter within bins (sd of the rest)")
    for key, label, f in (("goal_lateral", "final offset from the start-goal line, cm", 100),
                          ("lateral", "offset from the strike line, cm", 100),
                          ("launch", "launch angle, mrad", 1000),
                          ("launch_3", "direction over 3 steps after the contact, mrad", 1000),
                          ("glide", "bend of the glide, cm", 100),
                          ("impulse_angle", "impulse angle, mrad", 1000),
                          ("normal_angle", "contact normal angle, mrad", 1000),
                          ("grip_dev", "grip's signed sideways departure, mm", 1000)):
        row = []
        for sim, col in (("Fetch-v4", 0), ("ours", 1)):
            x = np.array([p[col].get(key, np.nan) for p in pairs], float) * f
            ok = ~np.isnan(x)
            med = np.array([np.median(x[ok & (k == b)]) if (ok & (k == b)).any() else np.nan
                            for b in range(BINS)])
            rest = x[ok] - med[k[ok]]
            row.append(f"{sim} systematic {np.nanstd(med):.2f}, scatter {rest.std():.2f} "
                       f"(bin medians {' '.join(f'{m:+.1f}' for m in med)})")
        print(f"    {label}: " + "; ".join(row))


DIRS = ((-0.7, -0.35), (-0.35, -0.15), (-0.15, 0.0), (0.0, 0.15), (0.15, 0.35), (0.35, 0.7))


def by_direction(pairs):
    """Medians by the strike's own direction (rad from +x, the puck-goal direction turned
    by the aim): launch, impulse and contact-normal angles to the strike line (mrad)."""
    th = np.array([a["phi_goal"] + a["aim"] for a, _ in pairs])
    print("  by strike direction (rad from +x): launch (over the 3 steps after) / impulse / "
          "contact normal angle to the strike line, mrad, median; deepest penetration, mm")
    for lo, hi in DIRS:
        m = (th >= lo) & (th < hi)
        if not m.any():
            continue
        cells = []
        for sim, col in (("Fetch-v4", 0), ("ours", 1)):
            med = {k: np.nanmedian([p[col].get(k, np.nan) for p, keep in zip(pairs, m) if keep])
                   for k in ("launch", "launch_3", "impulse_angle", "normal_angle", "depth")}
            cells.append(f"{sim} {1000 * med['launch']:+.0f} ({1000 * med['launch_3']:+.0f}) / "
                         f"{1000 * med['impulse_angle']:+.0f}"
                         f" / {1000 * med['normal_angle']:+.0f}, {1000 * med['depth']:.2f}")
        print(f"    {lo:+.2f}..{hi:+.2f} ({m.sum()}): " + "; ".join(cells))


def report_episodes(res):
    for name, by_sim in res.items():
        v = [r for r in by_sim["v4"]]
        o = [r for r in by_sim["ours"]]
        both = [(a, b) for a, b in zip(v, o) if a.get("struck") and b.get("struck")]
        print(f"\n{name}, controller episodes ({len(v)} seeds, {len(both)} struck in both; "
              "median (|median|, sd)):")
        print(f"  success: Fetch-v4 {100 * np.mean([r['success'] for r in v]):.1f}%, ours "
              f"{100 * np.mean([r['success'] for r in o]):.1f}%")
        for key, label, f, nd in EPISODE_FIELDS + FIELDS:
            print(f"  {label}: Fetch-v4 {_q([a[key] for a, _ in both], f, nd)}; ours "
                  f"{_q([b[key] for _, b in both], f, nd)}")
        decompose(both)
        by_direction(both)
        for sim, col in (("Fetch-v4", 0), ("ours", 1)):
            rs = [p[col] for p in both]
            lat = np.array([r["lateral"] for r in rs])
            pred = np.array([math.sin(r["launch"]) * r["travel"] for r in rs])
            ok = ~np.isnan(pred)
            print(f"  {sim}: sd of the offset from the strike line {100 * lat.std():.2f} cm;"
                  f" of launch angle x travel {100 * pred[ok].std():.2f}; of the rest (glide)"
                  f" {100 * (lat[ok] - pred[ok]).std():.2f}")


FINGER_BOX = '<collision><origin xyz="0 0 0.02" rpy="0 0 0"/><geometry><box size="0.027 0.014 0.077"/></geometry></collision>'


def rounded_finger_collisions(r, side):
    """URDF collision elements of one closed finger (box 27 x 14 x 77 mm at z 0.02 in its
    link frame) with its two outer vertical edges (``side`` +1: the finger at +y) rounded
    to radius ``r``; the same outline otherwise."""
    def box(x, y, z, sx, sy):
        return (f'<collision><origin xyz="{x:.6f} {y:.6f} {z}" rpy="0 0 0"/><geometry>'
                f'<box size="{sx:.6f} {sy:.6f} 0.077"/></geometry></collision>')
    out = [box(0.0, 0.0, 0.02, 0.027 - 2 * r, 0.014),
           box(0.0, -side * r / 2, 0.02, 0.027, 0.014 - r)]
    for sx in (1, -1):
        out.append(f'<collision><origin xyz="{sx * (0.0135 - r):.6f} {side * (0.007 - r):.6f} '
                   f'0.02" rpy="0 0 0"/><geometry><cylinder radius="{r}" length="0.077"/>'
                   '</geometry></collision>')
    return "".join(out)


def grown_finger_collisions(g, side):
    """One closed finger's collision box grown by ``g`` (m) outwards: by ``g`` on its front
    and back faces (x) and its outer face (y), so that the box's rounded edges (PyBullet's
    collision margin rounds a box's edges to the margin's radius) are centred on the
    nominal sharp edges when ``g`` is the margin."""
    return (f'<collision><origin xyz="0 {side * g / 2:.6f} 0.02" rpy="0 0 0"/><geometry>'
            f'<box size="{0.027 + 2 * g:.6f} {0.014 + g:.6f} 0.077"/></geometry></collision>')


def use_rounded_fingers(r):
    """A diagnostic variant: our envs built after this call load a copy of the gripper URDF
    whose fingers' outer vertical edges are rounded to radius ``r`` (m). Nothing in
    ``bullet_envs`` is changed; the copy lives in a temporary folder."""
    return use_finger_collisions(lambda side: rounded_finger_collisions(r, side), "rounded")


def use_finger_collisions(make, name):
    """Our envs built after this call load a temporary copy of the gripper URDF with each
    finger's collision box replaced by ``make(side)`` (side +1: the finger at +y)."""
    import tempfile
    from bullet_envs import sim as bsim
    src = Path(bsim.asset_path("fetch/fetch_gripper.urdf")).read_text()
    head, rest = src.split('<link name="r_gripper_finger_link">', 1)
    r_part, l_part = rest.split('<link name="l_gripper_finger_link">', 1)
    if r_part.count(FINGER_BOX) != 1 or l_part.count(FINGER_BOX) != 1:
        raise RuntimeError("the gripper URDF's finger collision boxes are not as expected")
    text = (head + '<link name="r_gripper_finger_link">' + r_part.replace(FINGER_BOX, make(1))
            + '<link name="l_gripper_finger_link">' + l_part.replace(FINGER_BOX, make(-1)))
    path = Path(tempfile.mkdtemp()) / f"fetch_gripper_{name}.urdf"
    path.write_text(text)
    plain = bsim.BulletSim.load_urdf

    def load_urdf(self, relative, *a, **kw):
        if relative == "fetch/fetch_gripper.urdf":
            self.check_open()
            pos = kw.get("base_pos", a[0] if a else (0, 0, 0))
            orn = kw.get("base_orn", a[1] if len(a) > 1 else (0, 0, 0, 1))
            return self.p.loadURDF(str(path), basePosition=list(pos), baseOrientation=list(orn),
                                   flags=self.p.URDF_USE_IMPLICIT_CYLINDER)
        return plain(self, relative, *a, **kw)
    bsim.BulletSim.load_urdf = load_urdf
    return path


def _q(x, f=1.0, nd=1):
    x = np.asarray([v for v in x if not (isinstance(v, float) and math.isnan(v))], float) * f
    if not len(x):
        return "-"
    return (f"{np.median(x):+.{nd}f} (|.| {np.median(abs(x)):.{nd}f}, sd {x.std():.{nd}f})")


FIELDS = (("lateral", "final offset from the strike line, cm", 100, 2),
          ("launch", "launch angle to the line (the puck's velocity as contact ends), mrad",
           1000, 1),
          ("launch_3", "the puck's direction over the 3 steps after the contact, mrad", 1000, 1),
          ("glide", "bend of the glide, cm", 100, 2),
          ("impulse_angle", "impulse angle to the line, mrad", 1000, 1),
          ("normal_angle", "contact normal (normal-force weighted) angle to the line, mrad",
           1000, 1),
          ("friction_share", "friction's share of the impulse (|impulse - normal part| / |impulse|)",
           1, 2),
          ("depth", "deepest finger-puck penetration, mm", 1000, 2),
          ("points", "most finger-puck contact points at once", 1, 0),
          ("offset_rel", "contact point off the puck's centre line, mm", 1000, 2),
          ("grip", "grip's largest sideways departure in the strike, mm", 1000, 2),
          ("spin", "spin about z after the contact, rad/s", 1, 2),
          ("spin_mid", "spin about z 10 steps later, rad/s", 1, 2),
          ("tilt", "largest tilt, mrad", 1000, 1),
          ("tilt_rate", "largest roll/pitch rate, rad/s", 1, 2),
          ("impulse", "impulse, N s", 1, 3),
          ("contact", "sub-steps in contact", 1, 0),
          ("travel", "travel, cm", 100, 1))


def report(res):
    for name, by_sim in res.items():
        print(f"\n{name} ({len(by_sim['v4'])} strikes; median (|median|, sd)):")
        for key, label, f, nd in FIELDS:
            print(f"  {label}: Fetch-v4 {_q([r[key] for r in by_sim['v4']], f, nd)}; ours "
                  f"{_q([r[key] for r in by_sim['ours']], f, nd)}")
        v, o = by_sim["v4"], by_sim["ours"]
        lat = np.array([[a["lateral"], b["lateral"]] for a, b in zip(v, o)])
        launch = np.array([[a["launch"], b["launch"]] for a, b in zip(v, o)])
        travel = np.array([[a["travel"], b["travel"]] for a, b in zip(v, o)])
        print(f"  per strike: corr(lateral v4, ours) {np.corrcoef(lat.T)[0, 1]:+.2f}; "
              f"lateral per metre of travel, median |.| Fetch-v4 "
              f"{100 * np.median(abs(lat[:, 0]) / travel[:, 0]):.2f} cm/m, ours "
              f"{100 * np.median(abs(lat[:, 1]) / travel[:, 1]):.2f}")
        # what part of the final offset the launch angle explains
        for sim, col in (("Fetch-v4", 0), ("ours", 1)):
            rs = v if col == 0 else o
            pred = np.array([math.sin(r["launch"]) * r["travel"] for r in rs])
            ok = ~np.isnan(pred)
            resid = lat[ok, col] - pred[ok]
            print(f"  {sim}: sd of the final offset {100 * lat[:, col].std():.2f} cm; of "
                  f"launch angle x travel {100 * pred[ok].std():.2f} cm; of the rest (glide) "
                  f"{100 * resid.std():.2f} cm")
        phi = np.array([r["phi"] for r in v])
        for lo, hi in ((-0.6, -0.2), (-0.2, 0.2), (0.2, 0.6)):
            m = (phi >= lo) & (phi < hi)
            print(f"  direction {lo:+.1f}..{hi:+.1f} rad ({m.sum()}): lateral median Fetch-v4 "
                  f"{100 * np.median(lat[m, 0]):+.2f} cm, ours {100 * np.median(lat[m, 1]):+.2f};"
                  f" launch Fetch-v4 {1000 * np.nanmedian(launch[m, 0]):+.1f} mrad, ours "
                  f"{1000 * np.nanmedian(launch[m, 1]):+.1f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--strikes", type=int, default=60)
    ap.add_argument("--controllers", nargs="+",
                    default=["SlideSlowPush", "SlideFastFlick", "SlideHighStrike"])
    ap.add_argument("--episodes", type=int, default=0,
                    help="also run this many controller episodes (seeds 0..) per controller")
    ap.add_argument("--no-strikes", action="store_true", help="controller episodes only")
    ap.add_argument("--finger-contact", nargs=2, type=float, metavar=("K", "D"),
                    help="a diagnostic variant: ours with this finger-puck contact stiffness "
                         "(N/m) and damping (N s/m) instead of tasks.SLIDE_FINGER_CONTACT")
    ap.add_argument("--round-fingers", type=float, metavar="R",
                    help="a diagnostic variant: ours with the fingers' outer vertical edges "
                         "rounded to radius R (m), from a temporary copy of the gripper URDF")
    ap.add_argument("--finger-margin", type=float, metavar="M",
                    help="a diagnostic variant: ours with the finger links' collision margin "
                         "set to M (m; PyBullet's URDF default is 0.001, which rounds the "
                         "boxes' edges to that radius) on the live env")
    ap.add_argument("--grow-fingers", type=float, metavar="G",
                    help="a diagnostic variant: ours with each finger's collision box grown "
                         "outwards by G (m), from a temporary copy of the gripper URDF")
    ap.add_argument("--json", help="save the per-strike figures here")
    args = ap.parse_args(argv)
    print("command: OMP_NUM_THREADS=1 python benchmarks/slide_lateral.py "
          + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])),
          flush=True)
    fd.load_fetch_v4()
    hc = fd.load_heldout()
    if args.finger_margin is not None:
        global FINGER_MARGIN
        FINGER_MARGIN = args.finger_margin
        print(f"ours with the finger links' collision margin {FINGER_MARGIN} m (a diagnostic "
              "variant)")
    if args.grow_fingers:
        print(f"ours with the finger boxes grown outwards by {args.grow_fingers} m (a diagnostic "
              "variant): " + str(use_finger_collisions(
                  lambda side: grown_finger_collisions(args.grow_fingers, side), "grown")))
    if args.round_fingers:
        print(f"ours with the fingers' outer vertical edges rounded to {args.round_fingers} m "
              f"(a diagnostic variant): {use_rounded_fingers(args.round_fingers)}")
    if args.finger_contact:
        import dataclasses
        import slide_strikes
        from bullet_envs.fetch import tasks
        slide_strikes.set_slide_task(dataclasses.replace(
            tasks.SLIDE, finger_contact=tuple(args.finger_contact)))
        print(f"ours with finger contact {args.finger_contact} (a diagnostic variant; "
              f"tasks.SLIDE_FINGER_CONTACT is {tasks.SLIDE_FINGER_CONTACT})")
    res, eps = {}, {}
    for name in args.controllers:
        cls = hc.HELDOUT["Slide"][name]
        t0 = time.perf_counter()
        if not args.no_strikes:
            strikes = strike_list(cls, args.strikes)
            res[name] = {sim: run(sim, cls, strikes) for sim in ("v4", "ours")}
        if args.episodes:
            eps[name] = {sim: run_episodes(sim, cls, range(args.episodes))
                         for sim in ("v4", "ours")}
        print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
    if res:
        report(res)
    if eps:
        report_episodes(eps)
    if args.json:
        Path(args.json).write_text(json.dumps({"strikes": res, "episodes": eps}))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
