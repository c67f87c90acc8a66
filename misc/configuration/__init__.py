"""What a run is before it runs: the config and its rules (:mod:`~misc.configuration.config`),
the reward modes (:mod:`~misc.configuration.modes`), the engine registry
(:mod:`~misc.configuration.engines`, engines by name, imported on first use) and the plan
of a run (:mod:`~misc.configuration.plan`: the config resolved once and checked against its
env and engine). The presets and the paper's settings are in :mod:`misc.core.presets`."""
