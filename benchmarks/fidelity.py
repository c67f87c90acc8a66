"""Fidelity: how closely the PyBullet Fetch envs behave like Gymnasium-Robotics' Fetch-v4.

Needs the ``bench`` extra (gymnasium-robotics with mujoco 3.3). Agreement is measured
against the MuJoCo original three ways, plus speed:

1. **Controllers tuned on Fetch-v4.** The scripted controllers below were written and
   tuned on ``Fetch{Reach,Push,PickAndPlace,Slide}-v4`` only (their constants, e.g. the
   Slide strike table, are Fetch-v4 measurements). They run unchanged on ours, on the
   same seeds; success is ``info["is_success"]`` at the last of 50 steps.
2. **Open-loop replay.** The action sequences the controllers produced on Fetch-v4
   (seed s) are replayed on ours from the same seed, and on Fetch-v4 itself with Gaussian
   action noise of 0.01 (1% of the action range's half-width) as the yardstick of how
   sensitive the task is. Errors are distances (m) to the recorded Fetch-v4 run: at the
   last step, and the mean over the 50 steps, for the object and the grip.
3. **Slide strikes.** The puck is put at rest in front of a corner of the closed fingers
   and struck: action ``s`` along a direction for 4 steps, then still. Puck travel at the
   end of the 50-step episode, ours against Fetch-v4, over a set of (speed, direction)
   pairs: the target is on the geometric mean of the per-strike ratio (the same strike
   in both simulators); the ratio of the two medians is shown too.
4. **Throughput.** Env steps/s of ours and Fetch-v4, random actions
   (``benchmarks/env_throughput.py``'s measurement).

Prints the figures and the command that produced them; writes them to the tracked
``docs/results/fidelity.md`` only with ``--write`` (or to ``--out PATH``), keeping the
notes below ``NOTES_MARKER`` in that file. ``--json`` saves the figures, ``--before``
shows a saved run's beside them.

    OMP_NUM_THREADS=1 python benchmarks/fidelity.py
    OMP_NUM_THREADS=1 python benchmarks/fidelity.py --episodes 200 --slide-episodes 1000 --write

``--controllers heldout`` (or ``all``) measures the held-out controllers of
``benchmarks/heldout_controllers.py`` the same way (success on the same seeds with the paired
standard error, replay errors) and what their failures show (issue 23):

    OMP_NUM_THREADS=1 python benchmarks/fidelity.py --controllers heldout --tasks Push \
        PickAndPlace Slide --out docs/results/fidelity_heldout.md
"""
from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import math
import os
import platform
import shlex
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np

import bullet_envs  # noqa: F401  (registers the ids)

TASKS = ("Reach", "Push", "PickAndPlace", "Slide")
ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs/results/fidelity.md"
STEPS = 50
DT = 0.04
NOISE = 0.01           # action noise of the Fetch-v4 self-replay
NOTES_MARKER = "<!-- notes: kept as they are by --write -->"
TARGETS = {            # issue 8: replay median final object error (m)
    "Push": 0.03, "PickAndPlace": 0.01, "Slide": 0.10}


# ==========================================================================
# Controllers, written and tuned on Fetch-v4 only. They read the Fetch-v4
# observation layout: grip 0:3, object 3:6, object - grip 6:9, fingers 9:11,
# object velocity relative to the grip (x dt) 14:17, grip velocity (x dt) 20:23.
# ==========================================================================
def _toward(grip, target, gain=10.0):
    """Proportional move to ``target`` (gain: action per metre), scaled into [-1, 1]."""
    v = gain * (np.asarray(target, dtype=np.float64) - grip)
    m = float(np.abs(v).max())
    return v / m if m > 1.0 else v


def _action(move, fingers):
    a = np.zeros(4, dtype=np.float32)
    a[:3] = move
    a[3] = fingers
    return a


class Controller:
    """A policy ``obs -> action`` with per-episode state (``reset()`` before each)."""

    def reset(self):
        pass

    def __call__(self, obs):
        raise NotImplementedError


class ReachV4(Controller):
    """Straight to the goal."""

    def __call__(self, obs):
        return _action(_toward(obs["observation"][:3], obs["desired_goal"], 12.0), 0.0)


class PushV4(Controller):
    """Travel over the cube to a spot ``STANDOFF`` behind it (on the goal-cube line),
    lower the fingers to the cube's centre height, then drive the grip to ``AIM``
    short of the goal, steering out any sideways offset."""

    STANDOFF = 0.065   # grip behind the cube centre when lowering, m
    HOVER = 0.07       # grip above the cube centre while travelling, m
    AIM = 0.035        # grip stops this far short of the goal, m

    def __call__(self, obs):
        o = obs["observation"]
        grip, obj, goal = o[:3], o[3:6], obs["desired_goal"]
        d = goal[:2] - obj[:2]
        dist = math.hypot(d[0], d[1])
        if dist < 0.01:
            return _action(np.zeros(3), 0.0)
        u = d / dist
        n = np.array([-u[1], u[0]])
        rel = grip[:2] - obj[:2]
        along, lateral = float(rel @ u), float(rel @ n)
        if grip[2] < obj[2] + 0.02 and along < -0.02 and abs(lateral) < 0.02:
            move = _toward(grip, [*(goal[:2] - u * self.AIM), obj[2]])
            move[:2] -= 15.0 * lateral * n
            m = float(np.abs(move).max())
            return _action(move / m if m > 1.0 else move, 0.0)
        spot = obj[:2] - u * self.STANDOFF
        if math.dist(grip[:2], spot) < 0.012:
            return _action(_toward(grip, [*spot, obj[2]]), 0.0)
        hover = obj[2] + self.HOVER
        if grip[2] < hover - 0.01 and math.dist(grip[:2], obj[:2]) < 0.1:
            return _action(_toward(grip, [*grip[:2], hover]), 0.0)   # rise clear first
        return _action(_toward(grip, [*spot, hover]), 0.0)


