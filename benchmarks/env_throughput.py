"""Env throughput: steps/s and resets/s per env id, single process, random actions.

Measures every id in ``bullet_envs.ALL_IDS`` that can be made (ids whose module does not
exist yet are listed as skipped), and, when importable, the peers Gymnasium-Robotics
``Fetch{Reach,Push,PickAndPlace,Slide}-v4`` (MuJoCo) and panda-gym
``Panda{Reach,Push,PickAndPlace,Slide}-v3`` (PyBullet), and prints the ratios of our
Fetch ids to them. Steps are timed without the resets they need (an env is reset when its
TimeLimit ends an episode, outside the timer); resets are timed separately. Each figure is
the best of ``--repeats`` timed windows (the machine is shared, so the best window is the
least disturbed one); the median is reported too.

Prints the results (a markdown table and the command line that produced them) to stdout;
writes them to the tracked ``docs/results/env_throughput.md`` only with ``--write`` (or to
another file with ``--out PATH``).

    OMP_NUM_THREADS=1 python benchmarks/env_throughput.py
    OMP_NUM_THREADS=1 python benchmarks/env_throughput.py --write
    OMP_NUM_THREADS=1 python benchmarks/env_throughput.py --ids Fetch --steps 3000

``--camera`` adds, for the PlayGround image ids, the cost of one robot-camera frame at the
poses of a random rollout (ms per call, best window): the camera now
(``PlayGroundEnv.camera_image``) against a TinyRenderer frame of the whole scene, floor and
robot included (how the camera rendered before it filled the floor in itself), and a
split of the step into camera, physics (the 20 sub-steps) and the rest. ``--cpu`` also
prints steps per CPU second of the stepping thread, steadier than wall clock when the
machine is shared.
"""
from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import platform
import shlex
import statistics
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np

import bullet_envs

TASKS = ("Reach", "Push", "PickAndPlace", "Slide")
ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs/results/env_throughput.md"


def _timed_steps(env, actions, cpu=None) -> float:
    """Seconds spent inside ``env.step`` for every action (resets excluded); ``cpu``, a
    list, gets the CPU seconds of this thread appended."""
    step = env.step
    spent = used = 0.0
    for a in actions:
        t0, c0 = time.perf_counter(), time.thread_time()
        _, _, terminated, truncated, _ = step(a)
        spent += time.perf_counter() - t0
        used += time.thread_time() - c0
        if terminated or truncated:
            env.reset()
    if cpu is not None:
        cpu.append(used)
    return spent


def measure(make, steps: int, resets: int, repeats: int, seed: int = 0, cpu=None):
    """(steps/s best, steps/s median, resets/s best, resets/s median) of one env; ``cpu``,
    a dict, gets the best steps per CPU second of this thread under "steps/s"."""
    env = make()
    rng = np.random.default_rng(seed)
    space = env.action_space
    actions = rng.uniform(space.low, space.high, size=(steps,) + space.shape).astype(
        space.dtype)
    env.reset(seed=seed)
    _timed_steps(env, actions[: min(200, steps)])  # warm-up
    step_rates, reset_rates, used = [], [], []
    for r in range(repeats):
        env.reset(seed=seed + r)
        step_rates.append(steps / _timed_steps(env, actions, used))
        t0 = time.perf_counter()
        for k in range(resets):
            env.reset(seed=seed + k)
        reset_rates.append(resets / (time.perf_counter() - t0))
    env.close()
    if cpu is not None:
        cpu["steps/s"] = steps / min(used)
    return (max(step_rates), statistics.median(step_rates), max(reset_rates),
            statistics.median(reset_rates))


