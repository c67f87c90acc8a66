"""The physics a run was trained on, and env ids compared between runs.

Every ``bullet_envs`` id names one physics version (:mod:`bullet_envs.versions`, the
``-vN`` of the id; ``-v0`` is a deprecated alias of ``-v1``). A run records the version
its env builds as ``physics_version`` in its ``config.yaml``
(:attr:`misc.configuration.config.TrainConfig.physics_version`): filled by
:meth:`~misc.configuration.config.TrainConfig.resolve` from the env id and checked against the
made env by :func:`misc.configuration.plan.make_plan`. It is a record, not a setting: a
value that differs from what the env builds is refused (:func:`check_recorded`), a resume
on other physics too (:mod:`misc.run.rundir`), and ``misc eval`` says when a run is
evaluated on other physics than it was trained on.

Recorded values: ``N`` (the physics of ``-vN``); ``0`` for the runs made before ``-v1``
on physics that no registered id builds any more (the ``-v0`` ids named several, see
``docs/envs.md``); ``None`` (no ``physics_version`` in config.yaml): a run made before
the versions, its physics unknown, or an env that ``bullet_envs`` does not version.

Ids of two runs are compared with :func:`same_env`: by the physics they build
(``bullet_envs.canonical_id``), so a ``-v0`` run and a ``-v1`` run of the same task match.
"""
from __future__ import annotations

from typing import Any, Optional


def current_physics_version(env_id: Any) -> Optional[int]:
    """The physics version ``env_id`` builds today (``bullet_envs.physics_version``; 1 for a
    ``-v0`` alias), None for an id that ``bullet_envs`` does not version (another package's
    env)."""
    import bullet_envs

    try:
        return int(bullet_envs.physics_version(env_id))
    except (ValueError, TypeError):
        return None


def env_physics_version(env, env_id: Any = None) -> Optional[int]:
    """``env.unwrapped.physics_version`` of a made env, else the version ``env_id`` builds
    (:func:`current_physics_version`), else None."""
    version = getattr(getattr(env, "unwrapped", env), "physics_version", None)
    if isinstance(version, int) and not isinstance(version, bool):
        return version
    return current_physics_version(env_id) if env_id is not None else None


def env_key(env_id: Any) -> Any:
    """What two ids are compared by: ``bullet_envs.canonical_id`` (the id whose physics
    ``env_id`` builds: ``FetchPush-v0`` -> ``FetchPush-v1``), the id itself for others."""
    import bullet_envs

    try:
        return bullet_envs.canonical_id(env_id)
    except (ValueError, TypeError):
        return env_id


def same_env(a: Any, b: Any) -> bool:
    """Whether the ids ``a`` and ``b`` build the same env and physics (``-v0`` and ``-v1``
    of one task do)."""
    return env_key(a) == env_key(b)


def task_name(env_id: Any) -> Any:
    """The id without its version (``bullet_envs/FetchPush``) for a ``bullet_envs`` id,
    else the id."""
    from bullet_envs.versions import canonical_name

    key = env_key(env_id)
    if current_physics_version(key) is None:
        return env_id
    return canonical_name(key)


def same_task(a: Any, b: Any) -> bool:
    """Whether ``a`` and ``b`` are one task, maybe on other physics versions."""
    return task_name(a) == task_name(b)


def physics_text(version: Optional[int]) -> str:
    """``physics version 1``; ``physics version 0 (pre-v1 ...)``; ``unknown physics ...``."""
    if version is None:
        return ("unknown physics (the run records no physics_version: it was made before "
                "the env ids were versioned)")
    if version == 0:
        return ("physics version 0 (pre-v1: a physics of the -v0 ids that no registered id "
                "builds any more)")
    return f"physics version {version}"


def env_text(env_id: Any, version: Optional[int] = None) -> str:
    """``bullet_envs/FetchPush-v0 (physics version 1)``; an id ``bullet_envs`` does not
    version: the id alone."""
    if version is None:
        version = current_physics_version(env_id)
        if version is None:
            return str(env_id)
    return f"{env_id} ({physics_text(version)})"


def mismatch(got: Any, want: Any, got_version: Optional[int] = None,
             want_version: Optional[int] = None) -> Optional[str]:
    """None when ``got`` and ``want`` build the same env (:func:`same_env`), else what
    differs: ``'X' and 'Y' are other envs``, or, for one task, the two physics versions."""
    if same_env(got, want):
        return None
    if same_task(got, want):
        return (f"{got!r} is {task_name(got)} on {physics_text(_or_current(got_version, got))}"
                f", {want!r} on {physics_text(_or_current(want_version, want))}: the same "
                "task on other physics")
    return f"{got!r} and {want!r} are other envs"


def _or_current(version: Optional[int], env_id: Any) -> Optional[int]:
    return version if version is not None else current_physics_version(env_id)


def check_recorded(cfg, version: Optional[int]) -> None:
    """ValueError when ``cfg.physics_version`` was given and is not ``version`` (what its
    env builds): the field records the physics of a run, the env id chooses it. Sets
    ``cfg.physics_version`` to ``version`` otherwise."""
    given = cfg.physics_version
    if given is not None and version is None:
        raise ValueError(
            f"physics_version {given} was given, but {cfg.env_id} has no physics versions "
            "(only bullet_envs ids have): physics_version records the physics a run was "
            "trained on, it is not a setting; drop it")
    if given is not None and given != version:
        raise ValueError(
            f"physics_version {given} was given, but {cfg.env_id} builds physics version "
            f"{version}: physics_version records the physics a run was trained on (written "
            f"at its start), it is not a setting (the env id chooses the physics); drop "
            f"physics_version to start a new run on physics version {version} (a run on "
            f"{physics_text(given)} cannot go on on it)")
    cfg.physics_version = version


__all__ = ["current_physics_version", "env_physics_version", "env_key", "same_env",
           "task_name", "same_task", "physics_text", "env_text", "mismatch",
           "check_recorded"]
