"""PlayGround physics: where a step's time goes, and what cheaper physics would cost.

One PlayGround env step is 20 PyBullet sub-steps of 5 ms. Three modes (results and
discussion: ``docs/results/env_throughput.md``, section "PlayGround physics"):

``profile``
    The physics of ``PlayGround-v1`` itself: the engine parameters, the bodies, links,
    collision shapes and filter groups, the contact points per sub-step over random and
    scripted rollouts and the CPU cost of a sub-step by its number of contact points, the
    cost of one sub-step in worlds with parts taken away (empty world, the arena alone, no
    ball, no robot contacts, no wheel controller, 1 solver iteration; paired, interleaved),
    the cost of each per-step PyBullet call, and a cProfile split of ``env.step``.
``levers``
    Rollout-changing levers, candidates for a future physics version (the envs use none of
    them): each one's CPU speed-up of the physics and of the whole step (paired rounds: each
    round runs every lever on the same action block from the same seeded reset, in rotating
    order; the median of the per-round ratios to today's physics), and its trajectory error
    against today's physics by the method of ``playground_substeps.py``: the same open-loop
    action sequences from the same seeded starts (``drive``: random wheel commands held for
    1 s; ``chase``: the scripted ball-chaser's actions recorded closed-loop on today's
    physics, which push the ball), the robot's planar distance (cm) and yaw (deg) and the
    ball's distance from today's after 10, 25, 50 and 200 env steps (median over
    sequences). ``substeps40`` (2.5 ms, the original's step) is run too: how far today's
    physics is from a finer integration, the scale to read the levers' errors against.
``python``
    The Python work of a step without the physics (``env.step`` with the sub-steps stubbed
    out; the sub-step loop's call overhead on an empty world; the observation, the fell-off
    check and the wheel command alone), CPU us, for the three ids: run it with the old and
    the new code on ``PYTHONPATH`` to compare.
``identity``
    A sha256 over the full state (every body's base pose and velocity and every joint
    state, the fixed arena left out), the observations, rewards, flags and infos after every
    step of seeded rollouts (12 configurations x 2 seeds x 720 steps with resets: the three
    ids, both arenas, distractions, dense/respawn/polar, torque/facing/failure/timeout;
    random, scripted-chaser and drive-off actions). ``--save FILE`` writes them, ``--check
    FILE`` compares (exit status 1 if any differs): for changes that must leave every
    rollout bit-identical (run the save with the old code on ``PYTHONPATH``). ``--lever``
    runs them with a lever, to see which rollouts it changes.

    OMP_NUM_THREADS=1 python benchmarks/playground_physics.py profile
    OMP_NUM_THREADS=1 python benchmarks/playground_physics.py levers
    OMP_NUM_THREADS=1 python benchmarks/playground_physics.py levers --levers iters10 pyramid
    OMP_NUM_THREADS=1 python benchmarks/playground_physics.py python
    OMP_NUM_THREADS=1 python benchmarks/playground_physics.py identity --save /tmp/before.json
    OMP_NUM_THREADS=1 python benchmarks/playground_physics.py identity --check /tmp/before.json

Prints markdown; writes nothing unless ``--out`` is given.
"""
from __future__ import annotations

import argparse
import collections
import contextlib
import cProfile
import hashlib
import json
import math
import os
import pstats
import re
import shlex
import struct
import sys
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np
import pybullet

from bullet_envs.layout import ObsLayout
from bullet_envs.playground import PlayGroundEnv
from bullet_envs.playground import env as env_module
from bullet_envs.playground import scene
from bullet_envs.playground.env import STATE_FIELDS
from bullet_envs.playground.quiet import quiet_stdout
from bullet_envs.playground.robot import ROBOT, Pioneer
from bullet_envs.playground.scripted import ScriptedReacher
from bullet_envs.sim import asset_path

MARKS = (10, 25, 50, 200)
BREAKING_DEFAULT = 0.02  # Bullet's gContactBreakingThreshold


# =========================================================================== levers
def _params(**kw):
    def apply(env):
        pybullet.setPhysicsEngineParameter(physicsClientId=env._cid, **kw)
    return apply


def _objects_may_sleep(env):
    for body, _, _ in env._objects:
        pybullet.changeDynamics(body, -1, activationState=pybullet.ACTIVATION_STATE_ENABLE_SLEEPING,
                                physicsClientId=env._cid)


def _velocity_motor(env):
    """Bullet's implicit velocity motor (target qdot, max force) instead of the P
    controller: the pdControlPlugin's controllers removed, the motor set once per step."""
    robot = env.robot
    for j in robot.wheels:  # pdControlPlugin command 2: remove the joint's controller
        pybullet.executePluginCommand(robot.plugin, "", [2, robot.body, j], [],
                                      physicsClientId=env._cid)
    robot.use_plugin = False
    robot._motor = True


_MERGED_DIR = None


