"""Intrinsic rewards by name. Configs, checkpoints and estimator files name a reward
class by its registry name (``intrinsic: {cls: constant, value: 0.5}``), never by an import
path, so that opening a config or a run directory someone shared cannot import or call
arbitrary code. Code of your own registers its classes with :func:`register` (in Python,
before training), e.g.::

    from misc.rewards import register
    register("my_bonus", MyBonus)

Older configs named classes as ``"module:Class"``; the paths of this package's own
classes are still understood, any other path is an error.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, FrozenSet, Mapping, Optional, Tuple, Type

from misc.rewards.base import ConstantReward, IntrinsicReward
from misc.rewards.misc_reward import MISCReward

#: what a reward may need from the run (RewardSpec.needs)
NEEDS = ("objective", "actions", "skill", "goal")


@dataclass(frozen=True)
class BuildContext:
    """What the trainer knows about the env when it builds an intrinsic reward: the flat
    state layout (``obs_layout``), the action size, the objective spec of the run
    (``"grip_pos:object_pos"``, None when not given), the seed and the torch device, and
    the size of the env's goal (``desired_goal``; 0: the env has none, None: not known).
    A mode that copies the policy of another run names it (``source_run``), and the trainer
    gives a loader of that run's estimator (``load_source_estimator(layout, device, what)``:
    frozen, bound to ``layout``; ``what`` names the caller in its errors), so that a method
    never opens run directories itself."""

    layout: Any = None                  # bullet_envs.layout.ObsLayout or None
    action_dim: Optional[int] = None
    objective: Optional[str] = None
    seed: int = 0
    device: str = "cpu"
    env_id: str = ""
    goal_dim: Optional[int] = None
    source_run: Optional[str] = None    # the run a mode copies the policy from (policy_from)
    load_source_estimator: Optional[Callable[..., IntrinsicReward]] = None

    @property
    def obs_dim(self) -> Optional[int]:
        return None if self.layout is None else int(self.layout.size)


@dataclass(frozen=True)
class RewardSpec:
    """One intrinsic reward method: its registry ``name``, its class, a dataclass of its
    settings (the defaults of the original method), what it ``needs`` from the run (a
    subset of :data:`NEEDS`), ``build(ctx, settings) -> IntrinsicReward`` and a one-line
    ``summary`` (for ``--help``). Saving and loading go through the reward's
    ``state_dict`` / ``load_state_dict``, which must hold tensors and plain values only
    (read back with ``torch.load(weights_only=True)``)."""

    name: str
    cls: Type[IntrinsicReward]
    settings: Type
    build: Callable[[BuildContext, Any], IntrinsicReward]
    needs: FrozenSet[str] = field(default_factory=frozenset)
    summary: str = ""
    #: ``wrap_env(env, settings) -> env``: a wrapper the method's policy needs on every env
    #: of a run, training and evaluation (DIAYN: a skill per episode appended to the state)
    wrap_env: Optional[Callable[[Any, Any], Any]] = None

    def make_settings(self, values: Optional[Mapping[str, Any]] = None):
        """The settings dataclass from ``values`` (unknown keys: ValueError naming the
        valid ones)."""
        values = dict(values or {})
        names = [f.name for f in dataclasses.fields(self.settings)]
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise ValueError(f"unknown settings {unknown} for intrinsic reward {self.name!r}; "
                             f"valid: {', '.join(names)}")
        return self.settings(**values)

    def check_context(self, ctx: BuildContext) -> None:
        """ValueError naming what this method needs and the run lacks."""
        if "objective" in self.needs or "skill" in self.needs:
            if ctx.layout is None:
                raise ValueError(f"intrinsic reward {self.name!r} needs an env with named state "
                                 f"slices (obs_layout); {ctx.env_id or 'this env'} has none")
        if "actions" in self.needs and not ctx.action_dim:
            raise ValueError(f"intrinsic reward {self.name!r} needs continuous actions; "
                             f"{ctx.env_id or 'this env'} has none")
        if "objective" in self.needs and not ctx.objective:
            raise ValueError(f"intrinsic reward {self.name!r} needs an objective "
                             "(--objective CONTROLLABLE:GOAL)")
        if "goal" in self.needs and ctx.goal_dim == 0:
            raise ValueError(f"intrinsic reward {self.name!r} needs a goal-conditioned env (a "
                             f"Dict observation with desired_goal); {ctx.env_id or 'this env'} "
                             "has no goal")
        if "skill" in self.needs and "skill" not in ctx.layout.names:
            raise ValueError(f"intrinsic reward {self.name!r} needs a skill slot in the "
                             f"observation (a 'skill' slice); {ctx.env_id or 'this env'} has "
                             f"{', '.join(ctx.layout.names)}: wrap the env with "
                             "bullet_envs.skills.SkillWrapper (misc train does this for "
                             f"--reward {self.name})")

    def make(self, ctx: BuildContext, values: Optional[Mapping[str, Any]] = None) -> IntrinsicReward:
        self.check_context(ctx)
        return self.build(ctx, self.make_settings(values))


_REGISTRY: Dict[str, Type[IntrinsicReward]] = {"misc": MISCReward, "constant": ConstantReward}
_SPECS: Dict[str, RewardSpec] = {}
#: import paths that earlier versions wrote, for this package's own classes only
_LEGACY_PATHS = {"misc.rewards.base:ConstantReward": "constant",
                 "misc.rewards.misc_reward:MISCReward": "misc"}


def register_spec(spec: RewardSpec, replace: bool = False) -> RewardSpec:
    """Add a method (``misc train --reward NAME`` once the trainer knows its mode)."""
    register(spec.name, spec.cls, replace=replace)
    _SPECS[spec.name] = spec
    return spec


def spec(name: str) -> RewardSpec:
    """The RewardSpec of a registered method (ValueError listing those with one). The
    package's own methods (:mod:`misc.rewards.methods`) are imported on first use."""
    from misc.rewards import methods

    methods.load(name)
    name = canonical_name(name)
    if name not in _SPECS:
        raise ValueError(f"intrinsic reward {name!r} has no method spec; methods: "
                         f"{', '.join(sorted(_SPECS)) or 'none'}")
    return _SPECS[name]