def camera_costs(make, steps: int, repeats: int, seed: int = 0, poses: int = 50,
                 calls: int = 10):
    """Robot camera of a PlayGround image env: ms per frame (a whole-scene TinyRenderer
    frame, the camera now) at the poses of a random rollout, and ms per step spent in the
    camera, the physics and the rest. Each the best of ``repeats`` windows, as wall-clock
    and as CPU time of this thread (``key + " cpu"``; steadier on a shared machine)."""
    import pybullet

    env = make()
    u = env.unwrapped
    rng = np.random.default_rng(seed)
    space = env.action_space
    actions = rng.uniform(space.low, space.high, size=(steps,) + space.shape).astype(
        space.dtype)
    side, cid = u.image_size, u._cid
    clocks = (time.perf_counter, time.thread_time)

    def whole_scene(pos, orn):  # the frame as rendered before the floor was filled in
        _, _, rgba, _, _ = pybullet.getCameraImage(
            side, side, viewMatrix=u.robot.camera_matrices(pos, orn),
            projectionMatrix=u.camera.projection, renderer=pybullet.ER_TINY_RENDERER,
            shadow=0, flags=pybullet.ER_NO_SEGMENTATION_MASK, physicsClientId=cid)
        return np.asarray(rgba, dtype=np.uint8).reshape(side, side, 4)[:, :, :3].copy()

    env.reset(seed=seed)
    at = []
    for a in actions[:poses]:
        env.step(a)
        at.append(u.robot.pose())
    best = {}

    def keep(key, values, n):
        for suffix, v in zip(("", " cpu"), values):
            best[key + suffix] = min(best.get(key + suffix, np.inf), 1e3 * v / n)

    for r in range(repeats):
        for name in ("whole scene", "camera now")[:: 1 if r % 2 == 0 else -1]:
            spent = [0.0, 0.0]
            for pose in at:
                with (u.camera.visuals_shown() if name == "whole scene"
                      else contextlib.nullcontext()):
                    fn = whole_scene if name == "whole scene" else u._camera
                    t0 = [c() for c in clocks]
                    for _ in range(calls):
                        fn(*pose)
                    for i, c in enumerate(clocks):
                        spent[i] += c() - t0[i]
            keep(name, spent, len(at) * calls)
        # a window of steps with the camera and the physics timed inside them
        parts = {"camera": [0.0, 0.0], "physics": [0.0, 0.0]}

        def timed(part, fn):
            def call(*args):
                t0 = [c() for c in clocks]
                out = fn(*args)
                for i, c in enumerate(clocks):
                    parts[part][i] += c() - t0[i]
                return out
            return call

        env.reset(seed=seed + r)
        u._camera = timed("camera", type(u)._camera.__get__(u))
        total = [0.0, 0.0]
        for a in actions:  # a reset builds a new robot: wrap its physics every step
            u.robot.step_physics = timed("physics", type(u.robot).step_physics.__get__(u.robot))
            t0 = [c() for c in clocks]
            _, _, terminated, truncated, _ = env.step(a)
            for i, c in enumerate(clocks):
                total[i] += c() - t0[i]
            if terminated or truncated:
                env.reset()
        del u._camera
        n = len(actions)
        keep("step", total, n)
        keep("step: camera", parts["camera"], n)
        keep("step: physics", parts["physics"], n)
        keep("step: rest", [t - c - p for t, c, p in zip(total, parts["camera"],
                                                          parts["physics"])], n)
    env.close()
    return best


def our_ids(patterns):
    for env_id in bullet_envs.ALL_IDS:
        if patterns and not any(p in env_id for p in patterns):
            continue
        yield env_id


def peer_ids(patterns):
    """(group, id, make) for the importable peers."""
    out = []
    try:
        import gymnasium_robotics  # noqa: F401

        gym.register_envs(gymnasium_robotics)
        out += [("Fetch-v4", f"Fetch{t}-v4") for t in TASKS]
    except ImportError:
        print("gymnasium-robotics not importable: Fetch-v4 skipped")
    try:
        import panda_gym  # noqa: F401

        out += [("Panda-v3", f"Panda{t}-v3") for t in TASKS]
    except ImportError:
        print("panda-gym not importable: Panda-v3 skipped")
    return [(g, i) for g, i in out if not patterns or any(p in i for p in patterns)]