def merged_arena_urdf(arena: str) -> str:
    """The arena URDF with its walls merged into one fixed link of several boxes (a
    compound shape): one link instead of 4 (open) or 7 (closed). Written once per process."""
    global _MERGED_DIR
    if _MERGED_DIR is None:
        _MERGED_DIR = tempfile.mkdtemp(prefix="pg_arena_")
    path = Path(_MERGED_DIR) / f"arena_{arena}_merged.urdf"
    if not path.exists():
        src = Path(asset_path(scene.ARENAS[arena])).read_text()
        walls = re.findall(r'<link name="(wall_[a-z_]+)">(.*?)</link>\s*<joint name="\1_joint" '
                           r'type="fixed">\s*<parent link="floor"/><child link="\1"/>'
                           r'<origin xyz="([^"]+)"/>\s*</joint>', src, re.S)
        if not walls:
            raise RuntimeError(f"no walls found in {scene.ARENAS[arena]}")
        boxes = [(xyz, re.search(r'<box size="([^"]+)"/>', body).group(1))
                 for _, body, xyz in walls]
        vis = "\n".join(f'    <visual><origin xyz="{o}"/><geometry><box size="{b}"/></geometry>'
                        f'<material name="wall"/></visual>' for o, b in boxes)
        col = "\n".join(f'    <collision><origin xyz="{o}"/><geometry><box size="{b}"/>'
                        f'</geometry></collision>' for o, b in boxes)
        head = src[:src.index('  <link name="wall_')]
        path.write_text(
            head + '  <link name="walls">\n    <inertial><mass value="0"/><inertia ixx="0" '
            'ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>\n' + vis + "\n" + col
            + '\n    <contact><lateral_friction value="0.0"/><restitution value="1.0"/>'
            '</contact>\n  </link>\n  <joint name="walls_joint" type="fixed">\n    <parent '
            'link="floor"/><child link="walls"/><origin xyz="0 0 0"/>\n  </joint>\n</robot>\n')
    return str(path)


def _load_arena_merged(client, arena):
    body = pybullet.loadURDF(merged_arena_urdf(arena), [0, 0, scene.FLOOR_BASE_Z],
                             [0, 0, 0, 1], useFixedBase=True, physicsClientId=client)
    pybullet.setCollisionFilterGroupMask(body, -1, scene.STATIC_GROUP | scene.FLOOR_GROUP,
                                         ~scene.STATIC_GROUP, physicsClientId=client)
    return body


def _load_arena_maximal(client, arena):
    body = pybullet.loadURDF(asset_path(scene.ARENAS[arena]), [0, 0, scene.FLOOR_BASE_Z],
                             [0, 0, 0, 1], useFixedBase=True, useMaximalCoordinates=True,
                             physicsClientId=client)
    pybullet.setCollisionFilterGroupMask(body, -1, scene.STATIC_GROUP | scene.FLOOR_GROUP,
                                         ~scene.STATIC_GROUP, physicsClientId=client)
    return body


#: name -> (description, {"after_build": [fn], "arena": loader or None, "substeps": n})
LEVERS = {
    "today": ("today's physics (the reference)", {}),
    "substeps40": ("40 x 2.5 ms sub-steps (the original's; for scale)", {"substeps": 40}),
    "substeps10": ("10 x 10 ms sub-steps", {"substeps": 10}),
    "iters20": ("numSolverIterations 20 (today 50)", {"after_build": [_params(numSolverIterations=20)]}),
    "iters10": ("numSolverIterations 10", {"after_build": [_params(numSolverIterations=10)]}),
    "iters5": ("numSolverIterations 5", {"after_build": [_params(numSolverIterations=5)]}),
    "resid1e-5": ("solverResidualThreshold 1e-5 (today 1e-7)",
                  {"after_build": [_params(solverResidualThreshold=1e-5)]}),
    "resid1e-3": ("solverResidualThreshold 1e-3",
                  {"after_build": [_params(solverResidualThreshold=1e-3)]}),
    "pyramid": ("pyramid friction, enableConeFriction 0 (today 1)",
                {"after_build": [_params(enableConeFriction=0)]}),
    "merged_walls": ("the walls one fixed link of 4/7 boxes (today one link each)",
                     {"arena": _load_arena_merged}),
    "arena_maximal": ("the arena as static rigid bodies (useMaximalCoordinates)",
                      {"arena": _load_arena_maximal, "no_camera": True}),
    "objects_sleep": ("balls and distractions may sleep (ACTIVATION_STATE_ENABLE_SLEEPING)",
                      {"after_build": [_objects_may_sleep]}),
    "velocity_motor": ("Bullet's velocity motor for the wheels instead of the P controller",
                       {"after_build": [_velocity_motor]}),
    "breaking0.005": ("contactBreakingThreshold 0.005 (today 0.02)",
                      {"after_build": [_params(contactBreakingThreshold=0.005)]}),
}
DEFAULT_LEVERS = ["substeps40", "substeps10", "iters20", "iters10", "iters5", "resid1e-5",
                  "resid1e-3", "pyramid", "merged_walls", "arena_maximal", "objects_sleep",
                  "velocity_motor", "breaking0.005", "merged_walls+objects_sleep",
                  "pyramid+merged_walls", "pyramid+merged_walls+objects_sleep+resid1e-5",
                  "pyramid+arena_maximal+objects_sleep+resid1e-5"]


def lever_spec(name: str) -> dict:
    """The combined spec of ``a+b+...``."""
    spec = {"after_build": [], "arena": None, "substeps": None, "no_camera": False}
    for part in name.split("+"):
        if part not in LEVERS:
            raise SystemExit(f"unknown lever {part!r}; choose from {sorted(LEVERS)}")
        s = LEVERS[part][1]
        spec["after_build"] += s.get("after_build", [])
        spec["arena"] = s.get("arena", spec["arena"])
        spec["substeps"] = s.get("substeps", spec["substeps"])
        spec["no_camera"] = spec["no_camera"] or s.get("no_camera", False)
    return spec


