"""One entry point from a resolved :class:`~misc.configuration.config.TrainConfig` to an SB3 model."""
from __future__ import annotations

import copy
from typing import Optional

from stable_baselines3.common.base_class import BaseAlgorithm

from misc.configuration.plan import estimator_plan, resolve_device
from misc.rewards.base import IntrinsicReward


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


__all__ = ["build_model", "model_intrinsics"]
