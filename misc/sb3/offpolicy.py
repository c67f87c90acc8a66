"""Off-policy MISC: DDPG / TD3 / SAC whose replay buffer adds the intrinsic reward at
sampling time and whose ``train()`` also trains the estimator on whole episodes.

Classes (subclasses of SB3's algorithms, extended at their documented seams):

* :class:`MISCTD3` -- TD3 plus
  ``action_l2``: actor loss += action_l2 * mean(a^2), a = actor output in [-1, 1] units
  (the paper's DDPG uses 1.0; SB3 has no such term), and
  ``random_eps``: during collection, with this probability per env step an action is drawn
  uniformly from [-1, 1] instead of (deterministic action + Gaussian noise), as in the
  original baselines code (``_sample_action`` seam).
* :class:`MISCDDPG` -- MISCTD3 with one critic, ``policy_delay=1`` and no target policy
  smoothing, as SB3's own DDPG is built from TD3.
* :class:`MISCSAC` -- SAC with estimator training. No L2 penalty or random-action mix: SAC's
  squashed-Gaussian policy explores through its entropy bonus, and an L2 penalty on the
  mean action would fight the entropy term; the paper's SAC runs add neither.

Target networks (all three classes): the original (baselines HER) schedule is one cycle =
a batch of episodes, then ``n_batches`` (40) gradient steps, then ONE polyak update of the
targets. So ``train(gradient_steps)`` here updates the target networks once, *after* all
its gradient steps (SB3 updates them after every step): with ``gradient_steps=40`` and
``tau=0.05`` the targets move by 5% towards the online networks per cycle, not by
``1 - 0.95**40 = 87%``. For TD3 (``policy_delay > 1``) the update is skipped in a call
that made no actor step. :class:`MISCSAC` therefore replaces SB3's ``SAC.train`` (same
losses and logging) and refuses ``target_update_interval != 1``.

Bellman target clip: ``target_clip=(lo, hi)`` clamps the critic target ``y`` (TD3/DDPG:
:meth:`MISCTD3.compute_critic_target`; SAC: :meth:`MISCSAC.compute_critic_target`, entropy
term included) to ``[lo, hi]`` as the original does (``[-1 / (1 - gamma), 0]`` for the
task reward). :func:`make_offpolicy_model` also takes ``target_clip="auto"``: the bounds of
:func:`misc.estimators.returns.target_clip` for its ``gamma``, ``w_task``, ``w_intrinsic`` and the number of
goal states of ``intrinsic`` (the paper presets use "auto"; it assumes task rewards in
[-1, 0], as Fetch's, and intrinsic terms in [0, 1]).

Terminal observations: with a VecNormalize, SB3 stores as the last next-state of an
episode ``unnormalize_obs(infos[i]["terminal_observation"])``, i.e. the un-normalised copy
of the normalised *and clipped* terminal observation (off by centimetres on Fetch where
a feature was clipped, and never bit-exact). ``_store_transition`` here takes
``infos[i]["raw_terminal_observation"]`` instead, which
:class:`misc.sb3.onpolicy.RawTerminalObservation` (put *under* the VecNormalize, as
``misc.run.envs.make_vec_env`` does) copies there before VecNormalize normalises it; without
that wrapper it falls back to SB3's reconstruction and warns once.

Every class takes ``intrinsic`` (an IntrinsicReward or None), ``mi_updates_per_step``
(estimator steps per gradient step, may be fractional; default 1) and
``mi_batch_episodes`` (episodes per estimator batch; default 256, the original). Before the
RL gradient steps of each ``train(gradient_steps)`` call the estimator (unless None or
frozen) does ``round(gradient_steps * mi_updates_per_step)`` update steps on
``replay_buffer.sample_episodes(mi_batch_episodes)`` and the SB3 logger gets
``misc/mi_estimate``, ``misc/mi_loss`` (what ``update`` returns) and
``misc/mi_reward_mean`` / ``_std`` / ``_max`` (intrinsic reward of the last sampled batch).

Prioritised replay (reward ``per``, :mod:`misc.sb3.per_buffers`): with a PER buffer the
critic loss weights each squared TD error by the sampled transition's importance weight,
and after each critic step the sampled transitions get ``mean_k |y - Q_k|`` (over the
critics) as their new priority (:meth:`_MISCMixin._critic_loss`); without one the losses
are SB3's.

Saving and loading: the estimator is *not* pickled into the SB3 zip (save it with its own
``save``); load with ``MISCDDPG.load(path, env, intrinsic=estimator)`` (and
``priority_reward=`` for MISC-p), or call :meth:`set_intrinsic` afterwards. A model built
with an intrinsic reward refuses to ``train`` without one instead of silently falling back
to the task reward.
"""
from __future__ import annotations

