"""Runs of skill-conditioned methods: the env wrapper a method asks for, and MISC+DIAYN's
start from a MISC policy that has no skill inputs.

* :func:`method_wrapper`: the wrapper of the run's reward method (its RewardSpec's
  ``wrap_env``; DIAYN: :class:`bullet_envs.skills.SkillWrapper`), which the env factory
  (:func:`misc.envs.make_env`, the lean engine's envs, ``misc eval`` / ``misc video``)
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
"""
from __future__ import annotations

import copy
from typing import Any, Callable, Dict, Optional

import numpy as np


def method_wrapper(cfg) -> Optional[Callable[[Any], Any]]:
    """``env -> env``: the wrapper the run's reward method puts on every env (its
    RewardSpec's ``wrap_env`` with the settings of ``cfg.intrinsic``), or None (the task reward,
    MISC and the methods without one)."""
    from misc.modes import get_mode

    method = get_mode(cfg.reward).method
    if method in (None, "misc"):
        return None
    from misc.rewards.registry import spec

    s = spec(method)
    if s.wrap_env is None:
        return None
    settings = s.make_settings(cfg.intrinsic)
    return lambda env: s.wrap_env(env, settings)


def skill_size(layout) -> int:
    """K, the size of ``layout``'s ``skill`` slice (0 when it has none)."""
    if layout is None or "skill" not in getattr(layout, "names", ()):
        return 0
    sl = layout.slice("skill")
    return sl.stop - sl.start


# ------------------------------------------------------------------ state dicts
def widen_columns(src: Dict[str, Any], dst: Dict[str, Any], at: int, k: int,
                  what: str = "policy") -> Dict[str, Any]:
    """``dst``-shaped copy of the tensors of ``src``: equal shapes are copied; a 2-D weight
    whose ``dst`` shape has ``k`` more columns gets ``k`` zero columns inserted before
    column ``at`` (the skill inputs). ValueError naming a missing key or a shape that does
    not fit that way."""
    import torch

    out = {}
    missing = sorted(set(dst) - set(src))
    if missing:
        raise ValueError(f"the source {what} has no {', '.join(missing[:4])}")
    for key, d in dst.items():
        s = src[key]
        if not isinstance(d, torch.Tensor):
            out[key] = copy.deepcopy(s)
            continue
        if tuple(s.shape) == tuple(d.shape):
            out[key] = s.detach().clone().to(d.dtype)
        elif (s.dim() == 2 and d.dim() == 2 and s.shape[0] == d.shape[0]
              and s.shape[1] + k == d.shape[1] and 0 <= at <= s.shape[1]):
            w = torch.zeros(d.shape, dtype=d.dtype)
            w[:, :at] = s[:, :at]
            w[:, at + k:] = s[:, at:]
            out[key] = w
        else:
            raise ValueError(f"{what} parameter {key}: source shape {tuple(s.shape)} does not "
                             f"fit {tuple(d.shape)} with {k} skill inputs added (different "
                             "env or net_arch?)")
    return out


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
    ddpg = dict(state["ddpg"])
    raw = obs_dim - k
    for name in ("actor", "critic", "actor_target", "critic_target"):
        sd = ddpg[name]
        want = {}
        for key, t in sd.items():
            shape = list(t.shape)
            if key == "net.0.weight":  # the first layer reads [state, goal(, action)]
                shape[1] += k
            want[key] = torch.zeros(shape, dtype=t.dtype)
        ddpg[name] = widen_columns(sd, want, raw, k, what=f"lean {name}")
    sizes = [int(v) for v in ddpg["sizes"]]
    ddpg["sizes"] = [sizes[0] + k, *sizes[1:]]
    out["ddpg"] = ddpg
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

    rms_all = venv.obs_rms
    rms = rms_all[obs_key] if isinstance(rms_all, dict) else rms_all
    space = venv.observation_space
    want = (space[obs_key] if isinstance(rms_all, dict) else space).shape
    if tuple(rms.mean.shape) == tuple(want):
        return
    if rms.mean.shape[-1] + k != want[-1]:
        raise ValueError(f"the source normaliser has {rms.mean.shape[-1]} state entries; this "
                         f"run has {want[-1]} ({k} of them the skill)")
    mean, var = _skill_stats(k)
    new = RunningMeanStd(shape=tuple(want))
    new.mean = np.concatenate([rms.mean, mean])
    new.var = np.concatenate([rms.var, var])
    new.count = rms.count
    if isinstance(rms_all, dict):
        rms_all[obs_key] = new
    else:
        venv.obs_rms = new


__all__ = ["method_wrapper", "skill_size", "widen_columns", "widen_lean_agent",
           "widen_sb3_policy", "widen_sb3_normalizer"]
