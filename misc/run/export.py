"""Exports: the small part of a finished run that re-makes its figures (``misc export``).

:func:`export_run` writes a run directory that ``misc eval``, ``misc video``,
``--estimator-from``, ``--policy-from`` (PPO) and :mod:`misc.pretrained`-style loading
accept, without what only training needs::

    OUT_DIR/
      config.yaml            the run's config; run_dir made neutral (OUT_DIR, relative)
      eval.csv               the run's evaluation log
      checkpoints/
        step_0001536000/     one checkpoint (the latest by default), the source's name
          model.zip | agent.pt   the policy for evaluation only (the engine decides, below)
          estimator.pt       the intrinsic reward (if any), its optimiser state emptied
          normalizer.json    the observation normaliser (SB3 runs; the lean engines keep
                             theirs in agent.pt)
          state.json         the source checkpoint's state, plus "export": what was kept
                             and left out, where it came from, the code and physics

What each engine's policy file keeps (``Engine.export_policy``, :mod:`misc.configuration.engines`):

* ``sb3``: ``model.zip`` re-written with ``policy.pth`` alone (DDPG/TD3/SAC: the actor's
  weights, the only network ``predict`` uses; PPO: the whole policy, actor and value
  net) and ``pytorch_variables.pth``; no optimiser states, no pickled ``data`` entry;
* ``lean`` (DDPG): ``agent.pt`` with the actor and the observation and goal normalisers;
  no critic, target networks, Adam states or generators;
* ``lean-ppo``: ``agent.pt`` with the policy (actor and value net) and its normaliser;
  no Adam state, generators or recent episodes.

Left out everywhere: the replay buffer, the optimiser states, TensorBoard logs, the other
checkpoints, videos and plots. An export is refused for training (resume or restart:
:func:`refuse_training`); evaluating it gives the same figures as the full run (same
weights, same seeds).
"""
from __future__ import annotations

import datetime as _dt
import io
import json
import os
import shutil
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Union

from misc.run import checkpoint as ck
from misc.run.provenance import code_version
from misc.core.fsio import temp_dir_in

EXPORT_FORMAT = "misc-export-v1"
#: files at the top of a run directory an export copies when they are there (the DIAYN-init
#: record of a diayn-f run is read by nothing at evaluation, but says which skill it fixed)
OPTIONAL_ROOT_FILES = ("diayn_init.json",)
#: config.yaml fields that may hold paths of the machine that trained the run
PATH_FIELDS = ("estimator_from", "policy_from")
#: keys under which a run may record the commit of the code that trained it (none of the
#: engines writes one yet; a run that does is read)
COMMIT_KEYS = ("git_commit", "code_commit", "commit", "trained_commit")
#: how many times the latest checkpoint is taken again when a run still training pruned it
PRUNE_RETRIES = 3


def refusal_message(run_dir) -> str:
    return (f"{run_dir} is an export (misc export): it has no replay buffer and no optimiser "
            "states, so it cannot be resumed or restarted for training; evaluate it (misc eval, "
            "misc video), use it as --estimator-from, or train into a new --run-dir")


def export_of(run_dir) -> Optional[Dict[str, Any]]:
    """The ``export`` record of ``run_dir``'s latest checkpoint when that is an export
    (``{}`` for one written by the old ``experiments/export_run.py``), else None (also for
    a directory without a readable checkpoint)."""
    try:
        latest = ck.latest_checkpoint(run_dir)
        if latest is None:
            return None
        state = ck.read_state(latest)
    except (OSError, ValueError):
        return None
    if not ck.is_export(state):
        return None
    rec = state.get(ck.EXPORT_KEY)
    return rec if isinstance(rec, dict) else {}


def refuse_training(run_dir) -> None:
    """ValueError when ``run_dir`` is an export (called before a trainer opens it)."""
    if Path(run_dir).is_dir() and export_of(run_dir) is not None:
        raise ValueError(refusal_message(run_dir))


def whole_policy(state: Dict[str, Any]) -> bool:
    """Whether checkpoint ``state`` holds every network of its policy (False for an export
    that kept the actor only: DDPG, TD3, SAC)."""
    if not ck.is_export(state):
        return True
    rec = state.get(ck.EXPORT_KEY)
    if not isinstance(rec, dict):  # experiments/export_run.py kept no policy at all
        return False
    return bool((rec.get("policy") or {}).get("whole", False))