class LeverEnv(PlayGroundEnv):
    """A PlayGround-v1 state env with a lever applied to every world it builds."""

    def __init__(self, lever: str = "today", **kwargs):
        self._lever_spec = spec = lever_spec(lever)
        if spec["substeps"]:
            kwargs.setdefault("substeps", spec["substeps"])
        super().__init__(**kwargs)

    def _build_world(self):
        # PyBullet keeps contactBreakingThreshold in a process-wide global (Bullet's
        # gContactBreakingThreshold), which outlives worlds and clients: set it in every
        # world, to Bullet's default 0.02 unless the lever changes it
        pybullet.setPhysicsEngineParameter(contactBreakingThreshold=BREAKING_DEFAULT,
                                           physicsClientId=self._cid)
        loader = self._lever_spec["arena"]
        with contextlib.ExitStack() as stack:
            if loader is not None:
                stack.enter_context(mock.patch.object(env_module, "load_arena", loader))
            if self._lever_spec["no_camera"]:  # the robot camera needs the floor as a base visual
                if self.observation_type == "image":
                    raise ValueError("this lever has no robot camera (state envs only)")
                stack.enter_context(mock.patch.object(self.camera, "attach", lambda *a: None))
            super()._build_world()
        for fn in self._lever_spec["after_build"]:
            fn(self)


_step_physics = Pioneer.step_physics


def _lever_step_physics(self, substeps):
    if getattr(self, "_motor", False):  # the velocity_motor lever
        pybullet.setJointMotorControlArray(self.body, self.wheels, pybullet.VELOCITY_CONTROL,
                                           targetVelocities=self._target, forces=self._force,
                                           physicsClientId=self.client)
        for _ in range(substeps):
            pybullet.stepSimulation(self.client)
        return
    _step_physics(self, substeps)


# ============================================================ trajectories (levers mode)
def drive_actions(seed: int, steps: int, hold: int = 10) -> np.ndarray:
    """As playground_substeps.drive_actions: uniform random commands held for ``hold``."""
    rng = np.random.default_rng(seed)
    blocks = rng.uniform(-1, 1, (math.ceil(steps / hold), 2))
    return np.repeat(blocks, hold, axis=0)[:steps].astype(np.float32)


def chase_actions(seed: int, steps: int) -> np.ndarray:
    """The scripted chaser's actions, closed-loop on today's physics."""
    env = PlayGroundEnv()
    ctrl = ScriptedReacher.for_env(env)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        a = ctrl(obs)
        out.append(a)
        obs, *_ = env.step(a)
    env.close()
    return np.array(out, dtype=np.float32)


def trajectory(lever: str, seed: int, actions: np.ndarray) -> np.ndarray:
    """(steps, 5): [robot x, robot y, yaw, ball x, ball y] after each action."""
    env = LeverEnv(lever)
    obs, _ = env.reset(seed=seed)
    lay = env.obs_layout
    out = []
    for a in actions:
        obs, *_ = env.step(a)
        pos, rpy, ball = lay.get(obs, "robot_pos"), lay.get(obs, "robot_rpy"), lay.get(obs, "ball_pos")
        out.append([pos[0], pos[1], rpy[2], ball[0], ball[1]])
    env.close()
    return np.array(out, dtype=np.float64)


