"""Run directories and checkpoints: atomic saving, finding the latest, loading a run back.

Layout of a run directory (see :func:`misc.train.train`)::

    run_dir/
      config.yaml                 the resolved TrainConfig
      eval.csv                    one row per evaluation
      tb/                         TensorBoard logs
      checkpoints/
        step_0000005000/          one directory per checkpoint (name = env steps)
          model.zip               the SB3 model (policy, critic, optimisers)
          estimator.pt            the intrinsic reward's state (if the run has one)
          vecnormalize.pkl        the observation normaliser (if any)
          replay_buffer.pkl       off-policy replay buffer (optional)
          state.json              step count, episodes, timing, file list; written last

A checkpoint is written to a hidden temporary directory and moved into place with
``os.replace``, so a killed run leaves either a whole checkpoint or none; only
directories with a readable ``state.json`` count.
"""
from __future__ import annotations

import importlib
import json
import os
import pickle
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Union

import numpy as np

CKPT_DIR = "checkpoints"
CONFIG_FILE = "config.yaml"
EVAL_FILE = "eval.csv"
STATE_FILE = "state.json"
MODEL_FILE = "model.zip"
ESTIMATOR_FILE = "estimator.pt"
NORMALIZER_FILE = "vecnormalize.pkl"
REPLAY_FILE = "replay_buffer.pkl"
FORMAT = "misc-checkpoint-v1"
PREFIX = "step_"


def checkpoint_name(step: int) -> str:
    return f"{PREFIX}{int(step):010d}"


def class_path(obj_or_cls) -> str:
    cls = obj_or_cls if isinstance(obj_or_cls, type) else type(obj_or_cls)
    return f"{cls.__module__}:{cls.__qualname__}"


def import_path(path: str):
    """``"package.module:Name"`` -> the object."""
    if not isinstance(path, str) or ":" not in path:
        raise ValueError(f"expected 'module:Name', got {path!r}")
    mod, name = path.split(":", 1)
    obj = importlib.import_module(mod)
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


# -------------------------------------------------------------------------- saving
def save_intrinsic(intrinsic, path: Path) -> None:
    """Write an intrinsic reward's state. Rewards with their own atomic ``save`` (MISCReward)
    use it; others are stored as ``{"class", "state"}`` with torch.save."""
    if hasattr(intrinsic, "save") and callable(intrinsic.save):
        intrinsic.save(path)
        return
    import torch

    torch.save({"class": class_path(intrinsic), "state": intrinsic.state_dict()}, path)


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
    tmp = ck_root / f".tmp-{name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    files = {"model": model_file}
    model.save(tmp / model_file)
    if intrinsic is not None:
        save_intrinsic(intrinsic, tmp / ESTIMATOR_FILE)
        files["estimator"] = ESTIMATOR_FILE
    if normalizer is not None:
        normalizer.save(str(tmp / NORMALIZER_FILE))
        files["normalizer"] = NORMALIZER_FILE
    rb = getattr(model, "replay_buffer", None)
    skipped = None
    if save_replay_buffer and rb is not None:
        size = buffer_nbytes(rb)
        if replay_max_bytes is None or size <= replay_max_bytes:
            model.save_replay_buffer(tmp / replay_file)
            files["replay_buffer"] = replay_file
        else:
            skipped = size
    state = {"format": FORMAT, "step": int(step), "model_class": class_path(model),
             "intrinsic_class": class_path(intrinsic) if intrinsic is not None else None,
             "files": files, "saved_at": time.time(),
             "replay_buffer_skipped_bytes": skipped}
    state.update(extra or {})
    with open(tmp / STATE_FILE, "w") as f:
        json.dump(state, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    final = ck_root / name
    if final.exists():  # same step saved again (e.g. final == last periodic)
        trash = ck_root / f".old-{name}-{os.getpid()}"
        os.replace(final, trash)
        os.replace(tmp, final)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(tmp, final)
    if keep and keep > 0:
        for old in list_checkpoints(run_dir)[:-keep]:
            shutil.rmtree(old, ignore_errors=True)
    return final


def buffer_nbytes(buffer) -> int:
    """Bytes of the numpy arrays a replay buffer holds (what pickling it writes)."""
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


def read_state(ckpt: Path) -> Dict[str, Any]:
    path = Path(ckpt) / STATE_FILE
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint state file not found: {path}")
    try:
        state = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"corrupt checkpoint state file {path}: {e}") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ValueError(f"{path} is not a checkpoint state file (format {FORMAT!r})")
    return state