import inspect
import math
import warnings
from copy import deepcopy
from typing import Any, Dict, Optional, Tuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer
from torch.nn import functional as F

from misc.rewards.base import IntrinsicReward
from misc.sb3.buffers import (
    EpisodePriorityFlatReplayBuffer,
    EpisodePriorityReplayBuffer,
    IntrinsicDictReplayBuffer,
    IntrinsicHerReplayBuffer,
    IntrinsicReplayBuffer,
    NoCompleteEpisodeError,
)
from misc.sb3.per_buffers import PERDictReplayBuffer, PERReplayBuffer

__all__ = ["MISCTD3", "MISCDDPG", "MISCSAC", "make_offpolicy_model", "auto_target_clip", "PAPER_DDPG",
           "PAPER_SAC", "ALGOS"]

from misc.core.presets import PAPER_DDPG, PAPER_SAC  # noqa: E402,F401  (the paper's settings)


class _MISCMixin:
    """Estimator training, intrinsic-reward plumbing and logging shared by the algorithms."""

    intrinsic: Optional[IntrinsicReward]
    priority_reward: Optional[Any]

    def _init_misc(self, intrinsic, priority_reward, replay_buffer_kwargs, mi_updates_per_step,
                   mi_batch_episodes) -> Dict[str, Any]:
        rb_kwargs = dict(replay_buffer_kwargs or {})
        for name, given in (("intrinsic", intrinsic), ("priority_reward", priority_reward)):
            in_kwargs = rb_kwargs.pop(name, None)
            if in_kwargs is not None and given is not None and in_kwargs is not given:
                raise ValueError(f"{name} given both as an argument and in replay_buffer_kwargs")
            setattr(self, name, given if given is not None else in_kwargs)
        if mi_updates_per_step < 0:
            raise ValueError(f"mi_updates_per_step must be >= 0, got {mi_updates_per_step}")
        if int(mi_batch_episodes) <= 0:
            raise ValueError(f"mi_batch_episodes must be positive, got {mi_batch_episodes}")
        self.mi_updates_per_step = float(mi_updates_per_step)
        self.mi_batch_episodes = int(mi_batch_episodes)
        self._mi_update_debt = 0.0
        # saved with the model: a model built with an intrinsic reward must get one back
        self._needs_intrinsic = self.intrinsic is not None and float(rb_kwargs.get("w_intrinsic", 1.0)) != 0.0
        return rb_kwargs

    # objects handed to the buffer at construction but kept out of SB3's pickled state
    def _setup_model(self) -> None:
        saved = self.replay_buffer_kwargs
        extra: Dict[str, Any] = {"intrinsic": self.intrinsic}
        if self.replay_buffer_class is None:  # built directly, not by make_offpolicy_model
            self.replay_buffer_class = (IntrinsicDictReplayBuffer if isinstance(self.observation_space, spaces.Dict)
                                        else IntrinsicReplayBuffer)
        cls = self.replay_buffer_class
        if cls is not None and issubclass(cls, (EpisodePriorityReplayBuffer, EpisodePriorityFlatReplayBuffer)):
            if self.priority_reward is None:
                raise ValueError(f"{cls.__name__} needs a priority estimator: pass priority_reward= "
                                 f"(also to {type(self).__name__}.load)")
            extra["priority_reward"] = self.priority_reward
        self.replay_buffer_kwargs = {**saved, **extra}
        try:
            super()._setup_model()
        finally:
            self.replay_buffer_kwargs = saved

    def _excluded_save_params(self):
        return super()._excluded_save_params() + ["intrinsic", "priority_reward", "_warned_raw_terminal"]

    def set_intrinsic(self, intrinsic: Optional[IntrinsicReward]) -> None:
        """Attach (or replace) the intrinsic reward used by the buffer and trained here."""
        self.intrinsic = intrinsic
        if self.replay_buffer is not None and hasattr(self.replay_buffer, "set_intrinsic"):
            self.replay_buffer.set_intrinsic(intrinsic)

    def save_replay_buffer(self, path) -> None:
        """``.npz`` paths: the filled part of the buffer's arrays, no pickle
        (:mod:`misc.sb3.buffer_io`); other paths: SB3's pickle."""
        if str(path).endswith(".npz"):
            from misc.sb3.buffer_io import save_buffer

            save_buffer(self.replay_buffer, path)
            return
        super().save_replay_buffer(path)

    def load_replay_buffer(self, path, truncate_last_traj: bool = True) -> None:
        """``.npz``: fill this model's own buffer (:mod:`misc.sb3.buffer_io`, no pickle);
        else SB3's pickle loader. Then re-attach the estimators (a saved buffer holds none)."""
        if str(path).endswith(".npz"):
            from misc.sb3.buffer_io import load_buffer

            load_buffer(self.replay_buffer, path)
            if truncate_last_traj and isinstance(self.replay_buffer, HerReplayBuffer):
                self.replay_buffer.truncate_last_trajectory()
        else:
            super().load_replay_buffer(path, truncate_last_traj)
        rb = self.replay_buffer
        if truncate_last_traj and hasattr(rb, "discard_unfinished_episodes") and not isinstance(rb, HerReplayBuffer):
            rb.discard_unfinished_episodes()  # the env is reset when learning resumes
        if hasattr(rb, "set_intrinsic"):
            rb.set_intrinsic(self.intrinsic)
        if hasattr(rb, "set_priority_reward") and self.priority_reward is not None:
            rb.set_priority_reward(self.priority_reward)
        if hasattr(rb, "after_load"):  # PER: the sum-tree from the loaded priorities
            rb.after_load()

    def _check_intrinsic(self) -> None:
        if getattr(self, "_needs_intrinsic", False) and self.intrinsic is None:
            raise RuntimeError(
                f"this {type(self).__name__} was built with an intrinsic reward but has none now "
                "(estimators are not stored in the SB3 zip): load it with "
                f"{type(self).__name__}.load(path, env, intrinsic=estimator) or call set_intrinsic()")
        rb = self.replay_buffer
        if rb is not None and getattr(rb, "intrinsic", None) is not self.intrinsic and hasattr(rb, "set_intrinsic"):
            rb.set_intrinsic(self.intrinsic)  # e.g. after load_replay_buffer()

    def _train_estimator(self, gradient_steps: int) -> None:
        est = self.intrinsic
        if est is None or getattr(est, "frozen", False) or self.mi_updates_per_step == 0:
            return
        if not hasattr(self.replay_buffer, "sample_episodes"):
            raise TypeError(f"estimator training needs a misc.sb3.buffers buffer, got "
                            f"{type(self.replay_buffer).__name__}")
        self._mi_update_debt += gradient_steps * self.mi_updates_per_step
        n = int(self._mi_update_debt + 1e-9)
        self._mi_update_debt -= n
        sums: Dict[str, float] = {}
        done = 0
        for _ in range(n):
            uses_goals = est.uses_goals  # DISCERN: + the episodes' goals
            try:
                batch = self.replay_buffer.sample_episodes(self.mi_batch_episodes,
                                                           **({"goals": True} if uses_goals else {}))
            except NoCompleteEpisodeError:
                break
            if uses_goals:
                stats = est.update(batch[0], batch[1], goals=batch[2]) or {}
            else:
                stats = est.update(*batch) or {}
            for k, v in stats.items():
                sums[k] = sums.get(k, 0.0) + float(v)
            done += 1
        for k, v in sums.items():
            self.logger.record(f"misc/{k}", v / done)
        self.logger.record("misc/mi_updates", done, exclude="tensorboard")

    def _log_intrinsic_stats(self) -> None:
        stats = getattr(self.replay_buffer, "last_intrinsic_stats", None) or {}
        for k, v in stats.items():
            self.logger.record(f"misc/mi_reward_{k}", v)

    # -- prioritised replay (misc.sb3.per_buffers) ----------------------------------------
    def _per_begin(self) -> None:
        """Before the gradient steps of a ``train`` call: a PER buffer's beta follows the
        model's env steps."""
        rb = self.replay_buffer
        if hasattr(rb, "per_step"):
            rb.per_step = self.num_timesteps
            self.logger.record("train/per_beta", rb.per_beta)
        self._per_td = None

    def _critic_loss(self, current_q, target_q) -> th.Tensor:
        """``sum_k mean (Q_k - y)^2``; after a PER buffer's sample each squared TD error is
        weighted by its importance weight and ``mean_k |y - Q_k|`` is kept for
        :meth:`_per_update`."""
        sample = getattr(self.replay_buffer, "last_per_sample", None)
        if sample is None:
            return sum(F.mse_loss(q, target_q) for q in current_q)
        td = [target_q - q for q in current_q]
        self._per_td = th.stack([d.detach().abs() for d in td]).mean(0)
        return sum((sample.weights * d.pow(2)).mean() for d in td)

    def _per_update(self) -> None:
        """After a critic step: the sampled transitions' new priorities (PER only)."""
        if getattr(self, "_per_td", None) is not None:
            self.replay_buffer.update_priorities(self._per_td)
            self._per_td = None

    # -- Bellman target clip ----------------------------------------------------------------
    def _init_target_clip(self, target_clip) -> None:
        self.target_clip = _check_target_clip(target_clip)

    def _clip_target(self, target: th.Tensor) -> th.Tensor:
        clip = getattr(self, "target_clip", None)  # models saved before the option: None
        if clip is None:
            return target
        return target.clamp(clip[0], clip[1])

    # -- collection: raw terminal observations (module docstring) ----------------------------
    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos) -> None:
        vn = self._vec_normalize_env
        if vn is None:
            return super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        # SB3's method, except for the terminal observations under VecNormalize
        new_obs_ = vn.get_original_obs()
        reward_ = vn.get_original_reward()
        next_obs = deepcopy(new_obs_)
        for i, done in enumerate(dones):
            if not done:
                continue
            term = infos[i].get("raw_terminal_observation")
            if term is None:
                term = infos[i].get("terminal_observation")
                if term is None:
                    continue
                if not getattr(self, "_warned_raw_terminal", False):
                    self._warned_raw_terminal = True
                    warnings.warn("VecNormalize without misc.sb3.onpolicy.RawTerminalObservation "
                                  "below it: terminal observations in the replay buffer are "
                                  "un-normalised copies of clipped values")
                term = vn.unnormalize_obs(term)
            if isinstance(next_obs, dict):
                for key in next_obs.keys():
                    next_obs[key][i] = term[key]
            else:
                next_obs[i] = term
        replay_buffer.add(self._last_original_obs, next_obs, buffer_action, reward_, dones, infos)
        self._last_obs = new_obs
        self._last_original_obs = new_obs_