class PickAndPlaceV4(Controller):
    """Open above the cube, descend to its centre, close, carry it to the goal (lifting
    it 3 cm first when the goal is on the table)."""

    def __call__(self, obs):
        o = obs["observation"]
        grip, obj, rel, goal = o[:3], o[3:6], o[6:9], obs["desired_goal"]
        width = o[9] + o[10]
        xy = math.hypot(rel[0], rel[1])
        if xy < 0.02 and abs(rel[2]) < 0.02 and 0.03 < width < 0.054:   # holding it
            target = np.array(goal, dtype=np.float64)
            if math.dist(obj[:2], goal[:2]) > 0.03 and obj[2] < goal[2] + 0.03:
                target[2] = max(goal[2], obj[2] + 0.03)
            return _action(_toward(obj, target), -1.0)
        if xy < 0.01 and abs(rel[2]) < 0.01:
            return _action(np.zeros(3), -1.0)                          # close
        if xy < 0.01:
            return _action(_toward(grip, obj), 1.0)                    # descend, open
        target = obj.copy()
        target[2] = obj[2] + 0.06
        if grip[2] < obj[2] + 0.04 and xy < 0.05:
            target[:2] = grip[:2]                                      # rise clear first
        return _action(_toward(grip, target), 1.0)


PUCK_RADIUS = 0.025
FINGER_PAD = (0.0135, 0.0149)   # closed fingers from above, half extents x, y (Fetch-v4 MJCF)


def finger_corner(u):
    """The vertical edge of the closed fingers that leads along the unit direction ``u``
    (xy offset from the grip, m)."""
    return np.array([math.copysign(FINGER_PAD[0], u[0]), math.copysign(FINGER_PAD[1], u[1])])


class SlideV4(Controller):
    """Line a vertical edge of the closed fingers up ``GAP`` behind the puck on the
    puck-goal line (an edge pushes through the puck's centre, a flat face along its own
    normal), then strike: action ``s`` along the line for ``STRIKE_STEPS`` steps, then
    hold still. ``s`` comes from the puck travel per strike measured on Fetch-v4
    (``S``/``TRAVEL``, medians over 250 strikes); ``DEFLECT`` corrects the aim for the
    puck's measured pull towards the fingers' diagonal."""

    GAP = 0.02
    STRIKE_STEPS = 4
    S = (0.287, 0.363, 0.438, 0.512, 0.588, 0.662, 0.738, 0.812, 0.887, 0.962)
    TRAVEL = (0.124, 0.167, 0.174, 0.217, 0.305, 0.405, 0.488, 0.611, 0.729, 0.808)
    DEFLECT = 0.18

    def __init__(self, speed=None):
        self.speed = speed   # fixed strike action (calibration), else from the table
        self.reset()

    def reset(self):
        self.strike = None   # (direction, action, steps left) once committed

    def __call__(self, obs):
        if self.strike is not None:
            u, s, left = self.strike
            if left > 0:
                self.strike = (u, s, left - 1)
                return _action([s * u[0], s * u[1], 0.0], 0.0)
            return _action(np.zeros(3), 0.0)
        o = obs["observation"]
        grip, obj, goal = o[:3], o[3:6], obs["desired_goal"]
        d = goal[:2] - obj[:2]
        dist = math.hypot(d[0], d[1])
        phi = math.atan2(d[1], d[0])
        phi -= self.DEFLECT * math.sin(4.0 * phi)
        u = np.array([math.cos(phi), math.sin(phi)])
        n = np.array([-u[1], u[0]])
        spot = obj[:2] - u * (PUCK_RADIUS + self.GAP) - finger_corner(u)
        err = grip[:2] - spot
        if grip[2] < obj[2] + 0.012 and abs(err @ n) < 0.0015 and abs(err @ u) < 0.004:
            s = self.speed if self.speed is not None else float(
                np.interp(dist, self.TRAVEL, self.S))
            self.strike = (u, s, self.STRIKE_STEPS)
            return self(obs)
        if math.dist(grip[:2], spot) < 0.008:
            return _action(_toward(grip, [*spot, obj[2]]), 0.0)
        hover = obj[2] + 0.05
        if grip[2] < hover - 0.015:
            return _action(_toward(grip, [*grip[:2], hover]), 0.0)    # rise clear first
        return _action(_toward(grip, [*spot, hover]), 0.0)


CONTROLLERS = {"Reach": ReachV4, "Push": PushV4, "PickAndPlace": PickAndPlaceV4,
               "Slide": SlideV4}


# ==========================================================================
# Env access: the same few operations on both simulators.
# ==========================================================================
def load_fetch_v4():
    """Import gymnasium_robotics and register its envs (ImportError if missing)."""
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    return gymnasium_robotics


