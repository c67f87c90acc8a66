"""Pinned rollouts: a short seeded rollout of every current env id, compared with the values
recorded in ``tests/data/physics_pins.json`` (``tests/test_physics_pins.py``).

Every id in :data:`bullet_envs.ALL_IDS` is made, reset with :data:`RESET_SEED` and stepped
:data:`STEPS` times with a fixed pseudo-random action sequence (``numpy`` Generator seeded
with :data:`ACTION_SEED`, uniform in the action box). At the steps in :data:`PIN_AT` the
rollout records every vector part of the observation (a Box observation as
``observation``, each key of a Dict observation but ``image``), the image env's
``info["distance"]`` (the robot-ball distance: its wheel states alone hardly see the robot's
position) and, for an image observation, the mean of each colour channel (identical pixels
give identical means, so a pure rendering speed-up passes); plus every step's reward and
termination flags. The seeds are chosen so that the Push, PickAndPlace and Slide rollouts
move their object (the pins cover contacts, not only the arm).

A mismatch means that the physics (or the observation) of an id changed: bump the id's
version (:mod:`bullet_envs.versions`) and re-pin::

    python -m bullet_envs.pins --write          # re-pin every current id
    python -m bullet_envs.pins --write --ids bullet_envs/FetchSlide-v2
    python -m bullet_envs.pins                  # only compare (exit status 1 on a mismatch)

``--write`` refuses to overwrite the pin of an id whose rollout changed while its version
did not (the rule: a change that alters rollouts bumps the version); ``--force`` overrides
that for pins that were wrong (say, recorded with another PyBullet build).
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import re
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Sequence

import numpy as np

#: the file the pins live in (a source checkout's tests/data)
PINS_FILE = Path(__file__).resolve().parents[1] / "tests" / "data" / "physics_pins.json"
#: the command that re-pins (quoted in every mismatch message)
REPIN_COMMAND = "python -m bullet_envs.pins --write"
FORMAT = 1
RESET_SEED = 6
ACTION_SEED = 6
STEPS = 40
PIN_AT = (0, 1, 2, 5, 10, 20, 30, 40)
#: absolute tolerance of every comparison (observations in metres, radians, m/s; rewards;
#: channel means in 0..255 units, where one pixel level of a 64 x 64 image is 2.4e-4)
ATOL = 1e-6


def rollout(env_id: str, steps: int = STEPS, pin_at: Sequence[int] = PIN_AT,
            reset_seed: int = RESET_SEED, action_seed: int = ACTION_SEED) -> Dict[str, Any]:
    """The pinned quantities of one seeded rollout of ``env_id`` (plain JSON types)."""
    import gymnasium as gym

    import bullet_envs  # noqa: F401  (registers the ids)

    env = gym.make(env_id)
    try:
        return _rollout(env, steps, pin_at, reset_seed, action_seed)
    finally:
        env.close()


def _rollout(env, steps, pin_at, reset_seed, action_seed) -> Dict[str, Any]:
    space = env.action_space
    rng = np.random.default_rng(action_seed)
    actions = rng.uniform(space.low, space.high, size=(steps,) + space.shape).astype(space.dtype)
    obs, info = env.reset(seed=reset_seed)
    pins: Dict[str, Dict[str, List[float]]] = {}
    rewards: List[float] = []
    ended_at: Optional[int] = None
    flags = []
    for t in range(steps + 1):
        if t in pin_at:
            pins[str(t)] = _pinned(obs, info)
        if t == steps:
            break
        obs, reward, terminated, truncated, info = env.step(actions[t])
        rewards.append(float(reward))
        flags.append([bool(terminated), bool(truncated)])
        if terminated or truncated:
            ended_at = t + 1
            break
    return {"obs": pins, "rewards": rewards, "ended_at": ended_at, "flags": flags,
            "physics_version": int(env.unwrapped.physics_version)}


def _pinned(obs, info) -> Dict[str, List[float]]:
    out: Dict[str, List[float]] = {}
    if isinstance(obs, dict):
        for key in sorted(obs):
            value = np.asarray(obs[key])
            if key == "image":
                out["image_channel_mean"] = [float(m) for m in
                                             value.reshape(-1, value.shape[-1]).mean(axis=0)]
            else:
                out[key] = [float(v) for v in value.ravel()]
    else:
        out["observation"] = [float(v) for v in np.asarray(obs).ravel()]
    if "distance" in info:
        out["info_distance"] = [float(info["distance"])]
    return out


def _field_name(env_id: str, key: str, index: int) -> str:
    """``observation[3] (object_pos[0])``: the layout's name of a pinned number."""
    try:
        import gymnasium as gym
        env = gym.make(env_id)
        layout, obs_key = env.unwrapped.obs_layout, env.unwrapped.obs_key
        env.close()
        if key == (obs_key or "observation"):
            for name, size in layout.fields:
                sl = layout.slice(name)
                if sl.start <= index < sl.stop:
                    return f"{key}[{index}] ({name}[{index - sl.start}])"
    except Exception:  # a name is a nicety only
        pass
    return f"{key}[{index}]"


