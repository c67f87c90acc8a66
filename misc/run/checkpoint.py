"""Run directories and checkpoints: atomic saving, finding the latest, loading a run back.

Layout of a run directory (see :func:`misc.run.train.train`)::

    run_dir/
      config.yaml                 the resolved TrainConfig
      eval.csv                    one row per evaluation
      tb/                         TensorBoard logs
      checkpoints/
        step_0000005000/          one directory per checkpoint (name = env steps)
          model.zip               the SB3 model (policy, critic, optimisers); lean: agent.pt
          estimator.pt            the intrinsic reward's state (if the run has one)
          normalizer.json         the observation normaliser's statistics (SB3, if any)
          replay_buffer.npz       the filled part of the replay buffer (optional)
          state.json              step count, counters, timing, file list; written last
      .no-checkpoint-yet          while no checkpoint was ever written (misc.run.rundir)

A checkpoint is written to a hidden temporary directory and moved into place with
``os.replace``, so a killed run leaves either a whole checkpoint or none; only
directories with a readable ``state.json`` count (:mod:`misc.run.rundir` cleans up what a
killed save leaves behind).

Loading is as safe as opening a data file: weights are read with
``torch.load(weights_only=True)`` (the SB3 zip's parameter files only; its pickled
``data`` entry is never read: the model is rebuilt from ``config.yaml``), the normaliser
and run state are JSON, the replay buffer an ``.npz`` read with ``allow_pickle=False``,
and classes are named from registries (algorithm from the config, intrinsic reward from
:mod:`misc.rewards.registry`), never imported from a path in a file. Checkpoints of older
versions hold pickles (``vecnormalize.pkl``, ``replay_buffer.pkl``): they are read only
with ``trust_pickles=True`` (``--trust-pickles``), for files from a source you trust.
"""
from __future__ import annotations

import json
import os
import pickle
import shutil
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Union

import numpy as np

from misc.core.fsio import atomic_open, temp_dir_in

CKPT_DIR = "checkpoints"
CONFIG_FILE = "config.yaml"
EVAL_FILE = "eval.csv"
STATE_FILE = "state.json"
MODEL_FILE = "model.zip"
ESTIMATOR_FILE = "estimator.pt"
NORMALIZER_FILE = "normalizer.json"
REPLAY_FILE = "replay_buffer.npz"
FORMAT = "misc-checkpoint-v2"
#: state.json formats this version reads (v1: SB3 files pickled, see the module docstring)
READ_FORMATS = ("misc-checkpoint-v1", FORMAT)
NORMALIZER_FORMAT = "misc-normalizer-v1"
PREFIX = "step_"
#: a run directory in which no checkpoint was written yet (misc.run.rundir: a kill before the
#: first checkpoint is started again, not taken for deleted checkpoints)
NO_CHECKPOINT_MARKER = ".no-checkpoint-yet"


class UnsafeFileError(ValueError):
    """A file that could only be read by unpickling it (code execution), without
    ``trust_pickles``."""


def _refuse_pickle(path: Path, what: str) -> None:
    raise UnsafeFileError(f"{path} is a pickled {what} (written by an older version); reading "
                          "it can run code stored in it: pass --trust-pickles "
                          "(trust_pickles=True) only if you trust where the run came from")


def _looks_pickled(path: Path) -> bool:
    """Whether ``path`` starts like a pickle (protocol 2 or later: ``0x80`` then the
    protocol number), or like the legacy torch format, which is one."""
    try:
        with open(path, "rb") as f:
            head = f.read(2)
    except OSError:
        return False
    return len(head) == 2 and head[0] == 0x80 and 2 <= head[1] <= 5


def _is_torch_pickle(path: Path) -> bool:
    """Whether ``path`` is a torch.save file (a zip holding ``*/data.pkl``, or the legacy
    format, a pickle) rather than bytes of another kind."""
    import zipfile

    if _looks_pickled(path):
        return True
    try:
        with zipfile.ZipFile(path) as z:
            return any(n.endswith("data.pkl") for n in z.namelist())
    except (zipfile.BadZipFile, OSError, ValueError):
        return False


