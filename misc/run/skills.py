"""Runs of skill-conditioned methods: the env wrapper a method asks for, and MISC+DIAYN's
start from a MISC policy that has no skill inputs.

* :func:`method_wrapper`: the wrapper of the run's reward method (its RewardSpec's
  ``wrap_env``; DIAYN: :class:`bullet_envs.skills.SkillWrapper`), which the env factory
  (:func:`misc.run.envs.make_env`, the lean engine's envs, ``misc eval`` / ``misc video``)
  puts on every env of the run.
* MISC+DIAYN (``misc train --reward misc+diayn --policy-from MISC_RUN``): the MISC run's
  actor and critic (and their targets) are copied with their first layers *widened*: the
  K columns that read the one-hot skill are new and zero, every other weight is the MISC
  run's, so the starting policy is the MISC policy whatever the skill
  (:func:`widen_columns`). The observation normaliser is the MISC run's with K entries
  added for the skill: the mean and variance of a uniform one-hot code (``1/K`` and
  ``1/K - 1/K^2``, our choice: the statistics the normaliser converges to; its own
  updates then continue) and the MISC run's count. Both engines: the lean engine
  (:func:`widen_lean_agent`) and SB3's DDPG/TD3/SAC/PPO policies on flat or Dict state
  observations (:func:`widen_sb3_policy`, :func:`widen_sb3_normalizer`; image
  observations are refused).
* DIAYN-init (``misc train --reward diayn-f --policy-from DIAYN_RUN``, the paper's
  comparison for MISC-f): the task reward, the actor, critic (and targets) and normaliser
  of a DIAYN run with its skill input fixed to one skill, by the reverse *narrowing*: the
  normalised one-hot of that skill (as the source policy saw it: through the source's
  normaliser, clipped) times the first layers' skill columns is folded into their biases
  and the columns are dropped, so the fine-tuned policy reads the env's plain observation
  and acts, at the start, exactly as the source policy with that skill
  (:func:`narrow_lean_agent`, :func:`narrow_sb3_policy`, :func:`narrow_sb3_normalizer`).
  Which skill: the source run's evaluations do not record a score per skill, so by default
  (``intrinsic: {skill: best}``, our choice) every skill of the source policy is run for
  ``select_episodes`` (10) deterministic episodes on the source's env and the one with the
  highest mean task reward is taken -- what DIAYN's authors did for policy initialisation
  ("the skill with highest reward" per task); ``intrinsic: {skill: K}`` fixes skill K
  instead. The choice and the per-skill scores are written to ``diayn_init.json`` in the
  run directory. On resume the run's own (already narrowed) checkpoint is loaded.
"""
from __future__ import annotations

import copy
from typing import Any, Callable, Dict, Optional

import numpy as np


def method_wrapper(cfg) -> Optional[Callable[[Any], Any]]:
    """``env -> env``: the wrapper the run's reward method puts on every env (its
    RewardSpec's ``wrap_env`` with the settings of ``cfg.intrinsic``), or None (the task reward,
    MISC and the methods without one)."""
    from misc.configuration.plan import method_env_wrapper

    return method_env_wrapper(cfg)


def skill_size(layout) -> int:
    """K, the size of ``layout``'s ``skill`` slice (0 when it has none)."""
    if layout is None or "skill" not in getattr(layout, "names", ()):
        return 0
    sl = layout.slice("skill")
    return sl.stop - sl.start


# ------------------------------------------------------------------ state dicts
def _fit_state(src: Dict[str, Any], dst: Dict[str, Any], what: str,
               resize: Callable[[str, Any, Any], Any]) -> Dict[str, Any]:
    """``dst``-shaped copy of ``src``: plain values and tensors of equal shapes are copied,
    the rest go through ``resize(key, src_tensor, dst_tensor)`` (which raises ValueError
    when the shapes do not fit). ValueError naming a key ``src`` lacks."""
    import torch

    missing = sorted(set(dst) - set(src))
    if missing:
        raise ValueError(f"the source {what} has no {', '.join(missing[:4])}")
    out: Dict[str, Any] = {}
    for key, d in dst.items():
        s = src[key]
        if not isinstance(d, torch.Tensor):
            out[key] = copy.deepcopy(s)
        elif tuple(s.shape) == tuple(d.shape):
            out[key] = s.detach().clone().to(d.dtype)
        else:
            out[key] = resize(key, s, d)
    return out