def errors(traj: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """(steps, 3): robot planar error (cm), |yaw error| (deg), ball planar error (cm)."""
    robot = 100 * np.hypot(traj[:, 0] - ref[:, 0], traj[:, 1] - ref[:, 1])
    dyaw = np.degrees(np.abs(np.arctan2(np.sin(traj[:, 2] - ref[:, 2]),
                                        np.cos(traj[:, 2] - ref[:, 2]))))
    ball = 100 * np.hypot(traj[:, 3] - ref[:, 3], traj[:, 4] - ref[:, 4])
    return np.stack([robot, dyaw, ball], axis=1)


def speedups(levers, rounds: int, block: int, observation: str = "state"):
    """Per lever: (physics speed-up, step speed-up, physics CPU us/step, step CPU us/step),
    medians of per-round ratios to "today" (run in every round)."""
    names = ["today"] + [n for n in levers if n != "today"]
    phys_time = [0.0]

    def timed(self, n):
        t0 = time.thread_time()
        _lever_step_physics(self, n)
        phys_time[0] += time.thread_time() - t0

    envs = {n: LeverEnv(n, observation=observation) for n in names}
    rng = np.random.default_rng(0)
    step_us = {n: [] for n in names}
    phys_us = {n: [] for n in names}
    with mock.patch.object(Pioneer, "step_physics", timed):
        for env in envs.values():
            env.reset(seed=0)
        for r in range(rounds):
            acts = rng.uniform(-1, 1, (block, 2)).astype(np.float32)
            k = r % len(names)
            order = names[k:] + names[:k]
            for n in (order if r % 2 == 0 else order[::-1]):
                env = envs[n]
                env.reset(seed=r)
                phys_time[0], used = 0.0, 0.0
                for a in acts:
                    t0 = time.thread_time()
                    env.step(a)
                    used += time.thread_time() - t0
                step_us[n].append(1e6 * used / block)
                phys_us[n].append(1e6 * phys_time[0] / block)
    for env in envs.values():
        env.close()
    out = {}
    for n in names:
        rp = np.array(phys_us["today"]) / np.array(phys_us[n])
        rs = np.array(step_us["today"]) / np.array(step_us[n])
        out[n] = (float(np.median(rp)), float(np.median(rs)), float(np.median(phys_us[n])),
                  float(np.median(step_us[n])),
                  (float(np.percentile(rp, 25)), float(np.percentile(rp, 75))))
    return out


def run_levers(args) -> list:
    levers = args.levers or DEFAULT_LEVERS
    for n in levers:
        lever_spec(n)
    t_start = time.perf_counter()
    seqs = {"drive": [drive_actions(s, args.steps) for s in range(args.episodes)],
            "chase": [chase_actions(s, args.steps) for s in range(args.episodes)]}
    refs = {k: [trajectory("today", s, a) for s, a in enumerate(v)] for k, v in seqs.items()}
    marks = [m for m in MARKS if m <= args.steps]
    speed = speedups(levers, args.rounds, args.block, args.observation)
    lines = [f"Command: `OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '')} python "
             f"benchmarks/playground_physics.py {shlex.join(args.argv)}`", "",
             f"Speed: {args.rounds} paired rounds of {args.block} env steps of the "
             f"{args.observation} env (random actions, "
             "resets outside the timer), CPU time of the stepping thread; speed-up = median "
             "over rounds of today's time / the lever's (interquartile range of the physics "
             "ratio in brackets). Errors: median over "
             f"{args.episodes} sequences of each kind against today's physics, robot xy (cm) "
             "/ yaw (deg) / ball xy (cm); a sequence is equal to today's when its robot x, y, "
             "yaw and ball x, y (float32 observations) are after every step.", "",
             "| lever | physics speed-up | step speed-up | physics CPU us/step | kind | "
             + " | ".join(f"step {m}" for m in marks) + f" | max robot cm at step {marks[-1]} "
             "| sequences equal to today's |",
             "|---|---:|---:|---:|---|" + "---:|" * (len(marks) + 2)]
    for n in levers:
        trajs = {k: [trajectory(n, s, a) for s, a in enumerate(v)] for k, v in seqs.items()}
        sp = speed[n]
        for j, kind in enumerate(seqs):
            e = np.array([errors(t, r) for t, r in zip(trajs[kind], refs[kind])])
            cells = [" / ".join(f"{np.median(e[:, m - 1, q]):.2f}" for q in range(3))
                     for m in marks]
            head = (f"| {n} | {sp[0]:.2f} ({sp[4][0]:.2f}-{sp[4][1]:.2f}) | {sp[1]:.2f} | "
                    f"{sp[2]:.0f} |" if j == 0 else "| | | | |")
            same = sum(bool((t == r).all()) for t, r in zip(trajs[kind], refs[kind]))
            lines.append(f"{head} {kind} | " + " | ".join(cells)
                         + f" | {e[:, marks[-1] - 1, 0].max():.2f} | {same} of {len(e)} |")
        print(f"{n}: physics x{sp[0]:.2f}, step x{sp[1]:.2f}", file=sys.stderr, flush=True)
    lines += ["", f"today's physics: {speed['today'][2]:.0f} us CPU per env step of "
              f"{speed['today'][3]:.0f} us ({1e6 / speed['today'][3]:.0f} steps per CPU second; "
              "the levers': " + ", ".join(f"{n} {1e6 / speed[n][3]:.0f}" for n in levers)
              + "); levers: "
              + "; ".join(f"`{n}` {LEVERS[n][0]}" for n in sorted({p for n in levers
                                                                 for p in n.split("+")})),
              f"Wall time: {time.perf_counter() - t_start:.0f} s"]
    return lines


# ======================================================================== profile mode
def _interleaved_substep_cost(worlds: dict, rounds: int = 6, steps: int = 200):
    """worlds: name -> (env or client, prepare(env, round), act(env, a)). Median CPU us per
    sub-step over paired rounds (the same actions, rotating order)."""
    rng = np.random.default_rng(0)
    res = {n: [] for n in worlds}
    names = list(worlds)
    for r in range(rounds):
        acts = rng.uniform(-1, 1, (steps, 2))
        for n in (names if r % 2 == 0 else names[::-1]):
            env, prepare, act = worlds[n]
            cid = prepare(env, r)
            used = 0.0
            for a in acts:
                act(env, a)
                t0 = time.thread_time()
                for _ in range(20):
                    pybullet.stepSimulation(cid)
                used += time.thread_time() - t0
            res[n].append(1e6 * used / steps / 20)
    return {n: float(np.median(v)) for n, v in res.items()}


def run_profile(args) -> list:
    lines = [f"Command: `OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '')} python "
             f"benchmarks/playground_physics.py {shlex.join(args.argv)}`", ""]
    env = PlayGroundEnv()
    env.reset(seed=0)
    cid = env._cid
    lines += ["Engine parameters (getPhysicsEngineParameters): "
              + repr(pybullet.getPhysicsEngineParameters(physicsClientId=cid)), ""]
    lines += ["| body | link | mass | friction | restitution (as getDynamicsInfo reports it) | "
              "collision shapes (type: full sizes or radii) |",
              "|---|---:|---:|---:|---:|---|"]
    kinds = {pybullet.GEOM_BOX: "box", pybullet.GEOM_SPHERE: "sphere",
             pybullet.GEOM_CYLINDER: "cylinder", pybullet.GEOM_PLANE: "plane"}
    for i in range(pybullet.getNumBodies(physicsClientId=cid)):
        b = pybullet.getBodyUniqueId(i, physicsClientId=cid)
        name = pybullet.getBodyInfo(b, physicsClientId=cid)[1].decode()
        for link in range(-1, pybullet.getNumJoints(b, physicsClientId=cid)):
            info = pybullet.getDynamicsInfo(b, link, physicsClientId=cid)
            try:
                shapes = pybullet.getCollisionShapeData(b, link, physicsClientId=cid)
                desc = ", ".join(f"{kinds.get(s[2], s[2])}: "
                                 + " ".join(f"{d:g}" for d in s[3][:3]) for s in shapes)
            except pybullet.error:  # a maximal-coordinates body (the ball): a sphere r 0.127
                desc = "(rigid body; sphere r 0.127 from ball.urdf)"
            lines.append(f"| {name} ({b}) | {link} | {info[0]:g} | {info[1]:g} | "
                         f"{info[5]:g} | {desc} |")
    lines += ["", "Collision filters: arena floor group STATIC|FLOOR mask ~STATIC (walls: "
              "PyBullet's static default), robot chassis default, wheel spheres group WHEEL "
              "mask FLOOR (see bullet_envs/playground/scene.py)", ""]

    # contact points per sub-step, and the cost of a sub-step by its contact count
    by_count = collections.defaultdict(list)
    pairs = collections.Counter()
    summary = []
    rng = np.random.default_rng(0)
    for cfg, kw in (("random", {}), ("chase", {}),
                    ("random, open arena, distractions can, car_wheel, table",
                     {"arena": "open", "distractions": ("can", "car_wheel", "table")})):
        e = PlayGroundEnv(**kw)
        obs, _ = e.reset(seed=1)
        ctrl = ScriptedReacher(ObsLayout(STATE_FIELDS)) if cfg == "chase" else None
        counts, costs = [], []
        for t in range(600):
            a = ctrl(obs) if ctrl is not None else rng.uniform(-1, 1, 2)
            e.robot.apply_action(*(float(v) for v in np.clip(a, -1, 1)))
            for _ in range(20):
                t0 = time.thread_time()
                pybullet.stepSimulation(e._cid)
                dt = time.thread_time() - t0
                cps = pybullet.getContactPoints(physicsClientId=e._cid)
                counts.append(len(cps))
                costs.append(dt)
                if "distractions" not in cfg:
                    by_count[len(cps)].append(dt)
                for c in cps:
                    pairs[(cfg, c[1], c[3], c[2], c[4])] += 1
            obs = e._observe()[0]
            if (t + 1) % 200 == 0:
                obs, _ = e.reset()
        e.close()
        summary.append((cfg, np.mean(counts), np.max(counts), 1e6 * np.median(costs),
                        1e6 * np.mean(costs)))
    lines += ["Contact points per 5 ms sub-step, 600 env steps (12,000 sub-steps, a reset "
              "every 200 env steps) of each rollout, and the sub-step's CPU cost:", "",
              "| rollout | mean points | max | median us | mean us |", "|---|---:|---:|---:|---:|"]
    lines += [f"| {c} | {m:.1f} | {x} | {md:.1f} | {mn:.1f} |" for c, m, x, md, mn in summary]
    n_sub = sum(len(v) for v in by_count.values())
    lines += ["", "The CPU cost of a sub-step by its number of contact points (the random and "
              f"chase rollouts, {n_sub} sub-steps):", "",
              "| contact points | share of sub-steps | median us | mean us |",
              "|---:|---:|---:|---:|"]
    for k in sorted(by_count):
        v = np.array(by_count[k]) * 1e6
        lines.append(f"| {k} | {len(v) / n_sub:.1%} | {np.median(v):.1f} | {v.mean():.1f} |")
    lines += ["", "Contact pairs (bodyA, linkA) - (bodyB, linkB): the arena is body 0 (link -1 "
              "the floor, 0.. the walls), the robot 1 (link -1 the chassis with its caster and "
              "guards, 0/1 the wheels), the red ball 2, distractions 3.. (can, car_wheel, "
              "table); contact points summed over the sub-steps", "",
              "| rollout | pair | points |", "|---|---|---:|"]
    for (cfg, a, la, b, lb), n in sorted(pairs.items(), key=lambda kv: (kv[0][0], -kv[1])):
        lines.append(f"| {cfg} | ({a}, {la}) - ({b}, {lb}) | {n} |")

    # one sub-step's cost in worlds with parts taken away
    def world(arena):
        c = pybullet.connect(pybullet.DIRECT)
        pybullet.setTimeStep(0.005, physicsClientId=c)
        pybullet.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)
        if arena:
            scene.load_arena(c, "closed")
        return c

    def drive(env, a):
        env.robot.apply_action(float(a[0]), float(a[1]))

    def nothing(env, a):
        pass

    def prep(variant):
        def prepare(env, r):
            if isinstance(env, int):
                return env
            env.reset(seed=r)
            c = env._cid
            if variant == "no ball":
                pybullet.removeBody(env.ball, physicsClientId=c)
            elif variant == "no robot contacts":
                for link in (-1, 0, 1):
                    pybullet.setCollisionFilterGroupMask(env.robot.body, link, 0, 0,
                                                         physicsClientId=c)
            elif variant == "1 solver iteration":
                pybullet.setPhysicsEngineParameter(numSolverIterations=1, physicsClientId=c)
            elif variant == "controllers removed":
                for j in env.robot.wheels:
                    pybullet.executePluginCommand(env.robot.plugin, "", [2, env.robot.body, j],
                                                  [], physicsClientId=c)
            return c
        return prepare

    driving = {"full (driving)": (PlayGroundEnv(), prep("full"), drive)}
    for v in ("no ball", "no robot contacts", "1 solver iteration"):
        driving[f"{v} (driving)"] = (PlayGroundEnv(), prep(v), drive)
    resting = {"empty world": (world(False), prep(""), nothing),
               "the arena alone": (world(True), prep(""), nothing),
               "full (at rest)": (PlayGroundEnv(), prep("full"), nothing),
               "controllers removed (at rest)": (PlayGroundEnv(), prep("controllers removed"),
                                                 nothing),
               "pdControlPlugin not loaded (at rest)": (PlayGroundEnv(use_pd_plugin=False),
                                                        prep("full"), nothing)}
    costs = _interleaved_substep_cost(driving)
    costs.update(_interleaved_substep_cost(resting))
    lines += ["", "CPU us per 5 ms sub-step (stepSimulation), median of 6 paired rounds of 200 "
              "env steps (driving: random actions; at rest: no actions after the reset):", "",
              "| world | us/sub-step |", "|---|---:|"]
    lines += [f"| {n} | {v:.1f} |" for n, v in costs.items()]

    # the per-step PyBullet calls
    for a in rng.uniform(-1, 1, (20, 2)).astype(np.float32):
        env.step(a)
    robot = env.robot

    def per_call(fn, n=5000):
        best = math.inf
        for _ in range(5):
            t0 = time.thread_time()
            for _ in range(n):
                fn()
            best = min(best, (time.thread_time() - t0) / n)
        return 1e6 * best

    calls = {
        "getBasePositionAndOrientation": lambda: pybullet.getBasePositionAndOrientation(robot.body, cid),
        "getBaseVelocity": lambda: pybullet.getBaseVelocity(robot.body, cid),
        "getJointStates (2 wheels)": lambda: pybullet.getJointStates(robot.body, robot.wheels, cid),
        "getContactPoints (all)": lambda: pybullet.getContactPoints(physicsClientId=cid),
        "multiplyTransforms": lambda: pybullet.multiplyTransforms((1, 2, 3), (0, 0, 0, 1),
                                                                  (1, 2, 3), (0, 0, 0, 1)),
        "executePluginCommand (one wheel's command)":
            lambda: pybullet.executePluginCommand(robot.plugin, "", robot._plugin_ints[0],
                                                  [0.0, 1.0, 1.0, 0.0, 1.0], cid),
        "setJointMotorControlArray (torques, 2 wheels)":
            lambda: pybullet.setJointMotorControlArray(robot.body, robot.wheels,
                                                       pybullet.TORQUE_CONTROL,
                                                       forces=[0.0, 0.0], physicsClientId=cid),
        "Pioneer.apply_action": lambda: robot.apply_action(0.3, -0.2),
        "PlayGroundEnv._observe": env._observe,
        "PlayGroundEnv._fell_off": env._fell_off,
    }
    lines += ["", "CPU us per call (min of 5 windows of 5,000 calls):", "",
              "| call | us |", "|---|---:|"]
    for n, fn in calls.items():
        lines.append(f"| {n} | {per_call(fn):.2f} |")
    empty = world(False)
    for label, kwargs in (("stepSimulation(physicsClientId=cid), empty world",
                           {"physicsClientId": empty}), ("stepSimulation(cid), empty world", None)):
        fn = ((lambda: pybullet.stepSimulation(**kwargs)) if kwargs
              else (lambda: pybullet.stepSimulation(empty)))
        lines.append(f"| {label} | {per_call(fn, 20000):.2f} |")

    # Bullet's own profile zones (counts; its timer inflates the times of small zones)
    log_dir = tempfile.mkdtemp(prefix="pg_zones_")
    env.reset(seed=0)
    for a in rng.uniform(-1, 1, (20, 2)).astype(np.float32):
        env.step(a)
    n_env = 100
    log = pybullet.startStateLogging(pybullet.STATE_LOGGING_PROFILE_TIMINGS,
                                     str(Path(log_dir) / "zones.json"), physicsClientId=cid)
    for a in rng.uniform(-1, 1, (n_env, 2)).astype(np.float32):
        robot.apply_action(float(a[0]), float(a[1]))
        for _ in range(20):
            pybullet.stepSimulation(cid)
    pybullet.stopStateLogging(log, physicsClientId=cid)
    events = []
    for f in Path(log_dir).glob("zones.json*"):
        events += json.loads(f.read_text())["traceEvents"]
    opened, incl, count = {}, collections.defaultdict(float), collections.Counter()
    for ev in events:
        if ev["ph"] == "B":
            opened[ev["name"]] = ev["ts"]
        elif ev["name"] in opened:
            zone = re.sub(r"\d+$", "", ev["name"])
            incl[zone] += ev["ts"] - opened.pop(ev["name"])
            count[zone] += 1
    n_sub = 20 * n_env
    whole = incl.get("CMD_STEP_FORWARD_SIMULATION", 0.0) or 1.0
    lines += ["", f"Bullet's profile zones over {n_sub} sub-steps (pybullet "
              "STATE_LOGGING_PROFILE_TIMINGS, random actions): calls per sub-step and inclusive "
              "time as a share of CMD_STEP_FORWARD_SIMULATION (the zone timer itself inflates "
              f"small zones: {whole / n_sub:.1f} us per logged sub-step)", "",
              "| zone | calls per sub-step | share |", "|---|---:|---:|"]
    for zone, t in sorted(incl.items(), key=lambda kv: -kv[1]):
        if zone.startswith("b3") or (t < 0.01 * whole and zone != "solveSingleIteration"):
            continue
        lines.append(f"| {zone} | {count[zone] / n_sub:.2f} | {t / whole:.0%} |")

    # what a reset costs (it rebuilds the world)
    def best_ms(fn, n=20):
        out = math.inf
        for _ in range(5):
            t0 = time.thread_time()
            for _ in range(n):
                fn()
            out = min(out, (time.thread_time() - t0) / n)
        return 1e3 * out

    loader = pybullet.connect(pybullet.DIRECT)
    merge = pybullet.URDF_MERGE_FIXED_LINKS | pybullet.URDF_USE_INERTIA_FROM_FILE

    def load(path, **kw):
        def fn():
            pybullet.resetSimulation(physicsClientId=loader)
            with quiet_stdout():
                pybullet.loadURDF(asset_path(path), physicsClientId=loader, **kw)
        return fn

    reset_rows = [
        ("PlayGroundEnv.reset (all of it)", best_ms(env.reset)),
        ("resetSimulation of an empty world", best_ms(
            lambda: pybullet.resetSimulation(physicsClientId=loader))),
        ("resetSimulation + loadURDF robot", best_ms(load(ROBOT.urdf, flags=merge))),
        ("resetSimulation + loadURDF robot, URDF_IGNORE_VISUAL_SHAPES", best_ms(
            load(ROBOT.urdf, flags=merge | pybullet.URDF_IGNORE_VISUAL_SHAPES))),
        ("resetSimulation + loadURDF closed arena", best_ms(
            load(scene.ARENAS["closed"], useFixedBase=True))),
        ("resetSimulation + loadURDF ball", best_ms(
            load(scene.BALL.urdf, useMaximalCoordinates=True))),
    ]
    pybullet.disconnect(loader)
    lines += ["", "A reset rebuilds the world: CPU ms (min of 5 windows of 20)", "",
              "| what | ms |", "|---|---:|"]
    lines += [f"| {n} | {v:.2f} |" for n, v in reset_rows]

    # cProfile split of env.step
    acts = rng.uniform(-1, 1, (args.steps * 10, 2)).astype(np.float32)
    env.reset(seed=0)
    t0 = time.thread_time()
    for i, a in enumerate(acts):
        env.step(a)
        if (i + 1) % 200 == 0:
            env.reset()
    plain = (time.thread_time() - t0) / len(acts)
    prof = cProfile.Profile(time.thread_time)
    env.reset(seed=0)
    prof.enable()
    for i, a in enumerate(acts):
        env.step(a)
        if (i + 1) % 200 == 0:
            env.reset()
    prof.disable()
    st = pstats.Stats(prof).stats
    total = sum(v[2] for v in st.values())
    rows = sorted(((v[2], v[0], k) for k, v in st.items()), reverse=True)[:12]
    lines += ["", f"cProfile of {len(acts)} env steps with a reset every 200 (unprofiled: "
              f"{1e3 * plain:.3f} ms CPU per step with resets; profiled total "
              f"{1e3 * total / len(acts):.3f} ms): own time per env step", "",
              "| function | calls per step | own ms per step | share |", "|---|---:|---:|---:|"]
    for own, calls_n, (fname, line, func) in rows:
        where = func if fname == "~" else f"{Path(fname).name}:{line} {func}"
        lines.append(f"| {where} | {calls_n / len(acts):.2f} | {1e3 * own / len(acts):.4f} | "
                     f"{own / total:.1%} |")
    env.close()
    return lines