def require_suffix(path: Path, suffix: str, what: str, trust_pickles: bool = False) -> bool:
    """Whether ``path`` (named in a state.json) may be read with the safe loader of
    ``what``: True when its name ends in exactly ``suffix`` (case-sensitive). Any other
    name is read only by unpickling it, so: False with ``trust_pickles`` (the caller may
    unpickle it), else UnsafeFileError for a pickle, ValueError for anything else."""
    path = Path(path)
    if path.suffix == suffix:
        return True
    if trust_pickles:
        return False
    if _looks_pickled(path):
        _refuse_pickle(path, what)
    raise ValueError(f"{path} is not a {what} file (expected a {suffix} file); the "
                     "checkpoint's state.json names a file this version cannot read")


def checkpoint_name(step: int) -> str:
    return f"{PREFIX}{int(step):010d}"


def class_path(obj_or_cls) -> str:
    cls = obj_or_cls if isinstance(obj_or_cls, type) else type(obj_or_cls)
    return f"{cls.__module__}:{cls.__qualname__}"



# -------------------------------------------------------------------------- saving
def save_intrinsic(intrinsic, path: Path) -> None:
    """Write an intrinsic reward's state. Rewards with their own atomic ``save`` (MISCReward)
    use it; others are stored as ``{"class": registry name, "state"}`` with torch.save."""
    if hasattr(intrinsic, "save") and callable(intrinsic.save):
        intrinsic.save(path)
        return
    import torch

    from misc.rewards.registry import name_of

    torch.save({"class": name_of(intrinsic), "state": intrinsic.state_dict()}, path)


def _intrinsic_name(intrinsic) -> Optional[str]:
    if intrinsic is None:
        return None
    from misc.rewards.registry import name_of

    try:
        return name_of(intrinsic)
    except ValueError:
        return class_path(intrinsic)  # informative only; never imported


def save_checkpoint(run_dir: Union[str, Path], step: int, model, *, intrinsic=None,
                    normalizer=None, save_replay_buffer: bool = False,
                    extra: Optional[Dict[str, Any]] = None, keep: int = 0,
                    replay_max_bytes: Optional[int] = None, model_file: str = MODEL_FILE,
                    replay_file: str = REPLAY_FILE) -> Path:
    """Write checkpoint ``step`` of ``model`` atomically; prune to the ``keep`` newest
    (0 keeps all). ``extra`` goes into state.json. The replay buffer is saved when asked
    and its arrays take at most ``replay_max_bytes`` (SB3 pickles the whole allocated
    buffer, not just the filled part); otherwise state.json records the skipped size.
    Returns the checkpoint directory. ``model_file`` / ``replay_file`` name the files that
    ``model.save`` / ``model.save_replay_buffer`` write (the lean engine's differ)."""
    ck_root = Path(run_dir) / CKPT_DIR
    ck_root.mkdir(parents=True, exist_ok=True)
    name = checkpoint_name(step)
    tmp = temp_dir_in(ck_root, f".tmp-{name}-")  # a new, unguessable name (never a planted one)
    final = ck_root / name
    try:
        _write_checkpoint(tmp, step, model, intrinsic, normalizer, save_replay_buffer, extra,
                          replay_max_bytes, model_file, replay_file)
        _move_into_place(tmp, final, ck_root, name)
    except Exception:
        # a failed save (a full disk ...) leaves nothing behind at once; a kill leaves its
        # leftovers to misc.run.rundir.clean_leftovers at the next start
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    marker = Path(run_dir) / NO_CHECKPOINT_MARKER
    if os.path.lexists(marker):
        os.unlink(marker)  # a checkpoint exists now: deleting them later is refused
    if keep and keep > 0:
        for old in list_checkpoints(run_dir)[:-keep]:
            shutil.rmtree(old, ignore_errors=True)
    return final


_RUN_CODE: Optional[Dict[str, Any]] = None


def run_code() -> Dict[str, Any]:
    """Which code this process runs (:func:`misc.run.provenance.code_version`), looked up at
    the first checkpoint and kept for the process: the code a run was started on, even if
    the checkout changes under it."""
    global _RUN_CODE
    if _RUN_CODE is None:
        from misc.run.provenance import code_version

        _RUN_CODE = code_version()
    return dict(_RUN_CODE)


