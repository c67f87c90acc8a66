"""MISC + DISCERN: the MISC paper's combination F = I(S^c; S^g) + I(S^g; G^e), i.e. the
MISC reward (MINE estimate of the mutual information between the controllable and the
goal state, :mod:`misc.rewards.misc_reward`) plus the DISCERN reward (how well the
reached goal state tells the episode's goal from achieved-state decoys,
:mod:`misc.rewards.discern`), as a :class:`~misc.rewards.sum.SumReward`.

Mode ``misc+discern`` is the Fetch tables' row R+DISCERN+MISC (Push 95.15%,
PickAndPlace 48.91%): the task reward plus both intrinsic rewards, the policy seeing the
env's goals; ``w_task: 0`` gives MISC+DISCERN alone. Our call: both estimators are
fresh and trained online in the same run, on the same batches of whole episodes (one
update step each per estimator step of the run); the mode needs no other run, and
MISC's reward follows the policy's own state distribution as in ``misc`` pre-training.

Settings (``intrinsic`` in the config): ``misc`` (MISCReward's keyword arguments; default the
paper's, :data:`misc.core.presets.PAPER_MISC`), ``discern`` (:class:`DiscernSettings`'
fields), and the weights ``w_misc`` and ``w_discern`` of the two terms (default 1 and
1, the paper's plain sum). The MISC objective is the run's ``objective`` (default per
env family: ``grip_pos:object_pos`` on Fetch).
"""
from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Any, Dict

from misc.core.presets import PAPER_MISC
from misc.rewards.discern import DiscernReward, DiscernSettings, build_discern
from misc.rewards.common import finite_float
from misc.rewards.registry import BuildContext, RewardSpec, register_spec
from misc.rewards.sum import SumReward

NAME = "misc+discern"
#: MISCReward keyword arguments a config may set here (device: the run's)
MISC_KEYS = ("alpha", "clip", "hidden", "lr", "bias_correction", "ema_rate", "seed",
             "activation", "chunk_size")


def _discern_defaults() -> Dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple) else v)
            for k, v in dataclasses.asdict(DiscernSettings()).items()}


@dataclass
class MiscDiscernSettings:
    """Settings of ``--reward misc+discern`` (module docstring). Given values are merged
    onto the defaults, so a resolved config records every setting; unknown keys are an
    error naming the valid ones."""

    misc: Dict[str, Any] = field(default_factory=lambda: copy.deepcopy(PAPER_MISC))
    discern: Dict[str, Any] = field(default_factory=_discern_defaults)
    w_misc: float = 1.0
    w_discern: float = 1.0

    def __post_init__(self):
        for name, value, valid in (("misc", self.misc, MISC_KEYS),
                                   ("discern", self.discern, tuple(_discern_defaults()))):
            if not isinstance(value, dict):
                raise ValueError(f"{NAME} setting {name!r} must be a mapping, got {value!r}")
            unknown = sorted(set(value) - set(valid))
            if unknown:
                raise ValueError(f"unknown {name} settings {unknown} for intrinsic reward "
                                 f"{NAME!r}; valid: {', '.join(valid)}")
        self.misc = {**copy.deepcopy(PAPER_MISC), **self.misc}
        self.discern = {**_discern_defaults(), **self.discern}
        DiscernSettings(**self.discern)  # checks them now (ValueError naming the bad one)
        self.w_misc = finite_float(self.w_misc, f"{NAME} w_misc", 0.0)
        self.w_discern = finite_float(self.w_discern, f"{NAME} w_discern", 0.0)


def build_misc_discern(ctx: BuildContext, s: MiscDiscernSettings) -> SumReward:
    from misc.estimators.objective import Objective
    from misc.rewards.misc_reward import MISCReward

    if ctx.layout is None:
        raise ValueError(f"intrinsic reward {NAME!r} needs an env with a flat state layout "
                         f"(obs_layout); {ctx.env_id or 'this env'} has none")
    discern: DiscernReward = build_discern(ctx, DiscernSettings(**s.discern), NAME)
    kw = dict(s.misc)
    if kw.get("clip") is not None:
        kw["clip"] = tuple(kw["clip"])
    kw["hidden"] = tuple(kw["hidden"])
    if kw.get("seed") is None:
        kw["seed"] = ctx.seed
    misc = MISCReward(Objective.parse(ctx.objective, ctx.layout, action_dim=ctx.action_dim),
                      device=ctx.device, **kw)
    return SumReward([misc, discern], [s.w_misc, s.w_discern])


SPEC = register_spec(RewardSpec(
    name=NAME, cls=SumReward, settings=MiscDiscernSettings, build=build_misc_discern,
    needs=frozenset({"objective", "goal"}),
    summary="MISC + DISCERN (the MISC paper's R+DISCERN+MISC): MISC's I(S^c; S^g) reward "
            "plus DISCERN's goal reward, both trained online"))

__all__ = ["MiscDiscernSettings", "build_misc_discern", "SPEC"]