def _file(ckpt: Path, state: Dict[str, Any], key: str) -> Optional[Path]:
    name = state.get("files", {}).get(key)
    if name is None:
        return None
    path = Path(ckpt) / name
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint file missing: {path}")
    return path


# -------------------------------------------------------------------------- loading
def load_config(run_dir: Union[str, Path]):
    from misc.config import TrainConfig

    path = Path(run_dir) / CONFIG_FILE
    if not Path(run_dir).is_dir():
        raise FileNotFoundError(f"run directory not found: {run_dir}")
    if not path.is_file():
        raise FileNotFoundError(f"run config not found: {path} (not a run directory?)")
    try:
        return TrainConfig.from_yaml(path)
    except ValueError as e:
        raise ValueError(f"corrupt run config {path}: {e}") from None


def load_intrinsic(path: Path, cls_path: Optional[str], layout, action_dim: Optional[int],
                   template=None, device: str = "cpu"):
    """Load an estimator file. With ``template`` (an intrinsic reward already built for
    this run) the saved state is loaded into it (sizes checked by its load_state_dict);
    otherwise the class named by ``cls_path`` is rebuilt (MISCReward.load binds the saved
    objective to ``layout``; ValueError if it does not fit)."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"estimator file not found: {path}")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:
        raise ValueError(f"corrupt estimator file {path} ({type(e).__name__}: {e})") from None
    generic = isinstance(raw, dict) and "class" in raw and "state" in raw
    state = raw["state"] if generic else raw
    if template is not None:
        try:
            template.load_state_dict(state)
        except (ValueError, KeyError, RuntimeError) as e:
            raise ValueError(f"estimator {path} does not fit this run: {e}") from None
        return template
    cls = import_path(raw["class"] if generic else (cls_path or
                                                    "misc.rewards.misc_reward:MISCReward"))
    if generic:
        est = cls.__new__(cls)
        try:
            est.__init__()
        except TypeError:
            raise ValueError(f"estimator {path}: class {raw['class']} needs constructor "
                             "arguments; pass a template") from None
        est.load_state_dict(state)
        return est
    if layout is None:
        raise ValueError(f"estimator {path}: the env has no obs_layout to bind it to")
    return cls.load(path, layout, action_dim, device=device)


def load_normalizer(path: Path, venv=None):
    """A VecNormalize from ``path``; with ``venv`` it wraps it (training), without it is a
    bare normaliser for ``normalize_obs`` (inference, ``training=False``)."""
    from stable_baselines3.common.vec_env import VecNormalize

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"normaliser file not found: {path}")
    try:
        if venv is not None:
            return VecNormalize.load(str(path), venv)
        with open(path, "rb") as f:
            norm = pickle.load(f)
    except Exception as e:
        raise ValueError(f"corrupt normaliser file {path} ({type(e).__name__}: {e})") from None
    if not isinstance(norm, VecNormalize):
        raise ValueError(f"{path} does not hold a VecNormalize")
    # what VecNormalize.__getstate__ dropped, so that the bare normaliser can be saved again
    norm.venv, norm.class_attributes, norm.returns = None, {}, None
    norm.training = False
    return norm


def load_model(ckpt: Path, state: Dict[str, Any], env=None, device: str = "auto", **kwargs):
    path = _file(ckpt, state, "model")
    if path is None:
        raise ValueError(f"checkpoint {ckpt} names no model file")
    try:
        cls = import_path(state["model_class"])
    except (ImportError, AttributeError, ValueError) as e:
        raise ValueError(f"checkpoint {ckpt}: cannot import model class "
                         f"{state.get('model_class')!r}: {e}") from None
    import zipfile

    if not zipfile.is_zipfile(path):
        raise ValueError(f"corrupt model file {path} (not a zip archive)")
    try:
        return cls.load(str(path), env=env, device=device, **kwargs)
    except (zipfile.BadZipFile, EOFError, pickle.UnpicklingError, KeyError, RuntimeError,
            OSError) as e:
        raise ValueError(f"corrupt model file {path} ({type(e).__name__}: {e})") from None


@dataclass
class LoadedRun:
    """A run loaded for inference: ``predict(obs)`` on raw single-env observations."""

    run_dir: Path
    checkpoint: Path
    state: Dict[str, Any]
    config: Any
    model: Any
    intrinsic: Any = None
    normalizer: Any = None
    env_kwargs: Dict[str, Any] = field(default_factory=dict)

    @property
    def step(self) -> int:
        return int(self.state["step"])

    def predict(self, obs) -> np.ndarray:
        """Deterministic action for one raw observation of ``make_env()``'s env."""
        if self.normalizer is not None:
            obs = self.normalizer.normalize_obs(obs)
        action, _ = self.model.predict(obs, deterministic=True)
        return action

    def make_env(self, render_mode: Optional[str] = None, **env_kwargs):
        """A single env with the training wrappers (zero goals, observation clipping,
        Monitor); ``env_kwargs`` go to ``gym.make``."""
        from misc.train import make_env

        return make_env(self.config, render_mode=render_mode, **env_kwargs)

    def policy(self) -> Callable[[Any], np.ndarray]:
        return self.predict