def compare(env_id: str, got: Dict[str, Any], pinned: Dict[str, Any],
            atol: float = ATOL, limit: int = 5) -> List[str]:
    """Human-readable differences between a rollout and its pin (empty: they match)."""
    diffs: List[str] = []
    if got.get("ended_at") != pinned.get("ended_at"):
        diffs.append(f"episode ended at step {got.get('ended_at')}, pinned "
                     f"{pinned.get('ended_at')}")
    if got.get("flags") != pinned.get("flags"):
        diffs.append("terminated/truncated flags differ from the pinned ones")
    for t in sorted(pinned["obs"], key=int):
        have = got["obs"].get(t)
        if have is None:
            diffs.append(f"step {t}: no observation (the episode ended earlier)")
            continue
        for key, ref in pinned["obs"][t].items():
            vals = have.get(key)
            if vals is None or len(vals) != len(ref):
                diffs.append(f"step {t}: {key} has {None if vals is None else len(vals)} "
                             f"numbers, pinned {len(ref)}")
                continue
            for i, (a, b) in enumerate(zip(vals, ref)):
                if not (abs(a - b) <= atol or (math.isnan(a) and math.isnan(b))):
                    diffs.append(f"step {t}: {_field_name(env_id, key, i)} = {a!r}, pinned "
                                 f"{b!r} (off by {abs(a - b):.3g})")
                    break
            if len(diffs) >= limit:
                return diffs
    ref_r, got_r = pinned["rewards"], got["rewards"]
    bad = [k for k, (a, b) in enumerate(zip(got_r, ref_r)) if not abs(a - b) <= atol]
    if len(got_r) != len(ref_r) or bad:
        k = bad[0] if bad else min(len(got_r), len(ref_r))
        diffs.append(f"reward of step {k + 1} = {got_r[k] if k < len(got_r) else None!r}, "
                     f"pinned {ref_r[k] if k < len(ref_r) else None!r}")
    return diffs[:limit]


def mismatch_message(env_id: str, diffs: Sequence[str], pins: Dict[str, Any]) -> str:
    """What a failing pin says: the physics changed, bump the version, re-pin."""
    from bullet_envs.versions import canonical_name

    made = pins.get("written_with", {})
    here = _platform()
    note = ""
    if made.get("pybullet") != here["pybullet"] or made.get("machine") != here["machine"]:
        note = (f"\n(The pins were written with pybullet {made.get('pybullet')} on "
                f"{made.get('machine')}; this is pybullet {here['pybullet']} on "
                f"{here['machine']}: a different build can round differently. If nothing "
                "in bullet_envs changed, re-pin with --force instead of bumping.)")
    return (f"{env_id}: the seeded rollout no longer matches its pin in "
            f"{PINS_FILE.relative_to(PINS_FILE.parents[2])}:\n  " + "\n  ".join(diffs)
            + f"\nThe physics (or the observation) of {env_id} changed, so its rollouts are "
            "no longer the ones recorded under this id. A change that alters rollouts bumps "
            f"the env id's version: register {canonical_name(env_id)}-v<N+1> in "
            "bullet_envs/versions.py (PHYSICS_VERSIONS; the old id becomes a deprecated "
            "alias or stays with its old physics), describe it in docs/envs.md, then re-pin "
            f"with: {REPIN_COMMAND}" + note)


def _platform() -> Dict[str, str]:
    from importlib import metadata

    try:
        pybullet_version = metadata.version("pybullet")
    except metadata.PackageNotFoundError:
        pybullet_version = "unknown"
    return {"pybullet": pybullet_version,
            "numpy": np.__version__, "python": platform.python_version(),
            "machine": f"{platform.system()} {platform.machine()}"}