def _write_checkpoint(tmp: Path, step: int, model, intrinsic, normalizer,
                      save_replay_buffer: bool, extra, replay_max_bytes, model_file: str,
                      replay_file: str) -> None:
    """Write the files of checkpoint ``step`` into the folder ``tmp``, state.json last."""
    files = {"model": model_file}
    model.save(tmp / model_file)
    if intrinsic is not None:
        save_intrinsic(intrinsic, tmp / ESTIMATOR_FILE)
        files["estimator"] = ESTIMATOR_FILE
    if normalizer is not None:
        save_normalizer(normalizer, tmp / NORMALIZER_FILE)
        files["normalizer"] = NORMALIZER_FILE
    rb = getattr(model, "replay_buffer", None)
    skipped = None
    if save_replay_buffer and rb is not None:
        size = filled_nbytes(rb)
        if replay_max_bytes is None or size <= replay_max_bytes:
            model.save_replay_buffer(tmp / replay_file)
            files["replay_buffer"] = replay_file
        else:
            skipped = size
    state = {"format": FORMAT, "step": int(step), "model_class": class_path(model),
             "intrinsic_class": _intrinsic_name(intrinsic),
             "files": files, "saved_at": time.time(),
             "replay_buffer_skipped_bytes": skipped}
    code = run_code()
    state["code_commit"] = code.get("commit")  # the code that wrote it (None: not a checkout)
    state["code"] = code
    state.update(extra or {})
    with open(tmp / STATE_FILE, "w") as f:
        json.dump(state, f, indent=1)
        f.flush()
        os.fsync(f.fileno())


def _move_into_place(tmp: Path, final: Path, ck_root: Path, name: str) -> None:
    if not final.exists():
        os.replace(tmp, final)
        return
    # same step saved again (e.g. final == last periodic): the old one moved aside first
    trash = temp_dir_in(ck_root, f".old-{name}-")  # empty: the rename replaces it
    try:
        os.replace(final, trash)
    except Exception:
        shutil.rmtree(trash, ignore_errors=True)
        raise
    try:
        os.replace(tmp, final)
    except Exception:
        os.replace(trash, final)  # put the old one back
        raise
    shutil.rmtree(trash, ignore_errors=True)


def filled_nbytes(buffer) -> int:
    """Bytes of the filled part of a replay buffer's arrays (what its checkpoint writes)."""
    if hasattr(buffer, "filled_nbytes"):
        return int(buffer.filled_nbytes())
    size = getattr(buffer, "buffer_size", None)
    total = buffer_nbytes(buffer)
    if size and not getattr(buffer, "full", True):
        total = int(total * getattr(buffer, "pos", size) / size)
    return total


def buffer_nbytes(buffer) -> int:
    """Bytes of the numpy arrays a replay buffer holds (allocated, filled or not)."""
    total = 0
    for v in vars(buffer).values():
        if isinstance(v, np.ndarray):
            total += v.nbytes
        elif isinstance(v, dict):
            total += sum(a.nbytes for a in v.values() if isinstance(a, np.ndarray))
    return int(total)


# -------------------------------------------------------------------------- finding
def _step_of(d: Path) -> Optional[int]:
    try:
        return int(d.name[len(PREFIX):])
    except ValueError:
        return None


def list_checkpoints(run_dir: Union[str, Path]) -> List[Path]:
    """Complete checkpoint directories (with state.json), oldest first."""
    root = Path(run_dir) / CKPT_DIR
    if not root.is_dir():
        return []
    found = [d for d in root.iterdir()
             if d.is_dir() and d.name.startswith(PREFIX) and _step_of(d) is not None
             and (d / STATE_FILE).is_file()]
    return sorted(found, key=_step_of)


def latest_checkpoint(run_dir: Union[str, Path]) -> Optional[Path]:
    cks = list_checkpoints(run_dir)
    return cks[-1] if cks else None