# ========================================================================= python mode
def run_python(args) -> list:
    """The Python work of a step without the physics: ``env.step`` with
    ``Pioneer.step_physics`` stubbed out, the 20-sub-step loop on an empty PyBullet world
    (its call overhead), and the observation, fell-off check and wheel command alone. Min
    over 7 windows, CPU us per call."""
    lines = [f"Command: `OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '')} python "
             f"benchmarks/playground_physics.py {shlex.join(args.argv)}` (code: "
             f"{Path(env_module.__file__).parents[2]})", "",
             "| env | step without physics | sub-step loop, empty world | _observe | "
             "_fell_off | apply_action |", "|---|---:|---:|---:|---:|---:|"]
    for name, kw in (("PlayGround", {}), ("PlayGroundTwoBalls", {"blue_ball": True}),
                     ("PlayGroundImage", {"observation": "image"})):
        env = PlayGroundEnv(**kw)
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        for a in rng.uniform(-1, 1, (30, 2)).astype(np.float32):
            env.step(a)  # a moving robot
        acts = rng.uniform(-1, 1, (3000, 2)).astype(np.float32)
        robot = env.robot

        def best(fn, n=3000):
            out = math.inf
            for _ in range(7):
                t0 = time.thread_time()
                for i in range(n):
                    fn(i)
                out = min(out, (time.thread_time() - t0) / n)
            return 1e6 * out

        with mock.patch.object(robot, "step_physics", lambda n: None):
            step = best(lambda i: env.step(acts[i]), 3000 if name != "PlayGroundImage" else 1000)
        empty = pybullet.connect(pybullet.DIRECT)
        cid, robot.client = robot.client, empty
        loop = best(lambda i: robot.step_physics(20), 1000)
        robot.client = cid
        pybullet.disconnect(empty)
        image = np.zeros(1) if kw.get("observation") == "image" else None
        observe = best(lambda i: env._observe(image=image))
        fell = best(lambda i: env._fell_off())
        command = best(lambda i: robot.apply_action(0.3, -0.2))
        lines.append(f"| {name} | {step:.2f} | {loop:.2f} | {observe:.2f} | {fell:.2f} | "
                     f"{command:.2f} |")
        env.close()
    return lines


