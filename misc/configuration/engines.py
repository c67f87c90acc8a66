"""Training engines by name: ``engine:`` in a config, ``misc train --engine NAME``.

An engine trains a run plan (:class:`misc.configuration.plan.RunPlan`: the resolved config, its reward
mode and estimators, the env facts) into its run directory and loads the policy of its
checkpoints back. It is an object with the methods of :class:`Engine`; the trainer
(:func:`misc.run.train.train`) and the loader (:func:`misc.run.runs.load_run`) only ever call
those, so engines never import each other.

The built-in engines are listed in :data:`BUILTIN` (name -> the module whose ``ENGINE``
is the engine object), imported on first use, so that listing the names (``misc train
--help``, config checks) imports nothing heavy. Adding a built-in engine is its folder
(``misc/NAME/engine.py`` defining ``ENGINE``) plus one line in :data:`BUILTIN`. Code of
your own registers an engine in Python, before training::

    from misc.configuration.engines import register_engine
    register_engine("mine", MyEngine())
"""
from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any, Dict, Protocol, Tuple, runtime_checkable

#: the built-in engines: name -> the module that defines ``ENGINE`` (imported on first use).
#: The first one whose ``default_for(cfg)`` is true trains a config that names no engine.
BUILTIN: Dict[str, str] = {
    "lean": "misc.lean.engine",   # the original's DDPG schedule in one process (fast)
    "sb3": "misc.sb3.engine",     # stable-baselines3: every algorithm, HER, PPO
    "lean-ppo": "misc.lean.ppo_engine",  # SB3's PPO in one process (never the default)
}

#: the engine of a checkpoint whose state.json names none (the SB3 engine never wrote one)
UNNAMED_CHECKPOINT_ENGINE = "sb3"

_ENGINES: Dict[str, "Engine"] = {}


@runtime_checkable
class Engine(Protocol):
    """What an engine provides.

    * ``name``: its registry name (``engine:`` in configs); ``summary``: one line for
      ``--help``.
    * ``default_for(cfg)``: whether it trains ``cfg`` when the config names no engine
      (asked of the built-in engines in the order of :data:`BUILTIN`).
    * ``paper_algo_kwargs(algo)``: the paper's settings of ``algo`` on this engine (preset
      ``paper``).
    * ``configure(cfg)``: called by :meth:`misc.configuration.config.TrainConfig.resolve` on the config
      being resolved: records the engine's settings in ``cfg.algo_kwargs`` (every setting,
      defaults filled) and refuses settings it does not know.
    * ``check(plan)``: the engine's own rules (ValueError naming what it cannot do), run on
      every plan before a run directory is opened.
    * ``train(plan, resume=, progress=, restart=, trust_pickles=)``: trains the plan into
      ``plan.config.run_dir`` and returns that directory.
    * ``load_policy(cfg, ckpt, state, facts=, intrinsic=, device=, trust_pickles=)``: the
      policy of checkpoint ``ckpt`` (``state``: its state.json) of a run of ``cfg``, as
      ``(model, normalizer)``: ``model.predict(obs, deterministic=True)`` returns
      ``(action, _)`` for one observation, normalised first by ``normalizer`` when it is
      not None. ``facts``: the env facts (:class:`misc.configuration.plan.EnvFacts`) when the caller
      has them (else None), ``intrinsic``: the run's estimator, already loaded (or None).
    * ``export_policy(cfg, ckpt, state, out_dir)`` (optional; ``misc export`` refuses the
      runs of an engine without it): writes into the folder ``out_dir`` the policy file of
      checkpoint ``ckpt`` with only what ``load_policy`` needs to act (no optimiser
      states), and returns ``{"file": name, "holds": what it holds, "whole": whether
      every network of the policy is in it, "left_out": [what was left out]}`` plus
      anything its ``load_policy`` reads back from ``state["export"]["policy"]``
      (:mod:`misc.run.export`).
    """

    name: str
    summary: str

    def default_for(self, cfg) -> bool: ...

    def paper_algo_kwargs(self, algo: str) -> Dict[str, Any]: ...

    def configure(self, cfg) -> None: ...

    def check(self, plan) -> None: ...

    def train(self, plan, *, resume: bool = True, progress: bool = True, restart: bool = False,
              trust_pickles: bool = False) -> Path: ...

    def load_policy(self, cfg, ckpt: Path, state: Dict[str, Any], *, facts=None, intrinsic=None,
                    device: str = "cpu", trust_pickles: bool = False) -> Tuple[Any, Any]: ...


def register_engine(name: str, engine: Engine, replace: bool = False) -> Engine:
    """Make ``engine`` available as ``name`` (``engine: NAME``, ``--engine NAME``).
    ValueError for a name that is taken (unless ``replace``) or an object that lacks a
    method of :class:`Engine`."""
    if not isinstance(name, str) or not name or name.strip() != name:
        raise ValueError(f"an engine name is a non-empty string, got {name!r}")
    missing = [m for m in ("default_for", "paper_algo_kwargs", "configure", "check", "train",
                           "load_policy") if not callable(getattr(engine, m, None))]
    if missing:
        raise ValueError(f"engine {name!r} lacks {', '.join(missing)} (see misc.configuration.engines.Engine)")
    taken = name in BUILTIN or (name in _ENGINES and _ENGINES[name] is not engine)
    if taken and not replace:
        raise ValueError(f"engine name {name!r} is taken")
    _ENGINES[name] = engine
    return engine


def unregister_engine(name: str) -> None:
    """Remove an engine registered with :func:`register_engine` (a built-in one comes back
    from :data:`BUILTIN` on next use)."""
    _ENGINES.pop(name, None)


def engine_names() -> Tuple[str, ...]:
    """Every engine name: the built-in ones, then those registered in this process (no
    engine module is imported)."""
    return tuple(BUILTIN) + tuple(sorted(n for n in _ENGINES if n not in BUILTIN))


def get_engine(name: str) -> Engine:
    """The engine called ``name`` (a built-in one is imported on first use); ValueError
    listing the valid names."""
    if name not in _ENGINES and name in BUILTIN:
        module = importlib.import_module(BUILTIN[name])
        _ENGINES.setdefault(name, module.ENGINE)
    if name not in _ENGINES:
        raise ValueError(f"unknown engine {name!r}; choose one of {', '.join(engine_names())}")
    return _ENGINES[name]


def default_engine(cfg) -> str:
    """The engine of a config that names none: the first built-in engine whose
    ``default_for(cfg)`` is true (the last built-in one otherwise)."""
    for name in BUILTIN:
        if get_engine(name).default_for(cfg):
            return name
    return list(BUILTIN)[-1]


def checkpoint_engine(state: Dict[str, Any]) -> str:
    """The engine name a checkpoint's state.json records (:data:`UNNAMED_CHECKPOINT_ENGINE`
    when it records none)."""
    return state.get("engine", UNNAMED_CHECKPOINT_ENGINE)


__all__ = ["Engine", "BUILTIN", "UNNAMED_CHECKPOINT_ENGINE", "register_engine", "unregister_engine",
           "engine_names", "get_engine", "default_engine", "checkpoint_engine"]