def load_run(run_dir: Union[str, Path], which: Union[str, int] = "latest",
             device: str = "cpu") -> LoadedRun:
    """Load config, model, intrinsic reward and normaliser of a run's checkpoint.

    Raises FileNotFoundError (missing run dir, config, checkpoint or checkpoint file)
    or ValueError (a corrupt file, an estimator that does not fit the env's layout)."""
    run_dir = Path(run_dir)
    cfg = load_config(run_dir)
    ckpt = find_checkpoint(run_dir, which)
    state = read_state(ckpt)
    intrinsic = None
    epath = _file(ckpt, state, "estimator")
    if state.get("engine") == "lean":
        return _load_lean_run(run_dir, ckpt, state, cfg, epath, device)
    if epath is not None:
        from misc.train import probe_env

        layout, _, action_dim = probe_env(cfg)
        intrinsic = load_intrinsic(epath, state.get("intrinsic_class"), layout, action_dim,
                                   template=_template_for(cfg, layout, action_dim))
        intrinsic.freeze()
    env = None
    if cfg.her:  # SB3 needs an env to rebuild a HerReplayBuffer
        from stable_baselines3.common.vec_env import DummyVecEnv

        from misc.train import make_env

        env = DummyVecEnv([lambda: make_env(cfg)])
    from misc.sb3.build import model_intrinsics

    reward_intr, priority = model_intrinsics(cfg, intrinsic)
    kwargs = {"intrinsic": reward_intr}
    if cfg.algo != "ppo":
        kwargs["priority_reward"] = priority
    model = load_model(ckpt, state, env=env, device=device, **kwargs)
    normalizer = None
    npath = _file(ckpt, state, "normalizer")
    if npath is not None:
        normalizer = load_normalizer(npath)
    return LoadedRun(run_dir=run_dir, checkpoint=ckpt, state=state, config=cfg, model=model,
                     intrinsic=intrinsic, normalizer=normalizer)


def _load_lean_run(run_dir: Path, ckpt: Path, state: Dict[str, Any], cfg, epath,
                   device: str) -> LoadedRun:
    """A lean-engine run: the policy object normalises its own inputs."""
    from misc.lean.trainer import EnvSpec, load_policy

    intrinsic = None
    if epath is not None:
        spec = EnvSpec(cfg.env_id)
        intrinsic = load_intrinsic(epath, state.get("intrinsic_class"), spec.layout, spec.act_dim,
                                   template=_template_for(cfg, spec.layout, spec.act_dim))
        intrinsic.freeze()
    policy = load_policy(cfg, _file(ckpt, state, "model"), device=device)
    return LoadedRun(run_dir=run_dir, checkpoint=ckpt, state=state, config=cfg, model=policy,
                     intrinsic=intrinsic, normalizer=None)


def _template_for(cfg, layout, action_dim):
    """A fresh intrinsic reward built from the config when it is not a MISCReward file
    format (custom ``mi["cls"]``), else None (MISCReward.load rebuilds it)."""
    if "cls" not in (cfg.mi or {}):
        return None
    from misc.train import make_intrinsic_from_config

    return make_intrinsic_from_config(cfg, layout, action_dim)


__all__ = ["LoadedRun", "load_run", "save_checkpoint", "find_checkpoint", "latest_checkpoint",
           "list_checkpoints", "read_state", "load_intrinsic", "load_normalizer", "load_model"]