# ======================================================================= identity mode
BASE_KW = {"PlayGround": {}, "PlayGroundTwoBalls": {"blue_ball": True},
           "PlayGroundImage": {"observation": "image"}}
IDENTITY_CONFIGS = [
    ("PlayGround", {}),
    ("PlayGround", {"arena": "open", "distractions": ("can", "car_wheel", "table"),
                    "reward_type": "dense", "on_success": "respawn", "placement": "polar"}),
    ("PlayGroundTwoBalls", {}),
    ("PlayGroundTwoBalls", {"arena": "open"}),
    ("PlayGroundImage", {}),
    ("PlayGroundImage", {"arena": "open", "blue_ball": True,
                         "distractions": ("can", "cup", "car_wheel"), "reward_type": "dense",
                         "on_success": "respawn", "placement": "polar"}),
    ("PlayGround", {"control": "torque", "require_facing": True, "failure_distance": 2.0,
                    "timeout_reward": -1.0}),
    ("PlayGround", {"_policy": "chase"}),
    ("PlayGroundTwoBalls", {"_policy": "chase", "on_success": "respawn",
                            "reward_type": "dense"}),
    ("PlayGroundImage", {"_policy": "chase", "distractions": ("table", "can")}),
    ("PlayGround", {"_policy": "forward", "arena": "open", "blue_ball": True,
                    "distractions": ("cup",)}),
    ("PlayGroundImage", {"_policy": "forward", "arena": "open"}),
]


