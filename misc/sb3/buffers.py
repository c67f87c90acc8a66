"""Replay buffers that add a learned intrinsic reward *when a batch is sampled*.

Why at sampling time (see shared/spec/misc.md, "known traps"): a reward written into
the buffer at collection time goes stale as the estimator learns, HER relabels most sampled
goals through ``env.compute_reward`` (which never sees an intrinsic term) and VecNormalize
stores the original reward, so edits made in a callback are lost. Every buffer here
therefore stores only the env's task reward and, on each ``sample``, returns::

    reward = w_task * task_reward + w_intrinsic * intrinsic.reward(obs, next_obs, actions)

with the estimator as it is at that moment. For HER the task reward is the relabelled one
and the intrinsic term is added after relabelling (it depends on the state only, which
relabelling does not touch).

What the buffers expect and see
--------------------------------
* SB3 stores the *original* (un-normalised) observations when the training env is a
  ``VecNormalize`` and normalises them on sampling. The intrinsic reward is computed from
  the stored arrays, i.e. on raw flat state vectors: ``obs[obs_key]`` for Dict observations
  (``"observation"`` for Fetch), the observation itself for Box observations. If raw
  observations are clipped to [-200, 200] (the paper's set-up), do it with
  :class:`misc.run.wrappers.ClipObservation` *below* the VecNormalize: the buffer then holds
  clipped raw values (Fetch states never reach 200, so this changes nothing in practice).
  The VecNormalize itself (``norm_obs=True, norm_reward=False, clip_obs=5``) wraps the
  VecEnv and is passed by SB3 to ``sample(env=...)``; only the policy/critic inputs are
  normalised.
* Actions are stored as SB3 stores them: scaled to [-1, 1].
* If the VecNormalize also normalises rewards, only the task part is normalised; the
  intrinsic term (in [0, 1] for MISC) is added unscaled.

Episode boundaries
------------------
All buffers keep SB3's HER bookkeeping: ``ep_start[i, e]`` (buffer index where the episode
of slot ``(i, e)`` starts) and ``ep_length[i, e]`` (its length once the episode is complete,
0 while it is still running or after it has been partly overwritten). Per env column
``e`` the episodes are contiguous modulo ``buffer_size`` (the circular buffer can wrap in
the middle of an episode). :meth:`sample_episodes` returns whole completed episodes.

Shapes: ``buffer_size`` below is SB3's per-env size (``total // n_envs``); D is the flat
state size, A the action size, T the episode length.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples, ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from misc.rewards.base import IntrinsicReward

__all__ = [
    "IntrinsicReplayBuffer",
    "IntrinsicDictReplayBuffer",
    "IntrinsicHerReplayBuffer",
    "EpisodePriorityReplayBuffer",
    "EpisodePriorityFlatReplayBuffer",
    "NoCompleteEpisodeError",
]


class NoCompleteEpisodeError(RuntimeError):
    """Raised by ``sample_episodes`` before the first episode has completed."""


class _IntrinsicMixin:
    """Shared part: intrinsic-reward settings, episode bookkeeping, episode sampling.

    Subclasses call :meth:`_init_intrinsic` after SB3's ``__init__`` and
    :meth:`_init_episodes` if SB3 does not keep episode arrays itself (HER does).
    """

    # set by _init_intrinsic
    intrinsic: Optional[IntrinsicReward]
    w_task: float
    w_intrinsic: float
    obs_key: Optional[str]
    last_intrinsic_stats: Dict[str, float]

    def _init_intrinsic(self, intrinsic, w_task, w_intrinsic, obs_key) -> None:
        if intrinsic is not None and not callable(getattr(intrinsic, "reward", None)):
            raise TypeError(f"intrinsic must implement IntrinsicReward.reward(), got {type(intrinsic).__name__}")
        self.w_task = float(w_task)
        self.w_intrinsic = float(w_intrinsic)
        if not (np.isfinite(self.w_task) and np.isfinite(self.w_intrinsic)):
            raise ValueError(f"w_task and w_intrinsic must be finite, got {w_task}, {w_intrinsic}")
        if isinstance(self.observation_space, spaces.Dict):
            if obs_key is None:
                raise ValueError(
                    "obs_key is required for Dict observations (the key holding the flat state "
                    f"vector, e.g. 'observation'); keys: {list(self.observation_space.spaces)}")
            if obs_key not in self.observation_space.spaces:
                raise ValueError(f"obs_key {obs_key!r} is not a key of the observation space; "
                                 f"keys: {list(self.observation_space.spaces)}")
        elif obs_key is not None:
            raise ValueError(f"obs_key={obs_key!r} given but the observation space is not a Dict")
        self.obs_key = obs_key
        self.intrinsic = intrinsic
        self.last_intrinsic_stats = {}
        self._batch_intrinsic: List[np.ndarray] = []
        self._add_count = 0            # bumped by every add(); keys the episode-index cache
        self._ep_cache = None

    def _init_episodes(self) -> None:
        self.ep_start = np.zeros((self.buffer_size, self.n_envs), dtype=np.int64)
        self.ep_length = np.zeros((self.buffer_size, self.n_envs), dtype=np.int64)
        self._current_ep_start = np.zeros(self.n_envs, dtype=np.int64)

    # -- pickling: estimators are saved separately (and may hold unpicklable state) ------
    def __getstate__(self) -> Dict[str, Any]:
        state = super().__getstate__() if hasattr(super(), "__getstate__") else self.__dict__.copy()
        state = dict(state)
        for key in ("intrinsic", "priority_reward"):
            if key in state:
                state[key] = None
        return state

    def __setstate__(self, state: Dict[str, Any]) -> None:
        state = dict(state)
        if "w_mi" in state:  # pickled by a version that called w_intrinsic w_mi
            state.setdefault("w_intrinsic", state.pop("w_mi"))
        if hasattr(super(), "__setstate__"):
            super().__setstate__(state)
        else:
            self.__dict__.update(state)

    def set_intrinsic(self, intrinsic: Optional[IntrinsicReward]) -> None:
        """(Re)attach the intrinsic reward, e.g. after unpickling a saved buffer."""
        self._init_intrinsic(intrinsic, self.w_task, self.w_intrinsic, self.obs_key)

    # -- flat state access ----------------------------------------------------------------
    def _flat(self, storage) -> np.ndarray:
        """The (buffer_size, n_envs, D) array of flat state vectors of obs storage."""
        return storage[self.obs_key] if self.obs_key is not None else storage

    def _next_flat(self, batch_inds: np.ndarray, env_inds: np.ndarray) -> np.ndarray:
        return self._flat(self.next_observations)[batch_inds, env_inds]

    # -- the reward -----------------------------------------------------------------------
    def _goal_array(self, storage, what: str) -> np.ndarray:
        if not isinstance(storage, dict) or "desired_goal" not in storage:
            raise ValueError(f"{what} needs the goals of a goal-conditioned Dict env (an "
                             "observation with desired_goal)")
        return storage["desired_goal"]

    def _intrinsic_rewards(self, batch_inds: np.ndarray, env_inds: np.ndarray,
                           goals: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
        """Intrinsic reward (N,) of stored transitions, from raw flat states, or None. A
        reward of a goal (``uses_goals``) also gets the stored raw goals (or ``goals``,
        HER's relabelled ones) and whether each transition ends its episode."""
        if self.intrinsic is None or self.w_intrinsic == 0.0 or len(batch_inds) == 0:
            return None
        obs = self._flat(self.observations)[batch_inds, env_inds]
        next_obs = self._next_flat(batch_inds, env_inds)
        acts = self.actions[batch_inds, env_inds]
        kw = {}
        if self.intrinsic.uses_goals:
            if goals is None:
                goals = self._goal_array(self.observations, type(self.intrinsic).__name__)[
                    batch_inds, env_inds]
            kw = {"goals": np.asarray(goals, dtype=np.float32),
                  "last": self.dones[batch_inds, env_inds].astype(bool)}
        r = np.asarray(self.intrinsic.reward(obs, next_obs, acts, **kw),
                       dtype=np.float32).reshape(-1)
        if r.shape[0] != len(batch_inds):
            raise ValueError(f"intrinsic.reward returned {r.shape[0]} values for {len(batch_inds)} transitions")
        self._batch_intrinsic.append(r)
        return r

    def _combine(self, task: th.Tensor, intr: Optional[np.ndarray]) -> th.Tensor:
        """w_task * task (already normalised if VecNormalize asks) + w_intrinsic * intrinsic; (N, 1)."""
        out = task * self.w_task if self.w_task != 1.0 else task
        if intr is not None:
            out = out + self.w_intrinsic * th.as_tensor(intr, device=task.device).reshape(-1, 1)
        return out

    def _publish_stats(self) -> None:
        if self._batch_intrinsic:
            r = np.concatenate(self._batch_intrinsic)
            self.last_intrinsic_stats = {"mean": float(r.mean()), "std": float(r.std()), "max": float(r.max())}
        self._batch_intrinsic = []

    # -- episode bookkeeping for buffers without HER's ------------------------------------
    def _before_add(self) -> None:
        """Invalidate a completed episode whose first slot is about to be overwritten."""
        pos = self.pos
        for e in np.flatnonzero(self.ep_length[pos] > 0):
            start, length = self.ep_start[pos, e], self.ep_length[pos, e]
            self.ep_length[np.arange(pos, start + length) % self.buffer_size, e] = 0
            self._on_episode_invalidated(e)
        self.ep_start[pos] = self._current_ep_start

    def _after_add(self, done: np.ndarray) -> None:
        """Called after SB3's add (``self.pos`` already advanced)."""
        self._add_count += 1
        for e in np.flatnonzero(np.asarray(done).reshape(-1)):
            self._close_episode(int(e))

    def _close_episode(self, e: int) -> None:
        start, end = int(self._current_ep_start[e]), int(self.pos)
        if end <= start:  # wrapped around the end of the circular buffer
            end += self.buffer_size
        idx = np.arange(start, end) % self.buffer_size
        self.ep_length[idx, e] = end - start
        self._current_ep_start[e] = self.pos
        self._on_episode_complete(start, end - start, e)

    def discard_unfinished_episodes(self) -> None:
        """Forget the episodes in progress: their stored transitions stay sampleable as
        transitions but never form an episode. Use when the envs are reset mid-episode,
        e.g. after loading a saved buffer (HER buffers use SB3's truncate_last_trajectory)."""
        self._current_ep_start[:] = self.pos

    def _on_episode_complete(self, start: int, length: int, env_idx: int) -> None:
        pass

    def _on_episode_invalidated(self, env_idx: int) -> None:
        pass

    # -- whole episodes ---------------------------------------------------------------------
    def _episode_index(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """``(starts, envs, lengths, modal length)`` of every complete, not overwritten
        episode; recomputed (one pass over the buffer) only after an add."""
        if self._ep_cache is None or self._ep_cache[0] != self._add_count:
            is_start = (self.ep_length > 0) & (self.ep_start == np.arange(self.buffer_size)[:, None])
            starts, envs = np.nonzero(is_start)
            lengths = self.ep_length[starts, envs]
            mode = 0
            if lengths.size:
                values, counts = np.unique(lengths, return_counts=True)
                mode = int(values[np.argmax(counts)])
            self._ep_cache = (self._add_count, starts, envs, lengths, mode)
        return self._ep_cache[1:]

    def _episode_starts(self) -> Tuple[np.ndarray, np.ndarray]:
        """(start index, env index) of every complete, not overwritten episode."""
        starts, envs, _, _ = self._episode_index()
        return starts, envs

    def n_complete_episodes(self) -> int:
        return int(self._episode_starts()[0].size)

    def _episode_arrays(self, starts: np.ndarray, envs: np.ndarray, length: int,
                        goals: bool = False):
        """Trajectories (B, T+1, D) and actions (B, T, A) of episodes of equal ``length``
        (and, with ``goals``, their raw goals (B, T, G))."""
        idx = (starts[:, None] + np.arange(length)[None, :]) % self.buffer_size  # (B, T)
        env_col = envs[:, None]
        flat = self._flat(self.observations)
        traj = np.empty((len(starts), length + 1, flat.shape[-1]), dtype=np.float32)
        traj[:, :length] = flat[idx, env_col]
        traj[:, length] = self._next_flat(idx[:, -1], envs)
        acts = self.actions[idx, env_col].astype(np.float32, copy=False)
        if goals:
            g = self._goal_array(self.observations, "sample_episodes(goals=True)")
            return traj, acts, g[idx, env_col].astype(np.float32, copy=False)
        return traj, acts

    def sample_episodes(self, batch_size: int, length: Optional[int] = None, goals: bool = False):
        """``batch_size`` whole completed episodes, drawn uniformly with replacement.

        :param length: episode length T to return; default: the most common length among
            the complete episodes (Fetch episodes are always 50 steps). Episodes of other
            lengths are skipped, so that the result is one rectangular array.
        :return: ``(traj, acts)``: raw, un-normalised flat states (B, T+1, D) float32 --
            the T observations of the episode followed by the final next observation --
            and the stored actions (B, T, A) in [-1, 1] units.
            With ``goals``, also the episodes' raw goals (B, T, G) (goal-conditioned Dict
            envs only).
        :raises NoCompleteEpisodeError: when no (matching) episode has completed yet.
        """
        if batch_size <= 0:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        starts, envs, lengths, mode = self._episode_index()
        if starts.size == 0:
            raise NoCompleteEpisodeError("no complete episode in the replay buffer yet")
        if length is None:
            length = mode
        keep = lengths == length
        if not keep.all():
            if not keep.any():
                raise NoCompleteEpisodeError(f"no complete episode of length {length}; lengths present: "
                                             f"{sorted(set(lengths.tolist()))}")
            starts, envs = starts[keep], envs[keep]
        pick = np.random.randint(0, starts.size, size=batch_size)
        return self._episode_arrays(starts[pick], envs[pick], length, goals=goals)


class IntrinsicReplayBuffer(_IntrinsicMixin, ReplayBuffer):
    """SB3 ``ReplayBuffer`` (Box observations) with the intrinsic reward added on sampling.

    Extra kwargs (through ``replay_buffer_kwargs``): ``intrinsic`` (an IntrinsicReward or
    None), ``w_task`` (default 1), ``w_intrinsic`` (default 1), ``obs_key`` (must be None here).
    """

    def __init__(self, buffer_size, observation_space, action_space, device="auto", n_envs=1,
                 optimize_memory_usage=False, handle_timeout_termination=True, *,
                 intrinsic: Optional[IntrinsicReward] = None, w_task: float = 1.0, w_intrinsic: float = 1.0,
                 obs_key: Optional[str] = None):
        if optimize_memory_usage:
            # SB3 keeps next_obs in observations[i + 1], which the next episode's reset obs
            # overwrites: the final state of every episode (needed by sample_episodes and
            # the intrinsic reward of the last transition) would be lost.
            raise ValueError("IntrinsicReplayBuffer does not support optimize_memory_usage=True")
        super().__init__(buffer_size, observation_space, action_space, device=device, n_envs=n_envs,
                         optimize_memory_usage=False,
                         handle_timeout_termination=handle_timeout_termination)
        if len(self.obs_shape) != 1:
            raise ValueError(f"IntrinsicReplayBuffer needs flat observations, got shape {self.obs_shape}")
        self._init_intrinsic(intrinsic, w_task, w_intrinsic, obs_key)
        self._init_episodes()

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        self._before_add()
        super().add(obs, next_obs, action, reward, done, infos)
        self._after_add(done)

    def sample(self, batch_size: int, env: Optional[VecNormalize] = None) -> ReplayBufferSamples:
        out = super().sample(batch_size, env=env)
        self._publish_stats()
        return out

    def _get_samples(self, batch_inds: np.ndarray, env: Optional[VecNormalize] = None) -> ReplayBufferSamples:
        env_inds = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        return self._flat_samples(batch_inds, env_inds, env)

    def _flat_samples(self, batch_inds, env_inds, env) -> ReplayBufferSamples:
        obs = self.observations[batch_inds, env_inds]
        next_obs = self.next_observations[batch_inds, env_inds]
        dones = self.dones[batch_inds, env_inds] * (1 - self.timeouts[batch_inds, env_inds])
        task = self._normalize_reward(self.rewards[batch_inds, env_inds].reshape(-1, 1), env)
        intr = self._intrinsic_rewards(batch_inds, env_inds)
        return ReplayBufferSamples(
            observations=self.to_torch(self._normalize_obs(obs, env)),
            actions=self.to_torch(self.actions[batch_inds, env_inds]),
            next_observations=self.to_torch(self._normalize_obs(next_obs, env)),
            dones=self.to_torch(dones.reshape(-1, 1)),
            rewards=self._combine(self.to_torch(task), intr),
        )


class IntrinsicDictReplayBuffer(_IntrinsicMixin, DictReplayBuffer):
    """SB3 ``DictReplayBuffer`` with the intrinsic reward (on ``obs[obs_key]``) added on
    sampling. Same extra kwargs as :class:`IntrinsicReplayBuffer`; ``obs_key`` is required."""

    def __init__(self, buffer_size, observation_space, action_space, device="auto", n_envs=1,
                 optimize_memory_usage=False, handle_timeout_termination=True, *,
                 intrinsic: Optional[IntrinsicReward] = None, w_task: float = 1.0, w_intrinsic: float = 1.0,
                 obs_key: Optional[str] = "observation"):
        super().__init__(buffer_size, observation_space, action_space, device=device, n_envs=n_envs,
                         optimize_memory_usage=optimize_memory_usage,
                         handle_timeout_termination=handle_timeout_termination)
        self._init_intrinsic(intrinsic, w_task, w_intrinsic, obs_key)
        self._init_episodes()

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        self._before_add()
        super().add(obs, next_obs, action, reward, done, infos)
        self._after_add(done)

    def sample(self, batch_size: int, env: Optional[VecNormalize] = None) -> DictReplayBufferSamples:
        out = super().sample(batch_size, env=env)
        self._publish_stats()
        return out

    def _get_samples(self, batch_inds: np.ndarray, env: Optional[VecNormalize] = None) -> DictReplayBufferSamples:
        env_inds = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        return self._dict_samples(batch_inds, env_inds, env)

    def _dict_samples(self, batch_inds, env_inds, env) -> DictReplayBufferSamples:
        obs = self._normalize_obs({k: v[batch_inds, env_inds] for k, v in self.observations.items()}, env)
        next_obs = self._normalize_obs({k: v[batch_inds, env_inds] for k, v in self.next_observations.items()}, env)
        dones = self.dones[batch_inds, env_inds] * (1 - self.timeouts[batch_inds, env_inds])
        task = self._normalize_reward(self.rewards[batch_inds, env_inds].reshape(-1, 1), env)
        intr = self._intrinsic_rewards(batch_inds, env_inds)
        return DictReplayBufferSamples(
            observations={k: self.to_torch(v) for k, v in obs.items()},
            actions=self.to_torch(self.actions[batch_inds, env_inds]),
            next_observations={k: self.to_torch(v) for k, v in next_obs.items()},
            dones=self.to_torch(dones).reshape(-1, 1),
            rewards=self._combine(self.to_torch(task), intr),
        )


class IntrinsicHerReplayBuffer(_IntrinsicMixin, HerReplayBuffer):
    """SB3 ``HerReplayBuffer`` whose real *and relabelled* transitions get the intrinsic
    term: SB3 relabels the task reward through ``env.compute_reward``; the intrinsic reward
    is added afterwards in the same sampling path (``_get_real_samples`` /
    ``_get_virtual_samples``). Episode bookkeeping is HER's own."""

    def __init__(self, buffer_size, observation_space, action_space, env, device="auto", n_envs=1,
                 optimize_memory_usage=False, handle_timeout_termination=True, n_sampled_goal=4,
                 goal_selection_strategy="future", copy_info_dict=False, *,
                 intrinsic: Optional[IntrinsicReward] = None, w_task: float = 1.0, w_intrinsic: float = 1.0,
                 obs_key: Optional[str] = "observation"):
        super().__init__(buffer_size, observation_space, action_space, env, device=device, n_envs=n_envs,
                         optimize_memory_usage=optimize_memory_usage,
                         handle_timeout_termination=handle_timeout_termination,
                         n_sampled_goal=n_sampled_goal, goal_selection_strategy=goal_selection_strategy,
                         copy_info_dict=copy_info_dict)
        self._init_intrinsic(intrinsic, w_task, w_intrinsic, obs_key)

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        super().add(obs, next_obs, action, reward, done, infos)
        self._add_count += 1

    def truncate_last_trajectory(self) -> None:
        super().truncate_last_trajectory()
        self._ep_cache = None

    def sample(self, batch_size: int, env: Optional[VecNormalize] = None) -> DictReplayBufferSamples:
        out = super().sample(batch_size, env=env)
        self._publish_stats()
        return out

    def _get_real_samples(self, batch_indices, env_indices, env=None) -> DictReplayBufferSamples:
        out = super()._get_real_samples(batch_indices, env_indices, env)
        return out._replace(rewards=self._combine(out.rewards, self._intrinsic_rewards(batch_indices, env_indices)))

    def _sample_goals(self, batch_indices, env_indices) -> np.ndarray:
        goals = super()._sample_goals(batch_indices, env_indices)
        self._virtual_goals = goals  # raw relabelled goals, for a reward of a goal
        return goals

    def _get_virtual_samples(self, batch_indices, env_indices, env=None) -> DictReplayBufferSamples:
        self._virtual_goals = None
        out = super()._get_virtual_samples(batch_indices, env_indices, env)
        goals, self._virtual_goals = self._virtual_goals, None  # no array left to be saved
        return out._replace(rewards=self._combine(out.rewards, self._intrinsic_rewards(
            batch_indices, env_indices, goals=goals)))


class _EpisodePriorityMixin:
    """MISC-p: replay episodes with probability proportional to the rank of their priority.

    When an episode completes, its priority is computed once with the (frozen) estimator:
    ``priority_reward.episode_priority(traj (T+1, D), acts (T, A)) -> float``. Sampling:
    an episode is drawn with probability ``rank / sum(ranks)``, then a transition uniformly
    inside it.

    ``rank_mode="dense_minus_one"`` (default) is the original implementation: dense ranks
    (equal priorities share a rank) minus one, so the lowest-priority group -- in practice
    all the episodes in which the object never moved and the clipped MI is 0 -- is never
    replayed; if all priorities are equal every rank is 0 and sampling falls back to
    uniform. We keep it by default because it is what the paper's numbers were obtained
    with. ``rank_mode="dense"`` (ranks from 1) keeps every episode replayable.
    """

    RANK_MODES = ("dense_minus_one", "dense")

    def _init_priority(self, priority_reward, rank_mode) -> None:
        if priority_reward is None or not callable(getattr(priority_reward, "episode_priority", None)):
            raise TypeError("EpisodePriorityReplayBuffer needs priority_reward= an estimator with "
                            f"episode_priority(traj, acts), got {type(priority_reward).__name__}")
        if rank_mode not in self.RANK_MODES:
            raise ValueError(f"rank_mode must be one of {self.RANK_MODES}, got {rank_mode!r}")
        self.priority_reward = priority_reward
        self.rank_mode = rank_mode
        self.ep_priority = np.zeros((self.buffer_size, self.n_envs), dtype=np.float64)
        self._probs_cache: Optional[Tuple[np.ndarray, np.ndarray, np.ndarray]] = None

    def set_priority_reward(self, priority_reward) -> None:
        """(Re)attach the priority estimator, e.g. after unpickling; stored priorities stay."""
        if priority_reward is None or not callable(getattr(priority_reward, "episode_priority", None)):
            raise TypeError(f"priority_reward needs episode_priority(traj, acts), got {type(priority_reward).__name__}")
        self.priority_reward = priority_reward

    def _on_episode_complete(self, start: int, length: int, env_idx: int) -> None:
        traj, acts = self._episode_arrays(np.array([start]), np.array([env_idx]), length)
        self.ep_priority[start, env_idx] = float(self.priority_reward.episode_priority(traj[0], acts[0]))
        self._probs_cache = None

    def _on_episode_invalidated(self, env_idx: int) -> None:
        self._probs_cache = None

    def episode_probabilities(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(starts, envs, probs)`` of the complete episodes (cached until one changes)."""
        if self._probs_cache is None:
            starts, envs = self._episode_starts()
            if starts.size == 0:
                raise RuntimeError("Unable to sample before the end of the first episode")
            prio = self.ep_priority[starts, envs]
            _, dense = np.unique(prio, return_inverse=True)  # 0 for the lowest group
            ranks = dense.astype(np.float64) + (1.0 if self.rank_mode == "dense" else 0.0)
            total = ranks.sum()
            probs = ranks / total if total > 0 else np.full(starts.size, 1.0 / starts.size)
            self._probs_cache = (starts, envs, probs)
        return self._probs_cache

    def _priority_indices(self, batch_size: int) -> Tuple[np.ndarray, np.ndarray]:
        starts, envs, probs = self.episode_probabilities()
        pick = np.random.choice(starts.size, size=batch_size, p=probs)
        lengths = self.ep_length[starts[pick], envs[pick]]
        offset = (np.random.random_sample(batch_size) * lengths).astype(np.int64)
        return (starts[pick] + offset) % self.buffer_size, envs[pick]


class EpisodePriorityReplayBuffer(_EpisodePriorityMixin, IntrinsicDictReplayBuffer):
    """MISC-p buffer for Dict observations (Fetch). Task reward only by default
    (``intrinsic=None``); extra kwargs ``priority_reward`` (required) and ``rank_mode``.
    Only complete episodes are sampled."""

    def __init__(self, buffer_size, observation_space, action_space, device="auto", n_envs=1,
                 optimize_memory_usage=False, handle_timeout_termination=True, *,
                 priority_reward=None, rank_mode: str = "dense_minus_one",
                 intrinsic: Optional[IntrinsicReward] = None, w_task: float = 1.0, w_intrinsic: float = 1.0,
                 obs_key: Optional[str] = "observation"):
        super().__init__(buffer_size, observation_space, action_space, device=device, n_envs=n_envs,
                         optimize_memory_usage=optimize_memory_usage,
                         handle_timeout_termination=handle_timeout_termination,
                         intrinsic=intrinsic, w_task=w_task, w_intrinsic=w_intrinsic, obs_key=obs_key)
        self._init_priority(priority_reward, rank_mode)

    def sample(self, batch_size: int, env: Optional[VecNormalize] = None) -> DictReplayBufferSamples:
        batch_inds, env_inds = self._priority_indices(batch_size)
        out = self._dict_samples(batch_inds, env_inds, env)
        self._publish_stats()
        return out


class EpisodePriorityFlatReplayBuffer(_EpisodePriorityMixin, IntrinsicReplayBuffer):
    """MISC-p buffer for Box observations; see :class:`EpisodePriorityReplayBuffer`."""

    def __init__(self, buffer_size, observation_space, action_space, device="auto", n_envs=1,
                 optimize_memory_usage=False, handle_timeout_termination=True, *,
                 priority_reward=None, rank_mode: str = "dense_minus_one",
                 intrinsic: Optional[IntrinsicReward] = None, w_task: float = 1.0, w_intrinsic: float = 1.0,
                 obs_key: Optional[str] = None):
        super().__init__(buffer_size, observation_space, action_space, device=device, n_envs=n_envs,
                         optimize_memory_usage=optimize_memory_usage,
                         handle_timeout_termination=handle_timeout_termination,
                         intrinsic=intrinsic, w_task=w_task, w_intrinsic=w_intrinsic, obs_key=obs_key)
        self._init_priority(priority_reward, rank_mode)

    def sample(self, batch_size: int, env: Optional[VecNormalize] = None) -> ReplayBufferSamples:
        batch_inds, env_inds = self._priority_indices(batch_size)
        out = self._flat_samples(batch_inds, env_inds, env)
        self._publish_stats()
        return out
