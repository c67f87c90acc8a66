"""The run layer, shared by every engine: the trainer's entry point (:mod:`~misc.run.train`),
the run directory and its lock (:mod:`~misc.run.rundir`), checkpoints
(:mod:`~misc.run.checkpoint`), loading a run back (:mod:`~misc.run.runs`), the envs
(:mod:`~misc.run.envs`), building and loading intrinsic rewards (:mod:`~misc.run.intrinsic`),
evaluation and eval.csv (:mod:`~misc.run.evaluate`, :mod:`~misc.run.metrics`; held-out and
fresh episodes, zero-action levels: :mod:`~misc.run.protocols`), on-policy
episodes (:mod:`~misc.run.episodes`), skill-conditioned runs (:mod:`~misc.run.skills`) and
the progress display (:mod:`~misc.run.progress`). The engines (misc.lean, misc.sb3) build on
it; it reaches an engine only through the registry (:mod:`misc.configuration.engines`)."""