class MISCTD3(_MISCMixin, TD3):
    """TD3 with the MISC reward plumbing, ``action_l2`` and ``random_eps`` (module doc)."""

    def __init__(self, policy, env, *, intrinsic: Optional[IntrinsicReward] = None, priority_reward=None,
                 action_l2: float = 0.0, random_eps: float = 0.0, mi_updates_per_step: float = 1.0,
                 mi_batch_episodes: int = 256, replay_buffer_kwargs: Optional[Dict[str, Any]] = None,
                 target_clip: Optional[Tuple[float, float]] = None, _init_setup_model: bool = True,
                 **kwargs):
        if action_l2 < 0:
            raise ValueError(f"action_l2 must be >= 0, got {action_l2}")
        if not 0.0 <= random_eps <= 1.0:
            raise ValueError(f"random_eps must be in [0, 1], got {random_eps}")
        self.action_l2 = float(action_l2)
        self.random_eps = float(random_eps)
        self._init_target_clip(target_clip)
        rb_kwargs = self._init_misc(intrinsic, priority_reward, replay_buffer_kwargs,
                                    mi_updates_per_step, mi_batch_episodes)
        super().__init__(policy, env, replay_buffer_kwargs=rb_kwargs, _init_setup_model=False, **kwargs)
        self._customise()
        if _init_setup_model:
            self._setup_model()

    def _customise(self) -> None:
        """Hook for subclasses to adjust SB3 settings before the networks are built."""

    # -- collection: the random-action mix --------------------------------------------------
    def _sample_action(self, learning_starts, action_noise=None, n_envs=1) -> Tuple[np.ndarray, np.ndarray]:
        action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)
        if self.random_eps > 0.0 and self.num_timesteps >= learning_starts and isinstance(self.action_space, spaces.Box):
            mask = np.random.random_sample(n_envs) < self.random_eps
            if mask.any():
                buffer_action = np.array(buffer_action, copy=True)
                buffer_action[mask] = np.random.uniform(-1.0, 1.0, size=(int(mask.sum()), buffer_action.shape[-1]))
                action = self.policy.unscale_action(buffer_action)
        return action, buffer_action

    # -- the pieces of one gradient step (separate so that tests can check them) ------------
    def compute_critic_target(self, replay_data) -> th.Tensor:
        """Bellman target (B, 1): r + (1 - done) * gamma * min_i Q_i'(s', pi'(s') + noise),
        clamped to ``target_clip`` when set."""
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        with th.no_grad():
            next_actions = self.actor_target(replay_data.next_observations)
            if self.target_policy_noise > 0:
                noise = th.randn_like(next_actions) * self.target_policy_noise
                next_actions = next_actions + noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_actions = next_actions.clamp(-1, 1)
            next_q = th.cat(self.critic_target(replay_data.next_observations, next_actions), dim=1)
            next_q, _ = th.min(next_q, dim=1, keepdim=True)
            return self._clip_target(replay_data.rewards + (1 - replay_data.dones) * discounts * next_q)

    def compute_actor_loss(self, observations) -> Tuple[th.Tensor, th.Tensor]:
        """``(-mean Q1(s, pi(s)) + action_l2 * mean(pi(s)^2), mean(pi(s)^2))``; pi in [-1, 1]."""
        actions = self.actor(observations)
        penalty = actions.pow(2).mean()
        loss = -self.critic.q1_forward(observations, actions).mean()
        if self.action_l2 > 0:
            loss = loss + self.action_l2 * penalty
        return loss, penalty

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self._check_intrinsic()
        self._train_estimator(gradient_steps)
        self._per_begin()

        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        actor_losses, critic_losses, penalties = [], [], []
        actor_updated = False
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            target_q = self.compute_critic_target(replay_data)
            current_q = self.critic(replay_data.observations, replay_data.actions)
            critic_loss = self._critic_loss(current_q, target_q)
            critic_losses.append(critic_loss.item())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()
            self._per_update()

            if self._n_updates % self.policy_delay == 0:
                actor_loss, penalty = self.compute_actor_loss(replay_data.observations)
                actor_losses.append(actor_loss.item())
                penalties.append(penalty.item())
                self.actor.optimizer.zero_grad()
                actor_loss.backward()
                self.actor.optimizer.step()
                actor_updated = True
        if actor_updated:
            self.update_targets()

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if actor_losses:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
            self.logger.record("train/action_l2", np.mean(penalties))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        self._log_intrinsic_stats()

    def update_targets(self) -> None:
        """One polyak update of the actor and critic targets (once per ``train`` call)."""
        polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
        polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
        polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
        polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)


