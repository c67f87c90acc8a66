"""PPO with a learned intrinsic reward added *before* returns and advantages are computed.

SB3's ``OnPolicyAlgorithm.collect_rollouts`` ends with
``rollout_buffer.compute_returns_and_advantage(...)`` and only then calls the callback's
``on_rollout_end``, so a bonus added in a callback is ignored by PPO. Here the seam is the
rollout buffer itself: :class:`IntrinsicRolloutBuffer` overrides
``compute_returns_and_advantage`` and, before GAE,

1. re-weights the task reward: ``r = w_task * r_task + (SB3's timeout bootstrap)``,
2. trains the estimator on the episodes that completed during this rollout (unless frozen),
3. adds ``w_intrinsic * intrinsic.reward(obs_t, obs_{t+1}, a_t)`` on raw flat state vectors.

The raw data the buffer does not see (un-normalised states, the next state, the clipped
env action, the task reward before SB3 adds ``gamma * V(terminal)`` on timeouts) is
captured each step by a small internal callback that :class:`MISCPPO` chains in front of
the user's callback (``callback.locals`` is SB3's documented view of the rollout loop).
The next state of step t is obs_{t+1} of the same env, except where the episode ended:
there it is ``infos[i]["terminal_observation"]`` (raw: see :class:`RawTerminalObservation`).

Episodes for the estimator: each env's states are accumulated across rollouts until the
episode ends, so the estimator sees every episode whole, once, in the rollout where it
finishes (a partial episode at the rollout's end waits for the next rollout). Episodes
are grouped by length (``update`` takes ``(B, T+1, D)`` arrays); ``mi_epochs`` passes
over each group in mini-batches of ``mi_batch_episodes`` episodes. Nothing of this
in-progress store is checkpointed: after a resume the first episode of each env is
only used once it restarts.
"""
from __future__ import annotations

import copy
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback

from misc.run.episodes import pop_completed, train_on_episodes
from misc.rewards.base import IntrinsicReward
from misc.run.rollouts import flat_states
# re-exported (their old home): RawTerminalObservation, raw_step_states
from misc.run.wrappers import RawTerminalObservation, raw_step_states  # noqa: F401

from misc.core.presets import PAPER_PPO  # noqa: E402,F401  (the paper's settings)

ACTIVATIONS = {"tanh": th.nn.Tanh, "relu": th.nn.ReLU, "elu": th.nn.ELU,
               "leaky_relu": th.nn.LeakyReLU, "gelu": th.nn.GELU}


def resolve_policy_kwargs(policy_kwargs: Optional[Dict[str, Any]]) -> Dict[str, Any]:
    """``activation_fn`` given by name ("tanh", "relu", ...) becomes the torch class."""
    pk = copy.deepcopy(dict(policy_kwargs or {}))
    act = pk.get("activation_fn")
    if isinstance(act, str):
        try:
            pk["activation_fn"] = ACTIVATIONS[act.lower()]
        except KeyError:
            raise ValueError(f"unknown activation_fn {act!r}; choose one of "
                             f"{', '.join(ACTIVATIONS)}") from None
    return pk


