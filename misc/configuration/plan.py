"""A run resolved once: :func:`make_plan` turns a :class:`~misc.configuration.config.TrainConfig` into
an immutable :class:`RunPlan`, which the trainer hands to the run's engine
(:mod:`misc.configuration.engines`).

``make_plan`` resolves the config (:meth:`~misc.configuration.config.TrainConfig.resolve`, once), checks
its device, makes its env once to read the facts every engine needs (:class:`EnvFacts`:
layout, observation key, action and goal sizes, horizon, the best task reward, physics
version), records the physics version the run is trained on (``physics_version``: a
record, a given value other than the env's is refused,
:func:`misc.configuration.physics.check_recorded`), checks the config against them
(:meth:`~misc.configuration.config.TrainConfig.validate_env`), looks up the reward
mode and the method's spec and settings once, describes the estimators to build or load
(:class:`EstimatorPlan`: what, from where, what for), and runs the engine's own rules
(``engine.check(plan)``). An engine builds the estimators of a plan with
:func:`misc.run.intrinsic.build_estimators`.

This module imports nothing heavy at import time and does not import :mod:`misc.configuration.config`
(which uses it in :meth:`~misc.configuration.config.TrainConfig.validate`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, FrozenSet, Optional, Tuple

from misc.configuration.modes import FRESH, FROM_RUN, NONE, RewardMode, get_mode

#: what an estimator of a run is for (:attr:`EstimatorPlan.role`)
REWARD, PRIORITY, LOGGED = "reward", "priority", "logged"


# ------------------------------------------------------------------------- env facts
@dataclass(frozen=True)
class EnvFacts:
    """What the engines need to know about a run's env, read once from one env (with the
    reward method's wrapper: DIAYN's skills), which is closed again."""

    env_id: str
    observation_space: Any
    action_space: Any
    layout: Any                  # bullet_envs.layout.ObsLayout of the flat state, or None
    obs_key: Optional[str]       # env.unwrapped.obs_key: the flat state's key of a Dict observation
    action_dim: Optional[int]    # the action's size (None: not a Box)
    goal_dim: int                # the size of desired_goal (0: the env has none)
    horizon: Optional[int]       # the registered max_episode_steps (None: not fixed)
    task_high: Optional[float]   # the best per-step task reward when known (Fetch: 0), else None
    physics_version: Optional[int] = None  # env.unwrapped.physics_version (None: not versioned)

    @property
    def has_goal(self) -> bool:
        return self.goal_dim > 0


def probe_env_id(env_id: str, wrap: Optional[Callable[[Any], Any]] = None,
                 checked: bool = False) -> EnvFacts:
    """The :class:`EnvFacts` of ``env_id`` (one env made, wrapped with ``wrap`` when given,
    closed). ``checked``: a failure to make the env is a ValueError naming it."""
    import math

    import gymnasium as gym
    from gymnasium import spaces

    import bullet_envs  # noqa: F401  (registers the env ids)
    from bullet_envs.skills import obs_layout_of

    try:
        env = gym.make(env_id)
    except (gym.error.Error, ImportError) as e:
        if not checked:
            raise
        raise ValueError(f"cannot make env {env_id}: {e}") from e
    try:
        if wrap is not None:
            env = wrap(env)
        space, act = env.observation_space, env.action_space
        goal_dim = 0
        if isinstance(space, spaces.Dict) and "desired_goal" in space.spaces:
            goal_dim = int(math.prod(space["desired_goal"].shape))
        from bullet_envs.fetch.base import FetchEnv

        horizon = getattr(env.spec, "max_episode_steps", None)
        from misc.configuration.physics import env_physics_version

        return EnvFacts(
            env_id=env_id, observation_space=space, action_space=act,
            layout=obs_layout_of(env), obs_key=getattr(env.unwrapped, "obs_key", None),
            action_dim=int(math.prod(act.shape)) if act.shape else None, goal_dim=goal_dim,
            horizon=int(horizon) if horizon else None,
            task_high=0.0 if isinstance(env.unwrapped, FetchEnv) else None,
            physics_version=env_physics_version(env, env_id))
    finally:
        env.close()


def env_wrapper(method_spec, settings) -> Optional[Callable[[Any], Any]]:
    """``env -> env``: the wrapper a method puts on every env of its runs (its RewardSpec's
    ``wrap_env`` with its settings; DIAYN: the skills), or None."""
    if method_spec is None or method_spec.wrap_env is None:
        return None
    return lambda env: method_spec.wrap_env(env, settings)


def method_of(cfg, mode: Optional[RewardMode] = None) -> Tuple[Any, Any]:
    """``(RewardSpec, settings)`` of the method ``cfg``'s reward mode trains (its settings
    from ``cfg.intrinsic``), or ``(None, None)``: the task reward, MISC, a frozen estimator."""
    mode = mode if mode is not None else get_mode(cfg.reward)
    if mode.method in (None, "misc"):
        return None, None
    from misc.rewards.registry import spec

    method_spec = spec(mode.method)
    return method_spec, method_spec.make_settings(cfg.intrinsic)


def method_env_wrapper(cfg, mode: Optional[RewardMode] = None) -> Optional[Callable[[Any], Any]]:
    """The env wrapper of ``cfg``'s reward method (:func:`env_wrapper`; the settings are
    only read for a method that has one), or None."""
    mode = mode if mode is not None else get_mode(cfg.reward)
    if mode.method in (None, "misc"):
        return None
    from misc.rewards.registry import spec

    method_spec = spec(mode.method)
    if method_spec.wrap_env is None:
        return None
    return env_wrapper(method_spec, method_spec.make_settings(cfg.intrinsic))


def probe_env(cfg, checked: bool = False) -> EnvFacts:
    """The :class:`EnvFacts` of ``cfg``'s env, with its reward method's wrapper."""
    return probe_env_id(cfg.env_id, method_env_wrapper(cfg), checked=checked)


# ------------------------------------------------------------------------- estimators
@dataclass(frozen=True)
class EstimatorPlan:
    """The intrinsic reward a run builds or loads, and what it is for.

    ``kind``: ``none``, ``fresh`` (built and trained online) or ``from_run`` (the estimator
    of the run ``source`` loaded and frozen; misc-f: only if that run has one, unless it is
    weighted). ``method``: the registry name of a fresh one (``misc``, ``icm``, ...; the
    class of ``intrinsic.cls``). ``role``: ``reward`` (a term of the reward, weight
    ``w_intrinsic``), ``priority`` (episode priorities only: misc-p) or ``logged`` (not
    part of the reward: ``w_intrinsic`` 0, its MI is still logged). ``needs``: what the
    method needs of the run (:data:`misc.rewards.registry.NEEDS`: goal, skill, ...).
    ``per``: transitions are replayed by TD-error priority (reward per)."""

    kind: str = NONE
    method: Optional[str] = None
    source: Optional[str] = None
    role: str = LOGGED
    trains: bool = False
    needs: FrozenSet[str] = field(default_factory=frozenset)
    per: bool = False

    def split(self, intrinsic) -> Tuple[Any, Any]:
        """``(reward_estimator, priority_estimator)`` of the built ``intrinsic``."""
        if self.role == PRIORITY:
            return None, intrinsic
        if self.role == LOGGED:
            return None, None
        return intrinsic, None


def estimator_plan(cfg, mode: Optional[RewardMode] = None) -> EstimatorPlan:
    """The :class:`EstimatorPlan` of a resolved config (its reward mode looked up unless
    given)."""
    mode = mode if mode is not None else get_mode(cfg.reward)
    method = source = None
    needs: FrozenSet[str] = frozenset()
    if mode.intrinsic == FRESH:
        method = mode.method
        cls = (cfg.intrinsic or {}).get("cls")
        if method == "misc" and cls is not None:
            from misc.rewards.registry import canonical_name

            try:
                method = canonical_name(cls)
            except ValueError:  # not registered in this process: its building says so
                method = str(cls)
        elif method not in (None, "misc"):
            from misc.rewards.registry import spec

            needs = frozenset(spec(method).needs)
    elif mode.intrinsic == FROM_RUN:
        source = getattr(cfg, mode.source)
    if mode.priority_only:
        role = PRIORITY
    elif cfg.w_intrinsic == 0.0:
        role = LOGGED
    else:
        role = REWARD
    return EstimatorPlan(kind=mode.intrinsic, method=method, source=source, role=role,
                         trains=mode.trains_intrinsic, needs=needs, per=mode.prioritised)


# ------------------------------------------------------------------------------- plan
@dataclass(frozen=True)
class RunPlan:
    """One run, resolved once (see the module docstring). ``config`` is the resolved
    TrainConfig (engines read it, never change it); ``mode`` its reward mode;
    ``method_spec`` / ``settings`` the RewardSpec of the method it trains and that
    method's settings (None for the task reward, MISC and frozen estimators); ``env`` the
    env facts; ``env_wrapper`` the method's env wrapper (or None); ``estimators`` what to
    build or load."""

    config: Any
    engine: str
    mode: RewardMode
    env: EnvFacts
    estimators: EstimatorPlan
    method_spec: Any = None
    settings: Any = None
    env_wrapper: Optional[Callable[[Any], Any]] = None

    @property
    def device(self) -> str:
        """The torch device of the run (``auto``: cuda when available, else cpu)."""
        return resolve_device(self.config.device)


def resolve_device(device: str) -> str:
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def make_plan(cfg, *, resolved: bool = False) -> RunPlan:
    """The :class:`RunPlan` of ``cfg`` (see the module docstring). ``resolved``: ``cfg`` is
    already the result of :meth:`~misc.configuration.config.TrainConfig.resolve` (it is not resolved
    again, and its method settings are recorded in it). ValueError for anything the run
    cannot do."""
    from misc.configuration.engines import get_engine

    if not resolved:
        cfg = cfg.resolve()
    cfg.check_device()
    mode = get_mode(cfg.reward)
    wrap = method_env_wrapper(cfg, mode)  # the method's own env wrapper (DIAYN: skills)
    facts = probe_env_id(cfg.env_id, wrap, checked=True)
    from misc.configuration.physics import check_recorded

    check_recorded(cfg, facts.physics_version)  # the physics the run records (not a setting)
    cfg.validate_env(facts)
    method_spec, settings = method_of(cfg, mode)
    plan = RunPlan(config=cfg, engine=cfg.engine, mode=mode, env=facts,
                   estimators=estimator_plan(cfg, mode), method_spec=method_spec,
                   settings=settings, env_wrapper=wrap)
    get_engine(cfg.engine).check(plan)
    return plan


__all__ = ["RunPlan", "EnvFacts", "EstimatorPlan", "make_plan", "estimator_plan", "probe_env",
           "method_of", "method_env_wrapper", "env_wrapper",
           "probe_env_id", "resolve_device", "REWARD", "PRIORITY", "LOGGED"]