class MISCDDPG(MISCTD3):
    """DDPG = TD3 with one critic, ``policy_delay=1`` and no target policy smoothing."""

    def __init__(self, policy, env, **kwargs):
        for k in ("policy_delay", "target_policy_noise", "target_noise_clip"):
            if k in kwargs:
                raise ValueError(f"{k} is fixed for DDPG; use MISCTD3 to change it")
        super().__init__(policy, env, policy_delay=1, target_policy_noise=0.0, target_noise_clip=0.0, **kwargs)

    def _customise(self) -> None:
        self.policy_kwargs.setdefault("n_critics", 1)

    def learn(self, total_timesteps, callback=None, log_interval=4, tb_log_name="DDPG",
              reset_num_timesteps=True, progress_bar=False):
        return super().learn(total_timesteps=total_timesteps, callback=callback, log_interval=log_interval,
                             tb_log_name=tb_log_name, reset_num_timesteps=reset_num_timesteps,
                             progress_bar=progress_bar)


class MISCSAC(_MISCMixin, SAC):
    """SAC with the MISC reward plumbing and estimator training (no L2 / random mix), one
    target update per ``train`` call and ``target_clip`` (module doc)."""

    def __init__(self, policy, env, *, intrinsic: Optional[IntrinsicReward] = None, priority_reward=None,
                 mi_updates_per_step: float = 1.0, mi_batch_episodes: int = 256,
                 replay_buffer_kwargs: Optional[Dict[str, Any]] = None,
                 target_clip: Optional[Tuple[float, float]] = None, _init_setup_model: bool = True, **kwargs):
        if kwargs.get("target_update_interval", 1) != 1:
            raise ValueError(f"target_update_interval={kwargs['target_update_interval']!r}: MISCSAC "
                             "updates the targets once per train() call, after its gradient steps; "
                             "only target_update_interval=1 is supported")
        self._init_target_clip(target_clip)
        rb_kwargs = self._init_misc(intrinsic, priority_reward, replay_buffer_kwargs,
                                    mi_updates_per_step, mi_batch_episodes)
        super().__init__(policy, env, replay_buffer_kwargs=rb_kwargs, _init_setup_model=_init_setup_model, **kwargs)

    def compute_critic_target(self, replay_data, ent_coef=None) -> th.Tensor:
        """Soft Bellman target (B, 1):
        ``r + (1 - done) * gamma * (min_i Q_i'(s', a') - ent_coef * log pi(a'|s'))``,
        ``a' ~ pi(s')``, clamped to ``target_clip`` when set. ``ent_coef`` defaults to the
        current coefficient."""
        if ent_coef is None:
            ent_coef = th.exp(self.log_ent_coef.detach()) if self.ent_coef_optimizer is not None \
                else self.ent_coef_tensor
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(replay_data.next_observations)
            next_q = th.cat(self.critic_target(replay_data.next_observations, next_actions), dim=1)
            next_q, _ = th.min(next_q, dim=1, keepdim=True)
            next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
            return self._clip_target(replay_data.rewards + (1 - replay_data.dones) * discounts * next_q)

    def update_targets(self) -> None:
        """One polyak update of the critic target (once per ``train`` call)."""
        polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
        polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """SB3's ``SAC.train`` (same losses and logs) with the Bellman target of
        :meth:`compute_critic_target` and one target update after all gradient steps."""
        self._check_intrinsic()
        self._train_estimator(gradient_steps)
        self._per_begin()

        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)

        ent_coef_losses, ent_coefs = [], []
        actor_losses, critic_losses = [], []
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            if self.use_sde:
                self.actor.reset_noise()
            actions_pi, log_prob = self.actor.action_log_prob(replay_data.observations)
            log_prob = log_prob.reshape(-1, 1)

            ent_coef_loss = None
            if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                ent_coef = th.exp(self.log_ent_coef.detach())
                ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
                ent_coef_losses.append(ent_coef_loss.item())
            else:
                ent_coef = self.ent_coef_tensor
            ent_coefs.append(ent_coef.item())
            if ent_coef_loss is not None and self.ent_coef_optimizer is not None:
                self.ent_coef_optimizer.zero_grad()
                ent_coef_loss.backward()
                self.ent_coef_optimizer.step()

            target_q = self.compute_critic_target(replay_data, ent_coef)
            current_q = self.critic(replay_data.observations, replay_data.actions)
            critic_loss = 0.5 * self._critic_loss(current_q, target_q)
            critic_losses.append(critic_loss.item())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()
            self._per_update()

            q_pi = th.cat(self.critic(replay_data.observations, actions_pi), dim=1)
            min_q_pi, _ = th.min(q_pi, dim=1, keepdim=True)
            actor_loss = (ent_coef * log_prob - min_q_pi).mean()
            actor_losses.append(actor_loss.item())
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()
        if gradient_steps > 0:
            self.update_targets()

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if ent_coefs:
            self.logger.record("train/ent_coef", np.mean(ent_coefs))
            self.logger.record("train/actor_loss", np.mean(actor_losses))
            self.logger.record("train/critic_loss", np.mean(critic_losses))
        if ent_coef_losses:
            self.logger.record("train/ent_coef_loss", np.mean(ent_coef_losses))
        self._log_intrinsic_stats()