class _IntrinsicRolloutMixin:
    """Shared part of the two rollout buffers (Box and Dict observations)."""

    def _init_intrinsic(self, intrinsic: Optional[IntrinsicReward], w_task: float,
                        w_intrinsic: float, obs_key: Optional[str], state_dim: int, action_dim: int,
                        mi_epochs: int = 1, mi_batch_episodes: int = 64) -> None:
        self.intrinsic = intrinsic
        self.w_task = float(w_task)
        self.w_intrinsic = float(w_intrinsic)
        self.obs_key = obs_key
        self.state_dim = int(state_dim)
        self.action_dim = int(action_dim)
        self.mi_epochs = int(mi_epochs)
        self.mi_batch_episodes = int(mi_batch_episodes)
        if self.mi_epochs < 0 or self.mi_batch_episodes < 1:
            raise ValueError("mi_epochs must be >= 0 and mi_batch_episodes >= 1")
        shape = (self.buffer_size, self.n_envs)
        # raw captures (filled by MISCPPO's capture callback)
        self.raw_obs = np.zeros(shape + (self.state_dim,), dtype=np.float32)
        self.raw_next_obs = np.zeros(shape + (self.state_dim,), dtype=np.float32)
        self.env_actions = np.zeros(shape + (self.action_dim,), dtype=np.float32)
        self.task_rewards = np.zeros(shape, dtype=np.float32)
        self.step_dones = np.zeros(shape, dtype=bool)
        self.intrinsic_rewards = np.zeros(shape, dtype=np.float32)
        self.n_captured = 0
        # per-env in-progress episodes: lists of (k, D) / (k, A) chunks, spanning rollouts
        self._ep_states: List[List[np.ndarray]] = [[] for _ in range(self.n_envs)]
        self._ep_actions: List[List[np.ndarray]] = [[] for _ in range(self.n_envs)]
        self.last_intrinsic_stats: Dict[str, float] = {}
        self.last_mi_stats: Dict[str, float] = {}
        self.recent_episodes: Optional[Tuple[np.ndarray, np.ndarray]] = None

    # -- capture ---------------------------------------------------------------------
    def capture(self, raw_obs: np.ndarray, raw_next_obs: np.ndarray, env_actions: np.ndarray,
                task_rewards: np.ndarray, dones: np.ndarray) -> None:
        """Record one step of all envs: raw states (n_envs, D), the clipped env action
        (n_envs, A), the env's reward before SB3's timeout bootstrap (n_envs,), dones."""
        t = self.n_captured
        if t >= self.buffer_size:
            raise RuntimeError("more steps captured than the rollout buffer holds")
        self.raw_obs[t] = raw_obs
        self.raw_next_obs[t] = raw_next_obs
        self.env_actions[t] = np.asarray(env_actions, dtype=np.float32).reshape(
            self.n_envs, self.action_dim)
        self.task_rewards[t] = task_rewards
        self.step_dones[t] = dones
        self.n_captured = t + 1

    def reset(self) -> None:
        super().reset()
        if hasattr(self, "n_captured"):
            self.n_captured = 0

    # -- episodes --------------------------------------------------------------------
    def _completed_episodes(self) -> Dict[int, List[Tuple[np.ndarray, np.ndarray]]]:
        """Append this rollout to the per-env episode stores; pop the finished episodes,
        grouped by length T (:func:`misc.run.episodes.pop_completed`)."""
        n = self.n_captured
        return pop_completed(self._ep_states, self._ep_actions, self.raw_obs[:n],
                             self.env_actions[:n], self.step_dones[:n], self.raw_next_obs[:n])

    def _train_estimator(self, groups) -> Dict[str, float]:
        return train_on_episodes(self.intrinsic, groups, self.mi_epochs, self.mi_batch_episodes)

    def add_intrinsic_reward(self) -> None:
        """Steps 1-3 of the module docstring. Called by compute_returns_and_advantage."""
        n = self.n_captured
        if n != self.buffer_size:
            raise RuntimeError(f"rollout has {self.buffer_size} steps but {n} were captured; "
                               "use MISCPPO (its capture callback fills the raw data)")
        if self.w_task != 1.0:
            self.rewards += (self.w_task - 1.0) * self.task_rewards
        groups = self._completed_episodes()
        if groups:
            T = max(groups, key=lambda k: len(groups[k]))
            eps = groups[T]
            self.recent_episodes = (np.stack([e[0] for e in eps]), np.stack([e[1] for e in eps]))
        self.last_mi_stats = self._train_estimator(groups)
        if self.intrinsic is not None and self.w_intrinsic != 0.0:
            D, A = self.state_dim, self.action_dim
            r = self.intrinsic.reward(self.raw_obs.reshape(-1, D),
                                      self.raw_next_obs.reshape(-1, D),
                                      self.env_actions.reshape(-1, A))
            r = np.asarray(r, dtype=np.float32).reshape(self.buffer_size, self.n_envs)
            self.intrinsic_rewards[:] = r
            self.rewards += self.w_intrinsic * r
            self.last_intrinsic_stats = {"mean": float(r.mean()), "std": float(r.std()),
                                         "max": float(r.max())}

    def compute_returns_and_advantage(self, last_values: th.Tensor, dones: np.ndarray) -> None:
        self.add_intrinsic_reward()
        super().compute_returns_and_advantage(last_values, dones)


def _state_dim(observation_space, obs_key):
    space = observation_space[obs_key] if isinstance(observation_space, spaces.Dict) else \
        observation_space
    if obs_key is not None and not isinstance(observation_space, spaces.Dict):
        raise ValueError(f"obs_key={obs_key!r} given but the observation space is not a Dict")
    return int(np.prod(space.shape))


