"""The trainer: one :class:`~misc.configuration.config.TrainConfig` in, one run directory out.

:func:`train` plans the run once (:func:`misc.configuration.plan.make_plan`: the config resolved and
checked, its env's facts read from one env, the estimators to build or load, the engine's
own rules) and hands the plan to the run's engine (:mod:`misc.configuration.engines`): ``lean``
(:mod:`misc.lean.trainer`, the original's DDPG schedule in one process) or ``sb3``
(:mod:`misc.sb3.trainer`, stable-baselines3), or one registered in this process. Each
engine's module docstring says what a run does, what a checkpoint holds and what a resume
keeps; all of them lock the run directory for the whole run (:mod:`misc.run.rundir`), resume
from its latest checkpoint, and stop after the current step with a checkpoint on SIGTERM
or Ctrl-C (exit 143 / 130).

The SB3 trainer's pieces that lived here before the SB3 loop moved to
:mod:`misc.sb3.trainer` (``RunCallback``, ``sb3_logger``, ``_Run``, ...) still resolve as
old names, with a DeprecationWarning (:data:`misc.MOVED_NAMES`).
"""
from __future__ import annotations

from pathlib import Path

from misc.configuration.plan import RunPlan, make_plan

def set_torch_threads(n: int) -> None:
    """torch's intra-op threads for this process (0 leaves torch's default). One thread per
    run is the measured best for these small networks when runs share the cores (see
    docs/results/train_throughput.md)."""
    if n:
        import torch

        torch.set_num_threads(int(n))


def train(cfg, resume: bool = True, progress: bool = True, restart: bool = False,
          trust_pickles: bool = False) -> Path:
    """Train the run of ``cfg`` (a TrainConfig, or the :class:`~misc.configuration.plan.RunPlan` of one)
    with its engine; returns its run directory.

    ``resume``: continue from the latest checkpoint when the run directory holds one
    (with ``resume=False`` such a directory is an error). ``restart``: delete the results
    of a run directory first and start from step 0 (needed for a directory with results
    but no checkpoint). ``trust_pickles``: admit the pickled files of checkpoints written
    by older versions (:mod:`misc.run.checkpoint`). A SIGTERM or SIGINT stops the run after the
    current step with a checkpoint (exit 143 / 130, via SystemExit)."""
    from misc.configuration.engines import get_engine

    plan = cfg if isinstance(cfg, RunPlan) else make_plan(cfg)
    set_torch_threads(plan.config.torch_threads)
    return get_engine(plan.engine).train(plan, resume=resume, progress=progress,
                                         restart=restart, trust_pickles=trust_pickles)


def __getattr__(name):
    """The old names of the SB3 loop's pieces (misc.MOVED_NAMES: now misc.sb3.trainer's)."""
    import misc

    return misc.moved_name(__name__, name)


__all__ = ["train", "set_torch_threads"]