def make(task, sim):
    """A Fetch env with its 50-step TimeLimit: ``sim`` is "ours" or "v4"."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(f"bullet_envs/Fetch{task}-v1" if sim == "ours" else f"Fetch{task}-v4")


def place_object(env, sim, xyz):
    """Put the object at rest at ``xyz`` (upright) and return the new observation."""
    u = env.unwrapped
    if sim == "ours":
        u.sim.p.resetBasePositionAndOrientation(u.object, list(xyz), [0, 0, 0, 1])
        u.sim.p.resetBaseVelocity(u.object, [0, 0, 0], [0, 0, 0])
        return u._get_obs()[0]
    import mujoco

    qpos = u._utils.get_joint_qpos(u.model, u.data, "object0:joint").copy()
    qpos[:3], qpos[3:] = xyz, (1.0, 0.0, 0.0, 0.0)
    u._utils.set_joint_qpos(u.model, u.data, "object0:joint", qpos)
    u._utils.set_joint_qvel(u.model, u.data, "object0:joint", np.zeros(6))
    mujoco.mj_forward(u.model, u.data)
    return u._get_obs()


def _trace(obs, task):
    o = obs["observation"]
    return o[:3].copy(), (o[3:6].copy() if task != "Reach" else None)


def run_episode(env, task, seed, policy=None, actions=None):
    """One 50-step episode from ``reset(seed)``, driven by ``policy`` or by the fixed
    ``actions`` (50, 4). Returns (actions, grip (51, 3), object (51, 3) or None, success)."""
    obs, _ = env.reset(seed=seed)
    if policy is not None:
        policy.reset()
    grips, objs, acts = [], [], []
    g, ob = _trace(obs, task)
    grips.append(g)
    objs.append(ob)
    info = {}
    for t in range(STEPS):
        a = policy(obs) if policy is not None else actions[t]
        acts.append(np.asarray(a, dtype=np.float64))
        obs, _, _, _, info = env.step(a)
        g, ob = _trace(obs, task)
        grips.append(g)
        objs.append(ob)
    objs = None if task == "Reach" else np.array(objs)
    return np.array(acts), np.array(grips), objs, float(info["is_success"])


# ==========================================================================
# The measurements.
# ==========================================================================
def controllers_and_replay(task, episodes, replays, seed0=0, log=print, controller=None,
                           traces=None):
    """Success of the Fetch-v4-tuned controller on both sims (seeds seed0..), and the
    replay errors of the first ``replays`` Fetch-v4 action sequences. ``controller``: a
    factory of the controller (default ``CONTROLLERS[task]``); ``traces``: a list that, when
    given, receives ``(seed, {sim: (grip (51, 3), object (51, 3), goal (3,), success)})``
    for every episode."""
    factory = controller or CONTROLLERS[task]
    v4, ours = make(task, "v4"), make(task, "ours")
    rng = np.random.default_rng(12345)
    wins = {"v4": [], "ours": []}
    err = {k: {"obj_final": [], "obj_mean": [], "grip_final": [], "grip_mean": []}
           for k in ("ours", "v4+noise")}
    t0 = time.perf_counter()
    for k in range(episodes):
        seed = seed0 + k
        acts, grip, obj, win = run_episode(v4, task, seed, factory())
        wins["v4"].append(win)
        mine = run_episode(ours, task, seed, factory())
        wins["ours"].append(mine[3])
        if traces is not None:
            traces.append((seed, {
                "v4": (grip, obj, _goal(v4), win),
                "ours": (mine[1], mine[2], _goal(ours), mine[3])}))
        if k >= replays:
            continue
        noisy = np.clip(acts + rng.normal(0.0, NOISE, acts.shape), -1.0, 1.0)
        for name, env, a in (("ours", ours, acts), ("v4+noise", v4, noisy)):
            _, g2, o2, _ = run_episode(env, task, seed, actions=a)
            eg = np.linalg.norm(g2 - grip, axis=1)
            err[name]["grip_final"].append(eg[-1])
            err[name]["grip_mean"].append(eg.mean())
            if obj is not None:
                eo = np.linalg.norm(o2 - obj, axis=1)
                err[name]["obj_final"].append(eo[-1])
                err[name]["obj_mean"].append(eo.mean())
    v4.close()
    ours.close()
    log(f"  {task}: {episodes} episodes, {time.perf_counter() - t0:.0f} s")
    return (success_figures(wins["v4"], wins["ours"]),
            {k: {m: np.array(v) for m, v in d.items()} for k, d in err.items()})


def _goal(env):
    return np.array(env.unwrapped.goal, dtype=np.float64)


def success_figures(v4_wins, ours_wins) -> dict:
    """Success rates on the same seeds, and the standard error of their difference from
    the episodes won in one simulator only (paired, as McNemar's test)."""
    v4, ours = np.asarray(v4_wins, bool), np.asarray(ours_wins, bool)
    discordant = int((v4 != ours).sum())
    return {"v4": float(v4.mean()), "ours": float(ours.mean()), "n": int(len(v4)),
            "diff_se": math.sqrt(discordant) / len(v4)}


SETTLE = 5   # still steps before a strike


def strike_travel(sim, strikes, steps=STEPS):
    """Puck travel (m) of each strike of :func:`strike_set` on ``sim``: after ``SETTLE``
    still steps from ``reset(seed=k)``, the puck is put at rest in front of a corner of
    the fingers and struck; travel is measured at the end of the 50-step episode."""
    env = make("Slide", sim)
    out = []
    for k, (s, phi) in enumerate(strike_set(strikes)):
        env.reset(seed=k)
        for _ in range(SETTLE):   # let the fingers rise off the table, where set-up pressed them
            obs = env.step(np.zeros(4))[0]
        grip = obs["observation"][:3]
        u = np.array([math.cos(phi), math.sin(phi)])
        start = grip[:2] + finger_corner(u) + u * (PUCK_RADIUS + SlideV4.GAP)
        height = env.unwrapped.height_offset if sim == "v4" else env.unwrapped.task.height_offset
        place_object(env, sim, (start[0], start[1], height))
        for t in range(steps - SETTLE):
            a = np.zeros(4) if t >= SlideV4.STRIKE_STEPS else np.array([s * u[0], s * u[1], 0, 0])
            obs = env.step(a)[0]
        out.append(float(np.linalg.norm(obs["observation"][3:5] - start)))
    env.close()
    return np.array(out)


def strike_set(n):
    """``n`` (action, direction) pairs on a fixed grid-like sequence: actions 0.3..1.0,
    directions -0.6..0.6 rad (a golden-ratio walk, so that any prefix is spread out)."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    return [(0.3 + 0.7 * ((k * g) % 1.0), -0.6 + 1.2 * ((k * g * g + 0.5) % 1.0))
            for k in range(n)]


# ==========================================================================
# Held-out controllers (issue 23): benchmarks/heldout_controllers.py, tuned on Fetch-v4
# only and frozen before they ran on ours.
# ==========================================================================
HELDOUT_FROZEN = "39b86cf"     # the commit that froze them
HELDOUT_FROZEN_LATER = {"PushAboveFixed": "aa12568"}   # added and frozen after that
CUBE_HALF = 0.025
TIP_BELOW_GRIP = 0.0185        # fingertips below the grip site (Fetch-v4 MJCF)


def load_heldout():
    """``benchmarks/heldout_controllers.py`` as a module."""
    spec = importlib.util.spec_from_file_location(
        "heldout_controllers", ROOT / "benchmarks" / "heldout_controllers.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def edge_rest(grip, obj, task):
    """Steps (of 50) at which the closed fingers rest on the cube's top: fingertips within
    6 mm of the cube's top face, the grip within the cube's footprint grown by the fingers'
    (xy), and the grip's height changing by under 2 mm over the step. Returns (steps, grip z,
    xy and 3-d distances of the grip from the cube centre) over those steps (medians)."""
    if task == "Slide" or obj is None:
        return 0, None, None, None
    tip = grip[1:, 2] - TIP_BELOW_GRIP
    top = obj[1:, 2] + CUBE_HALF
    rel = grip[1:, :2] - obj[1:, :2]
    inside = (np.abs(rel[:, 0]) < CUBE_HALF + FINGER_PAD[0]) & (
        np.abs(rel[:, 1]) < CUBE_HALF + FINGER_PAD[1])
    still = np.abs(np.diff(grip[:, 2])) < 0.002
    on = (np.abs(tip - top) < 0.006) & inside & still
    if not on.any():
        return 0, None, None, None
    d3 = np.linalg.norm(grip[1:] - obj[1:], axis=1)
    return (int(on.sum()), float(np.median(grip[1:, 2][on])),
            float(np.median(np.linalg.norm(rel, axis=1)[on])), float(np.median(d3[on])))


def episode_facts(task, grip, obj, goal, win):
    """What an episode did, for the failure analysis (distances in m)."""
    n, z, dxy, d3 = edge_rest(grip, obj, task)
    d0 = goal[:2] - obj[0, :2]
    u0 = d0 / max(float(np.linalg.norm(d0)), 1e-9)
    miss = obj[-1, :2] - goal[:2]
    return {"miss_along": float(miss @ u0), "miss_across": float(miss @ [-u0[1], u0[0]]),"success": bool(win), "final_dist": float(np.linalg.norm(obj[-1] - goal)),
            "travel": float(np.linalg.norm(obj[-1, :2] - obj[0, :2])),
            "goal_dist0": float(np.linalg.norm(goal[:2] - obj[0, :2])),
            "off_table": bool(obj[:, 2].min() < obj[0, 2] - 0.03),
            "lifted": bool(obj[:, 2].max() > obj[0, 2] + 0.01),
            "edge_steps": n, "edge_grip_z": z, "edge_dxy": dxy, "edge_d3": d3}


def heldout_measure(tasks, episodes, slide_episodes, replays, seed0=0, names=None,
                    log=print):
    """{task: {name: figures}} for every held-out controller: success on both sims over the
    same seeds, replay errors (:func:`controllers_and_replay`) and per-episode facts."""
    hc = load_heldout()
    out = {}
    for task in tasks:
        for name, cls in hc.HELDOUT.get(task, {}).items():
            if names and name not in names:
                continue
            n = slide_episodes if task == "Slide" else episodes
            traces = []
            succ, err = controllers_and_replay(task, n, min(replays, n), seed0, log=log,
                                               controller=cls, traces=traces)
            facts = {sim: [episode_facts(task, *t[sim]) for _, t in traces]
                     for sim in ("v4", "ours")}
            out.setdefault(task, {})[name] = {
                "style": cls.style, "success": succ, "seeds": [seed0, seed0 + n - 1],
                "replay": {k: {m: {"median": _pct(x, 50), "p90": _pct(x, 90), "n": len(x)}
                               for m, x in d.items() if len(x)} for k, d in err.items()},
                "failures": failure_summary(task, facts, [sd for sd, _ in traces])}
            log(f"    {name}: Fetch-v4 {100 * succ['v4']:.1f}%, ours {100 * succ['ours']:.1f}%")
    return out


def failure_summary(task, facts, seeds):
    """Per sim: the failed seeds and what happened in them; for Slide the puck's travel on
    both sims per seed as well."""
    out = {}
    for sim, fs in facts.items():
        fail = [(sd, f) for sd, f in zip(seeds, fs) if not f["success"]]
        edge = [f for _, f in fail if f["edge_steps"] >= 3]
        d = {"n_fail": len(fail), "seeds": [sd for sd, _ in fail][:40],
             "final_dist_median": _pct([f["final_dist"] for _, f in fail], 50),
             "edge_rest": len(edge),
             "edge_rest_in_successes": sum(1 for f in fs if f["success"] and f["edge_steps"] >= 3),
             "off_table": sum(f["off_table"] for _, f in fail),
             "not_moved": sum(f["travel"] < 0.01 for _, f in fail)}
        if edge:
            d["edge"] = {k: [_pct([f[key] for f in edge], q) for q in (10, 50, 90)]
                         for k, key in (("grip_z", "edge_grip_z"), ("dxy", "edge_dxy"),
                                        ("d3", "edge_d3"), ("steps", "edge_steps"))}
        if task == "PickAndPlace":
            d["never_lifted"] = sum(not f["lifted"] for _, f in fail)
        out[sim] = d
    v4t = np.array([f["travel"] for f in facts["v4"]])
    ourt = np.array([f["travel"] for f in facts["ours"]])
    if task == "Slide":
        ok = v4t > 0.05
        per = ourt[ok] / v4t[ok]
        out["travel"] = {"v4_median": _pct(v4t, 50), "ours_median": _pct(ourt, 50),
                         "ratio_of_medians": float(np.median(ourt) / max(np.median(v4t), 1e-9)),
                         "per_seed_geomean": float(np.exp(np.mean(np.log(per)))) if len(per)
                         else float("nan"),
                         "per_seed_p10_p50_p90": [_pct(per, q) for q in (10, 50, 90)]}
        for sim in facts:   # where the puck ends against the goal: along the line, across it
            al = [f["miss_along"] for f in facts[sim]]
            ac = [abs(f["miss_across"]) for f in facts[sim]]
            fl = [f for f in facts[sim] if not f["success"]]
            out["travel"][sim] = {
                "along_p25_p50_p75": [_pct(al, q) for q in (25, 50, 75)],
                "across_abs_median": _pct(ac, 50),
                "fail_mostly_range": sum(abs(f["miss_along"]) > abs(f["miss_across"])
                                         for f in fl)}
        # over- or undershoot of the failures, along the puck-goal distance
        out["overshoot"] = {sim: sum(1 for f in facts[sim] if not f["success"]
                                     and f["travel"] > f["goal_dist0"]) for sim in facts}
    return out


def heldout_report(fig, command_note=""):
    """Markdown lines of the held-out section; also the (target, met) pairs."""
    met = []
    later = ", ".join(f"`{n}` at `{c}`" for n, c in HELDOUT_FROZEN_LATER.items())
    lines = ["## Held-out controllers (tuned on Fetch-v4 only, frozen at commit "
             f"`{HELDOUT_FROZEN}`" + (f"; {later}" if later else "") + ")", "",
             "`benchmarks/heldout_controllers.py`; seeds from the first one below, disjoint "
             "from the tuning seeds (100000-100199). Targets: success within 5 points of "
             "Fetch-v4's; median final object replay error within the task's limit "
             "(Push 3, PickAndPlace 1, Slide 10 cm). \"+- s.e.\": paired standard error.", "",
             "| task | controller | episodes | Fetch-v4 | ours | difference | success target "
             "| replay, ours: object final, median (p90) | v4 + noise | replay target |",
             "|---|---|---:|---:|---:|---:|---|---:|---:|---|"]
    for task, ctrls in fig.items():
        for name, c in ctrls.items():
            s = c["success"]
            diff = 100.0 * (s["ours"] - s["v4"])
            ok = abs(diff) <= 5.0
            met.append((f"{name} success", ok))
            r = c["replay"]
            cells, rok = [], None
            for sim in ("ours", "v4+noise"):
                x = r.get(sim, {}).get("obj_final")
                cells.append(f"{_cm(x['median'])} ({_cm(x['p90'])})" if x else "-")
            x = r.get("ours", {}).get("obj_final")
            if x:
                rok = x["median"] <= TARGETS[task]
                met.append((f"{name} replay", rok))
            lines.append(
                f"| {task} | {name} | {s['n']} | {100 * s['v4']:.1f}% | {100 * s['ours']:.1f}% "
                f"| {diff:+.1f} +- {100 * s['diff_se']:.1f} | {'met' if ok else 'not met'} "
                f"| {cells[0]} | {cells[1]} | "
                + ("-" if rok is None else f"<= {_cm(TARGETS[task])}: "
                   f"{'met' if rok else 'not met'}") + " |")
    lines += ["", "Styles: " + "; ".join(f"`{n}` {c['style']}" for ctrls in fig.values()
                                         for n, c in ctrls.items()) + ".", "",
              "### Failures", "",
              "Edge rest: an episode with 3 or more steps at which the closed fingertips sit "
              "within 6 mm of the cube's top face, over its footprint, not moving down. "
              "Distances from the cube centre are the grip site's (xy, and 3-d).", "",
              "| controller | sim | failures | final distance, median (cm) | edge rest "
              "(in successes) | grip z at rest (10/50/90%) | xy from cube centre (cm) | "
              "3-d (cm) | steps at rest | cube off the table | not moved | other |",
              "|---|---|---:|---:|---:|---|---|---|---|---:|---:|---|"]
    for task, ctrls in fig.items():
        for name, c in ctrls.items():
            f = c["failures"]
            for sim in ("v4", "ours"):
                d = f[sim]
                e = d.get("edge")
                ez = " / ".join(f"{v:.3f}" for v in e["grip_z"]) if e else "-"
                exy = " / ".join(_cm(v) for v in e["dxy"]) if e else "-"
                e3 = " / ".join(_cm(v) for v in e["d3"]) if e else "-"
                est = " / ".join(f"{v:.0f}" for v in e["steps"]) if e else "-"
                other = []
                if "never_lifted" in d:
                    other.append(f"never lifted {d['never_lifted']}")
                if "overshoot" in f:
                    other.append(f"overshot {f['overshoot'][sim]}")
                lines.append(
                    f"| {name} | {'Fetch-v4' if sim == 'v4' else 'ours'} | {d['n_fail']} | "
                    f"{_cm(d['final_dist_median']) if d['n_fail'] else '-'} | "
                    f"{d['edge_rest']} ({d['edge_rest_in_successes']}) | {ez} | {exy} | {e3} "
                    f"| {est} | {d['off_table']} | {d['not_moved']} | "
                    f"{', '.join(other) or '-'} |")
    slide = fig.get("Slide", {})
    if slide:
        lines += ["", "### Slide: the puck's travel per episode (same seeds)", "",
                  "Miss along: where the puck ends past (+) or short of (-) the goal along the "
                  "start-goal line, 25/50/75th percentile over all episodes (cm); across: the "
                  "median distance off that line; failures mostly in range: failures whose "
                  "miss along the line is the larger part.", "",
                  "| controller | travel, Fetch-v4 (median) | ours | ratio of medians | "
                  "per-seed ratio, geometric mean | per seed 10/50/90% | miss along, Fetch-v4 "
                  "| ours | across, Fetch-v4 | ours | failures mostly in range, Fetch-v4 | ours |",
                  "|---|---:|---:|---:|---:|---|---|---|---:|---:|---:|---:|"]
        for name, c in slide.items():
            t = c["failures"]["travel"]
            mv, mo = t.get("v4", {}), t.get("ours", {})
            al = [" / ".join(_cm(v) for v in m.get("along_p25_p50_p75", [])) or "-"
                  for m in (mv, mo)]
            lines.append(f"| {name} | {_cm(t['v4_median'])} cm | {_cm(t['ours_median'])} cm | "
                         f"{t['ratio_of_medians']:.3f} | {t['per_seed_geomean']:.3f} | "
                         + ", ".join(f"{v:.2f}" for v in t["per_seed_p10_p50_p90"])
                         + f" | {al[0]} | {al[1]} | {_cm(mv.get('across_abs_median', 0))} | "
                         f"{_cm(mo.get('across_abs_median', 0))} | "
                         f"{mv.get('fail_mostly_range', '-')} | {mo.get('fail_mostly_range', '-')} |")
    lines.append("")
    return lines, met


def throughput(steps, repeats):
    """{task: (ours steps/s, Fetch-v4 steps/s)} with env_throughput.py's measure()."""
    spec = importlib.util.spec_from_file_location(
        "env_throughput", ROOT / "benchmarks" / "env_throughput.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = {}
    for task in TASKS:
        ours = mod.measure(lambda: make(task, "ours"), steps, 1, repeats)[0]
        v4 = mod.measure(lambda: make(task, "v4"), steps, 1, repeats)[0]
        out[task] = (ours, v4)
    return out


# ==========================================================================
# Report.
# ==========================================================================
def figures(success, errors, travel, speed):
    """The measured figures as a JSON-friendly dict (distances in m)."""
    out = {"success": success, "replay": {}, "strikes": None, "throughput": speed}
    for task, e in errors.items():
        out["replay"][task] = {
            name: {m: {"median": _pct(x, 50), "p90": _pct(x, 90), "n": len(x)}
                   for m, x in d.items() if len(x)}
            for name, d in e.items()}
    if travel is not None:
        v4t, ourt = travel
        per = ourt / np.maximum(v4t, 1e-6)
        out["strikes"] = {
            "n": len(v4t), "v4_median": float(np.median(v4t)),
            "ours_median": float(np.median(ourt)),
            "v4_p10_p90": [_pct(v4t, 10), _pct(v4t, 90)],
            "ours_p10_p90": [_pct(ourt, 10), _pct(ourt, 90)],
            "ratio_of_medians": float(np.median(ourt) / np.median(v4t)),
            "per_strike_ratio": [_pct(per, 10), _pct(per, 50), _pct(per, 90)],
            "per_strike_geomean": float(np.exp(np.mean(np.log(per))))}
    return out


def _cm(x):
    return f"{100.0 * x:.1f}"


def _pct(x, q):
    return float(np.percentile(x, q)) if len(x) else float("nan")


def report(args, argv, fig, elapsed, before=None):
    """Markdown of ``fig`` (:func:`figures`); ``before``: figures of an earlier run, shown
    beside ours."""
    env_vars = " ".join(f"{k}={shlex.quote(os.environ[k])}"
                        for k in ("OMP_NUM_THREADS",) if k in os.environ)
    command = (env_vars + " " if env_vars else "") + "python " + shlex.join(
        ["benchmarks/fidelity.py"] + argv)
    from importlib import metadata

    versions = []
    for dist in ("pybullet", "mujoco", "gymnasium", "gymnasium-robotics"):
        try:
            versions.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            pass
    b = before or {}
    bcol = " | before" if before else ""
    bsep = "---:|" if before else ""
    met = []
    lines = ["# Fidelity to Fetch-v4", "",
             f"Command: `{command}`", "",
             "Versions: " + ", ".join(versions) + ".", "",
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
             f"Python {platform.python_version()}, {datetime.date.today().isoformat()}; "
             f"{elapsed:.0f} s in all.", ""]
    if before:
        lines += [f"\"before\": {before.get('label', 'an earlier run')}.", ""]
    if fig["success"]:
        first = f", seeds from {args.first_seed}" if args.first_seed else ""
        lines += [f"## Controllers tuned on Fetch-v4, run unchanged on ours (seeded episodes{first})",
                  "",
                  "\"+- s.e.\": the standard error of the difference, from the episodes won "
                  "in one simulator only.", "",
                  f"| task | episodes | Fetch-v4 | ours{bcol} | difference | "
                  "target (within 5 points) |",
                  f"|---|---:|---:|---:|{bsep}---:|---|"]
        for task, s in fig["success"].items():
            diff = 100.0 * (s["ours"] - s["v4"])
            ok = abs(diff) <= 5.0
            met.append((f"{task} controller", ok))
            old = b.get("success", {}).get(task)
            bc = (f" | {100 * old['ours']:.1f}%" if old else " | -") if before else ""
            se = f" +- {100 * s['diff_se']:.1f}" if "diff_se" in s else ""
            lines.append(f"| {task} | {s.get('n', args.episodes)} | {100 * s['v4']:.1f}% | "
                         f"{100 * s['ours']:.1f}%{bc} | {diff:+.1f}{se} | "
                         f"{'met' if ok else 'not met'} |")
        lines.append("")
    if fig["replay"]:
        lines += [f"## Open-loop replay of Fetch-v4 action sequences "
                  f"({args.replays} per task)", "",
                  "Distances (cm) to the recorded Fetch-v4 run: median (90th percentile). "
                  f"\"v4 + noise\": Fetch-v4 replaying the same actions with N(0, {NOISE}) "
                  "noise added.", "",
                  "| task | replayed on | object, final | object, mean over episode | "
                  "grip, final | grip, mean over episode | target (median final object) |",
                  "|---|---|---:|---:|---:|---:|---|"]
        for task, e in fig["replay"].items():
            rows = [("ours", "ours", e["ours"]), ("v4+noise", "v4 + noise", e["v4+noise"])]
            old = b.get("replay", {}).get(task)
            if old:
                rows.insert(1, ("before", "ours, before", old["ours"]))
            for name, label, d in rows:
                cells = []
                for m in ("obj_final", "obj_mean", "grip_final", "grip_mean"):
                    x = d.get(m)
                    cells.append(f"{_cm(x['median'])} ({_cm(x['p90'])})" if x else "-")
                target = "-"
                if name == "ours" and task in TARGETS:
                    ok = d["obj_final"]["median"] <= TARGETS[task]
                    met.append((f"{task} replay", ok))
                    target = f"<= {_cm(TARGETS[task])}: {'met' if ok else 'not met'}"
                lines.append(f"| {task} | {label} | " + " | ".join(cells) + f" | {target} |")
        lines.append("")
    st = fig["strikes"]
    if st is not None:
        ok = abs(st["per_strike_geomean"] - 1.0) <= 0.10
        met.append(("Slide travel", ok))
        old = b.get("strikes")
        bc = " | ours, before" if old else ""
        lines += [f"## Slide strikes ({st['n']} strikes: action 0.3-1.0 for "
                  f"{SlideV4.STRIKE_STEPS} steps, direction -0.6..0.6 rad)", "",
                  f"| | Fetch-v4 | ours{bc} |", "|---|---:|---:|" + ("---:|" if old else ""),
                  f"| puck travel, median | {_cm(st['v4_median'])} cm | "
                  f"{_cm(st['ours_median'])} cm" +
                  (f" | {_cm(old['ours_median'])} cm" if old else "") + " |",
                  f"| puck travel, 10th-90th percentile | {_cm(st['v4_p10_p90'][0])}-"
                  f"{_cm(st['v4_p10_p90'][1])} cm | {_cm(st['ours_p10_p90'][0])}-"
                  f"{_cm(st['ours_p10_p90'][1])} cm" +
                  (f" | {_cm(old['ours_p10_p90'][0])}-{_cm(old['ours_p10_p90'][1])} cm"
                   if old else "") + " |",
                  f"| travel per strike, ours / Fetch-v4 (geometric mean) | | "
                  f"{st['per_strike_geomean']:.3f}" +
                  (f" | {old['per_strike_geomean']:.3f}" if old and "per_strike_geomean" in old
                   else (" | -" if old else "")) + " |",
                  f"| median travel, ours / Fetch-v4's median | | {st['ratio_of_medians']:.3f}" +
                  (f" | {old['ratio_of_medians']:.3f}" if old else "") + " |", "",
                  f"Target 0.9-1.1, on the travel per strike (each strike starts alike in both "
                  f"simulators): {'met' if ok else 'not met'}. Per strike, ours / "
                  f"Fetch-v4: 10th, 50th, 90th percentile "
                  + ", ".join(f"{v:.2f}" for v in st["per_strike_ratio"]) + ".", ""]
    if fig.get("heldout"):
        first = f" from seed {args.first_seed}" if args.first_seed else ""
        extra, hmet = heldout_report(fig["heldout"])
        lines += extra[:1] + ["", f"Seeded episodes{first}: {args.episodes} per controller, "
                              f"{args.slide_episodes} for Slide; {args.replays} replays "
                              "each."] + extra[1:]
        met += hmet
    if fig["throughput"]:
        lines += [f"## Env throughput (random actions, best of {args.repeats} windows of "
                  f"{args.steps} steps)", "",
                  "| task | ours steps/s | Fetch-v4 steps/s | ratio | target (>= 3x) |",
                  "|---|---:|---:|---:|---|"]
        for task, (o, v) in fig["throughput"].items():
            ok = o >= 3.0 * v
            met.append((f"{task} throughput", ok))
            lines.append(f"| {task} | {o:,.0f} | {v:,.0f} | {o / v:.1f}x | "
                         f"{'met' if ok else 'not met'} |")
        lines.append("")
    n_met = sum(ok for _, ok in met)
    lines += [f"Targets met: {n_met} of {len(met)}"
              + ("" if n_met == len(met) else
                 " (not met: " + ", ".join(k for k, ok in met if not ok) + ")") + "."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="*", default=list(TASKS), choices=TASKS)
    ap.add_argument("--controllers", choices=("main", "heldout", "all"), default="main",
                    help="main: the one controller per task above (default); heldout: only "
                         "the held-out controllers of benchmarks/heldout_controllers.py "
                         "(no strikes or throughput); all: both")
    ap.add_argument("--heldout-names", nargs="*", default=None, metavar="NAME",
                    help="only these held-out controllers")
    ap.add_argument("--episodes", type=int, default=200,
                    help="seeded controller episodes per task and sim")
    ap.add_argument("--slide-episodes", type=int, default=1000,
                    help="seeded controller episodes for Slide, whose rates sit near 50%% "
                         "(200 give a standard error of about 4 points on the difference)")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="seed of the first controller episode (the others follow on)")
    ap.add_argument("--replays", type=int, default=50,
                    help="Fetch-v4 action sequences replayed per task")
    ap.add_argument("--strikes", type=int, default=200, help="Slide strikes (0: skip)")
    ap.add_argument("--steps", type=int, default=2000,
                    help="timed steps per throughput window (0: skip throughput)")
    ap.add_argument("--repeats", type=int, default=3, help="throughput windows (best kept)")
    dest = ap.add_mutually_exclusive_group()
    dest.add_argument("--write", action="store_true",
                      help=f"also write the results to {RESULTS.relative_to(ROOT)} (tracked)")
    dest.add_argument("--out", type=Path, default=None, metavar="PATH",
                      help="also write the results to PATH")
    ap.add_argument("--json", type=Path, default=None, metavar="PATH",
                    help="also write the figures as JSON to PATH")
    ap.add_argument("--before", type=Path, default=None, metavar="PATH",
                    help="JSON figures of an earlier run (--json), shown beside ours")
    ap.add_argument("--before-label", default=None,
                    help="what the --before run was (printed above the tables)")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.slide_episodes < 1 or args.replays < 0 or args.strikes < 0 \
            or args.steps < 0 or args.repeats < 1 or args.first_seed < 0:
        ap.error("--episodes, --slide-episodes and --repeats must be positive; --replays, "
                 "--strikes, --steps and --first-seed at least 0")
    try:
        load_fetch_v4()
    except ImportError:
        ap.error("needs the bench extra: pip install 'gymnasium-robotics>=1.4' "
                 "'mujoco>=3.3,<3.4'")
    if args.controllers == "heldout" and args.write:
        ap.error(f"--controllers heldout would replace {RESULTS.relative_to(ROOT)}'s figures "
                 "with the held-out ones alone; write them with --out PATH")
    if args.controllers != "main" and args.first_seed + max(args.episodes,
                                                            args.slide_episodes) > 100_000:
        ap.error("the held-out controllers were tuned on seeds 100000-100199: measure them "
                 "on seeds below 100000")
    args.replays = min(args.replays, args.episodes, args.slide_episodes)
    out = RESULTS if args.write else args.out
    t0 = time.perf_counter()
    success, errors = {}, {}
    main_tasks = args.tasks if args.controllers != "heldout" else []
    if args.controllers == "heldout":
        args.strikes = args.steps = 0
    if main_tasks:
        print("controllers and replay:", flush=True)
    for task in main_tasks:
        n = args.slide_episodes if task == "Slide" else args.episodes
        success[task], errors[task] = controllers_and_replay(task, n, args.replays,
                                                             seed0=args.first_seed)
        print(f"    success Fetch-v4 {100 * success[task]['v4']:.1f}%, ours "
              f"{100 * success[task]['ours']:.1f}%", flush=True)
    travel = None
    if args.strikes and "Slide" in args.tasks:
        print("slide strikes:", flush=True)
        travel = (strike_travel("v4", args.strikes), strike_travel("ours", args.strikes))
    speed = {}
    if args.steps:
        print("throughput:", flush=True)
        speed = {t: v for t, v in throughput(args.steps, args.repeats).items()
                 if t in args.tasks}
    fig = figures(success, errors if args.replays else {}, travel, speed)
    if args.controllers != "main":
        print("held-out controllers:", flush=True)
        fig["heldout"] = heldout_measure(args.tasks, args.episodes, args.slide_episodes,
                                         args.replays, args.first_seed, args.heldout_names)
    before = None
    if args.before is not None:
        before = json.loads(args.before.read_text())
        if args.before_label:
            before["label"] = args.before_label
    text = report(args, argv, fig, time.perf_counter() - t0, before)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(fig, indent=1) + "\n")
    print()
    print(text, end="")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        kept = ""
        if out.exists():   # the hand-written notes below the marker survive a rewrite
            old = out.read_text()
            if NOTES_MARKER in old:
                kept = "\n" + old[old.index(NOTES_MARKER):]
        out.write_text(text + kept)
        print(f"\nwrote {out}" + (" (notes kept)" if kept else ""))
    else:
        print(f"\n(not written; add --write to update {RESULTS.relative_to(ROOT)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
