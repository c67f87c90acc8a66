"""The lean engine (``engine: lean``): the original implementation's DDPG schedule in one
process (:mod:`misc.lean.trainer`), behind the engine protocol of :mod:`misc.configuration.engines`.

This module is light (the trainer, torch included, is imported when a run trains or
loads), so that resolving a config does not import torch.
"""
from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Dict, Tuple

from misc.lean.settings import ENGINE_NAME as NAME
from misc.core.presets import PAPER_LEAN_DDPG


class LeanEngine:
    name = NAME
    summary = "the original's DDPG schedule in one process, fast (default for DDPG without HER)"

    def default_for(self, cfg) -> bool:
        return cfg.algo == "ddpg" and not cfg.her

    def paper_algo_kwargs(self, algo: str) -> Dict[str, Any]:
        return copy.deepcopy(PAPER_LEAN_DDPG)

    def configure(self, cfg) -> None:
        """Every setting of the engine is recorded (defaults are the paper's); unknown or
        bad ones are refused (:class:`misc.lean.settings.LeanDDPGSettings`)."""
        from misc.lean.settings import LeanDDPGSettings, merge_settings

        cfg.algo_kwargs = merge_settings(self.paper_algo_kwargs(cfg.algo), cfg.algo_kwargs)
        LeanDDPGSettings.from_kwargs(cfg.algo_kwargs)

    def check(self, plan) -> None:
        """DDPG without HER, observations normalised, the engine's settings, and an env it
        can step (:func:`misc.lean.trainer.check_plan`)."""
        cfg = plan.config
        if cfg.algo != "ddpg" or cfg.her:
            raise ValueError(f"engine 'lean' trains DDPG without HER only (got algo {cfg.algo!r}"
                             f"{', her' if cfg.her else ''}); use engine 'sb3'")
        from misc.lean.trainer import check_plan

        check_plan(plan)

    def train(self, plan, *, resume: bool = True, progress: bool = True, restart: bool = False,
              trust_pickles: bool = False) -> Path:
        from misc.lean.trainer import train

        return train(plan, resume=resume, progress=progress, restart=restart)

    def load_policy(self, cfg, ckpt: Path, state: Dict[str, Any], *, facts=None, intrinsic=None,
                    device: str = "cpu", trust_pickles: bool = False) -> Tuple[Any, Any]:
        """The lean policy normalises its own inputs: no separate normaliser."""
        from misc.run import checkpoint as ck
        from misc.lean.trainer import load_policy

        path = ck.checkpoint_file(ckpt, state, "model")
        if path is None:  # e.g. a run exported with its estimator only
            raise ValueError(f"checkpoint {ckpt} names no model file (agent.pt): its policy "
                             "cannot be loaded")
        return load_policy(cfg, path, device=device, facts=facts), None

    def export_policy(self, cfg, ckpt: Path, state: Dict[str, Any], out_dir: Path) -> Dict[str, Any]:
        """``agent.pt`` with the actor and the normalisers only
        (:func:`misc.lean.trainer.export_agent`)."""
        from misc.run import checkpoint as ck
        from misc.lean.trainer import export_agent

        return export_agent(ck.checkpoint_file(ckpt, state, "model"), out_dir)


ENGINE = LeanEngine()

__all__ = ["ENGINE", "LeanEngine", "NAME"]