def find_checkpoint(run_dir: Union[str, Path], which: Union[str, int] = "latest") -> Path:
    """``which``: "latest", a step (int or digits), a checkpoint name ("step_0000005000")
    or a path to a checkpoint directory. FileNotFoundError naming what is missing."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory not found: {run_dir}")
    if isinstance(which, str) and which not in ("latest", "last") and not which.isdigit():
        p = Path(which)
        cand = p if p.is_dir() else run_dir / CKPT_DIR / which
        if not cand.is_dir():
            names = [d.name for d in list_checkpoints(run_dir)]
            raise FileNotFoundError(f"checkpoint {which!r} not found in {run_dir / CKPT_DIR}; "
                                    f"available: {names or 'none'}")
        return cand
    if which in ("latest", "last"):
        ck = latest_checkpoint(run_dir)
        if ck is None:
            raise FileNotFoundError(f"no checkpoint in {run_dir / CKPT_DIR} (the run has not "
                                    f"saved one yet, or this is not a run directory)")
        return ck
    step = int(which)
    for d in list_checkpoints(run_dir):
        if _step_of(d) == step:
            return d
    names = [d.name for d in list_checkpoints(run_dir)]
    raise FileNotFoundError(f"no checkpoint at step {step} in {run_dir / CKPT_DIR}; "
                            f"available: {names or 'none'}")


#: the largest state.json / normalizer.json read (they are a few KB)
MAX_STATE_BYTES = 4 * 2 ** 20
MAX_NORMALIZER_BYTES = 64 * 2 ** 20


def _read_json(path: Path, what: str, max_bytes: int):
    """The JSON value of ``path``: ValueError (one line) for a file over ``max_bytes``,
    not UTF-8, not JSON, or nested too deeply to parse."""
    with open(path, "rb") as f:
        raw = f.read(max_bytes + 1)
    if len(raw) > max_bytes:
        raise ValueError(f"corrupt {what} file {path}: larger than {max_bytes:,} bytes")
    try:
        return json.loads(raw.decode())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"corrupt {what} file {path}: {e}") from None
    except RecursionError:
        raise ValueError(f"corrupt {what} file {path}: nested too deeply") from None


def read_state(ckpt: Path) -> Dict[str, Any]:
    """The state.json of checkpoint ``ckpt``, checked: a mapping of a known format whose
    ``step`` is a non-negative integer and whose ``files`` name files (ValueError)."""
    path = Path(ckpt) / STATE_FILE
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint state file not found: {path}")
    state = _read_json(path, "checkpoint state", MAX_STATE_BYTES)
    if not isinstance(state, dict) or state.get("format") not in READ_FORMATS:
        raise ValueError(f"{path} is not a checkpoint state file (format {FORMAT!r})")
    step = state.get("step")
    if isinstance(step, bool) or not isinstance(step, int) or step < 0:
        raise ValueError(f"corrupt checkpoint state file {path}: step must be a non-negative "
                         f"integer, got {step!r:.60}")
    for key in ("episodes", "last_eval_step", "cycles"):
        v = state.get(key, 0)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"corrupt checkpoint state file {path}: {key} must be a "
                             f"non-negative integer, got {v!r:.60}")
    files = state.get("files", {})
    if not isinstance(files, dict) or not all(isinstance(k, str) and isinstance(v, str)
                                              for k, v in files.items()):
        raise ValueError(f"corrupt checkpoint state file {path}: files must map names to "
                         "file names")
    return state


def checkpoint_file(ckpt: Path, state: Dict[str, Any], key: str) -> Optional[Path]:
    """The file that state.json names for ``key`` (None when it names none): a plain file
    name inside the checkpoint folder. ValueError for an absolute name, one with ``..``
    or a folder in it, or a symlink that leads out of the checkpoint."""
    name = state.get("files", {}).get(key)
    if name is None:
        return None
    if not isinstance(name, str) or not name or Path(name).name != name \
            or name in (".", "..") or os.sep in name or (os.altsep and os.altsep in name):
        raise ValueError(f"checkpoint {ckpt}: state.json names {key} file {name!r}, which is "
                         "not a file name inside the checkpoint folder; refused")
    path = Path(ckpt) / name
    if os.path.lexists(path) and Path(os.path.realpath(path)).parent != \
            Path(os.path.realpath(ckpt)):
        raise ValueError(f"checkpoint {ckpt}: {key} file {name} is a link that leads outside "
                         "the checkpoint folder; refused (keep every file inside the checkpoint)")
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint file missing: {path}")
    return path


#: the old (private) name of :func:`checkpoint_file`
_file = checkpoint_file


#: the key of an export's state.json that describes it (:mod:`misc.run.export`)
EXPORT_KEY = "export"


def is_export(state: Dict[str, Any]) -> bool:
    """Whether a checkpoint's state.json is an export's (``misc export``; or the older
    ``experiments/export_run.py``, which recorded ``exported_from``): the policy and
    estimator for evaluation, without replay buffer or optimiser states."""
    return isinstance(state, dict) and (EXPORT_KEY in state or "exported_from" in state)


# -------------------------------------------------------------------------- loading
def load_config(run_dir: Union[str, Path]):
    from misc.configuration.config import TrainConfig

    path = Path(run_dir) / CONFIG_FILE
    if not Path(run_dir).is_dir():
        raise FileNotFoundError(f"run directory not found: {run_dir}")
    if not path.is_file():
        raise FileNotFoundError(f"run config not found: {path} (not a run directory?)")
    try:
        return TrainConfig.from_yaml(path)
    except ValueError as e:
        raise ValueError(f"corrupt run config {path}: {e}") from None


def _torch_load(path: Path, what: str, trust_pickles: bool = False):
    """``torch.load(weights_only=True)``; with ``trust_pickles`` a file that needs full
    unpickling is read too. ValueError for a corrupt file, UnsafeFileError for one that
    needs unpickling without ``trust_pickles``."""
    import torch

    def invalid(e):
        return ValueError(f"{path} is not a valid {what} file (corrupt, or not written by "
                          f"misc: {type(e).__name__}: {' '.join(str(e).split())[:160]})")

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        if not trust_pickles:
            # only a file that really is a pickle (torch's zip or legacy format) whose
            # objects weights_only refuses invites --trust-pickles
            if _is_torch_pickle(path) and ("weights_only" in str(e)
                                           or "Unsupported global" in str(e)):
                _refuse_pickle(path, what)
            raise invalid(e) from None
    except Exception as e:
        raise invalid(e) from None
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:
        raise ValueError(f"corrupt {what} file {path} ({type(e).__name__}: {e})") from None


def load_intrinsic(path: Path, cls_name: Optional[str], layout, action_dim: Optional[int],
                   template=None, device: str = "cpu", trust_pickles: bool = False):
    """Load an estimator file (``torch.load(weights_only=True)``). With ``template`` (an
    intrinsic reward already built for this run) the saved state is loaded into it (sizes
    checked by its load_state_dict); otherwise the class named by the file (generic
    ``{"class", "state"}`` files) or by ``cls_name`` is looked up in the registry
    (:mod:`misc.rewards.registry`; default MISCReward) and rebuilt; MISCReward.load binds
    the saved objective to ``layout`` (ValueError if it does not fit)."""
    from misc.rewards.registry import get_reward_class

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"estimator file not found: {path}")
    raw = _torch_load(path, "estimator", trust_pickles)
    generic = isinstance(raw, dict) and "class" in raw and "state" in raw
    state = raw["state"] if generic else raw
    if template is not None:
        try:
            template.load_state_dict(state)
        except (ValueError, KeyError, RuntimeError, TypeError) as e:
            raise ValueError(f"estimator {path} does not fit this run: {e}") from None
        return template
    try:
        cls = get_reward_class(raw["class"] if generic else (cls_name or "misc"))
    except ValueError as e:
        raise ValueError(f"estimator {path}: {e}") from None
    if generic:
        est = cls.__new__(cls)
        try:
            est.__init__()
        except TypeError:
            raise ValueError(f"estimator {path}: class {raw['class']} is rebuilt from the "
                             "settings in the config.yaml of the run that trained it; for a "
                             "run with a frozen estimator (misc-r, misc-p, misc-t, misc-f) "
                             "that is its source run (estimator_from / policy_from), which "
                             "must be there; else pass a template") from None
        est.load_state_dict(state)
        return est
    if layout is None:
        raise ValueError(f"estimator {path}: the env has no obs_layout to bind it to")
    return cls.load(path, layout, action_dim, device=device)


# ------------------------------------------------------------------------ normaliser
def _rms_to_json(rms) -> Dict[str, Any]:
    return {"mean": np.asarray(rms.mean, np.float64).tolist(),
            "var": np.asarray(rms.var, np.float64).tolist(), "count": float(rms.count)}


def _rms_from_json(d, path: Path):
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    try:
        mean = np.asarray(d["mean"], dtype=np.float64)
        var = np.asarray(d["var"], dtype=np.float64)
        count = float(d["count"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"corrupt normaliser file {path} (statistics: {e})") from None
    if mean.shape != var.shape or not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var))
                                       and np.all(var >= 0) and count > 0):
        raise ValueError(f"corrupt normaliser file {path} (statistics out of range)")
    rms = RunningMeanStd(shape=mean.shape)
    rms.mean, rms.var, rms.count = mean, var, count
    return rms


def save_normalizer(norm, path: Path) -> Path:
    """A VecNormalize's statistics and settings as JSON (float64 values round-trip)."""
    obs_rms = norm.obs_rms
    data = {"format": NORMALIZER_FORMAT, "class": type(norm).__name__,
            "norm_obs": bool(norm.norm_obs), "norm_reward": bool(norm.norm_reward),
            "clip_obs": float(norm.clip_obs), "clip_reward": float(norm.clip_reward),
            "gamma": float(norm.gamma), "epsilon": float(norm.epsilon),
            "std_floor": getattr(norm, "std_floor", None),
            "norm_obs_keys": list(norm.norm_obs_keys) if getattr(norm, "norm_obs_keys", None)
            else None,
            "obs_rms": ({k: _rms_to_json(v) for k, v in obs_rms.items()}
                        if isinstance(obs_rms, dict) else _rms_to_json(obs_rms)),
            "ret_rms": _rms_to_json(norm.ret_rms)}
    path = Path(path)
    with atomic_open(path, "w") as f:
        f.write(json.dumps(data))
    return path


