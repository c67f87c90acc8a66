"""SB3 replay buffers with prioritised experience replay (reward ``per``; Schaul et al.
2016, proportional variant, :mod:`misc.estimators.per`).

:class:`PERReplayBuffer` (Box observations) and :class:`PERDictReplayBuffer` (Dict
observations, e.g. Fetch without HER) are the :mod:`misc.sb3.buffers` buffers (task reward,
optional intrinsic term added at sampling time, episode bookkeeping) whose ``sample``
draws transitions by priority instead of uniformly:

* every slot ``(i, e)`` (buffer index i, env column e) is leaf ``i * n_envs + e`` of a
  sum-tree; ``add`` gives the written slots the current maximum priority;
* ``sample`` draws ``batch_size`` slots stratified by ``p^alpha`` and keeps their indices
  and importance weights (B, 1) in :attr:`last_per_sample`; ``beta`` is
  :func:`misc.estimators.per.beta_at` of :attr:`per_step` (the model sets it to its ``num_timesteps``
  before its gradient steps) over ``total_steps``;
* :meth:`update_priorities` gives the last sampled slots ``|td| + eps``. The off-policy
  models of :mod:`misc.sb3.offpolicy` weight their critic losses and call it after each
  gradient step.

The raw priorities are the array ``per_priority`` (buffer_size, n_envs) and the running
maximum ``per_max_priority`` (1,): plain attributes, so :mod:`misc.sb3.buffer_io` saves and
loads them with the rest of the buffer (``.npz``, no pickle); :meth:`after_load` rebuilds the
tree from them. HER is not supported (its relabelled goals are not the stored transitions
the priorities were measured on); :func:`misc.sb3.offpolicy.make_offpolicy_model` refuses it.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecNormalize

from misc.estimators.per import DEFAULT_ALPHA, DEFAULT_BETA0, DEFAULT_EPS, PERSettings, Priorities, beta_at
from misc.rewards.base import IntrinsicReward
from misc.sb3.buffers import IntrinsicDictReplayBuffer, IntrinsicReplayBuffer

__all__ = ["PERReplayBuffer", "PERDictReplayBuffer", "PERSample"]


class PERSample(NamedTuple):
    """The slots of the last prioritised batch and their importance weights (B, 1)."""

    batch_inds: np.ndarray
    env_inds: np.ndarray
    weights: th.Tensor


class _PERMixin:
    """Priorities, prioritised sampling and their updates (module docstring)."""

    def _init_per(self, alpha: float, beta0: float, eps: float, total_steps: Optional[int]) -> None:
        self.per_settings = PERSettings(alpha=alpha, beta0=beta0, eps=eps).check()
        if isinstance(total_steps, bool) or not isinstance(total_steps, (int, np.integer)) or total_steps < 1:
            raise ValueError(f"{type(self).__name__} needs total_steps= the run's budget in env "
                             f"steps (beta is annealed over it), got {total_steps!r}")
        self.per_total_steps = int(total_steps)
        self._per = Priorities(self.buffer_size * self.n_envs, alpha, eps)
        # views of the priorities, saved and loaded in place by misc.sb3.buffer_io
        self.per_priority = self._per.priority.reshape(self.buffer_size, self.n_envs)
        self.per_max_priority = self._per.max_priority
        assert np.shares_memory(self.per_priority, self._per.priority)
        self.per_step = 0
        self.last_per_sample: Optional[PERSample] = None

    @property
    def per_beta(self) -> float:
        return beta_at(self.per_settings.beta0, self.per_step, self.per_total_steps)

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        pos = self.pos
        super().add(obs, next_obs, action, reward, done, infos)
        self._per.add(pos * self.n_envs + np.arange(self.n_envs))

    def _n_filled(self) -> int:
        return (self.buffer_size if self.full else self.pos) * self.n_envs

    def _samples(self, batch_inds, env_inds, env):
        raise NotImplementedError

    def sample(self, batch_size: int, env: Optional[VecNormalize] = None):
        leaf, w = self._per.sample(batch_size, np.random, self.per_beta, n_filled=self._n_filled())
        batch_inds, env_inds = leaf // self.n_envs, leaf % self.n_envs
        out = self._samples(batch_inds, env_inds, env)
        self._publish_stats()
        self.last_per_sample = PERSample(batch_inds, env_inds,
                                         self.to_torch(w.astype(np.float32).reshape(-1, 1)))
        return out

    def update_priorities(self, td_errors, sample: Optional[PERSample] = None) -> None:
        """Priorities ``|td_errors| + eps`` of ``sample`` (default: the last one, which is
        then used up)."""
        if sample is None:
            sample, self.last_per_sample = self.last_per_sample, None
        if sample is None:
            raise RuntimeError("update_priorities: no prioritised batch was sampled")
        td = td_errors.detach().cpu().numpy() if isinstance(td_errors, th.Tensor) else td_errors
        self._per.update(sample.batch_inds * self.n_envs + sample.env_inds,
                         np.asarray(td, np.float64).reshape(-1))

    def priorities(self, batch_inds, env_inds) -> np.ndarray:
        """Raw priorities of slots ``(batch_inds, env_inds)``."""
        return self.per_priority[batch_inds, env_inds]

    def after_load(self) -> None:
        """Rebuild the tree from ``per_priority`` / ``per_max_priority`` just loaded in place
        (misc.sb3.buffer_io); ValueError when a stored transition has no priority."""
        filled = self.buffer_size if self.full else self.pos
        if not (self.per_priority[:filled] > 0).all():
            raise ValueError("the loaded replay buffer has transitions without a PER priority")
        self._per.rebuild()
        self.last_per_sample = None


class PERReplayBuffer(_PERMixin, IntrinsicReplayBuffer):
    """Prioritised :class:`~misc.sb3.buffers.IntrinsicReplayBuffer` (Box observations).
    Extra kwargs: ``alpha``, ``beta0``, ``eps`` (:class:`misc.estimators.per.PERSettings`) and
    ``total_steps`` (required), besides the intrinsic-reward ones."""

    def __init__(self, buffer_size, observation_space, action_space, device="auto", n_envs=1,
                 optimize_memory_usage=False, handle_timeout_termination=True, *,
                 alpha: float = DEFAULT_ALPHA, beta0: float = DEFAULT_BETA0, eps: float = DEFAULT_EPS,
                 total_steps: Optional[int] = None, intrinsic: Optional[IntrinsicReward] = None,
                 w_task: float = 1.0, w_intrinsic: float = 1.0, obs_key: Optional[str] = None):
        super().__init__(buffer_size, observation_space, action_space, device=device, n_envs=n_envs,
                         optimize_memory_usage=optimize_memory_usage,
                         handle_timeout_termination=handle_timeout_termination,
                         intrinsic=intrinsic, w_task=w_task, w_intrinsic=w_intrinsic, obs_key=obs_key)
        self._init_per(alpha, beta0, eps, total_steps)

    def _samples(self, batch_inds, env_inds, env):
        return self._flat_samples(batch_inds, env_inds, env)


class PERDictReplayBuffer(_PERMixin, IntrinsicDictReplayBuffer):
    """Prioritised :class:`~misc.sb3.buffers.IntrinsicDictReplayBuffer` (Dict observations);
    kwargs as :class:`PERReplayBuffer`."""

    def __init__(self, buffer_size, observation_space, action_space, device="auto", n_envs=1,
                 optimize_memory_usage=False, handle_timeout_termination=True, *,
                 alpha: float = DEFAULT_ALPHA, beta0: float = DEFAULT_BETA0, eps: float = DEFAULT_EPS,
                 total_steps: Optional[int] = None, intrinsic: Optional[IntrinsicReward] = None,
                 w_task: float = 1.0, w_intrinsic: float = 1.0, obs_key: Optional[str] = "observation"):
        super().__init__(buffer_size, observation_space, action_space, device=device, n_envs=n_envs,
                         optimize_memory_usage=optimize_memory_usage,
                         handle_timeout_termination=handle_timeout_termination,
                         intrinsic=intrinsic, w_task=w_task, w_intrinsic=w_intrinsic, obs_key=obs_key)
        self._init_per(alpha, beta0, eps, total_steps)

    def _samples(self, batch_inds, env_inds, env):
        return self._dict_samples(batch_inds, env_inds, env)
