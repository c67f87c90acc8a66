"""Intrinsic rewards by name. Configs, checkpoints and estimator files name a reward
class by its registry name (``mi: {cls: constant, value: 0.5}``), never by an import
path, so that opening a config or a run directory someone shared cannot import or call
arbitrary code. Code of your own registers its classes with :func:`register` (in Python,
before training), e.g.::

    from misc.rewards import register
    register("my_bonus", MyBonus)

Older configs named classes as ``"module:Class"``; the paths of this package's own
classes are still understood, any other path is an error.
"""
from __future__ import annotations

from typing import Dict, Type

from misc.rewards.base import ConstantReward, IntrinsicReward
from misc.rewards.misc_reward import MISCReward

_REGISTRY: Dict[str, Type[IntrinsicReward]] = {"misc": MISCReward, "constant": ConstantReward}
#: import paths that earlier versions wrote, for this package's own classes only
_LEGACY_PATHS = {"misc.rewards.base:ConstantReward": "constant",
                 "misc.rewards.misc_reward:MISCReward": "misc"}


def register(name: str, cls: Type[IntrinsicReward], replace: bool = False) -> None:
    """Make ``cls`` available as ``name`` (``mi.cls`` in configs, checkpoints)."""
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"a reward name is a non-empty string without ':', got {name!r}")
    if not (isinstance(cls, type) and issubclass(cls, IntrinsicReward)):
        raise ValueError(f"{cls!r} is not an IntrinsicReward subclass")
    if name in _REGISTRY and _REGISTRY[name] is not cls and not replace:
        raise ValueError(f"reward name {name!r} is taken by {_REGISTRY[name].__name__}")
    _REGISTRY[name] = cls


def names():
    return sorted(_REGISTRY)


def canonical_name(name: str) -> str:
    """The registry name for ``name`` (a name or a legacy path of this package's classes);
    ValueError listing the registered names otherwise."""
    if isinstance(name, str):
        name = _LEGACY_PATHS.get(name, name)
        if name in _REGISTRY:
            return name
    if isinstance(name, str) and ":" in name:
        raise ValueError(f"intrinsic reward class {name!r}: classes are named from the "
                         f"registry, not imported from a path ({', '.join(names())}; "
                         "register your own with misc.rewards.register)")
    raise ValueError(f"unknown intrinsic reward {name!r}; registered: {', '.join(names())}")


def get_reward_class(name: str) -> Type[IntrinsicReward]:
    return _REGISTRY[canonical_name(name)]


def name_of(obj_or_cls) -> str:
    """The registry name of an intrinsic reward (or its class); ValueError if it has none."""
    cls = obj_or_cls if isinstance(obj_or_cls, type) else type(obj_or_cls)
    for name, c in _REGISTRY.items():
        if c is cls:
            return name
    raise ValueError(f"{cls.__name__} is not registered: call misc.rewards.register(name, "
                     f"{cls.__name__}) before training with it")


__all__ = ["register", "names", "canonical_name", "get_reward_class", "name_of"]