def _task_of(env_id):
    for t in sorted(TASKS, key=len, reverse=True):
        if t in env_id:
            return t
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ids", nargs="*", default=[],
                    help="only ids containing one of these substrings (ours and peers)")
    ap.add_argument("--steps", type=int, default=5000, help="timed steps per window")
    ap.add_argument("--resets", type=int, default=200, help="timed resets per window")
    ap.add_argument("--repeats", type=int, default=3, help="timed windows per id (best kept)")
    ap.add_argument("--no-peers", action="store_true", help="skip Fetch-v4 and Panda-v3")
    ap.add_argument("--cpu", action="store_true",
                    help="also print steps per CPU second of the stepping thread (steadier "
                         "than wall-clock rates on a shared machine)")
    ap.add_argument("--camera", action="store_true",
                    help="also time the robot camera of the PlayGround image ids (ms/frame)")
    dest = ap.add_mutually_exclusive_group()
    dest.add_argument("--write", action="store_true",
                      help=f"also write the results to {RESULTS.relative_to(ROOT)} (tracked)")
    dest.add_argument("--out", "--output", dest="out", type=Path, default=None,
                      metavar="PATH", help="also write the results to PATH")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = ap.parse_args(argv)
    out = RESULTS if args.write else args.out
    if args.steps <= 0 or args.resets <= 0 or args.repeats <= 0:
        ap.error("--steps, --resets and --repeats must be positive")

    rows, skipped, cameras = [], [], []
    for env_id in our_ids(args.ids):
        try:
            def make(i=env_id):
                return gym.make(i)
            make().close()
        except (ImportError, AttributeError, gym.error.Error) as exc:
            skipped.append((env_id, f"{type(exc).__name__}: {exc}".splitlines()[0][:100]))
            print(f"skip {env_id}: {skipped[-1][1]}")
            continue
        cpu = {} if args.cpu else None
        res = measure(make, args.steps, args.resets, args.repeats, cpu=cpu)
        rows.append(("bullet_envs", env_id) + res)
        print(f"{env_id:40s} {res[0]:9.0f} steps/s (median {res[1]:.0f})  "
              f"{res[2]:8.0f} resets/s"
              + (f"  {cpu['steps/s']:8.0f} steps per CPU second" if cpu else ""), flush=True)
        if args.camera and "PlayGround" in env_id and "Image" in env_id:
            cost = camera_costs(make, min(args.steps, 1000), args.repeats)
            cameras.append((env_id, cost))
            for sfx, clock in (("", "wall"), (" cpu", "CPU")):
                print(f"{env_id:40s} {clock} ms: camera {cost['camera now' + sfx]:.3f} per "
                      f"frame, whole-scene frame {cost['whole scene' + sfx]:.3f}; step "
                      f"{cost['step' + sfx]:.3f} = camera {cost['step: camera' + sfx]:.3f} + "
                      f"physics {cost['step: physics' + sfx]:.3f} + rest "
                      f"{cost['step: rest' + sfx]:.3f}", flush=True)
    if not args.no_peers:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for group, env_id in peer_ids(args.ids):
                try:
                    gym.make(env_id).close()
                except Exception as exc:  # e.g. gymnasium-robotics vs a newer mujoco
                    why = f"{type(exc).__name__}: {exc}".splitlines()[0][:100]
                    skipped.append((env_id, why or type(exc).__name__))
                    print(f"skip {env_id}: {skipped[-1][1]}")
                    continue
                res = measure(lambda i=env_id: gym.make(i), args.steps, args.resets,
                              args.repeats)
                rows.append((group, env_id) + res)
                print(f"{env_id:40s} {res[0]:9.0f} steps/s (median {res[1]:.0f})  "
                      f"{res[2]:8.0f} resets/s", flush=True)

    # Ratios of our sparse Fetch ids to each peer's same task.
    best = {(g, _task_of(i)): r[0] for g, i, *r in rows if g != "bullet_envs"}
    ratios = []
    for g, i, *r in rows:
        if g == "bullet_envs" and "Fetch" in i and "Dense" not in i:
            t = _task_of(i)
            ratios.append((i, best.get(("Fetch-v4", t)), best.get(("Panda-v3", t)), r[0]))

    env_vars = " ".join(f"{k}={shlex.quote(os.environ[k])}"
                        for k in ("OMP_NUM_THREADS", "PYTHONPATH") if k in os.environ)
    script = Path(__file__).resolve()
    script = script.relative_to(ROOT) if script.is_relative_to(ROOT) else script
    command = "python " + shlex.join([str(script)] + argv)
    versions = []
    from importlib import metadata

    for dist in ("pybullet", "mujoco", "gymnasium", "gymnasium-robotics", "panda-gym"):
        try:
            versions.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:  # pybullet's wheel may lack metadata
            try:
                versions.append(f"{dist} {__import__(dist.replace('-', '_')).__version__}")
            except (ImportError, AttributeError):
                pass
    lines = ["# Env throughput", "",
             f"Command: `{(env_vars + ' ' if env_vars else '') + command}`",
             "",
             "Versions: " + ", ".join(versions) + ".",
             "",
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
             f"Python {platform.python_version()}, {datetime.date.today().isoformat()}. "
             "Single process, random actions, best of "
             f"{args.repeats} windows of {args.steps} steps / {args.resets} resets "
             "(median in brackets). Numbers are noisy when the machine is shared.", "",
             "| id | steps/s | resets/s |", "|---|---:|---:|"]
    for g, i, sb, sm, rb, rm in rows:
        lines.append(f"| {i} | {sb:,.0f} ({sm:,.0f}) | {rb:,.0f} ({rm:,.0f}) |")
    if ratios:
        lines += ["", "Ratios (steps/s, best windows):", "",
                  "| id | / Fetch-v4 (MuJoCo) | / Panda-v3 (PyBullet) |", "|---|---:|---:|"]
        for i, fv, pv, ours in ratios:
            f = f"{ours / fv:.2f}x" if fv else "-"
            pz = f"{ours / pv:.2f}x" if pv else "-"
            lines.append(f"| {i} | {f} | {pz} |")
    if cameras:
        lines += ["", "Robot camera, ms (best windows; whole scene: a TinyRenderer frame with "
                  "the floor and the robot, as before the camera filled the floor in):", "",
                  "| id | clock | camera per frame | whole scene per frame | step | camera "
                  "| physics | rest |", "|---|---|---:|---:|---:|---:|---:|---:|"]
        for i, c in cameras:
            for sfx, clock in (("", "wall"), (" cpu", "CPU")):
                lines.append(f"| {i} | {clock} | {c['camera now' + sfx]:.3f} | "
                             f"{c['whole scene' + sfx]:.3f} | {c['step' + sfx]:.3f} | "
                             f"{c['step: camera' + sfx]:.3f} | {c['step: physics' + sfx]:.3f} "
                             f"| {c['step: rest' + sfx]:.3f} |")
    if skipped:
        lines += ["", "Skipped (could not be made):", ""]
        lines += [f"- {i}: {why}" for i, why in skipped]
    text = "\n".join(lines) + "\n"
    print()
    print(text, end="")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(f"\nwrote {out}")
    else:
        print(f"\n(not written; add --write to update {RESULTS.relative_to(ROOT)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
