"""Intrinsic rewards behind one interface (:class:`IntrinsicReward`), named from a
registry (:mod:`misc.rewards.registry`)."""
from misc.rewards.base import ConstantReward, IntrinsicReward
from misc.rewards.misc_reward import MISCReward
from misc.rewards.registry import (BuildContext, RewardSpec, canonical_name, get_reward_class,
                                   name_of, names, register, register_spec, spec, specs)
from misc.rewards import methods  # noqa: F401,E402  (registers the method modules)

__all__ = ["IntrinsicReward", "ConstantReward", "MISCReward", "register", "register_spec",
           "spec", "specs", "names", "canonical_name", "get_reward_class", "name_of",
           "RewardSpec", "BuildContext"]
