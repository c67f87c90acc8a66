"""Intrinsic rewards behind one interface (:class:`IntrinsicReward`), named from a
registry (:mod:`misc.rewards.registry`)."""
from misc.rewards.base import ConstantReward, IntrinsicReward
from misc.rewards.misc_reward import MISCReward
from misc.rewards.registry import canonical_name, get_reward_class, name_of, names, register

__all__ = ["IntrinsicReward", "ConstantReward", "MISCReward", "register", "names",
           "canonical_name", "get_reward_class", "name_of"]