ALGOS = {"ddpg": MISCDDPG, "td3": MISCTD3, "sac": MISCSAC}


def _check_target_clip(target_clip) -> Optional[Tuple[float, float]]:
    """``None`` or ``(lo, hi)`` floats with lo <= hi (ValueError otherwise)."""
    if target_clip is None:
        return None
    if isinstance(target_clip, str):
        raise ValueError(f"target_clip={target_clip!r}: give (lo, hi) (target_clip='auto' is "
                         "resolved by make_offpolicy_model)")
    try:
        lo, hi = (float(v) for v in target_clip)
    except (TypeError, ValueError):
        raise ValueError(f"target_clip must be None or (lo, hi), got {target_clip!r}") from None
    if math.isnan(lo) or math.isnan(hi) or not lo <= hi:
        raise ValueError(f"target_clip must be (lo, hi) with lo <= hi, got {target_clip!r}")
    return lo, hi


def auto_target_clip(gamma: float, w_task: float, w_intrinsic: float,
                     intrinsic: Optional[IntrinsicReward]) -> Tuple[float, float]:
    """``target_clip="auto"``: :func:`misc.estimators.returns.target_clip` with one intrinsic term per
    goal state of ``intrinsic`` (``n_goals``, else 1; none without an intrinsic reward).
    ValueError when the estimator's own clip lets a term leave [0, 1] (the bounds assume
    it does not)."""
    from misc.estimators.returns import target_clip

    n_terms = int(getattr(intrinsic, "n_goals", 1)) if intrinsic is not None else 0
    if intrinsic is not None and w_intrinsic and hasattr(intrinsic, "clip"):
        clip = intrinsic.clip
        if clip is None or float(clip[0]) < 0.0 or float(clip[1]) > 1.0:
            raise ValueError(f"target_clip='auto' assumes intrinsic terms in [0, 1], but the "
                             f"estimator clips to {clip!r}; give target_clip=(lo, hi)")
    return target_clip(gamma, w_task, w_intrinsic, n_terms)