def refuse_policy_source(run_dir, state: Dict[str, Any], what: str = "policy_from") -> None:
    """ValueError when ``run_dir`` (checkpoint ``state``) is an export without the whole
    policy: misc-f starts from the actor and the critic."""
    if ck.is_export(state) and not whole_policy(state):
        raise ValueError(f"{what} {run_dir} is an export (misc export) that keeps the actor "
                         "only: starting a run from its policy needs the critic too; give "
                         "the full run directory")


# ------------------------------------------------------------------------ the export
@dataclass
class ExportResult:
    """What :func:`export_run` wrote: ``out_dir``, its checkpoint, the files with their
    sizes (paths relative to ``out_dir``) and the state.json it recorded."""

    out_dir: Path
    checkpoint: Path
    state: Dict[str, Any]
    sizes: Dict[str, int] = field(default_factory=dict)
    source_bytes: int = 0

    @property
    def total_bytes(self) -> int:
        return int(sum(self.sizes.values()))

    def report(self) -> str:
        lines = [f"exported {self.state[ck.EXPORT_KEY]['exported_from']} (step "
                 f"{self.state['step']:,}, checkpoint {self.checkpoint.name}) -> {self.out_dir}"]
        width = max(len(k) for k in self.sizes)
        for name, n in self.sizes.items():
            lines.append(f"  {name:<{width}}  {human_bytes(n):>9}")
        lines.append(f"  total {human_bytes(self.total_bytes)} (the source checkpoint "
                     f"{human_bytes(self.source_bytes)}); left out: "
                     + "; ".join(self.state[ck.EXPORT_KEY]["left_out"]))
        return "\n".join(lines)


def human_bytes(n: int) -> str:
    n = float(n)
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GB"  # pragma: no cover


def export_run(run_dir: Union[str, Path], out_dir: Union[str, Path],
               which: Union[str, int] = "latest", force: bool = False,
               trained_commit: Optional[str] = None) -> ExportResult:
    """Export checkpoint ``which`` (``latest``, a step, or a checkpoint name) of the run in
    ``run_dir`` to ``out_dir`` (see the module docstring). ``force``: replace an
    ``out_dir`` that holds an export or a kept run (config and checkpoint, no training
    logs); never a training run. ``trained_commit``: the commit of the code that trained
    the run, recorded when the run did not record one itself.

    Written into a temporary folder beside ``out_dir`` and moved into place, so a failure
    leaves nothing. ValueError / FileNotFoundError (one line each) for: no run directory,
    no checkpoint, ``which`` naming none of its checkpoints (``best``: the run layer keeps
    no best checkpoint), a source that is itself an export, ``out_dir`` inside the source
    (or the source inside ``out_dir``), ``out_dir`` an existing non-empty directory without
    ``force``, a file that is not in the safe formats."""
    src = Path(run_dir)
    out = Path(out_dir)
    if not src.is_dir():
        raise FileNotFoundError(f"run directory not found: {src}")
    if not (src / ck.CONFIG_FILE).is_file():
        raise FileNotFoundError(f"{src} holds no {ck.CONFIG_FILE}: not a run directory")
    _check_out(src, out, force)
    if isinstance(which, str) and which.strip().lower() == "best":
        raise ValueError("--checkpoint best: a run keeps its newest checkpoints "
                         "(keep_checkpoints), not a best one; give latest or a step: "
                         f"{_available(src)}")
    cfg = ck.load_config(src)
    for attempt in range(PRUNE_RETRIES + 1):
        ckpt = _find(src, which)
        try:
            return _export(src, out, ckpt, cfg, which, force, trained_commit)
        except FileNotFoundError:
            # a run still training pruned the checkpoint being read: take the newest again
            if str(which) not in ("latest", "last") or attempt == PRUNE_RETRIES \
                    or ckpt.is_dir():
                raise
    raise AssertionError("unreachable")  # pragma: no cover


def _available(src: Path) -> str:
    names = [d.name for d in ck.list_checkpoints(src)]
    return f"available: {', '.join(names) if names else 'none'}"


