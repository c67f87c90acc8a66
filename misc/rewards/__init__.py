"""Intrinsic rewards behind one interface (:class:`IntrinsicReward`)."""
from misc.rewards.base import ConstantReward, IntrinsicReward

__all__ = ["IntrinsicReward", "ConstantReward"]
