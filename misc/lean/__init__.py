"""The lean training engine: the original implementation's DDPG schedule in one process
(:mod:`misc.lean.trainer`)."""
