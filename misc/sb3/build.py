"""One entry point from a resolved :class:`~misc.configuration.config.TrainConfig` to an SB3
model: a fresh one (:func:`build_model`) or one read back from a checkpoint, safely
(:func:`load_model`; the checkpoint's files are :mod:`misc.run.checkpoint`'s)."""
from __future__ import annotations

import copy
import pickle
from pathlib import Path
from typing import Any, Dict, Optional

from stable_baselines3.common.base_class import BaseAlgorithm

from misc.configuration.plan import estimator_plan, resolve_device
from misc.rewards.base import IntrinsicReward
from misc.run.checkpoint import EXPORT_KEY, MODEL_FILE, checkpoint_file


def model_intrinsics(cfg, intrinsic):
    """``(reward_intrinsic, priority_estimator)`` handed to the model for ``cfg.reward``:
    misc-p uses the estimator for episode priorities only; with ``w_intrinsic == 0`` (misc-f)
    the estimator is not part of the reward (the trainer still logs its MI). The roles of
    :func:`misc.configuration.plan.estimator_plan`."""
    return estimator_plan(cfg).split(intrinsic)


def build_model(cfg, venv, intrinsic: Optional[IntrinsicReward],
                tensorboard_log: Optional[str] = None, plan=None) -> BaseAlgorithm:
    """The model of ``cfg`` (resolved) on ``venv`` (the training VecEnv, VecNormalize on
    top if any). ``intrinsic`` is the MI reward of the run (trained for ``misc``, frozen
    for ``misc-r/-p/-t``): for ``misc-p`` it becomes the episode-priority estimator and the
    reward is the task reward only; for the rest it is added with weight ``cfg.w_intrinsic``.
    Reward ``per`` gets a prioritised replay buffer with the settings ``cfg.per``.

    Off-policy algos go through ``misc.sb3.offpolicy.make_offpolicy_model``, PPO through
    ``misc.sb3.onpolicy.make_ppo_model``; ``cfg.algo_kwargs`` are passed on. ``plan``: the
    run's :class:`misc.configuration.plan.RunPlan` (its estimators' roles), else they follow from ``cfg``.
    """
    estimators = plan.estimators if plan is not None else estimator_plan(cfg)
    kw = copy.deepcopy(dict(cfg.algo_kwargs))
    kw.setdefault("device", resolve_device(cfg.device))
    if isinstance(kw.get("train_freq"), list):  # a tuple, after a YAML round trip
        kw["train_freq"] = tuple(kw["train_freq"])
    reward_intrinsic, priority = estimators.split(intrinsic)
    if cfg.algo == "ppo":
        from misc.sb3.onpolicy import make_ppo_model

        return make_ppo_model(venv, intrinsic=reward_intrinsic, w_task=cfg.w_task,
                              w_intrinsic=cfg.w_intrinsic, seed=cfg.seed, tensorboard_log=tensorboard_log,
                              **kw)
    from misc.sb3.offpolicy import make_offpolicy_model

    per = None
    if estimators.per:  # PER: beta annealed over the run's budget
        per = {**cfg.per, "total_steps": int(cfg.total_steps)}
    return make_offpolicy_model(cfg.algo, venv, intrinsic=reward_intrinsic, w_task=cfg.w_task,
                                w_intrinsic=cfg.w_intrinsic, her=cfg.her, priority_reward=priority,
                                seed=cfg.seed, tensorboard_log=tensorboard_log, per=per, **kw)


# ----------------------------------------------------------------------------- model
#: model counters kept in state.json (an SB3 zip's counters sit in its pickled data)
MODEL_COUNTERS = ("_n_updates", "_episode_num", "_mi_update_debt")


def model_counters(model) -> Dict[str, Any]:
    """The counters of :data:`MODEL_COUNTERS` that ``model`` has (for state.json)."""
    return {k: getattr(model, k) for k in MODEL_COUNTERS
            if isinstance(getattr(model, k, None), (int, float))}


