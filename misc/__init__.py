"""MISC (mutual-information state intrinsic control) on the package's PyBullet envs.

The package is in role packages, in layers: a module imports its own layer and the layers
below it, never one above (tests/test_import_graph.py checks it, imports inside functions
included). From the top:

* :mod:`misc.commands` -- the command line (``misc``), the demo job, videos;
  :mod:`misc.pretrained` -- the shipped agents (``pretrained:NAME``);
* :mod:`misc.paper` -- the paper's analyses, plots, sweeps, statistics, reproduction tables;
* :mod:`misc.lean`, :mod:`misc.sb3` -- the training engines (they never import each other);
* :mod:`misc.run` -- what every engine shares: train, run directories, checkpoints, loading
  a run, envs, intrinsic rewards, evaluation, eval.csv;
* :mod:`misc.configuration` -- the config, reward modes, the engine registry, the plan;
* :mod:`misc.rewards` -- the intrinsic rewards and their registry;
* :mod:`misc.estimators` -- MINE, objectives, return bounds, prioritised replay, normalisers;
* :mod:`misc.core` -- presets and the paper's settings, file I/O.

**Old names.** The modules that sat at the root of ``misc/`` before (``misc.config``,
``misc.mine``, ``misc.train``, ...) and ``misc.sb3.wrappers`` still import, under their old
dotted names, as the *same module object* as their new home, with a ``DeprecationWarning``
naming it: saved run directories and pickles may name them, and so may your code.
:data:`MOVED` lists them; a finder on ``sys.meta_path`` serves them, so no file sits at an
old path. :data:`MOVED_NAMES` lists the names that moved out of a module that still exists
(its module ``__getattr__`` asks :func:`moved_name`).
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings

#: old dotted module name -> the module it is now
MOVED = {
    **{f"misc.{m}": f"misc.commands.{m}" for m in ("cli", "demo", "video")},
    **{f"misc.{m}": f"misc.paper.{m}" for m in ("analyses", "reproduce", "sweep", "stats", "plot")},
    **{f"misc.{m}": f"misc.run.{m}" for m in (
        "rundir", "checkpoint", "runs", "envs", "intrinsic", "metrics", "evaluate", "train",
        "episodes", "skills", "progress")},
    **{f"misc.{m}": f"misc.configuration.{m}" for m in ("config", "modes", "engines", "plan")},
    **{f"misc.{m}": f"misc.estimators.{m}" for m in (
        "mine", "objective", "returns", "per", "normalizer")},
    **{f"misc.{m}": f"misc.core.{m}" for m in ("presets", "fsio")},
    # the env wrappers: the run layer builds every engine's envs (vecnormalize.pkl files
    # of older runs name misc.sb3.wrappers.FlooredVecNormalize)
    "misc.sb3.wrappers": "misc.run.wrappers",
}

#: module -> {old name: the module that defines it now}: names that left a module that
#: still exists (the module's ``__getattr__`` calls :func:`moved_name`)
MOVED_NAMES = {
    # the SB3 loop's pieces, in misc.train before the loop moved to misc.sb3.trainer
    "misc.run.train": dict.fromkeys(("RunCallback", "sb3_logger", "EVAL_SEED_BASE", "_Run",
                                     "_restore", "_copy_policy", "_skill_inputs", "_attach",
                                     "_goal_key"), "misc.sb3.trainer"),
    # the SB3 model's loader: it builds an SB3 model, the sb3 engine's business
    "misc.run.checkpoint": dict.fromkeys(("load_model", "model_counters", "MODEL_COUNTERS"),
                                         "misc.sb3.build"),
}


def _deprecated(old: str, new: str, stacklevel: int) -> None:
    warnings.warn(f"{old} is now {new}; import it from there (the old name is an alias "
                  "and will go)", DeprecationWarning, stacklevel=stacklevel + 1)


def moved_name(module: str, name: str):
    """The object that ``module``'s old attribute ``name`` is now (a DeprecationWarning
    names its home); AttributeError when ``name`` is not one of :data:`MOVED_NAMES`."""
    home = MOVED_NAMES.get(module, {}).get(name)
    if home is None:
        raise AttributeError(f"module {module!r} has no attribute {name!r}")
    _deprecated(f"{module}.{name}", f"{home}.{name}", stacklevel=3)
    return getattr(importlib.import_module(home), name)


class MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports an old name of :data:`MOVED` as its new module (the same object, also in
    ``sys.modules`` under the old name), with a DeprecationWarning. ``python -m OLD``
    runs the new module's code."""

    def find_spec(self, fullname, path=None, target=None):
        new = MOVED.get(fullname)
        if new is None:
            return None
        home = importlib.util.find_spec(new)
        return importlib.machinery.ModuleSpec(fullname, self, origin=home and home.origin)

    def create_module(self, spec):
        new = MOVED[spec.name]
        _deprecated(spec.name, new, stacklevel=2)  # the frame with the import statement
        module = importlib.import_module(new)
        spec.loader_state = module.__spec__
        return module

    def exec_module(self, module):
        # the import system gave the module the alias's spec; it keeps its own
        alias = module.__spec__
        if alias.loader is self and alias.loader_state is not None:
            module.__spec__ = alias.loader_state

    def get_code(self, fullname):
        """The new module's code (``python -m misc.cli`` runs misc.commands.cli)."""
        new = MOVED[fullname]
        _deprecated(fullname, new, stacklevel=2)
        return importlib.util.find_spec(new).loader.get_code(new)


if not any(type(f).__name__ == "MovedModules" and type(f).__module__ == __name__
           for f in sys.meta_path):
    sys.meta_path.insert(0, MovedModules())

__all__ = ["MOVED", "MOVED_NAMES", "moved_name", "MovedModules"]
