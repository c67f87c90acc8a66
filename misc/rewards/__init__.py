"""Intrinsic rewards behind one interface (:class:`IntrinsicReward`)."""
from misc.rewards.base import ConstantReward, IntrinsicReward
from misc.rewards.misc_reward import MISCReward

__all__ = ["IntrinsicReward", "ConstantReward", "MISCReward"]
