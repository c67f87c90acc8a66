"""The lean engine's observation normaliser: :class:`misc.estimators.normalizer.Normalizer` (shared
with the reward methods that normalise their inputs, e.g. DIAYN's discriminator)."""
from misc.estimators.normalizer import Normalizer

__all__ = ["Normalizer"]
