"""The leaves every layer reads: the presets and the paper's settings
(:mod:`~misc.core.presets`) and bounded, atomic file I/O (:mod:`~misc.core.fsio`). They
import nothing from the package."""