class IntrinsicRolloutBuffer(_IntrinsicRolloutMixin, RolloutBuffer):
    """RolloutBuffer whose rewards get ``w_task * task + w_intrinsic * intrinsic`` before GAE.

    Extra kwargs (through PPO's ``rollout_buffer_kwargs``): ``intrinsic``, ``w_task``,
    ``w_intrinsic``, ``obs_key`` (None for Box observations), ``mi_epochs``,
    ``mi_batch_episodes``.
    """

    def __init__(self, buffer_size, observation_space, action_space, device="auto",
                 gae_lambda=1.0, gamma=0.99, n_envs=1, *, intrinsic=None, w_task=1.0,
                 w_intrinsic=1.0, obs_key=None, mi_epochs=1, mi_batch_episodes=64):
        super().__init__(buffer_size, observation_space, action_space, device=device,
                         gae_lambda=gae_lambda, gamma=gamma, n_envs=n_envs)
        self._init_intrinsic(intrinsic, w_task, w_intrinsic, obs_key,
                             _state_dim(observation_space, obs_key),
                             int(np.prod(action_space.shape or (1,))), mi_epochs,
                             mi_batch_episodes)


class IntrinsicDictRolloutBuffer(_IntrinsicRolloutMixin, DictRolloutBuffer):
    """DictRolloutBuffer counterpart of :class:`IntrinsicRolloutBuffer` (Fetch Dict obs;
    the flat state is ``obs[obs_key]``)."""

    def __init__(self, buffer_size, observation_space, action_space, device="auto",
                 gae_lambda=1.0, gamma=0.99, n_envs=1, *, intrinsic=None, w_task=1.0,
                 w_intrinsic=1.0, obs_key="observation", mi_epochs=1, mi_batch_episodes=64):
        super().__init__(buffer_size, observation_space, action_space, device=device,
                         gae_lambda=gae_lambda, gamma=gamma, n_envs=n_envs)
        self._init_intrinsic(intrinsic, w_task, w_intrinsic, obs_key,
                             _state_dim(observation_space, obs_key),
                             int(np.prod(action_space.shape or (1,))), mi_epochs,
                             mi_batch_episodes)


class _CaptureCallback(BaseCallback):
    """Chained in front of the user's callback by MISCPPO.collect_rollouts: records the raw
    step data into the rollout buffer, then forwards every event to ``inner``."""

    def __init__(self, algo: "MISCPPO"):
        super().__init__(verbose=0)
        self.algo = algo
        self.inner: Optional[BaseCallback] = None
        self._raw_last: Optional[np.ndarray] = None

    def _raw_current_obs(self, obs=None) -> np.ndarray:
        """Raw flat states (n_envs, D) of the latest observation (``obs`` when given and
        there is no VecNormalize, else VecNormalize's original obs)."""
        vn = self.algo.get_vec_normalize_env()
        if vn is not None:
            obs = vn.get_original_obs()
        elif obs is None:
            obs = self.algo._last_obs
        return flat_states(obs, self.algo.obs_key).reshape(self.algo.n_envs, -1).copy()

    def _on_rollout_start(self) -> None:
        self._raw_last = self._raw_current_obs()
        if self.inner is not None:
            self.inner.on_rollout_start()

    def update_child_locals(self, locals_: Dict[str, Any]) -> None:
        if self.inner is not None:
            self.inner.update_locals(locals_)

    def _on_step(self) -> bool:
        loc = self.locals
        dones = np.asarray(loc["dones"], dtype=bool)
        raw_new, raw_next = raw_step_states(self.algo.get_vec_normalize_env(), loc["new_obs"],
                                            dones, loc["infos"], self.algo.obs_key,
                                            self.algo.n_envs)
        self.algo.rollout_buffer.capture(self._raw_last, raw_next, loc["clipped_actions"],
                                         np.asarray(loc["rewards"], dtype=np.float32), dones)
        self._raw_last = raw_new
        return self.inner.on_step() if self.inner is not None else True

    def _on_rollout_end(self) -> None:
        if self.inner is not None:
            self.inner.on_rollout_end()


