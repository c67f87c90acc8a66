"""The SB3 engine (``engine: sb3``): stable-baselines3's algorithms (DDPG, TD3, SAC with
HER, PPO) with the package's intrinsic rewards (:mod:`misc.sb3.trainer`), behind the engine
protocol of :mod:`misc.configuration.engines`.

This module is light (the trainer, stable-baselines3 and torch are imported when a run
trains or loads), so that resolving a config does not import them.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Tuple

from misc.core.presets import paper_algo_kwargs

NAME = "sb3"


class SB3Engine:
    name = NAME
    summary = "stable-baselines3: every algorithm (DDPG, TD3, SAC, PPO), HER"

    def default_for(self, cfg) -> bool:
        return True

    def paper_algo_kwargs(self, algo: str) -> Dict[str, Any]:
        return paper_algo_kwargs(algo)

    def configure(self, cfg) -> None:
        """``algo_kwargs`` go to the SB3 model as given (misc.sb3.build)."""

    def check(self, plan) -> None:
        """Every algorithm, HER and env the config rules admit (misc.configuration.config)."""

    def train(self, plan, *, resume: bool = True, progress: bool = True, restart: bool = False,
              trust_pickles: bool = False) -> Path:
        from misc.sb3.trainer import train

        return train(plan, resume=resume, progress=progress, restart=restart,
                     trust_pickles=trust_pickles)

    def load_policy(self, cfg, ckpt: Path, state: Dict[str, Any], *, facts=None, intrinsic=None,
                    device: str = "cpu", trust_pickles: bool = False) -> Tuple[Any, Any]:
        from misc.sb3.trainer import load_policy

        return load_policy(cfg, ckpt, state, facts=facts, intrinsic=intrinsic, device=device,
                           trust_pickles=trust_pickles)

    def export_policy(self, cfg, ckpt: Path, state: Dict[str, Any], out_dir: Path) -> Dict[str, Any]:
        """``model.zip`` with the policy's weights alone (DDPG/TD3/SAC: the actor; PPO: the
        whole policy), no optimiser states (:func:`misc.sb3.build.export_model`)."""
        from misc.sb3.build import export_model

        return export_model(ckpt, state, cfg, out_dir)


ENGINE = SB3Engine()

__all__ = ["ENGINE", "SB3Engine", "NAME"]
