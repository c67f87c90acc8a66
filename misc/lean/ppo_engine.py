"""The lean PPO engine (``engine: lean-ppo``): SB3's PPO schedule in one process
(:mod:`misc.lean.ppo_trainer`), behind the engine protocol of :mod:`misc.configuration.engines`. It is
never the default (the SB3 engine trains PPO configs that name no engine): ask for it with
``engine: lean-ppo`` / ``misc train --engine lean-ppo --algo ppo``.

This module is light (the trainer, torch included, is imported when a run is checked,
trains or loads), so that resolving a config does not import torch.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Tuple

from misc.core.presets import paper_algo_kwargs

NAME = "lean-ppo"  # misc.lean.ppo_trainer.ENGINE: what its state.json files say


class LeanPPOEngine:
    name = NAME
    summary = "SB3's PPO in one process, flat Box observations only (PlayGround)"

    def default_for(self, cfg) -> bool:
        return False

    def paper_algo_kwargs(self, algo: str) -> Dict[str, Any]:
        return paper_algo_kwargs(algo)  # SB3 PPO's settings (misc.core.presets.PAPER_PPO)

    def configure(self, cfg) -> None:
        """``algo_kwargs`` are SB3 PPO's, as given; the ones the engine cannot do are
        refused by :meth:`check`."""

    def check(self, plan) -> None:
        """PPO (no HER), on the CPU, flat Box observations and actions, the settings it
        implements (:func:`misc.lean.ppo_trainer.check_plan`)."""
        cfg = plan.config
        if cfg.algo != "ppo":
            raise ValueError(f"engine 'lean-ppo' trains PPO only (got algo {cfg.algo!r}); use "
                             "engine 'lean' or 'sb3'")
        from misc.lean.ppo_trainer import check_plan

        check_plan(plan)

    def train(self, plan, *, resume: bool = True, progress: bool = True, restart: bool = False,
              trust_pickles: bool = False) -> Path:
        from misc.lean.ppo_trainer import train

        return train(plan, resume=resume, progress=progress, restart=restart)

    def load_policy(self, cfg, ckpt: Path, state: Dict[str, Any], *, facts=None, intrinsic=None,
                    device: str = "cpu", trust_pickles: bool = False) -> Tuple[Any, Any]:
        """The lean PPO policy normalises its own inputs (the run's statistics): no separate
        normaliser. It runs on the CPU."""
        from misc.run import checkpoint as ck
        from misc.lean.ppo_trainer import load_policy

        path = ck.checkpoint_file(ckpt, state, "model")
        if path is None:  # e.g. a run exported with its estimator only
            raise ValueError(f"checkpoint {ckpt} names no model file (agent.pt): its policy "
                             "cannot be loaded")
        return load_policy(cfg, path, facts=facts), None

    def export_policy(self, cfg, ckpt: Path, state: Dict[str, Any], out_dir: Path) -> Dict[str, Any]:
        """``agent.pt`` with the policy (actor and value net) and its normaliser only
        (:func:`misc.lean.ppo_trainer.export_agent`)."""
        from misc.run import checkpoint as ck
        from misc.lean.ppo_trainer import export_agent

        return export_agent(ck.checkpoint_file(ckpt, state, "model"), out_dir)


ENGINE = LeanPPOEngine()

__all__ = ["ENGINE", "LeanPPOEngine", "NAME"]
