"""A run directory loaded for inference (``misc eval``, ``misc video``, ``--policy-from``):
config, policy, intrinsic reward and normaliser of one checkpoint, read without running
any code from the directory (:mod:`misc.run.checkpoint`)."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Union

import numpy as np

from misc.run.checkpoint import (checkpoint_file, find_checkpoint, latest_checkpoint, load_config,
                             load_intrinsic, read_state)
from misc.run.envs import make_env
from misc.run.intrinsic import template_for
from misc.configuration.plan import probe_env


#: how many times load_run takes the newest checkpoint again when a training run pruned
#: the one it was reading
PRUNE_RETRIES = 3


@dataclass
class LoadedRun:
    """A run loaded for inference: ``predict(obs)`` on raw single-env observations."""

    run_dir: Path
    checkpoint: Path
    state: Dict[str, Any]
    config: Any
    model: Any
    intrinsic: Any = None
    normalizer: Any = None
    env_kwargs: Dict[str, Any] = field(default_factory=dict)

    @property
    def step(self) -> int:
        return int(self.state["step"])

    def predict(self, obs) -> np.ndarray:
        """Deterministic action for one raw observation of ``make_env()``'s env."""
        if self.normalizer is not None:
            obs = self.normalizer.normalize_obs(obs)
        action, _ = self.model.predict(obs, deterministic=True)
        return action

    def make_env(self, render_mode: Optional[str] = None, **env_kwargs):
        """A single env with the training wrappers (zero goals, observation clipping,
        Monitor); ``env_kwargs`` go to ``gym.make``."""
        return make_env(self.config, render_mode=render_mode, **env_kwargs)

    def policy(self) -> Callable[[Any], np.ndarray]:
        return self.predict


def load_run(run_dir: Union[str, Path], which: Union[str, int] = "latest",
             device: str = "cpu", trust_pickles: bool = False) -> LoadedRun:
    """Load config, model, intrinsic reward and normaliser of a run's checkpoint, without
    unpickling anything (see the module docstring; ``trust_pickles`` admits the pickled
    files of older versions).

    ``which="latest"`` on a run that is still training: when the trainer prunes the
    checkpoint while it is read, the newest one is read instead (a checkpoint named or
    given by step is never swapped).

    Raises FileNotFoundError (missing run dir, config, checkpoint or checkpoint file)
    or ValueError (a corrupt or unsafe file, an estimator that does not fit the env)."""
    run_dir = Path(run_dir)
    cfg = load_config(run_dir)
    for attempt in range(PRUNE_RETRIES + 1):
        ckpt = find_checkpoint(run_dir, which)
        seen = _inode(ckpt)
        try:
            return _load_checkpoint(run_dir, ckpt, cfg, device, trust_pickles)
        except (FileNotFoundError, ValueError):
            # a run still training prunes old checkpoints (keep_checkpoints) and replaces
            # a checkpoint saved again at the same step: when the one being read was
            # replaced meanwhile, read the newest instead
            newest = latest_checkpoint(run_dir)
            if which not in ("latest", "last") or attempt == PRUNE_RETRIES or newest is None \
                    or (newest == ckpt and _inode(newest) == seen):
                raise
    raise AssertionError("unreachable")  # pragma: no cover


def _inode(path: Path):
    try:
        return os.stat(path).st_ino
    except OSError:
        return None


def _load_checkpoint(run_dir: Path, ckpt: Path, cfg, device: str,
                     trust_pickles: bool) -> LoadedRun:
    """The estimator (frozen, bound to the env's layout) and the policy of the engine that
    wrote the checkpoint (``engine.load_policy``, :mod:`misc.configuration.engines`)."""
    from misc.configuration.engines import checkpoint_engine, get_engine

    state = read_state(ckpt)
    engine = get_engine(checkpoint_engine(state))
    intrinsic = facts = None
    epath = checkpoint_file(ckpt, state, "estimator")
    if epath is not None:
        facts = probe_env(cfg)
        intrinsic = load_intrinsic(epath, state.get("intrinsic_class"), facts.layout,
                                   facts.action_dim,
                                   template=template_for(cfg, facts.layout, facts.action_dim),
                                   trust_pickles=trust_pickles)
        intrinsic.freeze()
    model, normalizer = engine.load_policy(cfg, ckpt, state, facts=facts, intrinsic=intrinsic,
                                           device=device, trust_pickles=trust_pickles)
    return LoadedRun(run_dir=run_dir, checkpoint=ckpt, state=state, config=cfg, model=model,
                     intrinsic=intrinsic, normalizer=normalizer)


__all__ = ["LoadedRun", "load_run"]