def widen_columns(src: Dict[str, Any], dst: Dict[str, Any], at: int, k: int,
                  what: str = "policy") -> Dict[str, Any]:
    """``dst``-shaped copy of the tensors of ``src``: equal shapes are copied; a 2-D weight
    whose ``dst`` shape has ``k`` more columns gets ``k`` zero columns inserted before
    column ``at`` (the skill inputs). ValueError naming a missing key or a shape that does
    not fit that way."""
    import torch

    def resize(key, s, d):
        if (s.dim() == 2 and d.dim() == 2 and s.shape[0] == d.shape[0]
                and s.shape[1] + k == d.shape[1] and 0 <= at <= s.shape[1]):
            w = torch.zeros(d.shape, dtype=d.dtype)
            w[:, :at] = s[:, :at]
            w[:, at + k:] = s[:, at:]
            return w
        raise ValueError(f"{what} parameter {key}: source shape {tuple(s.shape)} does not "
                         f"fit {tuple(d.shape)} with {k} skill inputs added (different "
                         "env or net_arch?)")

    return _fit_state(src, dst, what, resize)


def _lean_first_layers(ddpg: Dict[str, Any], delta: int, fit) -> Dict[str, Any]:
    """``ddpg`` (a lean DDPG state) with each net's state passed through ``fit(src, want,
    name)``, ``want`` the net's shapes with ``delta`` more state inputs in its first layer
    (``net.0.weight``: it reads [state, goal(, action)]), and the state size moved so."""
    import torch

    ddpg = dict(ddpg)
    for name in ("actor", "critic", "actor_target", "critic_target"):
        sd = ddpg[name]
        want = {}
        for key, t in sd.items():
            if not isinstance(t, torch.Tensor):
                want[key] = t
                continue
            shape = list(t.shape)
            if key == "net.0.weight":
                shape[1] += delta
            want[key] = torch.zeros(shape, dtype=t.dtype)
        ddpg[name] = fit(sd, want, f"lean {name}")
    sizes = [int(v) for v in ddpg["sizes"]]
    ddpg["sizes"] = [sizes[0] + delta, *sizes[1:]]
    return ddpg


def _replace_state_rms(venv, obs_key: Optional[str], make) -> None:
    """Set the running mean/std of a VecNormalize's flat state (``obs_key`` of a Dict) to
    ``make(rms, want_shape)``; no-op when its shape already fits."""
    rms_all = venv.obs_rms
    rms = rms_all[obs_key] if isinstance(rms_all, dict) else rms_all
    space = venv.observation_space
    want = tuple((space[obs_key] if isinstance(rms_all, dict) else space).shape)
    if tuple(rms.mean.shape) == want:
        return
    new = make(rms, want)
    if isinstance(rms_all, dict):
        rms_all[obs_key] = new
    else:
        venv.obs_rms = new


def _skill_stats(k: int):
    """Mean and variance of a uniform one-hot code of ``k`` skills."""
    return np.full(k, 1.0 / k), np.full(k, 1.0 / k - 1.0 / k ** 2)


# ------------------------------------------------------------------ lean engine
def widen_lean_agent(state: Dict[str, Any], obs_dim: int, k: int) -> Dict[str, Any]:
    """A lean agent state (``misc.lean.trainer.LeanAgent.state_dict``) of a policy without
    skill inputs, widened for ``k`` skill entries at the end of an ``obs_dim``-state
    (module docstring). A state that already has ``obs_dim`` inputs is returned as it is."""
    import torch

    dims = [int(v) for v in state["dims"]]
    if dims[0] == obs_dim:
        return state
    if dims[0] + k != obs_dim:
        raise ValueError(f"the source agent has {dims[0]} state inputs; this run has {obs_dim} "
                         f"({k} of them the skill)")
    out = dict(state)
    raw = obs_dim - k
    out["ddpg"] = _lean_first_layers(
        state["ddpg"], k, lambda sd, want, what: widen_columns(sd, want, raw, k, what=what))
    on = dict(state["o_norm"])
    n = int(on["count"])
    mean, var = _skill_stats(k)
    on["size"] = int(on["size"]) + k
    on["sum"] = torch.cat([torch.as_tensor(on["sum"], dtype=torch.float64),
                           torch.as_tensor(n * mean, dtype=torch.float64)])
    on["sumsq"] = torch.cat([torch.as_tensor(on["sumsq"], dtype=torch.float64),
                             torch.as_tensor(n * (var + mean ** 2), dtype=torch.float64)])
    out["o_norm"] = on
    out["dims"] = [dims[0] + k, *dims[1:]]
    return out