def _commit() -> Optional[str]:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, cwd=Path(__file__).resolve().parents[1], timeout=10)
        if out.returncode != 0 or not out.stdout.strip():
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "bullet_envs", "assets"],
                               capture_output=True, text=True, timeout=10,
                               cwd=Path(__file__).resolve().parents[1]).stdout.strip()
        return out.stdout.strip() + ("+changes" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def load_pins(path: Path = PINS_FILE) -> Dict[str, Any]:
    return json.loads(Path(path).read_text())


def compute_pins(ids: Iterable[str]) -> Dict[str, Any]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # a deprecated alias, on purpose
        return {env_id: rollout(env_id) for env_id in ids}


def _document(envs: Dict[str, Any]) -> Dict[str, Any]:
    return {"about": "Seeded rollouts of every current env id (bullet_envs/pins.py); "
                     "tests/test_physics_pins.py compares them. Re-pin with: " + REPIN_COMMAND,
            "format": FORMAT, "reset_seed": RESET_SEED, "action_seed": ACTION_SEED,
            "steps": STEPS, "pin_at": list(PIN_AT), "atol": ATOL,
            "written_with": dict(_platform(), commit=_commit()), "envs": envs}


def dumps(doc: Dict[str, Any]) -> str:
    """JSON with one line per list of numbers (floats as repr: they read back exactly)."""
    text = json.dumps(doc, indent=1)
    return re.sub(r"\[\s+([^\[\]{}]*?)\s+\]",
                  lambda m: "[" + re.sub(r"\s+", " ", m.group(1)) + "]", text) + "\n"


def main(argv: Optional[Sequence[str]] = None) -> int:
    import bullet_envs

    ap = argparse.ArgumentParser(prog="python -m bullet_envs.pins",
                                 description="Compare (default) or write the pinned seeded "
                                             "rollouts of the current env ids.")
    ap.add_argument("--write", action="store_true", help="write the pins file")
    ap.add_argument("--ids", nargs="+", metavar="ID",
                    help="only these ids (default: every id of bullet_envs.ALL_IDS)")
    ap.add_argument("--force", action="store_true",
                    help="with --write: also overwrite the pin of an id whose rollout "
                         "changed though its version did not")
    ap.add_argument("--file", type=Path, default=PINS_FILE,
                    help=f"the pins file (default {PINS_FILE})")
    args = ap.parse_args(argv)
    ids = tuple(args.ids or bullet_envs.ALL_IDS)
    unknown = [i for i in ids if i not in bullet_envs.ALL_IDS]
    if unknown:
        ap.error(f"not a current env id: {', '.join(unknown)} (current: "
                 f"{', '.join(bullet_envs.ALL_IDS)})")
    old = load_pins(args.file) if args.file.exists() else None
    got = compute_pins(ids)
    failed = {}
    if old is not None:
        for env_id in ids:
            if env_id in old["envs"]:
                diffs = compare(env_id, got[env_id], old["envs"][env_id])
                if diffs:
                    failed[env_id] = diffs
    if not args.write:
        if old is None:
            print(f"no pins file {args.file}; write it with {REPIN_COMMAND}", file=sys.stderr)
            return 1
        missing = [i for i in ids if i not in old["envs"]]
        for env_id, diffs in failed.items():
            print(mismatch_message(env_id, diffs, old), file=sys.stderr)
        for env_id in missing:
            print(f"{env_id}: not pinned; pin it with {REPIN_COMMAND}", file=sys.stderr)
        if not failed and not missing:
            print(f"{len(ids)} ids match their pins in {args.file}")
        return 1 if failed or missing else 0
    if failed and not args.force:
        for env_id, diffs in failed.items():
            print(f"{env_id}: its rollout changed but its version did not:\n  "
                  + "\n  ".join(diffs), file=sys.stderr)
        print("refusing to re-pin: bump the version of these ids first (a change that alters "
              "rollouts bumps the env id's version, bullet_envs/versions.py), or pass "
              "--force if the old pins were wrong", file=sys.stderr)
        return 1
    envs = {} if old is None or not args.ids else {
        k: v for k, v in old["envs"].items() if k in bullet_envs.ALL_IDS}
    envs.update(got)
    envs = {k: envs[k] for k in bullet_envs.ALL_IDS if k in envs}
    args.file.parent.mkdir(parents=True, exist_ok=True)
    args.file.write_text(dumps(_document(envs)))
    print(f"wrote the pins of {len(got)} ids to {args.file}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