def _world_state(env) -> bytes:
    u, out = env.unwrapped, []
    cid = u._cid
    for i in range(pybullet.getNumBodies(physicsClientId=cid)):
        b = pybullet.getBodyUniqueId(i, physicsClientId=cid)
        if b == u.arena_body:
            continue  # fixed
        out += pybullet.getBasePositionAndOrientation(b, physicsClientId=cid)
        out += pybullet.getBaseVelocity(b, physicsClientId=cid)
        for j in range(pybullet.getNumJoints(b, physicsClientId=cid)):
            s = pybullet.getJointState(b, j, physicsClientId=cid)
            out.append((s[0], s[1]))
    return repr(out).encode()


def _obs_bytes(obs) -> bytes:
    if isinstance(obs, dict):
        return b"".join(k.encode() + np.ascontiguousarray(v).tobytes()
                        for k, v in sorted(obs.items()))
    return np.ascontiguousarray(obs).tobytes()


def identity_rollout(name: str, kw: dict, seed: int, steps: int = 720,
                     lever: str = "today") -> str:
    from gymnasium.wrappers import TimeLimit
    kw = dict(kw)
    policy = kw.pop("_policy", "random")
    kw = {**BASE_KW[name], **kw}
    env = TimeLimit(PlayGroundEnv(**kw) if lever == "today" else LeverEnv(lever, **kw), 200)
    u = env.unwrapped
    noise = np.random.default_rng(seed + 1000).uniform(-1.1, 1.1, (steps, 2)).astype(np.float32)
    ctrl = ScriptedReacher(ObsLayout(STATE_FIELDS)) if policy == "chase" else None

    def true_state():  # the chaser steers by the true state (image envs too)
        pos, orn = u.robot.pose()
        vel, w = u.robot.velocity()
        (ql, vl), (qr, vr) = u.robot.wheel_states()
        ball = pybullet.getBasePositionAndOrientation(u.ball, physicsClientId=u._cid)[0]
        return np.array(ball + pos + pybullet.getEulerFromQuaternion(orn) + vel + w
                        + (math.sin(ql), math.cos(ql), vl, math.sin(qr), math.cos(qr), vr))

    h = hashlib.sha256()

    def record(obs, info):
        h.update(_obs_bytes(obs))
        h.update(repr(sorted(info.items())).encode())
        h.update(_world_state(env))

    record(*env.reset(seed=seed))
    for t in range(steps):
        a = noise[t]
        if policy == "chase":
            a = (np.asarray(ctrl(true_state()), np.float32) + 0.3 * a).astype(np.float32)
        elif policy == "forward":
            a = (np.float32(0.9) + 0.2 * a).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        h.update(struct.pack("d??", r, term, trunc))
        record(obs, info)
        if term or trunc:
            record(*env.reset())
    env.close()
    return h.hexdigest()


