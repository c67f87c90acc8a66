"""Reward modes: how a run combines the task reward with an intrinsic one. One table
(:data:`MODES`) replaces the string branches the config, the trainers and the model
builders would otherwise each carry.

A mode says where the intrinsic reward comes from (``intrinsic``: none, built fresh and
trained online, or loaded from another run and frozen), the default weights of the task
and intrinsic terms, whether the policy sees zero goals by default, whether the estimator
only sets replay priorities (misc-p) and whether the actor/critic are copied from another
run (misc-f; diayn-f: a DIAYN run's, with its skill input fixed, misc.run.skills), and whether
transitions are replayed by TD-error priority (per, :mod:`misc.estimators.per`). Every intrinsic reward method registered with a
:class:`~misc.rewards.registry.RewardSpec` (icm, empowerment, ...) gets a mode of its own
name: the method trained online, its reward only (the task reward is still evaluated).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Tuple

NONE, FRESH, FROM_RUN = "none", "fresh", "from_run"


@dataclass(frozen=True)
class RewardMode:
    name: str
    intrinsic: str = NONE              # none | fresh | from_run
    method: Optional[str] = None       # registry name of the fresh intrinsic reward
    source: Optional[str] = None       # config field naming the run to load from
    w_task: float = 1.0                # default weights
    w_intrinsic: float = 0.0
    zero_goals: bool = False           # default: the policy sees zero goals
    priority_only: bool = False        # the estimator sets episode priorities, not rewards
    copy_policy: bool = False          # actor, critic and normaliser from ``source``
    prioritised: bool = False          # transitions replayed by TD-error priority (misc.estimators.per)
    fixed_skill: bool = False          # the copied policy's skill input fixed (DIAYN-init)
    offpolicy_only: bool = False
    summary: str = ""

    @property
    def trains_intrinsic(self) -> bool:
        return self.intrinsic == FRESH

    def needs_intrinsic(self, w_intrinsic: float) -> bool:
        """Whether the run builds an intrinsic reward (trained or frozen)."""
        if self.intrinsic == NONE:
            return False
        if self.copy_policy:  # misc-f: the source's estimator, only when it is weighted
            return bool(w_intrinsic)
        return True


MODES: Dict[str, RewardMode] = {m.name: m for m in (
    RewardMode("task", summary="the task reward only"),
    RewardMode("misc", intrinsic=FRESH, method="misc", w_task=0.0, w_intrinsic=1.0,
               zero_goals=True,
               summary="MISC pre-training: the MI reward only, estimator trained online, "
                       "goals hidden from the policy"),
    RewardMode("misc-r", intrinsic=FROM_RUN, source="estimator_from", w_intrinsic=1.0,
               summary="task reward + the frozen estimator of a MISC run"),
    RewardMode("misc-p", intrinsic=FROM_RUN, source="estimator_from", priority_only=True,
               offpolicy_only=True,
               summary="task reward, episodes replayed by the rank of their MI priority"),
    RewardMode("misc-t", intrinsic=FROM_RUN, source="estimator_from", w_intrinsic=1.0,
               summary="misc-r with the estimator of a MISC run on another task"),
    RewardMode("misc-f", intrinsic=FROM_RUN, source="policy_from", copy_policy=True,
               summary="actor, critic and normaliser of a MISC run, then the task reward"),
    RewardMode("diayn-f", source="policy_from", copy_policy=True, fixed_skill=True,
               summary="DIAYN-init: actor, critic and normaliser of a DIAYN run, its skill "
                       "input fixed to one skill (the best on the task by default; "
                       "misc.run.skills), then the task reward"),
    RewardMode("misc+diayn", intrinsic=FRESH, method="diayn", source="policy_from",
               copy_policy=True, w_task=0.0, w_intrinsic=1.0, zero_goals=True,
               summary="the policy of a MISC run (skill inputs added with zero weights), "
                       "then DIAYN's reward (misc.run.skills)"),
    RewardMode("discern", intrinsic=FRESH, method="discern", w_task=0.0, w_intrinsic=1.0,
               offpolicy_only=True,
               summary="DISCERN's goal reward only, trained online; the policy sees the "
                       "env's goals (misc.rewards.discern)"),
    RewardMode("r+discern", intrinsic=FRESH, method="discern", w_task=1.0, w_intrinsic=1.0,
               offpolicy_only=True,
               summary="task reward + DISCERN's goal reward (the paper's R+DISCERN)"),
    RewardMode("misc+discern", intrinsic=FRESH, method="misc+discern", w_task=1.0,
               w_intrinsic=1.0, offpolicy_only=True,
               summary="task reward + MISC + DISCERN, both trained online (the paper's "
                       "R+DISCERN+MISC; --w-task 0 for MISC+DISCERN alone)"),
    RewardMode("per", prioritised=True, offpolicy_only=True,
               summary="task reward, transitions replayed by TD-error priority (PER, "
                       "Schaul et al. 2016, proportional)"),
)}

#: names a registered method cannot take (they name the modes above or test helpers)
_RESERVED = set(MODES) | {"constant"}


def _method_mode(name: str) -> RewardMode:
    from misc.rewards.registry import spec

    s = spec(name)
    return RewardMode(name, intrinsic=FRESH, method=name, w_task=0.0, w_intrinsic=1.0,
                      zero_goals=True,
                      summary=s.summary or f"the {name} intrinsic reward only, trained online")


def mode_names() -> Tuple[str, ...]:
    """Every reward mode: the table's, then one per method (the package's own, listed in
    :mod:`misc.rewards.methods` without importing them, and any registered in this process)."""
    from misc.rewards import methods

    names = set(methods.METHODS)
    import sys

    registry = sys.modules.get("misc.rewards.registry")  # imported only if already in use
    if registry is not None:
        names |= set(registry.registered_names())
    return tuple(MODES) + tuple(sorted(names - _RESERVED))


def get_mode(name: str) -> RewardMode:
    """The mode called ``name``; ValueError listing the valid ones."""
    if name in MODES:
        return MODES[name]
    if isinstance(name, str) and name in mode_names():
        return _method_mode(name)
    raise ValueError(f"unknown reward {name!r}; choose one of {', '.join(mode_names())}")


__all__ = ["RewardMode", "MODES", "get_mode", "mode_names", "NONE", "FRESH", "FROM_RUN"]