def _default_gamma(cls) -> float:
    for klass in cls.__mro__:
        param = inspect.signature(klass.__init__).parameters.get("gamma")
        if param is not None and param.default is not inspect.Parameter.empty:
            return float(param.default)
    raise ValueError(f"cannot find the default gamma of {cls.__name__}; pass gamma=")


def _env_attr(env, name: str):
    """Attribute of the (first) underlying env of a gym env or VecEnv, or None."""
    try:
        if isinstance(env, VecEnv):
            return env.get_attr(name, indices=[0])[0]
        return env.get_wrapper_attr(name)
    except AttributeError:
        return None


def _is_fetch(env) -> bool:
    """Whether the (first) env is one of bullet_envs' Fetch envs, from its registered entry
    point: the env object itself cannot come back from a SubprocVecEnv worker (envs refuse
    to be pickled), its EnvSpec can."""
    spec = _env_attr(env, "spec")
    entry = getattr(spec, "entry_point", None)
    if isinstance(entry, str):
        return entry.startswith("bullet_envs.fetch")
    if not isinstance(env, VecEnv):
        from bullet_envs.fetch.base import FetchEnv

        return isinstance(getattr(env, "unwrapped", None), FetchEnv)
    return False


def _max_episode_steps(env) -> Optional[int]:
    spec = _env_attr(env, "spec")
    steps = getattr(spec, "max_episode_steps", None)
    return int(steps) if steps else None