def run_identity(args) -> list:
    got = {}
    for i, (name, kw) in enumerate(IDENTITY_CONFIGS):
        for seed in (0, 1):
            if args.lever != "today" and lever_spec(args.lever)["no_camera"] \
                    and name == "PlayGroundImage":
                continue
            got[f"{i}:{name}:{seed}"] = identity_rollout(name, kw, seed, lever=args.lever)
            print(f"{i}:{name}:{seed} {got[f'{i}:{name}:{seed}'][:16]}", file=sys.stderr,
                  flush=True)
    lines = [f"Command: `OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '')} python "
             f"benchmarks/playground_physics.py {shlex.join(args.argv)}` (code: "
             f"{Path(env_module.__file__).parents[2]}; lever: {args.lever})", ""]
    if args.save:
        args.save.write_text(json.dumps(got, indent=1) + "\n")
        lines.append(f"{len(got)} rollout hashes written to {args.save}")
    if args.check:
        want = json.loads(args.check.read_text())
        same = [k for k in got if want.get(k) == got[k]]
        args.check_failed = len(same) != len(got)
        lines.append(f"{len(same)} of {len(got)} rollouts bit-identical to {args.check}")
        lines += [f"differs: {k}" for k in got if k not in same]
    return lines


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mode", choices=("profile", "levers", "identity", "python"))
    p.add_argument("--levers", nargs="+", help=f"levers mode: which (a+b combines); default "
                   f"{' '.join(DEFAULT_LEVERS)}")
    p.add_argument("--episodes", type=int, default=20, help="levers: sequences of each kind")
    p.add_argument("--steps", type=int, default=200, help="levers: env steps per sequence; "
                   "profile: the cProfile run is 10x this")
    p.add_argument("--rounds", type=int, default=24, help="levers: paired speed rounds")
    p.add_argument("--block", type=int, default=100, help="levers: env steps per round")
    p.add_argument("--observation", default="state", choices=("state", "image"),
                   help="levers: the env whose speed is measured (errors: always the state "
                   "env's trajectories, which the image env shares)")
    p.add_argument("--lever", default="today", help="identity: run the rollouts with this "
                   "lever (to see which rollouts it changes)")
    p.add_argument("--save", type=Path, help="identity: write the rollout hashes here")
    p.add_argument("--check", type=Path, help="identity: compare with these hashes")
    p.add_argument("--out", type=Path, help="also write the report (markdown) here")
    args = p.parse_args(argv)
    args.argv = argv
    if args.episodes < 1 or args.steps < 1 or args.rounds < 1 or args.block < 1:
        p.error("--episodes, --steps, --rounds and --block must be >= 1")
    with mock.patch.object(Pioneer, "step_physics", _lever_step_physics):
        lines = {"profile": run_profile, "levers": run_levers, "identity": run_identity,
                 "python": run_python}[args.mode](args)
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 1 if getattr(args, "check_failed", False) else 0


if __name__ == "__main__":
    raise SystemExit(main())
