"""Estimator maths, free of runs and configs: the MINE lower bound (:mod:`~misc.estimators.mine`),
objectives over named state slices (:mod:`~misc.estimators.objective`), return bounds and
target clips (:mod:`~misc.estimators.returns`), prioritised replay's sum tree
(:mod:`~misc.estimators.per`) and running normalisers (:mod:`~misc.estimators.normalizer`)."""