def _find(src: Path, which) -> Path:
    try:
        ckpt = ck.find_checkpoint(src, which)
    except FileNotFoundError as e:
        if not ck.list_checkpoints(src):
            raise FileNotFoundError(f"run directory {src} has no checkpoint to export (it has "
                                    "not saved one yet, or this is not a run directory)") from None
        raise FileNotFoundError(str(e)) from None
    root = Path(os.path.realpath(src / ck.CKPT_DIR))
    if Path(os.path.realpath(ckpt)).parent != root:
        raise ValueError(f"checkpoint {which!r} is not one of {src}'s checkpoints ({_available(src)})")
    return ckpt


def _inside(a: Path, b: Path) -> bool:
    """Whether ``a`` is ``b`` or inside it (real paths)."""
    a, b = Path(os.path.realpath(a)), Path(os.path.realpath(b))
    return a == b or b in a.parents


def _check_out(src: Path, out: Path, force: bool) -> None:
    if _inside(out, src):
        raise ValueError(f"OUT_DIR {out} is inside the run directory {src}; export to "
                         "another place")
    if _inside(src, out):
        raise ValueError(f"OUT_DIR {out} holds the run directory {src}; export to another place")
    if out.exists() and not out.is_dir():
        raise ValueError(f"OUT_DIR {out} is a file, not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise FileExistsError(f"OUT_DIR {out} exists and is not empty; give another one, or "
                                  "--force to replace an earlier export there")
        training = [n for n in ("tb", ".lock", ".no-checkpoint-yet") if os.path.lexists(out / n)]
        training += [f"{d.name}/{f.name}" for d in ck.list_checkpoints(out)
                     for f in d.iterdir() if f.name.startswith("replay_buffer")]
        if training or not (out / ck.CONFIG_FILE).is_file():
            what = (f"a training run ({', '.join(training[:3])})" if training
                    else "no run (no config.yaml)")
            raise ValueError(f"OUT_DIR {out} holds {what}: --force replaces only an export or "
                             "a kept run (config, eval log, a checkpoint); remove it yourself")
    for parent in out.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"OUT_DIR {out}: {parent} is a file, not a directory")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise ValueError(f"OUT_DIR {out}: {parent} is not writable")
            break


