"""The env factory of the trainers: one env with the training wrappers, the vectorised
training envs and their observation normaliser, and a probe of an env's layout."""
from __future__ import annotations

from typing import Any, List, Optional, Tuple

import gymnasium as gym
from gymnasium import spaces
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import bullet_envs  # noqa: F401  (registers the env ids)
from misc.configuration.config import TrainConfig
from misc.run.wrappers import RawTerminalObservation
from misc.configuration.plan import method_env_wrapper as method_wrapper

RAW_OBS_CLIP = 200.0


def _has_goal(space) -> bool:
    return isinstance(space, spaces.Dict) and "desired_goal" in space.spaces


def _all_box(space) -> bool:
    if isinstance(space, spaces.Dict):
        return all(isinstance(s, spaces.Box) for s in space.spaces.values())
    return isinstance(space, spaces.Box)


def make_env(cfg: TrainConfig, seed: Optional[int] = None, render_mode: Optional[str] = None,
             monitor: bool = True, **env_kwargs) -> gym.Env:
    """One env with the training wrappers: the reward method's own wrapper if it has one
    (:func:`method_wrapper`: DIAYN's skills), Monitor, ZeroGoalWrapper (when ``zero_goals``
    and the env has a ``desired_goal``; without one there is no goal to hide) and
    ClipObservation to [-200, 200] (Box / Dict-of-Box observations)."""
    from misc.run.wrappers import ClipObservation, ZeroGoalWrapper

    if render_mode is not None:
        env_kwargs["render_mode"] = render_mode
    env = gym.make(cfg.env_id, **env_kwargs)
    wrap = method_wrapper(cfg)
    if wrap is not None:
        env = wrap(env)
    if monitor:
        env = Monitor(env)
    if cfg.zero_goals and _has_goal(env.observation_space):
        env = ZeroGoalWrapper(env)
    if _all_box(env.observation_space) and not _is_image(env.observation_space):
        env = ClipObservation(env, -RAW_OBS_CLIP, RAW_OBS_CLIP)
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env


def _is_image(space) -> bool:
    boxes = space.spaces.values() if isinstance(space, spaces.Dict) else [space]
    return any(len(b.shape) >= 3 for b in boxes if isinstance(b, spaces.Box))


def probe_env(cfg: TrainConfig) -> Tuple[Any, Optional[str], Optional[int]]:
    """``(obs_layout, obs_key, action_dim)`` of the config's env (made once, closed; with
    the method's wrapper, whose layout it reports): three of its
    :class:`misc.configuration.plan.EnvFacts`."""
    from misc.configuration.plan import probe_env as env_facts

    facts = env_facts(cfg)
    return facts.layout, facts.obs_key, facts.action_dim


def make_vec_env(cfg: TrainConfig):
    """``n_envs`` training envs (Dummy/Subproc), RawTerminalObservation on top. Not normalised."""
    fns = [(lambda i=i: make_env(cfg)) for i in range(cfg.n_envs)]
    venv = SubprocVecEnv(fns) if cfg.vec_env == "subproc" and cfg.n_envs > 1 else DummyVecEnv(fns)
    venv.seed(cfg.seed)
    return RawTerminalObservation(venv)


def _norm_keys(space) -> Optional[List[str]]:
    if not isinstance(space, spaces.Dict):
        return None
    return [k for k, s in space.spaces.items() if isinstance(s, spaces.Box) and len(s.shape) == 1]


def normalize(venv, cfg: TrainConfig):
    """VecNormalize of observations only (rewards untouched: the paper's set-up and the
    intrinsic reward is added later anyway), clipped to ``cfg.clip_obs``, with the
    original's std floor of 0.01 (:class:`~misc.run.wrappers.FlooredVecNormalize`)."""
    if not cfg.norm_obs:
        return venv
    from misc.run.wrappers import STD_FLOOR, FlooredVecNormalize

    return FlooredVecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=cfg.clip_obs,
                               norm_obs_keys=_norm_keys(venv.observation_space),
                               std_floor=STD_FLOOR)


__all__ = ["make_env", "probe_env", "method_wrapper", "make_vec_env", "normalize", "RAW_OBS_CLIP"]