# ------------------------------------------------------------------ SB3
def _feature_offset(space, obs_key: Optional[str], k: int) -> int:
    """Where the skill columns start in the flat features SB3's extractor makes of an
    observation of ``space`` (the run's, skill included)."""
    from gymnasium import spaces

    if not isinstance(space, spaces.Dict):
        return int(np.prod(space.shape)) - k
    offset = 0
    for key, sub in space.spaces.items():
        if len(sub.shape) >= 3:
            raise ValueError("misc+diayn on SB3: image observations are not supported (the "
                             "CNN features' layout is not known here); use a state env")
        if key == obs_key:
            return offset + int(np.prod(sub.shape)) - k
        offset += int(np.prod(sub.shape))
    raise ValueError(f"obs_key {obs_key!r} is not a key of the observation space")


def widen_sb3_policy(src_state: Dict[str, Any], model, obs_key: Optional[str], k: int
                     ) -> Dict[str, Any]:
    """The state dict of an SB3 policy without skill inputs, fitted to ``model.policy``
    (whose observations end their flat state with ``k`` skill entries): first layers get
    zero columns for the skill (module docstring)."""
    at = _feature_offset(model.observation_space, obs_key, k)
    return widen_columns(src_state, model.policy.state_dict(), at, k, what="SB3 policy")