def load_model(ckpt: Path, state: Dict[str, Any], cfg, venv, intrinsic=None,
               device: str = "auto", tensorboard_log: Optional[str] = None):
    """The SB3 model of checkpoint ``ckpt``, safely: a fresh model is built from ``cfg`` on
    ``venv`` (:func:`misc.sb3.build.build_model`), then its parameters and optimiser
    states are read from the zip's ``.pth`` entries with ``torch.load(weights_only=True)``
    and its counters from state.json. The zip's pickled ``data`` entry is never read."""
    import zipfile

    path = checkpoint_file(ckpt, state, "model")
    if path is None:
        raise ValueError(f"checkpoint {ckpt} names no model file")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"corrupt model file {path} (not a zip archive)")
    from stable_baselines3.common.save_util import load_from_zip_file
    from stable_baselines3.common.utils import get_device

    kw_cfg = cfg
    if device != "auto":
        kw_cfg = copy.deepcopy(cfg)
        kw_cfg.device = device
    model = build_model(kw_cfg, venv, intrinsic, tensorboard_log=tensorboard_log)
    try:
        _, params, variables = load_from_zip_file(str(path), load_data=False,
                                                  device=get_device(model.device),
                                                  print_system_info=False)
    except pickle.UnpicklingError as e:
        raise ValueError(f"model file {path} holds objects other than weights; refused "
                         f"({' '.join(str(e).split())[:160]})") from None
    except (zipfile.BadZipFile, EOFError, KeyError, RuntimeError, OSError, ValueError) as e:
        raise ValueError(f"corrupt model file {path} ({type(e).__name__}: {e})") from None
    rec = state.get(EXPORT_KEY)
    exported = rec.get("policy") if isinstance(rec, dict) else None
    try:
        if exported is not None:  # an export: the policy's weights alone (export_model)
            _load_exported_policy(model, params, exported, path, cfg)
        else:
            model.set_parameters(params, exact_match=True, device=model.device)
        for name, value in (variables or {}).items():
            target = model
            for part in name.split("."):
                target = getattr(target, part)
            target.data = value.data.to(target.device)
    except (ValueError, KeyError, RuntimeError, AttributeError) as e:
        raise ValueError(f"model file {path} does not fit the model of {cfg.algo} on "
                         f"{cfg.env_id} ({type(e).__name__}: {e})") from None
    model.num_timesteps = int(state["step"])
    for k, v in (state.get("counters") or {}).items():
        if k in MODEL_COUNTERS and isinstance(v, (int, float)):
            setattr(model, k, type(getattr(model, k, v))(v))
    return model


# ---------------------------------------------------------------------------- export
#: what an export keeps of an off-policy policy: the actor, the only network ``predict``
#: uses (critic and target networks are for training). PPO's policy is kept whole (its
#: actor and value net are small, and misc-f / lean PPO start from both).
EXPORT_POLICY_PREFIXES = {"ddpg": ("actor.",), "td3": ("actor.",), "sac": ("actor.",)}
#: the entries of an SB3 zip that an export keeps besides ``policy.pth``
EXPORT_ZIP_KEEP = ("pytorch_variables.pth", "_stable_baselines3_version")
_LEFT_OUT = {"data": "SB3's pickled model data (data: settings and last observations; misc "
                     "never reads it, the model is rebuilt from config.yaml)",
             "system_info.txt": "the training machine's system_info.txt"}


