"""PlayGroundImage step: where a step's CPU time goes, and the camera before / after (issue 23).

    OMP_NUM_THREADS=1 python benchmarks/playground_image.py profile
    OMP_NUM_THREADS=1 python benchmarks/playground_image.py ab
    OMP_NUM_THREADS=1 python benchmarks/playground_image.py hashes --save ref.json
    OMP_NUM_THREADS=1 python benchmarks/playground_image.py hashes --check ref.json

``profile``: ``bullet_envs/PlayGroundImage-v1`` stepped with random actions (resets outside
the timers, as in ``env_throughput.py``), CPU time of the thread (``time.thread_time_ns``)
split into the physics (``Pioneer.step_physics``: the 20 sub-steps), the camera's
``getCameraImage`` call (TinyRenderer and PyBullet's copies), ``computeViewMatrix``, the floor
fill (the rest of ``RobotCamera.render`` but the RGBA to RGB conversion), that conversion
(``cv2.cvtColor``), the rest of the observation (getters, the states array, the camera pose)
and the rest of the step (action check, wheel command, task logic, info, Gymnasium's
wrappers); best of 5 windows of 2,000 steps (timer overhead included: ~0.3 us a timed call,
8 a step). ``--legacy``: the same with the camera as it was before (:func:`legacy_render`).
Then ``getCameraImage`` alone at the poses of a random rollout: as the camera calls it,
with every visual hidden (TinyRenderer's fixed cost of a frame: buffers cleared, flipped and
copied), at 1 x 1 with every visual hidden (the call itself), and with only the walls shown.

``ab``: two envs made alike and reset with the same seed step the same random actions in
turns of ``--block`` steps for ``--rounds`` rounds (order alternating); one has its camera's
``render`` replaced by the camera as it was before the floor test skipped rows
(:func:`legacy_render`, a copy of commit e35797a's). Steps per CPU second
(``time.process_time``) per turn; reports the best of each and the median of the per-round
ratios. The two envs must see identical observations (checked every step).

``hashes``: the sha256 of every observation (image and states bytes), reward, flag and info
of 12 seeded 200-step rollouts with random actions in four configurations (closed arena;
open arena with three distractions; the blue ball, dense reward, respawn and polar placement;
open arena with ``on_success="continue"``). ``--save`` writes them, ``--check`` compares.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import struct
import time
from pathlib import Path

import numpy as np
import pybullet

from bullet_envs.playground import camera as camera_module
from bullet_envs.playground import env as env_module
from bullet_envs.playground import robot as robot_module

HASH_CONFIGS = (
    {},
    {"arena": "open", "distractions": ("can", "car_wheel", "table")},
    {"blue_ball": True, "reward_type": "dense", "on_success": "respawn", "placement": "polar"},
    {"arena": "open", "on_success": "continue"},
)


def legacy_render(self, eye, forward, up):
    """``RobotCamera.render`` as of commit e35797a: the floor test over every pixel."""
    import cv2
    cv2 = camera_module._CV2 or cv2  # (the profile's timed stand-ins)
    pybullet = camera_module.pybullet

    side, cid = self.size, self.client
    ex, ey, ez = eye
    fx, fy, fz = forward
    ux, uy, uz = up
    view = pybullet.computeViewMatrix([ex, ey, ez], [ex + fx, ey + fy, ez + fz],
                                      [ux, uy, uz], physicsClientId=cid)
    _, _, rgba, depth, _ = pybullet.getCameraImage(
        side, side, viewMatrix=view, projectionMatrix=self.projection,
        renderer=pybullet.ER_TINY_RENDERER, shadow=0,
        flags=pybullet.ER_NO_SEGMENTATION_MASK, physicsClientId=cid)
    rgba = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(side, side, 4))
    if ez > 0.0:
        rx, ry, rz = fy * uz - fz * uy, fz * ux - fx * uz, fx * uy - fy * ux
        half = self.floor_half
        coeffs = []
        for w1, w2, w3, c in ((0.0, 0.0, 1.0, ez / self.far),
                              (ez, 0.0, half - ex, 0.0), (-ez, 0.0, half + ex, 0.0),
                              (0.0, ez, half - ey, 0.0), (0.0, -ez, half + ey, 0.0)):
            coeffs.append((w1 * rx + w2 * ry + w3 * rz, w1 * ux + w2 * uy + w3 * uz,
                           w1 * fx + w2 * fy + w3 * fz + c))
        floor = np.logical_and.reduce(np.array(coeffs) @ self._rays <= 0.0, axis=0)
        floor &= np.asarray(depth).reshape(-1) >= 1.0
        np.putmask(rgba.view(np.uint32).reshape(-1), floor, self._floor_rgba32)
    return cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)


def _make(**kw):
    import gymnasium as gym

    import bullet_envs  # noqa: F401  (registers the ids)
    return gym.make("bullet_envs/PlayGroundImage-v1", **kw)


# ------------------------------------------------------------------ profile
def run_profile(args) -> list:
    import cv2

    clock = time.thread_time_ns
    acc: dict = {}

    def timed(key, fn):
        def call(*a, **k):
            t = clock()
            try:
                return fn(*a, **k)
            finally:
                acc[key] = acc.get(key, 0) + clock() - t
        return call

    class TimedPyBullet:  # what camera.py sees as ``pybullet``
        getCameraImage = staticmethod(timed("getCameraImage", pybullet.getCameraImage))
        computeViewMatrix = staticmethod(timed("computeViewMatrix", pybullet.computeViewMatrix))

        def __getattr__(self, name):
            return getattr(pybullet, name)

    class TimedCv2:  # what camera.py (and legacy_render) see as ``cv2``
        cvtColor = staticmethod(timed("cvtColor", cv2.cvtColor))

        def __getattr__(self, name):
            return getattr(cv2, name)

    saved = (camera_module.pybullet, camera_module._CV2, camera_module.RobotCamera.render,
             robot_module.Pioneer.step_physics, robot_module.Pioneer.camera_frame,
             env_module.PlayGroundEnv._observe)
    camera_module.pybullet, camera_module._CV2 = TimedPyBullet(), TimedCv2()
    camera_module.RobotCamera.render = timed("render", legacy_render if args.legacy else saved[2])
    robot_module.Pioneer.step_physics = timed("physics", saved[3])
    robot_module.Pioneer.camera_frame = timed("camera_frame", saved[4])
    env_module.PlayGroundEnv._observe = timed("observe", saved[5])
    try:
        env = _make()
        actions = np.random.default_rng(0).uniform(
            -1, 1, (args.windows * args.steps, 2)).astype(np.float32)
        env.reset(seed=0)
        best = None
        for w in range(args.windows):
            acc.clear()
            total = 0
            for a in actions[w * args.steps:(w + 1) * args.steps]:
                t = clock()
                _, _, terminated, truncated, _ = env.step(a)
                total += clock() - t
                if terminated or truncated:
                    acc_before = dict(acc)
                    env.reset()
                    acc.clear()
                    acc.update(acc_before)  # resets stay outside the split
            us = {k: v / args.steps / 1e3 for k, v in acc.items()}
            us["step"] = total / args.steps / 1e3
            if best is None or us["step"] < best["step"]:
                best = us
        env.close()
    finally:
        (camera_module.pybullet, camera_module._CV2, camera_module.RobotCamera.render,
         robot_module.Pioneer.step_physics, robot_module.Pioneer.camera_frame,
         env_module.PlayGroundEnv._observe) = saved
    b = best
    parts = [
        ("physics: 20 stepSimulation calls and their loop", b["physics"]),
        ("camera: getCameraImage (TinyRenderer, PyBullet's copies)", b["getCameraImage"]),
        ("camera: computeViewMatrix", b["computeViewMatrix"]),
        ("camera: floor fill (row plan, tests, paint)", b["render"] - b["getCameraImage"]
         - b["computeViewMatrix"] - b["cvtColor"]),
        ("camera: RGBA to RGB (cv2.cvtColor)", b["cvtColor"]),
        ("observation: the rest (getters, camera pose, states array)",
         b["observe"] - b["render"]),
        ("step: the rest (action, wheel command, task, info, wrappers)",
         b["step"] - b["observe"] - b["physics"]),
    ]
    lines = [f"PlayGroundImage-v1 step{' (legacy camera)' if args.legacy else ''}, random "
             f"actions: {b['step']:.1f} us CPU "
             f"({1e6 / b['step']:.0f} steps per CPU second; best of {args.windows} windows "
             f"of {args.steps} steps)", "", "| part | us per step | share |", "|---|---:|---:|"]
    lines += [f"| {name} | {v:.1f} | {100 * v / b['step']:.1f}% |" for name, v in parts]
    lines += ["", *frame_costs()]
    return lines


def frame_costs(poses: int = 60, repeats: int = 5) -> list:
    """getCameraImage alone, us CPU per call, best of ``repeats`` passes over the poses."""
    env = _make()
    u = env.unwrapped
    cid, cam = u._cid, u.camera
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    views = []
    for _ in range(poses):
        env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        views.append(u.robot.camera_matrices(*u.robot.pose()))

    def cost(side):
        best = float("inf")
        for _ in range(repeats):
            t = time.thread_time()
            for v in views:
                pybullet.getCameraImage(side, side, viewMatrix=v, projectionMatrix=cam.projection,
                                        renderer=pybullet.ER_TINY_RENDERER, shadow=0,
                                        flags=pybullet.ER_NO_SEGMENTATION_MASK,
                                        physicsClientId=cid)
            best = min(best, (time.thread_time() - t) / len(views))
        return best * 1e6

    shapes = []
    for i in range(pybullet.getNumBodies(physicsClientId=cid)):
        body = pybullet.getBodyUniqueId(i, physicsClientId=cid)
        index: dict = {}
        for s in pybullet.getVisualShapeData(body, physicsClientId=cid):
            index[s[1]] = index.get(s[1], -1) + 1
            shapes.append((body, s[1], index[s[1]], tuple(s[7])))

    def show(keep):
        for body, link, k, rgba in shapes:
            alpha = rgba[3] if keep(body, link) else 0.0
            pybullet.changeVisualShape(body, link, shapeIndex=k, rgbaColor=list(rgba[:3]) + [alpha],
                                       physicsClientId=cid)

    side = u.image_size
    rows = [("as the camera calls it", cost(side))]
    show(lambda body, link: False)
    rows += [("every visual hidden", cost(side)), ("every visual hidden, 1 x 1", cost(1))]
    show(lambda body, link: body == u.arena_body and link >= 0)
    rows += [("only the walls shown", cost(side))]
    env.close()
    return [f"getCameraImage alone at the poses of a {poses}-step random rollout "
            f"({side} x {side} unless said; us CPU per call, best of {repeats} passes):", "",
            "| frame | us |", "|---|---:|"] + [f"| {n} | {v:.1f} |" for n, v in rows]


# ----------------------------------------------------------------------- ab
def run_ab(args) -> list:
    envs = {"before": _make(), "after": _make()}
    legacy = legacy_render.__get__(envs["before"].unwrapped.camera)
    envs["before"].unwrapped.camera.render = legacy
    actions = np.random.default_rng(0).uniform(
        -1, 1, (args.rounds * args.block, 2)).astype(np.float32)
    obs = {k: e.reset(seed=0)[0] for k, e in envs.items()}
    warm = np.random.default_rng(1).uniform(-1, 1, (200, 2)).astype(np.float32)
    for e in envs.values():  # warm-up (caches, the cv2 import), then the same start again
        for a in warm:
            e.step(a)
    for k, e in envs.items():
        obs[k] = e.reset(seed=0)[0]
    rates = {k: [] for k in envs}
    last = {}
    for r in range(args.rounds):
        block = actions[r * args.block:(r + 1) * args.block]
        for name in (("before", "after") if r % 2 == 0 else ("after", "before")):
            e, images = envs[name], []
            t = time.process_time()
            for a in block:
                o, _, terminated, truncated, _ = e.step(a)
                images.append(o)
                if terminated or truncated:
                    t_reset = time.process_time()
                    images.append(e.reset()[0])
                    t += time.process_time() - t_reset  # resets outside the timer
            rates[name].append(args.block / (time.process_time() - t))
            last[name] = images
        for x, y in zip(last["before"], last["after"]):
            if not (np.array_equal(x["image"], y["image"])
                    and x["states"].tobytes() == y["states"].tobytes()):
                raise SystemExit(f"round {r}: before and after observations differ")
    ratios = [a / b for a, b in zip(rates["after"], rates["before"])]
    for e in envs.values():
        e.close()
    return [f"{args.rounds} rounds of {args.block} steps each (order alternating), steps per "
            f"CPU second (time.process_time); observations identical at every step", "",
            "| | best | median |", "|---|---:|---:|",
            f"| before (floor test over every pixel) | {max(rates['before']):.0f} | "
            f"{statistics.median(rates['before']):.0f} |",
            f"| after | {max(rates['after']):.0f} | {statistics.median(rates['after']):.0f} |",
            "", f"after / before: best against best {max(rates['after']) / max(rates['before']):.3f}"
            f", median of per-round ratios {statistics.median(ratios):.3f} "
            f"(quartiles {np.percentile(ratios, 25):.3f}-{np.percentile(ratios, 75):.3f})"]


# ------------------------------------------------------------------- hashes
def rollout_hash(i: int, steps: int = 200) -> str:
    from gymnasium.wrappers import TimeLimit

    env = TimeLimit(env_module.PlayGroundEnv(observation="image",
                                             **HASH_CONFIGS[i % len(HASH_CONFIGS)]), 200)
    h = hashlib.sha256()
    actions = np.random.default_rng(100 + i).uniform(-1.1, 1.1, (steps, 2)).astype(np.float32)

    def record(obs, info):
        h.update(obs["image"].tobytes())
        h.update(obs["states"].tobytes())
        h.update(repr(sorted(info.items())).encode())

    record(*env.reset(seed=i))
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        h.update(struct.pack("d??", reward, terminated, truncated))
        record(obs, info)
        if terminated or truncated:
            record(*env.reset())
    env.close()
    return h.hexdigest()


def run_hashes(args) -> list:
    got = {str(i): rollout_hash(i) for i in range(args.rollouts)}
    lines = [f"{len(got)} rollouts of 200 steps hashed"]
    if args.save:
        args.save.write_text(json.dumps(got, indent=1) + "\n")
        lines.append(f"written to {args.save}")
    if args.check:
        want = json.loads(args.check.read_text())
        same = [k for k in got if want.get(k) == got[k]]
        args.failed = len(same) != len(got)
        lines.append(f"{len(same)} of {len(got)} rollouts bit-identical to {args.check}")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("mode", choices=("profile", "ab", "hashes"))
    p.add_argument("--steps", type=int, default=2000, help="profile: steps per window")
    p.add_argument("--windows", type=int, default=5, help="profile: windows")
    p.add_argument("--rounds", type=int, default=16, help="ab: rounds")
    p.add_argument("--block", type=int, default=500, help="ab: steps per env and round")
    p.add_argument("--rollouts", type=int, default=12, help="hashes: rollouts")
    p.add_argument("--legacy", action="store_true",
                   help="profile: the camera as before (legacy_render)")
    p.add_argument("--save", type=Path)
    p.add_argument("--check", type=Path)
    args = p.parse_args(argv)
    lines = {"profile": run_profile, "ab": run_ab, "hashes": run_hashes}[args.mode](args)
    print("\n".join(lines))
    return 1 if getattr(args, "failed", False) else 0


if __name__ == "__main__":
    raise SystemExit(main())