class MISCPPO(PPO):
    """PPO whose rewards are ``w_task * task + w_intrinsic * intrinsic`` (added before GAE).

    :param intrinsic: an IntrinsicReward (or None: plain PPO with ``w_task`` scaling)
    :param w_task, w_intrinsic: weights of the task and intrinsic rewards
    :param obs_key: key of the flat state in Dict observations (None: Box observations;
        default: ``env.unwrapped.obs_key`` when it can be read, else "observation" for
        Dict spaces)
    :param mi_epochs: passes over each rollout's completed episodes per iteration
    :param mi_batch_episodes: episodes per estimator step
    The estimator is not part of the saved .zip; pass ``intrinsic=`` to :meth:`load`.
    """

    def __init__(self, policy, env, *, intrinsic: Optional[IntrinsicReward] = None,
                 w_task: float = 1.0, w_intrinsic: float = 1.0, obs_key: Optional[str] = "auto",
                 mi_epochs: int = 1, mi_batch_episodes: int = 64, **kwargs):
        self.intrinsic = intrinsic
        self.w_task = float(w_task)
        self.w_intrinsic = float(w_intrinsic)
        self.obs_key = obs_key
        self.mi_epochs = int(mi_epochs)
        self.mi_batch_episodes = int(mi_batch_episodes)
        self._capture: Optional[_CaptureCallback] = None
        super().__init__(policy, env, **kwargs)

    def _excluded_save_params(self) -> List[str]:
        return super()._excluded_save_params() + ["intrinsic", "_capture"]

    def _setup_model(self) -> None:
        if self.obs_key == "auto":
            self.obs_key = _guess_obs_key(self.env, self.observation_space)
        dict_obs = isinstance(self.observation_space, spaces.Dict)
        self.rollout_buffer_class = IntrinsicDictRolloutBuffer if dict_obs else \
            IntrinsicRolloutBuffer
        self.rollout_buffer_kwargs = {"intrinsic": self.intrinsic, "w_task": self.w_task,
                                      "w_intrinsic": self.w_intrinsic, "obs_key": self.obs_key,
                                      "mi_epochs": self.mi_epochs,
                                      "mi_batch_episodes": self.mi_batch_episodes}
        super()._setup_model()
        # do not pickle the estimator inside the model's data
        self.rollout_buffer_kwargs = {}

    def set_intrinsic(self, intrinsic: Optional[IntrinsicReward]) -> None:
        self.intrinsic = intrinsic
        self.rollout_buffer.intrinsic = intrinsic

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps) -> bool:
        if self._capture is None:
            self._capture = _CaptureCallback(self)
            self._capture.init_callback(self)
        self._capture.inner = callback
        return super().collect_rollouts(env, self._capture, rollout_buffer, n_rollout_steps)

    def train(self) -> None:
        buf = self.rollout_buffer
        for k, v in buf.last_intrinsic_stats.items():
            self.logger.record(f"misc/mi_reward_{k}", v)
        for k, v in buf.last_mi_stats.items():
            self.logger.record(f"misc/{k}", v)
        self.logger.record("misc/task_reward_mean", float(buf.task_rewards.mean()))
        super().train()


def _guess_obs_key(env, observation_space) -> Optional[str]:
    if not isinstance(observation_space, spaces.Dict):
        return None
    key = None
    try:
        key = env.get_attr("obs_key")[0] if env is not None else None
    except Exception:  # attribute not reachable through the wrappers
        key = None
    if key is None:
        key = "observation" if "observation" in observation_space.spaces else None
    return key


def make_ppo_model(env, *, intrinsic: Optional[IntrinsicReward] = None, w_task: float = 1.0,
                   w_intrinsic: float = 1.0, seed: int = 0, tensorboard_log: Optional[str] = None,
                   **algo_kwargs) -> MISCPPO:
    """A :class:`MISCPPO` on ``env`` (a VecEnv). ``algo_kwargs`` override SB3's defaults
    (pass ``**PAPER_PPO`` for the paper's set-up); ``policy`` defaults to MlpPolicy /
    MultiInputPolicy by observation space; ``batch_size`` is clamped to the rollout size
    ``n_steps * n_envs``; ``policy_kwargs["activation_fn"]`` may be a name; ``net_arch``
    is a shorthand for ``policy_kwargs["net_arch"]``."""
    kw = copy.deepcopy(dict(algo_kwargs))
    policy = kw.pop("policy", None) or ("MultiInputPolicy"
                                        if isinstance(env.observation_space, spaces.Dict)
                                        else "MlpPolicy")
    kw["policy_kwargs"] = resolve_policy_kwargs(kw.get("policy_kwargs"))
    if "net_arch" in kw:  # same shorthand as make_offpolicy_model
        kw["policy_kwargs"]["net_arch"] = kw.pop("net_arch")
    n_steps = int(kw.get("n_steps", 2048))
    rollout = n_steps * env.num_envs
    if int(kw.get("batch_size", 64)) > rollout:
        kw["batch_size"] = rollout
    return MISCPPO(policy, env, intrinsic=intrinsic, w_task=w_task, w_intrinsic=w_intrinsic, seed=seed,
                   tensorboard_log=tensorboard_log, **kw)


__all__ = ["PAPER_PPO", "MISCPPO", "IntrinsicRolloutBuffer", "IntrinsicDictRolloutBuffer",
           "RawTerminalObservation", "raw_step_states", "make_ppo_model", "resolve_policy_kwargs"]
