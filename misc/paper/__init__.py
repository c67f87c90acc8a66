"""The paper's outputs from trained runs: its analyses (:mod:`~misc.paper.analyses`),
training curves (:mod:`~misc.paper.plot`), seed sweeps on Ray (:mod:`~misc.paper.sweep`),
the statistics over seeds (:mod:`~misc.paper.stats`) and the reproduction tables
(:mod:`~misc.paper.reproduce`). Imports the run layer and below, never an engine."""