def widen_sb3_normalizer(venv, obs_key: Optional[str], k: int) -> None:
    """Append the statistics of a uniform one-hot code of ``k`` skills to the running
    mean/std of a VecNormalize whose ``obs_rms`` came from a run without skills (no-op
    when its sizes already fit)."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    def make(rms, want):
        if rms.mean.shape[-1] + k != want[-1]:
            raise ValueError(f"the source normaliser has {rms.mean.shape[-1]} state entries; "
                             f"this run has {want[-1]} ({k} of them the skill)")
        mean, var = _skill_stats(k)
        new = RunningMeanStd(shape=want)
        new.mean = np.concatenate([rms.mean, mean])
        new.var = np.concatenate([rms.var, var])
        new.count = rms.count
        return new

    _replace_state_rms(venv, obs_key, make)


# ------------------------------------------------------------------ DIAYN-init (narrowing)
#: DIAYN-init's settings (``intrinsic:`` of a ``diayn-f`` run) and their check live in
#: misc.core.presets (the config resolves them); re-exported here
from misc.core.presets import DIAYN_INIT_DEFAULTS, diayn_init_settings  # noqa: E402,F401
#: the file of a diayn-f run that records which skill it fixed and why
DIAYN_INIT_FILE = "diayn_init.json"
#: episode seeds of the skill selection: SKILL_SELECT_SEED_BASE + 1000 * seed + i, apart
#: from the evaluation's (1_000_000 + 1000 * seed + i), so the skill is not chosen on the
#: episodes the run is then scored on
SKILL_SELECT_SEED_BASE = 2_000_000


def narrow_columns(src: Dict[str, Any], dst: Dict[str, Any], at: int, z, what: str = "policy"
                   ) -> Dict[str, Any]:
    """``dst``-shaped copy of the tensors of ``src`` (a policy whose inputs include
    ``k = len(z)`` skill entries from column ``at``), those inputs fixed to the values
    ``z``: a 2-D weight with ``k`` more columns than its ``dst`` shape loses them, and
    ``W[:, at:at+k] @ z`` is added to its bias (``...bias`` beside ``...weight``), so the
    layer's output on the other inputs is the source's on them plus ``z``. Equal shapes
    are copied. ValueError naming a missing key, a weight without a bias, or a shape that
    does not fit."""
    import torch

    z = torch.as_tensor(np.asarray(z, dtype=np.float64))
    k = int(z.numel())
    folded: Dict[str, Any] = {}

    def resize(key, s, d):
        if (s.dim() == 2 and d.dim() == 2 and s.shape[0] == d.shape[0]
                and s.shape[1] == d.shape[1] + k and 0 <= at <= d.shape[1]):
            if not key.endswith("weight") or key[:-len("weight")] + "bias" not in src:
                raise ValueError(f"{what} parameter {key} reads the skill but has no bias "
                                 "to fold the fixed skill into")
            w = s.detach().to(torch.float64)
            folded[key[:-len("weight")] + "bias"] = w[:, at:at + k] @ z
            return torch.cat([w[:, :at], w[:, at + k:]], dim=1).to(d.dtype)
        raise ValueError(f"{what} parameter {key}: source shape {tuple(s.shape)} does not "
                         f"fit {tuple(d.shape)} with {k} skill inputs removed (different "
                         "env or net_arch?)")

    out = _fit_state(src, dst, what, resize)
    for key, shift in folded.items():
        out[key] = (src[key].detach().to(torch.float64) + shift).to(dst[key].dtype)
    return out


def one_hot(skill: int, k: int) -> np.ndarray:
    if not 0 <= int(skill) < int(k):
        raise ValueError(f"skill {skill} is not one of the source run's {k} skills (0 .. {k - 1})")
    out = np.zeros(int(k), np.float64)
    out[int(skill)] = 1.0
    return out


def narrow_lean_agent(state: Dict[str, Any], obs_dim: int, skill: int) -> Dict[str, Any]:
    """A lean agent state of a skill-conditioned policy (its state ends in ``k`` skill
    entries) turned into one for an ``obs_dim``-state env without them, the skill fixed to
    ``skill``: the normalised one-hot (the source normaliser's mean, std and clip, as the
    source policy saw it) is folded into the first layers' biases and the normaliser loses
    the skill entries (module docstring of this section: DIAYN-init)."""
    import torch

    dims = [int(v) for v in state["dims"]]
    k = dims[0] - obs_dim
    if k <= 0:
        raise ValueError(f"the source agent has {dims[0]} state inputs and this run {obs_dim}: "
                         "it has no skill inputs to fix (is it a DIAYN run?)")
    on = dict(state["o_norm"])
    n = int(on["count"])
    ssum = torch.as_tensor(on["sum"], dtype=torch.float64).numpy()
    ssq = torch.as_tensor(on["sumsq"], dtype=torch.float64).numpy()
    eps, clip = float(on["eps"]), float(on["clip"])
    if n > 0:
        mean = ssum / n
        std = np.sqrt(np.maximum(eps ** 2, ssq / n - np.square(mean)))
    else:
        mean, std = np.zeros(dims[0]), np.ones(dims[0])
    # as misc.lean.normalizer.Normalizer.normalize computes it (float32)
    z = np.clip((one_hot(skill, k).astype(np.float32) - mean[obs_dim:].astype(np.float32))
                * (1.0 / std[obs_dim:]).astype(np.float32), -clip, clip)
    out = dict(state)
    out["ddpg"] = _lean_first_layers(
        state["ddpg"], -k, lambda sd, want, what: narrow_columns(sd, want, obs_dim, z, what=what))
    on["size"] = int(on["size"]) - k
    on["sum"] = torch.as_tensor(ssum[:obs_dim].copy())
    on["sumsq"] = torch.as_tensor(ssq[:obs_dim].copy())
    out["o_norm"] = on
    out["dims"] = [obs_dim, *dims[1:]]
    return out


def sb3_skill_values(normalizer, obs_key: Optional[str], skill: int, k: int) -> np.ndarray:
    """The skill entries of an observation as an SB3 policy saw them: the one-hot of
    ``skill`` through VecNormalize (its mean, variance, epsilon and clip), or raw without
    a normaliser (or with ``norm_obs`` off)."""
    z = one_hot(skill, k)
    if normalizer is None or not getattr(normalizer, "norm_obs", True):
        return z
    rms = normalizer.obs_rms
    if isinstance(rms, dict):
        keys = getattr(normalizer, "norm_obs_keys", None) or list(rms)
        if obs_key not in keys:
            return z
        rms = rms[obs_key]
    mean, var = np.asarray(rms.mean)[-k:], np.asarray(rms.var)[-k:]
    return np.clip((z - mean) / np.sqrt(var + normalizer.epsilon), -normalizer.clip_obs,
                   normalizer.clip_obs)


def narrow_sb3_policy(src_state: Dict[str, Any], src_space, model, obs_key: Optional[str],
                      z) -> Dict[str, Any]:
    """The state dict of a skill-conditioned SB3 policy (observations of ``src_space``,
    their flat state ending in ``len(z)`` skill entries) fitted to ``model.policy`` (no
    skill), the skill inputs fixed to the values ``z`` and folded into the biases."""
    at = _feature_offset(src_space, obs_key, len(z))
    return narrow_columns(src_state, model.policy.state_dict(), at, z, what="SB3 policy")


def narrow_sb3_normalizer(venv, obs_key: Optional[str], k: int) -> None:
    """Drop the ``k`` skill entries from the running mean/std of a VecNormalize whose
    ``obs_rms`` came from a run with skills (no-op when its sizes already fit)."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    def make(rms, want):
        if rms.mean.shape[-1] - k != want[-1]:
            raise ValueError(f"the source normaliser has {rms.mean.shape[-1]} state entries; "
                             f"this run has {want[-1]} (the source {k} more: its skill)")
        new = RunningMeanStd(shape=want)
        new.mean = np.asarray(rms.mean)[:-k].copy()
        new.var = np.asarray(rms.var)[:-k].copy()
        new.count = rms.count
        return new

    _replace_state_rms(venv, obs_key, make)