def export_model(ckpt: Path, state: Dict[str, Any], cfg, out_dir: Path) -> Dict[str, Any]:
    """Write the policy of SB3 checkpoint ``ckpt`` as ``out_dir/model.zip`` for evaluation:
    ``policy.pth`` (off-policy algorithms: the actor's weights only, see
    :data:`EXPORT_POLICY_PREFIXES`) and :data:`EXPORT_ZIP_KEEP`, no optimiser states and
    no pickled ``data``. Returns the export's record of the policy (``file``, ``holds``,
    ``prefixes``, ``whole``, ``left_out``), which :func:`load_model` reads back."""
    import io
    import zipfile

    import torch

    path = checkpoint_file(ckpt, state, "model")
    if path is None:
        raise ValueError(f"checkpoint {ckpt} names no model file")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"corrupt model file {path} (not a zip archive)")
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            if "policy.pth" not in names:
                raise ValueError(f"model file {path} holds no policy.pth")
            policy = torch.load(io.BytesIO(z.read("policy.pth")), map_location="cpu",
                                weights_only=True)
            keep = {n: z.read(n) for n in EXPORT_ZIP_KEEP if n in names}
    except pickle.UnpicklingError as e:
        raise ValueError(f"model file {path} holds objects other than weights; refused "
                         f"({' '.join(str(e).split())[:160]})") from None
    except (zipfile.BadZipFile, EOFError, KeyError, RuntimeError, OSError) as e:
        raise ValueError(f"corrupt model file {path} ({type(e).__name__}: {e})") from None
    prefixes = EXPORT_POLICY_PREFIXES.get(cfg.algo)
    dropped = []
    if prefixes:
        dropped = sorted({k.split(".")[0] for k in policy if not k.startswith(prefixes)})
        policy = type(policy)((k, v) for k, v in policy.items() if k.startswith(prefixes))
        if not policy:
            raise ValueError(f"model file {path}: no {'/'.join(prefixes)} weights in its policy")
    buf = io.BytesIO()
    torch.save(policy, buf)
    with zipfile.ZipFile(out_dir / MODEL_FILE, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("policy.pth", buf.getvalue())
        for n, data in keep.items():
            z.writestr(n, data)
    left = [f"the {', '.join(dropped)} networks of the policy"] if dropped else []
    left += [f"the optimiser state ({n})" for n in names if n.endswith("optimizer.pth")]
    left += [_LEFT_OUT.get(n, n) for n in names if n not in ("policy.pth", *keep)
             and not n.endswith("optimizer.pth")]
    holds = (f"the actor of the {cfg.algo.upper()} policy (policy.pth)" if prefixes else
             f"the whole {cfg.algo.upper()} policy, actor and value net (policy.pth)")
    return {"file": MODEL_FILE, "holds": holds, "whole": not dropped,
            "prefixes": list(prefixes) if prefixes else None, "left_out": left}


def _load_exported_policy(model, params: Dict[str, Any], exported: Dict[str, Any], path: Path,
                          cfg) -> None:
    """Load an export's ``policy.pth`` (:func:`export_model`) into ``model``'s policy: the
    weights it names must be exactly those of the policy (under ``prefixes`` when the
    export kept part of it); the rest keep their fresh values (not used by predict)."""
    pol = params.get("policy")
    others = sorted(set(params) - {"policy"})
    if pol is None or others:
        raise ValueError(f"model file {path} of an export holds {others or 'no policy'}; an "
                         "export's model holds policy.pth only")
    prefixes = exported.get("prefixes") or ()
    if not isinstance(prefixes, (list, tuple)) or not all(isinstance(p, str) for p in prefixes):
        raise ValueError(f"export of {path}: prefixes must be a list of names")
    prefixes = tuple(prefixes)
    want = [k for k in model.policy.state_dict() if not prefixes or k.startswith(prefixes)]
    missing, extra = sorted(set(want) - set(pol)), sorted(set(pol) - set(want))
    if missing or extra:
        raise ValueError(f"model file {path} does not fit the policy of {cfg.algo} on "
                         f"{cfg.env_id} (missing {missing[:3]}, unexpected {extra[:3]})")
    model.policy.load_state_dict(pol, strict=False)


__all__ = ["build_model", "model_intrinsics", "load_model", "model_counters", "MODEL_COUNTERS",
           "export_model", "EXPORT_POLICY_PREFIXES"]
