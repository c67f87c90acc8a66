"""Physics versions of the env ids, as Gymnasium versions its envs.

The ``-vN`` of an id names one physics: **a change that alters rollouts** (the same seed
and actions giving other observations, rewards or episode ends) **bumps the version** of
every id it touches. ``tests/test_physics_pins.py`` holds each current id to a pinned
seeded rollout (:mod:`bullet_envs.pins`); re-pin with ``python -m bullet_envs.pins
--write`` after the bump.

* :data:`PHYSICS_VERSIONS`: every id with its own physics -> :class:`PhysicsVersion`
  (number, the commit the physics dates from, what it is).
* :data:`DEPRECATED_ALIASES`: ids kept for one release that build another id's physics and
  warn (:class:`EnvIdDeprecationWarning`). ``-v0`` is one: the ids stayed ``-v0`` through
  several physics changes, so ``-v0`` names no single physics; it now builds ``-v1``.
* :func:`physics_version`, :func:`canonical_id`, :func:`physics_info` look ids up;
  ``env.unwrapped.physics_version`` says the same of a made env.

History (the seeded pin rollout run on the tree of every commit that touched
``bullet_envs/`` or ``assets/``, back to the first with other rollouts for every id): Reach, Push and PickAndPlace have had today's physics
since 8660f29 (the spring weld grip), Slide since afa8767 (refit finger contacts), the
three PlayGround ids since 2de66d7 (the robot that no longer rolls over; the camera rewrite
947c68a left every pixel as it was). Results recorded on commit 0caa0dd (FetchPush,
FetchPickAndPlace) ran on the physics of 64c34b1, before 6c73c0a and 8660f29: ``-v0``
physics that no registered id builds any more; the FetchSlide results (physics of 2ae666d)
are ``FetchSlide-v1``.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, Dict, Tuple, Union

NAMESPACE = "bullet_envs"


class EnvIdDeprecationWarning(FutureWarning):
    """Making a deprecated env id (a ``-v0`` alias). A :class:`FutureWarning`, Python's
    category for deprecations meant for the people running a program: Python's default
    filters show it once per process for each id (a ``DeprecationWarning`` raised in a
    library is hidden unless a filter shows it, as gymnasium installs one for its own
    modules), and ``pytest.warns`` catches it."""


@dataclass(frozen=True)
class PhysicsVersion:
    """One physics of one env id."""

    id: str          #: the registered id, e.g. ``bullet_envs/FetchPush-v1``
    version: int     #: N of ``-vN``
    since: str       #: the first commit whose seeded rollouts are these
    summary: str     #: what the physics is

    @property
    def name(self) -> str:
        """The id without its version: ``bullet_envs/FetchPush``."""
        return self.id.rsplit("-v", 1)[0]


@dataclass(frozen=True)
class DeprecatedAlias:
    """An id kept for one release: it builds ``target`` and warns."""

    id: str          #: e.g. ``bullet_envs/FetchPush-v0``
    target: str      #: the id it builds, e.g. ``bullet_envs/FetchPush-v1``
    summary: str     #: what the id used to name
    until: str       #: the release that removes it

    def message(self) -> str:
        return (f"{self.id} is deprecated: {self.summary} It now builds the physics of "
                f"{self.target} (see bullet_envs.physics_info({self.target!r})); use "
                f"{self.target}. {self.id} goes away {self.until}.")


_FETCH_V1 = ("Fetch-v4-fitted gripper: the grip follows Fetch-v4's soft mocap weld as a "
             "damped spring (omega 51.5 1/s, damping 106.6 1/s), finger-object restitution "
             "0.4, 5 ms sub-steps; Push and PickAndPlace: the cube's table friction is "
             "MuJoCo's pyramidal cone (commits 6c73c0a, 8660f29)")
_SLIDE_V1 = ("Fetch-v4-fitted Slide: the gripper of the other Fetch tasks, spring-damper "
             "fingers 8,000 N/m / 65 N s/m, the puck's pyramidal friction cone with the "
             "refit creep law and cone gain (commit afa8767; the FetchSlide results of "
             "docs/results/reproduction.md)")
_PLAYGROUND_V1 = ("the Pioneer robot that no longer rolls over: low centre of mass, wheel "
                  "friction 1.2, torque control capped at the motors' 30 rad/s, a body "
                  "leaving the floor ends the episode (commits fb545f5, 2de66d7)")
_IMAGE_V1 = _PLAYGROUND_V1 + ("; robot camera 64 x 64 by TinyRenderer, the floor filled in "
                              "analytically (947c68a, the same pixels)")

_FETCH_TASK_SINCE = {"Reach": "8660f29", "Push": "8660f29", "PickAndPlace": "8660f29",
                     "Slide": "afa8767"}

#: every id that builds its own physics -> its :class:`PhysicsVersion`
PHYSICS_VERSIONS: Dict[str, PhysicsVersion] = {}
for _task, _since in _FETCH_TASK_SINCE.items():
    for _suffix in ("", "Dense"):
        _id = f"{NAMESPACE}/Fetch{_task}{_suffix}-v1"
        PHYSICS_VERSIONS[_id] = PhysicsVersion(
            _id, 1, _since, _SLIDE_V1 if _task == "Slide" else _FETCH_V1)
for _name, _summary in (("PlayGround", _PLAYGROUND_V1),
                        ("PlayGroundTwoBalls", _PLAYGROUND_V1 + "; a pushable blue ball"),
                        ("PlayGroundImage", _IMAGE_V1)):
    _id = f"{NAMESPACE}/{_name}-v1"
    PHYSICS_VERSIONS[_id] = PhysicsVersion(_id, 1, "2de66d7", _summary)

_V0 = ("-v0 named several physics versions (the ids stayed -v0 through the physics changes "
       "of 2026-12-13 to 2026-12-18; the FetchPush and FetchPickAndPlace results of commit "
       "0caa0dd ran on an older one).")

#: ids kept for one release: alias id -> :class:`DeprecatedAlias`
DEPRECATED_ALIASES: Dict[str, DeprecatedAlias] = {
    v1.name + "-v0": DeprecatedAlias(v1.name + "-v0", v1_id, _V0, "in the next release")
    for v1_id, v1 in PHYSICS_VERSIONS.items()}


def _strip(env_id: Any) -> str:
    """``env_id`` without a ``module:`` prefix (an EnvSpec gives its id)."""
    env_id = getattr(env_id, "id", env_id)
    if not isinstance(env_id, str):
        raise TypeError(f"an env id must be a string, got {type(env_id).__name__}")
    return env_id.split(":", 1)[1] if ":" in env_id else env_id


def canonical_name(env_id: Any) -> str:
    """The id without module prefix and version: ``bullet_envs/FetchPush``."""
    name = _strip(env_id)
    base, sep, version = name.rpartition("-v")
    return base if sep and version.isdigit() else name


def canonical_id(env_id: Union[str, Any]) -> str:
    """The id whose physics ``env_id`` builds: itself for a current id, the target of a
    deprecated alias (``-v0`` -> ``-v1``), the newest version of an unversioned name (as
    ``gymnasium.make`` picks); a ``module:`` prefix is dropped. ValueError for other ids."""
    name = _strip(env_id)
    if name in PHYSICS_VERSIONS:
        return name
    if name in DEPRECATED_ALIASES:
        return DEPRECATED_ALIASES[name].target
    versions = [v for v in PHYSICS_VERSIONS.values() if v.name == name]
    if versions:
        return max(versions, key=lambda v: v.version).id
    raise ValueError(f"unknown bullet_envs env id {name!r}; known: "
                     f"{', '.join(PHYSICS_VERSIONS)} (deprecated: "
                     f"{', '.join(DEPRECATED_ALIASES)})")


def physics_info(env_id: Union[str, Any]) -> PhysicsVersion:
    """The :class:`PhysicsVersion` that ``env_id`` builds (see :func:`canonical_id`)."""
    return PHYSICS_VERSIONS[canonical_id(env_id)]


def physics_version(env_id: Union[str, Any]) -> int:
    """The physics version ``env_id`` builds: ``physics_version("bullet_envs/FetchPush-v1")
    == physics_version("bullet_envs:bullet_envs/FetchPush-v0") == 1``."""
    return physics_info(env_id).version


def env_physics_version(env, name: str) -> int:
    """``env.unwrapped.physics_version``: the version of the id ``env`` was made as (its
    spec), else the current version of ``name`` (an env constructed directly)."""
    spec = getattr(env, "spec", None)
    env_id = getattr(spec, "id", None)
    if env_id is not None:
        try:
            return physics_version(env_id)
        except ValueError:  # registered under an id of someone else's
            pass
    return physics_version(name)


def warn_if_deprecated(env_id: Any) -> None:
    """Warn (:class:`EnvIdDeprecationWarning`) when ``env_id`` is a deprecated alias."""
    alias = DEPRECATED_ALIASES.get(_strip(env_id)) if env_id is not None else None
    if alias is not None:
        # stacklevel 1: one code location, so that Python's default filter shows it once
        # per process for each alias
        warnings.warn(alias.message(), EnvIdDeprecationWarning)


class PhysicsVersionedEnv:
    """Mixin of the bullet_envs envs: ``physics_version`` (see :func:`env_physics_version`;
    the class names its current id with ``_physics_name()``), and a ``spec`` that warns
    when ``gymnasium.make`` gives the env the spec of a deprecated alias. A deprecated
    alias is registered with its target's entry point, kwargs and time limit (code that
    reads ``spec.entry_point`` treats it as the target), so the env learns that it was
    made under an alias only from the spec gymnasium sets on it."""

    def _physics_name(self) -> str:
        raise NotImplementedError

    @property
    def physics_version(self) -> int:
        """The physics version (:mod:`bullet_envs.versions`) of the id this env was made as
        (a deprecated ``-v0`` alias: the ``-v1`` it builds), else of its current id."""
        return env_physics_version(self, self._physics_name())

    @property
    def spec(self):
        return self.__dict__.get("_spec")

    @spec.setter
    def spec(self, value) -> None:
        warn_if_deprecated(getattr(value, "id", None))
        self.__dict__["_spec"] = value


def register_all(specs: Dict[str, Tuple[str, int, Dict[str, Any]]]) -> None:
    """Register every id of :data:`PHYSICS_VERSIONS` from ``specs`` (id, or unversioned
    name for every version of it, -> ``(entry_point, max_episode_steps, kwargs)``; an old
    version kept beside a new one needs its own entry under its id) and every deprecated
    alias with its target's entry point, kwargs and time limit (an id already registered
    is left as it is). The env warns when made under an alias (:class:`PhysicsVersionedEnv`)."""
    from gymnasium.envs.registration import register, registry

    for env_id, info in PHYSICS_VERSIONS.items():
        if env_id not in registry:
            entry_point, steps, kwargs = specs.get(env_id) or specs[info.name]
            register(id=env_id, entry_point=entry_point, max_episode_steps=steps,
                     kwargs=dict(kwargs))
    for alias, dep in DEPRECATED_ALIASES.items():
        if alias not in registry:
            target = registry[dep.target]
            register(id=alias, entry_point=target.entry_point,
                     max_episode_steps=target.max_episode_steps, kwargs=dict(target.kwargs))


__all__ = ["PhysicsVersion", "DeprecatedAlias", "EnvIdDeprecationWarning",
           "PHYSICS_VERSIONS", "DEPRECATED_ALIASES", "physics_version", "physics_info",
           "canonical_id", "canonical_name", "env_physics_version", "warn_if_deprecated",
           "PhysicsVersionedEnv", "register_all"]