def _export(src: Path, out: Path, ckpt: Path, cfg, which, force: bool,
            trained_commit: Optional[str]) -> ExportResult:
    from misc.configuration.engines import checkpoint_engine, get_engine

    state = ck.read_state(ckpt)
    if ck.is_export(state):
        came = (state.get(ck.EXPORT_KEY) or {}).get("exported_from") or state.get("exported_from")
        raise ValueError(f"{src} is an export already (exported from {came}); export the "
                         "run it came from")
    engine_name = checkpoint_engine(state)
    engine = get_engine(engine_name)
    if not callable(getattr(engine, "export_policy", None)):
        raise ValueError(f"engine {engine_name!r} cannot export its policy (it has no "
                         "export_policy, misc.configuration.engines.Engine)")
    if ck.checkpoint_file(ckpt, state, "model") is None:
        raise ValueError(f"checkpoint {ckpt} names no policy file: nothing to export")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_dir_in(out.parent, f".{out.name}.export-")
    try:
        t_ckpt = tmp / ck.CKPT_DIR / ckpt.name
        t_ckpt.mkdir(parents=True)
        files: Dict[str, str] = {}
        kept: Dict[str, str] = {}
        left: List[str] = []
        # the policy, as the engine keeps it for evaluation
        policy = dict(engine.export_policy(cfg, ckpt, state, t_ckpt))
        files["model"] = policy["file"]
        kept[policy["file"]] = policy["holds"]
        left += list(policy.get("left_out", ()))
        # the estimator, its optimiser state emptied
        epath = ck.checkpoint_file(ckpt, state, "estimator")
        if epath is not None:
            dropped = slim_estimator(epath, t_ckpt / ck.ESTIMATOR_FILE)
            files["estimator"] = ck.ESTIMATOR_FILE
            kept[ck.ESTIMATOR_FILE] = (f"the intrinsic reward ({state.get('intrinsic_class')}): "
                                       "weights and statistics")
            if dropped:
                left.append(f"the estimator's optimiser state ({human_bytes(dropped)})")
        npath = ck.checkpoint_file(ckpt, state, "normalizer")
        if npath is not None:
            ck.require_suffix(npath, ".json", "normaliser")
            ck.load_normalizer(npath)  # a readable one only
            shutil.copyfile(npath, t_ckpt / ck.NORMALIZER_FILE)
            files["normalizer"] = ck.NORMALIZER_FILE
            kept[ck.NORMALIZER_FILE] = "the observation normaliser's statistics"
        rpath = ck.checkpoint_file(ckpt, state, "replay_buffer")
        if rpath is not None:
            left.insert(0, f"the replay buffer ({rpath.name}, {human_bytes(rpath.stat().st_size)})")
        elif state.get("replay_buffer_skipped_bytes"):
            left.insert(0, "the replay buffer (not saved by the run)")
        others = [d.name for d in ck.list_checkpoints(src) if d.name != ckpt.name]
        if others:
            left.append(f"the other checkpoints ({', '.join(others)})")
        if (src / "tb").is_dir():
            left.append("the TensorBoard logs (tb/)")
        extra = [p.name for p in sorted(src.iterdir())
                 if p.name not in (ck.CONFIG_FILE, ck.EVAL_FILE, ck.CKPT_DIR, "tb",
                                   *OPTIONAL_ROOT_FILES)
                 and not p.name.startswith(".")]
        if extra:
            left.append(f"everything else of the run directory ({', '.join(extra)})")
        # the run directory's small files
        raw_cfg = _write_config(src, tmp, out)
        kept[ck.CONFIG_FILE] = "the run's config (run_dir: the export's own folder)"
        if (src / ck.EVAL_FILE).is_file():
            shutil.copyfile(src / ck.EVAL_FILE, tmp / ck.EVAL_FILE)
            kept[ck.EVAL_FILE] = "the run's evaluation log"
        for name in OPTIONAL_ROOT_FILES:
            if (src / name).is_file():
                shutil.copyfile(src / name, tmp / name)
                kept[name] = "a record of the run (copied)"
        rec = {
            "format": EXPORT_FORMAT,
            "exported_from": _neutral_path(src),
            "source_checkpoint": ckpt.name,
            "step": int(state["step"]),
            "checkpoint": str(which),
            "final": int(state["step"]) >= int(cfg.total_steps or 0),
            "engine": engine_name,
            "kept": kept,
            "left_out": left,
            "policy": {k: v for k, v in policy.items() if k not in ("left_out",)},
            "trained_by": _trained_commit(raw_cfg, state, trained_commit),
            "exported_by": code_version(),
            "physics": _physics(cfg.env_id, raw_cfg),
            "exported_at": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        }
        new_state = dict(state, files=files)
        new_state[ck.EXPORT_KEY] = rec
        with open(t_ckpt / ck.STATE_FILE, "w") as f:
            json.dump(new_state, f, indent=1)
            f.write("\n")
        _verify(tmp)
        _move_into_place(tmp, out, force)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    sizes = {str(p.relative_to(out)): p.stat().st_size
             for p in sorted(out.rglob("*")) if p.is_file()}
    source_bytes = sum(p.stat().st_size for p in ckpt.iterdir() if p.is_file())
    return ExportResult(out_dir=out, checkpoint=out / ck.CKPT_DIR / ckpt.name, state=new_state,
                        sizes=sizes, source_bytes=source_bytes)


