"""The lean training engine: the original implementation's DDPG schedule in one process
(:mod:`misc.lean.trainer`; the engine object of :mod:`misc.configuration.engines` is
:mod:`misc.lean.engine`)."""
