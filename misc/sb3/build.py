"""One entry point from a resolved :class:`~misc.config.TrainConfig` to an SB3 model."""
from __future__ import annotations

import copy
import warnings
from typing import Optional

from stable_baselines3.common.base_class import BaseAlgorithm

from misc.rewards.base import IntrinsicReward


def _device(cfg) -> str:
    if cfg.device != "auto":
        return cfg.device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def model_intrinsics(cfg, intrinsic):
    """``(reward_intrinsic, priority_estimator)`` handed to the model for ``cfg.reward``:
    misc-p uses the estimator for episode priorities only; with ``w_mi == 0`` (misc-f)
    the estimator is not part of the reward (the trainer still logs its MI)."""
    from misc.modes import get_mode

    if get_mode(cfg.reward).priority_only:
        return None, intrinsic
    if cfg.w_mi == 0.0:
        return None, None
    return intrinsic, None


def build_model(cfg, venv, intrinsic: Optional[IntrinsicReward],
                tensorboard_log: Optional[str] = None) -> BaseAlgorithm:
    """The model of ``cfg`` (resolved) on ``venv`` (the training VecEnv, VecNormalize on
    top if any). ``intrinsic`` is the MI reward of the run (trained for ``misc``, frozen
    for ``misc-r/-p/-t``): for ``misc-p`` it becomes the episode-priority estimator and the
    reward is the task reward only; for the rest it is added with weight ``cfg.w_mi``.

    Off-policy algos go through ``misc.sb3.offpolicy.make_offpolicy_model``, PPO through
    ``misc.sb3.onpolicy.make_ppo_model``; ``cfg.algo_kwargs`` are passed on.
    """
    kw = copy.deepcopy(dict(cfg.algo_kwargs))
    kw.setdefault("device", _device(cfg))
    if isinstance(kw.get("train_freq"), list):  # a tuple, after a YAML round trip
        kw["train_freq"] = tuple(kw["train_freq"])
    reward_intrinsic, priority = model_intrinsics(cfg, intrinsic)
    if cfg.algo == "ppo":
        from misc.sb3.onpolicy import make_ppo_model

        return make_ppo_model(venv, intrinsic=reward_intrinsic, w_task=cfg.w_task,
                              w_mi=cfg.w_mi, seed=cfg.seed, tensorboard_log=tensorboard_log,
                              **kw)
    try:
        from misc.sb3.offpolicy import make_offpolicy_model
    except ImportError as e:
        return _sb3_fallback(cfg, venv, reward_intrinsic, priority, tensorboard_log, kw, e)
    return make_offpolicy_model(cfg.algo, venv, intrinsic=reward_intrinsic, w_task=cfg.w_task,
                                w_mi=cfg.w_mi, her=cfg.her, priority_reward=priority,
                                seed=cfg.seed, tensorboard_log=tensorboard_log, **kw)


def _sb3_fallback(cfg, venv, intrinsic, priority, tensorboard_log, kw, err):
    """Plain SB3 DDPG/TD3/SAC while misc.sb3.offpolicy is missing (task reward only)."""
    if intrinsic is not None or priority is not None or cfg.w_task != 1.0:
        raise ImportError(f"{cfg.algo} with reward {cfg.reward!r} needs "
                          f"misc.sb3.offpolicy ({err})") from err
    warnings.warn("misc.sb3.offpolicy not available: using plain SB3 " + cfg.algo)
    from gymnasium import spaces
    from stable_baselines3 import DDPG, SAC, TD3, HerReplayBuffer

    from misc.sb3.onpolicy import resolve_policy_kwargs

    cls = {"ddpg": DDPG, "td3": TD3, "sac": SAC}[cfg.algo]
    for k in ("action_l2", "random_eps", "noise_std", "mi_updates_per_step",
              "mi_batch_episodes"):
        kw.pop(k, None)
    kw["policy_kwargs"] = resolve_policy_kwargs(kw.get("policy_kwargs"))
    dict_obs = isinstance(venv.observation_space, spaces.Dict)
    policy = kw.pop("policy", None) or ("MultiInputPolicy" if dict_obs else "MlpPolicy")
    if cfg.her:
        kw["replay_buffer_class"] = HerReplayBuffer
        kw.setdefault("replay_buffer_kwargs", {"n_sampled_goal": 4,
                                               "goal_selection_strategy": "future"})
    return cls(policy, venv, seed=cfg.seed, tensorboard_log=tensorboard_log, **kw)


__all__ = ["build_model", "model_intrinsics"]