def _move_into_place(tmp: Path, out: Path, force: bool) -> None:
    if not out.exists():
        os.replace(tmp, out)
        return
    if any(out.iterdir()) and not force:  # appeared meanwhile
        raise FileExistsError(f"OUT_DIR {out} exists and is not empty")
    old = temp_dir_in(out.parent, f".{out.name}.old-")
    os.replace(out, old)  # ``old`` is empty: the rename replaces it
    try:
        os.replace(tmp, out)
    except BaseException:
        os.replace(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _verify(tmp: Path) -> None:
    """The export loads as ``misc eval`` loads it (a ValueError names what does not)."""
    from misc.run.runs import load_run

    try:
        load_run(tmp)
    except (ValueError, FileNotFoundError) as e:
        raise ValueError(f"the export does not load back ({e}); nothing was written") from None


# ------------------------------------------------------------------------- the pieces
def _neutral_path(p: Path) -> str:
    """``p`` relative to the working directory when it is inside it, else its name (never
    an absolute path of this machine)."""
    try:
        rel = os.path.relpath(os.path.abspath(p), os.getcwd())
    except ValueError:  # another drive (Windows)
        return Path(p).name
    return rel if not rel.startswith("..") else Path(os.path.abspath(p)).name


def _write_config(src: Path, tmp: Path, out: Path) -> Dict[str, Any]:
    """config.yaml with ``run_dir`` the export's folder (relative) and the path fields
    without absolute paths; every other field as the run recorded it. Returns the raw
    mapping read."""
    import yaml

    from misc.configuration.config import read_config_file

    raw = read_config_file(src / ck.CONFIG_FILE)
    d = dict(raw)
    d["run_dir"] = _neutral_path(out)
    for name in PATH_FIELDS:
        v = d.get(name)
        if isinstance(v, str) and os.path.isabs(v):
            d[name] = _neutral_path(Path(v))
    with open(tmp / ck.CONFIG_FILE, "w") as f:
        f.write(yaml.safe_dump(d, sort_keys=False))
    return raw


def slim_estimator(src: Path, dst: Path) -> int:
    """Copy an estimator file with every optimiser state in it emptied (``{"state": {},
    "param_groups": ...}``, what a fresh optimiser's ``state_dict`` is: it loads, the
    moments start from zero); weights, statistics and generators stay. Returns the bytes
    saved. Only ``torch.load(weights_only=True)`` files (ValueError for a pickle)."""
    import torch

    try:
        state = torch.load(src, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"estimator {src} is not a weights-only torch file (written by an "
                         f"older version?): {type(e).__name__}; export the run from a "
                         "checkpoint of this version") from None

    def empty_optimisers(x):
        if isinstance(x, dict):
            if set(x) == {"state", "param_groups"} and isinstance(x["param_groups"], list):
                return {"state": {}, "param_groups": x["param_groups"]}
            if not isinstance(x, OrderedDict):
                return {k: empty_optimisers(v) for k, v in x.items()}
            y = OrderedDict((k, empty_optimisers(v)) for k, v in x.items())
            if hasattr(x, "_metadata"):  # a module's state_dict: its version records
                y._metadata = x._metadata
            return y
        if isinstance(x, list):
            return [empty_optimisers(v) for v in x]
        return x

    buf = io.BytesIO()
    torch.save(empty_optimisers(state), buf)
    data = buf.getvalue()
    with open(dst, "wb") as f:
        f.write(data)
    return max(0, src.stat().st_size - len(data))


def _trained_commit(raw_cfg: Dict[str, Any], state: Dict[str, Any],
                    given: Optional[str]) -> Dict[str, Any]:
    for where, d in (("config.yaml", raw_cfg), ("state.json", state)):
        for key in COMMIT_KEYS:
            v = d.get(key) if isinstance(d, dict) else None
            if isinstance(v, str) and v.strip():
                return {"commit": v.strip(), "source": f"recorded by the run ({where}: {key})"}
    if given:
        return {"commit": str(given).strip(),
                "source": "not recorded by the run; given to misc export (--trained-commit)"}
    return {"commit": None, "source": "not recorded by the run"}


def _physics(env_id: str, raw_cfg: Dict[str, Any]) -> Dict[str, Any]:
    """The env's physics version: the one the run recorded in config.yaml
    (``physics_version``) when it did, else the id's version today, marked assumed."""
    import bullet_envs

    rec: Dict[str, Any] = {"env_id": env_id}
    try:
        rec["canonical_id"] = bullet_envs.canonical_id(env_id)
        current = int(bullet_envs.physics_version(env_id))
    except (ValueError, KeyError, AttributeError):
        current = None
    recorded = raw_cfg.get("physics_version")
    if isinstance(recorded, dict):
        recorded = recorded.get("version", recorded.get("physics_version"))
    if recorded is not None:
        rec.update(physics_version=recorded, assumed=False,
                   source="recorded at the run's start (config.yaml physics_version)")
    elif current is not None:
        rec.update(physics_version=current, assumed=True,
                   source="not recorded by the run: the id's current version "
                          "(bullet_envs.physics_version), assumed")
    else:
        rec.update(physics_version=None, assumed=False,
                   source="not a bullet_envs id: no physics version")
    return rec


def sizes_of(out_dir: Union[str, Path]) -> Dict[str, int]:
    out = Path(out_dir)
    return {str(p.relative_to(out)): p.stat().st_size for p in sorted(out.rglob("*"))
            if p.is_file()}


__all__ = ["export_run", "ExportResult", "export_of", "refuse_training", "refusal_message",
           "refuse_policy_source", "whole_policy", "slim_estimator", "EXPORT_FORMAT",
           "human_bytes", "sizes_of"]
