"""Intrinsic rewards behind one interface (:class:`IntrinsicReward`), named from a
registry (:mod:`misc.rewards.registry`). Attributes are imported on first use, so that
``misc.rewards.methods`` (the list of methods) can be read without importing torch."""
from __future__ import annotations

import importlib

_EXPORTS = {
    "IntrinsicReward": "misc.rewards.base", "ConstantReward": "misc.rewards.base",
    "MISCReward": "misc.rewards.misc_reward",
    **{name: "misc.rewards.registry" for name in (
        "BuildContext", "RewardSpec", "canonical_name", "get_reward_class", "name_of", "names",
        "register", "register_spec", "spec", "specs")},
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'misc.rewards' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