def source_skills(src_cfg) -> int:
    """K, the number of skills the source run's env appends (0: none)."""
    import gymnasium as gym

    import bullet_envs  # noqa: F401  (registers the ids)
    from bullet_envs.skills import obs_layout_of

    wrap = method_wrapper(src_cfg)
    if wrap is None:
        return 0
    env = wrap(gym.make(src_cfg.env_id))
    try:
        return skill_size(obs_layout_of(env))
    finally:
        env.close()


def choose_skill(src_cfg, src_dir, policy: Callable[[Any], Any], make_env: Callable[[], Any],
                 settings: Dict[str, Any], seed: int, run_dir=None) -> int:
    """DIAYN-init's skill: ``settings["skill"]`` when it is an index, else (``best``) the
    skill whose ``select_episodes`` deterministic episodes of the source run's policy
    (``policy``: one raw observation -> action, in ``make_env()``, the source run's env
    with its SkillWrapper, skill fixed; episode seeds ``seed + i``, the same for every skill)
    score the highest mean task reward, the lowest index among ties. With ``run_dir`` the
    choice and the per-skill scores are written to :data:`DIAYN_INIT_FILE` there. Raises
    ValueError for an index that is not one of the source's skills."""
    import json
    from pathlib import Path

    from bullet_envs.skills import SkillWrapper
    from misc.run.evaluate import evaluate

    k = source_skills(src_cfg)
    if k == 0:
        raise ValueError(f"reward 'diayn-f': the policy_from run {src_dir} has no "
                         "skill inputs (train it with --reward diayn)")
    record: Dict[str, Any] = {"source": str(src_dir), "n_skills": k}
    if settings["skill"] != "best":
        skill = int(settings["skill"])
        one_hot(skill, k)  # range check
        record.update(skill=skill, chosen_by="the skill setting")
    else:
        scores = []
        env = make_env()
        try:
            wrapper = env
            while not isinstance(wrapper, SkillWrapper):
                wrapper = getattr(wrapper, "env", None)
                if wrapper is None:
                    raise ValueError(f"the env of {src_dir} has no SkillWrapper")
            for z in range(k):
                wrapper.fixed_skill = z
                res = evaluate(policy, env, settings["select_episodes"], seed=seed)
                scores.append(float(res["mean_task_reward"]))
        finally:
            env.close()
        skill = int(np.argmax(scores))
        record.update(skill=skill, chosen_by="highest mean task reward", scores=scores,
                      episodes=settings["select_episodes"], episode_seed=seed)
    if run_dir is not None:
        path = Path(run_dir) / DIAYN_INIT_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record, indent=1))
    return skill


__all__ = ["method_wrapper", "skill_size", "widen_columns", "widen_lean_agent",
           "widen_sb3_policy", "widen_sb3_normalizer", "DIAYN_INIT_DEFAULTS",
           "diayn_init_settings", "narrow_columns", "narrow_lean_agent", "narrow_sb3_policy",
           "narrow_sb3_normalizer", "sb3_skill_values", "choose_skill", "source_skills"]
