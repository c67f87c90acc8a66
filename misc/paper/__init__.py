"""The paper's outputs from trained runs: its analyses (:mod:`~misc.paper.analyses`),
training curves (:mod:`~misc.paper.plot`), seed sweeps on Ray (:mod:`~misc.paper.sweep`),
the statistics over seeds (:mod:`~misc.paper.stats`), the reproduction tables
(:mod:`~misc.paper.reproduce`) and the docs' tables re-made from exported runs
(:mod:`~misc.paper.tables`). Imports the run layer and below, never an engine."""