def registered_names() -> Tuple[str, ...]:
    """The names of the specs registered in this process so far (imports no method module:
    :func:`specs` loads them all first)."""
    return tuple(sorted(_SPECS))


def specs() -> Dict[str, RewardSpec]:
    from misc.rewards import methods

    methods.load_all()
    return dict(_SPECS)


def register(name: str, cls: Type[IntrinsicReward], replace: bool = False) -> None:
    """Make ``cls`` available as ``name`` (``intrinsic.cls`` in configs, checkpoints)."""
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"a reward name is a non-empty string without ':', got {name!r}")
    if not (isinstance(cls, type) and issubclass(cls, IntrinsicReward)):
        raise ValueError(f"{cls!r} is not an IntrinsicReward subclass")
    if name in _REGISTRY and _REGISTRY[name] is not cls and not replace:
        raise ValueError(f"reward name {name!r} is taken by {_REGISTRY[name].__name__}")
    _REGISTRY[name] = cls


def names():
    from misc.rewards import methods

    return sorted(set(_REGISTRY) | set(methods.METHODS))


def canonical_name(name: str) -> str:
    """The registry name for ``name`` (a name or a legacy path of this package's classes);
    ValueError listing the registered names otherwise."""
    from misc.rewards import methods

    if isinstance(name, str) and name in methods.METHODS:
        methods.load(name)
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


__all__ = ["register", "register_spec", "spec", "specs", "registered_names", "names", "canonical_name",
           "get_reward_class", "name_of", "RewardSpec", "BuildContext", "NEEDS"]