def make_offpolicy_model(algo: str, env, *, intrinsic: Optional[IntrinsicReward] = None, w_task: float = 1.0,
                         w_intrinsic: float = 1.0, her: bool = False, priority_reward=None, seed: int = 0,
                         tensorboard_log: Optional[str] = None, per: Optional[Dict[str, Any]] = None,
                         **algo_kwargs):
    """Build a MISC off-policy model with the right replay buffer.

    :param algo: ``"ddpg"``, ``"td3"`` or ``"sac"``.
    :param env: a gym env or VecEnv (possibly a VecNormalize, which SB3 then uses to
        normalise sampled observations; the buffers keep raw ones). Dict observations use
        ``MultiInputPolicy``, Box observations ``MlpPolicy``.
    :param intrinsic: reward added at sampling time (None: task reward only).
    :param w_task, w_intrinsic: reward = w_task * task + w_intrinsic * intrinsic.
    :param her: HER relabelling (``IntrinsicHerReplayBuffer``, goal-conditioned Dict envs).
    :param priority_reward: a frozen estimator with ``episode_priority``: MISC-p replay
        (``EpisodePriorityReplayBuffer``); incompatible with ``her``.
    :param per: prioritised experience replay (``PERReplayBuffer`` / ``PERDictReplayBuffer``)
        with these settings: ``alpha``, ``beta0``, ``eps`` and ``total_steps`` (the run's
        budget, over which beta is annealed); incompatible with ``her`` and ``priority_reward``.
    :param algo_kwargs: SB3 keyword arguments (e.g. ``**PAPER_DDPG``) plus these extras:
        ``net_arch`` (-> policy_kwargs), ``noise`` (std of Gaussian action noise in [-1, 1]
        units; DDPG/TD3), ``action_l2``, ``random_eps`` (DDPG/TD3), ``mi_updates_per_step``,
        ``mi_batch_episodes``, ``obs_key`` (default: ``env.unwrapped.obs_key``),
        ``her_kwargs`` (n_sampled_goal, goal_selection_strategy, ...), ``rank_mode`` (MISC-p),
        ``policy`` (default MultiInputPolicy / MlpPolicy), ``target_clip`` (``(lo, hi)``,
        None, or ``"auto"``: :func:`auto_target_clip` of this model's gamma, weights and
        intrinsic reward).
        ``train_freq=(k, "episode")`` with several envs (SB3 refuses episodic training
        there) becomes ``(ceil(k / n_envs) * max_episode_steps, "step")``: about k
        episodes in all between two training rounds, as in the original (2 episodes per
        worker of 2 envs, then 40 gradient steps).
    """
    name = str(algo).lower()
    if name not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; choices: {', '.join(ALGOS)}")
    cls = ALGOS[name]
    kw = dict(algo_kwargs)
    obs_space = env.observation_space
    is_dict = isinstance(obs_space, spaces.Dict)
    if not (is_dict or isinstance(obs_space, spaces.Box)):
        raise ValueError(f"observation space must be Box or Dict, got {type(obs_space).__name__}")

    obs_key = kw.pop("obs_key", None) if "obs_key" in kw else _env_attr(env, "obs_key")
    if is_dict and obs_key is None:
        raise ValueError("the env has Dict observations but no obs_key (env.unwrapped.obs_key); pass obs_key=")
    if not is_dict:
        obs_key = None
    rb_kwargs: Dict[str, Any] = dict(kw.pop("replay_buffer_kwargs", None) or {})
    rb_kwargs.update(w_task=w_task, w_intrinsic=w_intrinsic, obs_key=obs_key)
    her_kwargs = kw.pop("her_kwargs", None) or {}
    rank_mode = kw.pop("rank_mode", None)
    if per is not None:
        if her or priority_reward is not None:
            raise ValueError("prioritised replay (per) cannot be combined with "
                             f"{'HER' if her else 'MISC-p episode priorities (priority_reward)'}")
        rb_class = PERDictReplayBuffer if is_dict else PERReplayBuffer
        rb_kwargs.update(per)
    elif priority_reward is not None:
        if her:
            raise ValueError("MISC-p (priority_reward) and HER cannot be combined: the paper uses no HER here")
        rb_class = EpisodePriorityReplayBuffer if is_dict else EpisodePriorityFlatReplayBuffer
        if rank_mode is not None:
            rb_kwargs["rank_mode"] = rank_mode
    elif her:
        if not is_dict or not {"achieved_goal", "desired_goal"} <= set(obs_space.spaces):
            raise ValueError("her=True needs a goal-conditioned Dict env (achieved_goal / desired_goal)")
        rb_class = IntrinsicHerReplayBuffer
        rb_kwargs.update(her_kwargs)
    else:
        rb_class = IntrinsicDictReplayBuffer if is_dict else IntrinsicReplayBuffer
    if her_kwargs and not her:
        raise ValueError("her_kwargs given but her=False")
    if rank_mode is not None and priority_reward is None:
        raise ValueError("rank_mode given but no priority_reward")

    policy_kwargs = dict(kw.pop("policy_kwargs", None) or {})
    net_arch = kw.pop("net_arch", None)
    if net_arch is not None:
        policy_kwargs["net_arch"] = list(net_arch)
    noise = kw.pop("noise", None)
    if name == "sac":
        for k in ("action_l2", "random_eps"):
            if kw.get(k):
                raise ValueError(f"{k} is not supported for SAC (see misc.sb3.offpolicy)")
            kw.pop(k, None)
        if noise:
            kw["action_noise"] = NormalActionNoise(np.zeros(env.action_space.shape), noise * np.ones(env.action_space.shape))
    elif noise:
        kw["action_noise"] = NormalActionNoise(np.zeros(env.action_space.shape), noise * np.ones(env.action_space.shape))

    n_envs = env.num_envs if isinstance(env, VecEnv) else 1
    train_freq = kw.get("train_freq")
    if n_envs > 1 and isinstance(train_freq, (tuple, list)) and str(train_freq[1]).startswith("episode"):
        steps = _max_episode_steps(env)
        if steps is None:
            raise ValueError("train_freq in episodes needs max_episode_steps with several envs; "
                             "give train_freq=(n, 'step')")
        per_env = -(-int(train_freq[0]) // n_envs)  # ceil: k episodes in all, spread over the envs
        kw["train_freq"] = (per_env * steps, "step")

    clip = kw.pop("target_clip", None)
    if isinstance(clip, str):
        if clip != "auto":
            raise ValueError(f"target_clip must be None, (lo, hi) or 'auto', got {clip!r}")
        gamma = kw["gamma"] if "gamma" in kw else _default_gamma(cls)
        # the bounds need the task reward's best value: known for the Fetch envs (-1/0 and
        # -distance: 0); elsewhere (e.g. PlayGround's 0/1) only intrinsic-only runs clip
        from misc.estimators.returns import unit_terms

        if (_is_fetch(env) or not w_task) and unit_terms(intrinsic if w_intrinsic else None):
            clip = auto_target_clip(gamma, w_task, w_intrinsic, intrinsic)
        else:
            clip = None

    policy = kw.pop("policy", None) or ("MultiInputPolicy" if is_dict else "MlpPolicy")
    return cls(policy, env, intrinsic=intrinsic, target_clip=clip,
               priority_reward=priority_reward, replay_buffer_class=rb_class, replay_buffer_kwargs=rb_kwargs,
               policy_kwargs=policy_kwargs or None, seed=seed, tensorboard_log=tensorboard_log, **kw)