def load_normalizer(path: Path, venv=None, trust_pickles: bool = False):
    """The observation normaliser of ``path`` (``normalizer.json``; an old
    ``vecnormalize.pkl`` only with ``trust_pickles``). With ``venv`` it wraps it (training,
    a FlooredVecNormalize when the file says so); without, a bare normaliser for
    ``normalize_obs`` (inference, ``training=False``)."""
    from stable_baselines3.common.vec_env import VecNormalize

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"normaliser file not found: {path}")
    if not require_suffix(path, ".json", "normaliser", trust_pickles):
        return _load_pickled_normalizer(path, venv, trust_pickles)
    data = _read_json(path, "normaliser", MAX_NORMALIZER_BYTES)
    if not isinstance(data, dict) or data.get("format") != NORMALIZER_FORMAT:
        raise ValueError(f"{path} is not a normaliser file (format {NORMALIZER_FORMAT!r})")
    from misc.run.wrappers import FlooredVecNormalize

    obs = data.get("obs_rms")
    if isinstance(obs, dict) and "mean" not in obs:
        obs_rms = {str(k): _rms_from_json(v, path) for k, v in obs.items()}
    else:
        obs_rms = _rms_from_json(obs, path)
    ret_rms = _rms_from_json(data.get("ret_rms"), path)
    floor = data.get("std_floor")
    cls = FlooredVecNormalize if floor is not None else VecNormalize
    try:
        settings = dict(norm_obs=bool(data["norm_obs"]), norm_reward=bool(data["norm_reward"]),
                        clip_obs=float(data["clip_obs"]), clip_reward=float(data["clip_reward"]),
                        gamma=float(data["gamma"]), epsilon=float(data["epsilon"]),
                        norm_obs_keys=data.get("norm_obs_keys"))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"corrupt normaliser file {path} (settings: {e})") from None
    if floor is not None:
        settings["std_floor"] = float(floor)
    if venv is not None:
        norm = cls(venv, training=True, **settings)
        if isinstance(norm.obs_rms, dict) != isinstance(obs_rms, dict) or (
                isinstance(obs_rms, dict) and set(norm.obs_rms) != set(obs_rms)):
            raise ValueError(f"normaliser {path} does not fit this env's observations")
        norm.obs_rms, norm.ret_rms = obs_rms, ret_rms
        return norm
    norm = cls.__new__(cls)  # a bare normaliser: statistics and settings, no env
    for k, v in settings.items():
        setattr(norm, k, v)
    norm.obs_rms, norm.ret_rms = obs_rms, ret_rms
    norm.venv, norm.class_attributes, norm.returns = None, {}, None
    norm.training = False
    return norm


def _load_pickled_normalizer(path: Path, venv, trust_pickles: bool):
    from stable_baselines3.common.vec_env import VecNormalize

    if not trust_pickles:
        _refuse_pickle(path, "normaliser")
    try:
        if venv is not None:
            return VecNormalize.load(str(path), venv)
        with open(path, "rb") as f:
            norm = pickle.load(f)
    except Exception as e:
        raise ValueError(f"corrupt normaliser file {path} ({type(e).__name__}: {e})") from None
    if not isinstance(norm, VecNormalize):
        raise ValueError(f"{path} does not hold a VecNormalize")
    norm.venv, norm.class_attributes, norm.returns = None, {}, None
    norm.training = False
    return norm


__all__ = ["save_checkpoint", "find_checkpoint", "latest_checkpoint", "list_checkpoints",
           "checkpoint_file", "is_export", "EXPORT_KEY",
           "read_state", "load_config", "load_intrinsic", "load_normalizer",
           "save_normalizer", "UnsafeFileError"]


def __getattr__(name):
    """Old names (misc.MOVED_NAMES): the SB3 model's loader is misc.sb3.build's now."""
    import misc

    return misc.moved_name(__name__, name)
