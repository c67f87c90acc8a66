"""Every hyper-parameter of a training run in one place: :class:`TrainConfig`.

A config is written by hand (Python or YAML), optionally names a *preset* ("paper",
"demo") and is *resolved* before training: fields left at ``None`` are filled first from
the preset, then from per-algorithm defaults; ``algo_kwargs`` and ``intrinsic`` are merged
dictionaries (defaults < preset < user). The resolved config is what a run directory
stores as ``config.yaml``, so a run can be repeated from that file alone.

Variants (``reward``):

==========  =================================================================
task        the env's task reward only (baseline; ``her=True`` gives DDPG+HER)
misc        MI reward only (``w_task=0``), estimator trained online, goals zeroed
misc-r      task reward + MI reward of a *frozen* estimator from ``estimator_from``
misc-p      task reward only, episodes replayed by MI priority (frozen estimator)
misc-f      policy (actor, critic) + normaliser from ``policy_from``, then task only
misc-t      misc-r with an estimator trained on another task (input sizes must fit)
per         task reward only, transitions replayed by TD-error priority (``per``
            settings: alpha, beta0, eps; :mod:`misc.estimators.per`)
==========  =================================================================

Example::

    cfg = TrainConfig(env_id="bullet_envs/FetchPush-v1", algo="ddpg", reward="misc",
                      preset="demo")
    cfg = cfg.resolve()          # fills total_steps, n_envs, algo_kwargs, objective ...
    cfg.to_yaml("run/config.yaml")
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional, Union

ALGOS = ("ddpg", "td3", "sac", "ppo")
from misc.core.presets import OFFPOLICY_ALGOS  # noqa: E402
REWARDS = ("task", "misc", "misc-r", "misc-p", "misc-f", "misc-t", "diayn-f", "per")  # the table's (misc.configuration.modes)
#: rewards that need a frozen estimator from ``estimator_from``
FROZEN_ESTIMATOR_REWARDS = ("misc-r", "misc-p", "misc-t")


def _reward_modes() -> tuple:
    """Every reward mode: the table's and one per intrinsic reward method (misc.configuration.modes)."""
    from misc.configuration.modes import mode_names

    return mode_names()
VEC_ENVS = ("dummy", "subproc")


def _engine_names() -> tuple:
    """Every training engine (:mod:`misc.configuration.engines`: the built-in ones and those registered)."""
    from misc.configuration.engines import engine_names

    return engine_names()


#: default objective per env family (first match on the env id wins; misc.core.presets)
from misc.core.presets import DEFAULT_OBJECTIVES, default_objective  # noqa: E402

from misc.core.presets import BASE_DEFAULTS, PRESETS  # noqa: E402  (one home for presets)


#: the largest seed: numpy's legacy seeding takes seeds below 2**32 and a run adds its step
#: count to the seed on resume, so seeds stay below 2**31
SEED_MAX = 2 ** 31 - 1
#: sanity bounds of the command line and of config files alike
N_ENVS_MAX = 1024
TORCH_THREADS_MAX = 256
EVAL_EPISODES_MAX = 100_000
#: torch devices a run may name (``auto``: cuda when available, else cpu)
DEVICE_PATTERN = r"auto|cpu|mps|cuda(:[0-9]+)?"


@dataclass(frozen=True)
class FieldRule:
    """What a TrainConfig field may hold: ``kind`` is ``int``, ``float`` (ints accepted,
    finite only), ``bool``, ``str``, ``path`` (a str, or an os.PathLike from Python code),
    ``choice`` (one of ``choices``) or ``mapping``; numbers lie in ``[lo, hi]``
    (``lo_open``: ``lo`` itself excluded); ``optional``: None allowed (left for
    :meth:`TrainConfig.resolve` to fill); ``pattern``: a full-match regex for a str. The
    command line parses its flags with the same rules (misc.commands.cli), and a YAML config file
    is checked with them field by field, so both refuse the same values."""

    kind: str
    lo: Optional[float] = None
    hi: Optional[float] = None
    lo_open: bool = False
    choices: Any = ()                 # a tuple, or a callable returning one
    optional: bool = False
    pattern: Optional[str] = None
    pattern_doc: str = ""

    @property
    def options(self) -> tuple:
        return tuple(self.choices()) if callable(self.choices) else tuple(self.choices)

    def describe(self, null: bool = True) -> str:
        """``a positive integer``, ``true or false``, ``one of ddpg, td3, sac, ppo`` ...;
        ``null``: mention that None is allowed (for config files, not for flags)."""
        if self.kind in ("int", "float"):
            noun = "integer" if self.kind == "int" else "number"
            article = "an" if self.kind == "int" else "a"
            if self.lo == 0 and not self.lo_open:
                text = f"a non-negative {noun}"
            elif (self.lo == 0 and self.lo_open) or (self.kind == "int" and self.lo == 1):
                text = f"a positive {noun}"
            elif self.lo is not None and self.hi is not None:
                text = (f"{article} {noun} in {'(' if self.lo_open else '['}"
                        f"{_num(self.lo)}, {_num(self.hi)}]")
            elif self.lo is not None:
                text = (f"{article} {noun} {'>' if self.lo_open else '>='} "
                        f"{_num(self.lo)}")
            else:
                text = f"{article} {noun}"
            if self.hi is not None and " in " not in text:
                text += f" <= {_num(self.hi)}"
        elif self.kind == "bool":
            text = "true or false"
        elif self.kind == "choice":
            text = f"one of {', '.join(map(str, self.options))}"
        elif self.kind == "mapping":
            text = "a mapping"
        elif self.pattern_doc:
            text = f"one of {self.pattern_doc}"
        elif self.kind == "path":
            text = "a path (a non-empty string)"
        else:
            text = "a non-empty string"
        return text + (" (or null)" if self.optional and null else "")

    def problem(self, value) -> Optional[str]:
        """None when ``value`` is allowed, else why not (``expected ..., got ...``)."""
        if value is None:
            return None if self.optional else f"expected {self.describe()}, got null"
        why = self._why(value)
        if why is None:
            return None
        bad = f"expected {self.describe()}, got {short_repr(value)}"  # only when refused
        if isinstance(value, str) and self.kind in ("int", "float", "bool"):
            bad += " (a string)"
        return bad + why

    def _why(self, value) -> Optional[str]:
        """None when ``value`` (not None) is allowed, else a suffix for the message."""
        import math
        import numbers
        import re

        if self.kind == "bool":
            return None if isinstance(value, bool) else ""
        if self.kind in ("int", "float"):
            number = numbers.Integral if self.kind == "int" else numbers.Real
            if isinstance(value, bool) or not isinstance(value, number):
                return ""
            if self.kind == "float" and not math.isfinite(value):
                return " (not finite)"
            if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
                return ""
            if self.hi is not None and value > self.hi:
                return ""
            return None
        if self.kind == "mapping":
            return None if isinstance(value, dict) else ""
        if self.kind == "path" and isinstance(value, os.PathLike):
            value = os.fspath(value)
        if not isinstance(value, str) or not value:
            return ""
        if self.kind == "choice" and value not in self.options:
            return ""
        if self.pattern is not None and not re.fullmatch(self.pattern, value):
            return ""
        return None


def short_repr(value, limit: int = 120) -> str:
    """``repr(value)`` for an error message, bounded in size and depth (reprlib): a value
    read from a file may be huge."""
    import reprlib

    r = reprlib.Repr()
    r.maxstring, r.maxother, r.maxlevel = limit, limit, 3
    r.maxlist = r.maxtuple = r.maxdict = r.maxset = 8
    text = r.repr(value)
    return text if len(text) <= limit + 20 else text[:limit] + "..."


def _num(x) -> str:
    return f"{x:,}".replace(",", "_") if isinstance(x, int) and abs(x) >= 10_000 else str(x)


def _int(lo=None, hi=None, optional=False) -> FieldRule:
    return FieldRule("int", lo=lo, hi=hi, optional=optional)


def _float(lo=None, hi=None, lo_open=False, optional=False) -> FieldRule:
    return FieldRule("float", lo=lo, hi=hi, lo_open=lo_open, optional=optional)


#: one rule per TrainConfig field (tests check that none is missing)
FIELD_RULES: Dict[str, FieldRule] = {
    "env_id": FieldRule("str"),
    "physics_version": _int(0, optional=True),   # a record (resolve fills it), not a setting
    "algo": FieldRule("choice", choices=ALGOS),
    "reward": FieldRule("choice", choices=_reward_modes),
    "her": FieldRule("bool"),
    "objective": FieldRule("str", optional=True),
    "preset": FieldRule("choice", choices=tuple(PRESETS), optional=True),
    "seed": _int(0, SEED_MAX),
    "total_steps": _int(1, optional=True),
    "n_envs": _int(1, N_ENVS_MAX, optional=True),
    "vec_env": FieldRule("choice", choices=VEC_ENVS),
    "w_task": _float(0, optional=True),
    "w_intrinsic": _float(0, optional=True),
    "zero_goals": FieldRule("bool", optional=True),
    "estimator_from": FieldRule("path", optional=True),
    "policy_from": FieldRule("path", optional=True),
    "eval_every": _int(0, optional=True),           # 0: no periodic evaluation
    "eval_episodes": _int(1, EVAL_EPISODES_MAX, optional=True),
    "eval_fresh_episodes": _int(0, EVAL_EPISODES_MAX, optional=True),  # 0: held-out only
    "checkpoint_every": _int(0, optional=True),     # 0: no periodic checkpoint
    "keep_checkpoints": _int(0),
    "save_replay_buffer": FieldRule("bool"),
    "replay_buffer_max_mb": _float(0),
    "norm_obs": FieldRule("bool"),
    "clip_obs": _float(0, lo_open=True),
    "run_dir": FieldRule("path", optional=True),
    "device": FieldRule("str", pattern=DEVICE_PATTERN, pattern_doc="auto, cpu, cuda, cuda:N, mps"),
    "engine": FieldRule("choice", choices=_engine_names, optional=True),
    "torch_threads": _int(0, TORCH_THREADS_MAX),
    "intrinsic": FieldRule("mapping"),
    "algo_kwargs": FieldRule("mapping"),
    "per": FieldRule("mapping"),
}


#: old TrainConfig field names -> their names now (config files and run directories written
#: before the rename say ``w_mi:`` and ``mi:``; they still load, see upgrade_legacy_fields)
LEGACY_FIELDS: Dict[str, str] = {"w_mi": "w_intrinsic", "mi": "intrinsic"}


def upgrade_legacy_fields(values: Dict[str, Any], source: Optional[str] = None) -> Dict[str, Any]:
    """A copy of ``values`` (field -> value) with the old field names of
    :data:`LEGACY_FIELDS` renamed (``w_mi`` -> ``w_intrinsic``, ``mi`` -> ``intrinsic``), the
    order of the keys kept. Giving both names of one field is allowed when they hold the
    same value (a missing mapping and an empty one are the same); different values are a
    ValueError naming both (and ``source`` if given)."""
    if not isinstance(values, dict) or not any(k in values for k in LEGACY_FIELDS):
        return values
    where = f"{source}: " if source else ""
    out: Dict[str, Any] = {}
    for key, value in values.items():
        new = LEGACY_FIELDS.get(key)
        if new is None:
            if key not in out:
                out[key] = value
            continue
        empty = FIELD_RULES[new].kind == "mapping"       # null: an empty mapping (from_dict)
        why = None if empty and value is None else FIELD_RULES[new].problem(value)
        if why is not None:
            raise ValueError(f"{where}field {key!r} (the old name of {new!r}): {why}")
        if new in values:
            other = values[new]
            if (value if not (empty and value is None) else {}) != \
                    (other if not (empty and other is None) else {}):
                raise ValueError(f"{where}{key!r} (the old name of {new!r}) = {short_repr(value)} "
                                 f"and {new!r} = {short_repr(other)} disagree; give only "
                                 f"{new!r}")
            continue
        out[new] = value
    return out


def check_fields(values: Dict[str, Any], source: Optional[str] = None) -> None:
    """ValueError naming the first field of ``values`` (field -> value) that breaks its
    :data:`FIELD_RULES` rule, and ``source`` (e.g. ``config file run.yaml``) if given."""
    where = f"{source}: " if source else ""
    for name, value in values.items():
        rule = FIELD_RULES.get(name)
        why = None if rule is None else rule.problem(value)
        if why is None:
            continue
        if rule.kind == "choice" and isinstance(value, str):
            raise ValueError(f"{where}unknown {name} {short_repr(value)}; choose one of "
                             f"{', '.join(rule.options)}{' (or null)' if rule.optional else ''}")
        raise ValueError(f"{where}field {name!r}: {why}")


def check_env_id(env_id: str, source: Optional[str] = None) -> None:
    """ValueError unless ``env_id`` is registered in gymnasium's registry (after
    ``import bullet_envs``). ``module:id`` is refused outright: gymnasium would import
    ``module`` to find the id, and a config file (a run directory's config.yaml
    included) must never make a command import code."""
    where = f"{source}: " if source else ""
    import gymnasium as gym

    import bullet_envs  # noqa: F401  (registers the ids)

    if ":" in env_id:
        raise ValueError(f"{where}env id {short_repr(env_id)} names a module to import (module:id), "
                         "which is refused; give a registered env id such as "
                         f"{bullet_envs.ALL_IDS[0]} (import a module that registers more "
                         "envs in your own code)")
    if env_id not in gym.registry:
        raise ValueError(f"{where}unknown env id {short_repr(env_id)}; valid ids include "
                         f"{', '.join(bullet_envs.ALL_IDS)}")


#: the largest config file read (resolved configs are a few KB)
MAX_CONFIG_BYTES = 256 * 1024


@functools.lru_cache(maxsize=None)
def _yaml_loader():
    """``(AliasRefused, ConfigLoader)``, made on first use (misc.configuration.config stays light)."""
    import yaml

    class AliasRefused(yaml.YAMLError):
        """A YAML anchor or alias in a config file."""

    class ConfigLoader(yaml.SafeLoader):
        """yaml.SafeLoader without anchors and aliases: an alias shares its node, so a
        1.5 KB file of nested aliases expands to billions of values once anything walks
        it (a comparison, a repr, a deepcopy). Configs never need them."""

        def compose_node(self, parent, index):
            event = self.peek_event()
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None):
                kind = "alias *" if isinstance(event, yaml.AliasEvent) else "anchor &"
                line = event.start_mark.line + 1
                raise AliasRefused(f"YAML {kind}{event.anchor} on line {line}: anchors and "
                                   "aliases are not allowed in config files; write the "
                                   "values out")
            return super().compose_node(parent, index)

    return AliasRefused, ConfigLoader


def read_config_file(path: Union[str, Path]) -> Dict[str, Any]:
    """The mapping a YAML config file holds (an empty file: ``{}``). FileNotFoundError
    when there is no such file; ValueError for a directory, an unreadable file, YAML that
    does not parse, or a document that is not a mapping (each naming the file)."""
    import yaml

    path = Path(path)
    if path.is_dir():
        raise ValueError(f"config file {path} is a directory, not a YAML file")
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
        if len(raw) > MAX_CONFIG_BYTES:
            raise ValueError(f"config file {path} is too large (over {MAX_CONFIG_BYTES:,} "
                             "bytes); a config is a short YAML mapping of TrainConfig fields")
        text = raw.decode()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"config file {path}: cannot read it ({e})") from None
    alias_refused, loader = _yaml_loader()
    try:
        data = yaml.load(text, Loader=loader)
    except alias_refused as e:
        raise ValueError(f"config file {path}: {e}") from None
    except yaml.YAMLError as e:
        raise ValueError(f"could not parse config file {path} (not valid YAML): {e}") from None
    except RecursionError:
        raise ValueError(f"config file {path} is nested too deeply") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"config file {path} must hold a mapping of TrainConfig fields, "
                         f"got a {type(data).__name__}")
    return data


def _default_objective(env_id: str) -> Optional[str]:
    return default_objective(env_id, DEFAULT_OBJECTIVES)


def default_run_dir(cfg) -> str:
    """The run directory of a config that names none: ``runs/<env>-<algo>-<reward>-s<seed>``
    (no resolve needed: it depends on given fields only)."""
    short = cfg.env_id.split("/")[-1]
    return str(Path("runs") / f"{short}-{cfg.algo}-{cfg.reward}-s{cfg.seed}")


def _paper_algo_kwargs(algo: str, engine: str) -> Dict[str, Any]:
    """The paper's settings of ``algo`` on ``engine`` (the engine's own, misc.configuration.engines)."""
    from misc.configuration.engines import get_engine

    return _to_plain(get_engine(engine).paper_algo_kwargs(algo))


def _to_plain(value):
    """Tuples to lists, recursively, so that the value survives a YAML round trip."""
    if isinstance(value, dict):
        return {str(k): _to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_plain(v) for v in value]
    return value


def _merge(base: Dict[str, Any], over: Optional[Dict[str, Any]]) -> Dict[str, Any]:
    """Recursive dict merge: ``over`` wins; nested dicts are merged, not replaced."""
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


@dataclass
class TrainConfig:
    """One training run. Fields left ``None`` are filled by :meth:`resolve`.

    Steps are environment steps summed over all ``n_envs`` parallel envs; SB3 collects
    whole chunks (PPO: ``n_steps * n_envs``, off-policy: ``train_freq``), so a run may end
    a little past ``total_steps``. ``intrinsic`` holds the intrinsic reward's settings: MISCReward
    keyword arguments (alpha, clip, hidden, lr, ...) for MISC, a registered method's settings
    for its mode; ``intrinsic["cls"] = NAME`` builds another registered IntrinsicReward
    (:mod:`misc.rewards.registry`, e.g. ``constant``) from the remaining keys instead.
    ``algo_kwargs`` go to make_offpolicy_model / make_ppo_model (SB3 names plus their
    extras such as ``net_arch``, ``action_l2``, ``random_eps``, ``mi_batch_episodes``).
    ``per`` holds the prioritised-replay settings of reward ``per`` (``alpha``, ``beta0``,
    ``eps``; :class:`misc.estimators.per.PERSettings`), all of them after :meth:`resolve`.
    ``physics_version`` is what the run was trained on, not a setting: :meth:`resolve`
    fills it with the physics ``env_id`` builds, and a run refuses a value that differs
    (:mod:`misc.configuration.physics`).
    """

    env_id: str = "bullet_envs/FetchPush-v1"
    #: the physics version the run was trained on (misc.configuration.physics): a record,
    #: not a setting: resolve() fills it from env_id, make_plan checks it against the made
    #: env, a value that differs is refused; no flag sets it. None in a stored config: a
    #: run from before the versions (physics unknown), or an env without versions
    physics_version: Optional[int] = None
    algo: str = "ddpg"                      # ddpg | td3 | sac | ppo
    reward: str = "misc"                    # task | misc | misc-r | misc-p | misc-f | misc-t
    her: bool = False                       # HER relabelling (off-policy, Dict obs)
    objective: Optional[str] = None         # e.g. "grip_pos:object_pos"; None: per env family
    preset: Optional[str] = None            # "paper", "demo", "schedule" or None
    seed: int = 0
    total_steps: Optional[int] = None
    n_envs: Optional[int] = None
    vec_env: str = "dummy"                  # dummy | subproc
    w_task: Optional[float] = None          # weight of the task reward (misc: 0, else 1)
    w_intrinsic: Optional[float] = None     # weight of the intrinsic reward (misc, -r, -t: 1, else 0)
    zero_goals: Optional[bool] = None       # policy sees zero goals (default: reward=="misc")
    estimator_from: Optional[str] = None    # run dir of a MISC run (misc-r, -p, -t)
    policy_from: Optional[str] = None       # run dir of a MISC run (misc-f)
    eval_every: Optional[int] = None        # env steps between evaluations
    eval_episodes: Optional[int] = None
    #: new episodes per evaluation besides the held-out ones (the paper's protocol,
    #: misc.run.protocols; 0: none; preset paper: 320 for DDPG/TD3/SAC)
    eval_fresh_episodes: Optional[int] = None
    checkpoint_every: Optional[int] = None  # env steps between checkpoints
    keep_checkpoints: int = 2               # how many step checkpoints to keep (0: all)
    save_replay_buffer: bool = True         # off-policy: checkpoint the replay buffer too,
    replay_buffer_max_mb: float = 2048.0    # ... when its arrays take at most this many MB
    norm_obs: bool = True                   # VecNormalize observations (running mean/std)
    clip_obs: float = 5.0                   # clip of the normalised observations
    run_dir: Optional[str] = None           # None: runs/<env>-<algo>-<reward>-s<seed>
    device: str = "auto"
    engine: Optional[str] = None            # misc.configuration.engines name; None: the default one (lean for DDPG without HER)
    torch_threads: int = 1                  # torch intra-op threads of the run (0: torch's default)
    intrinsic: Dict[str, Any] = field(default_factory=dict)   # intrinsic reward settings (+ "cls")
    algo_kwargs: Dict[str, Any] = field(default_factory=dict)  # algorithm overrides
    per: Dict[str, Any] = field(default_factory=dict)  # reward per: alpha, beta0, eps (misc.estimators.per)

    # -- the fields' old names (read and written by older code) -----------------------
    @property
    def w_mi(self) -> Optional[float]:
        """The old name of :attr:`w_intrinsic` (deprecated)."""
        return self.w_intrinsic

    @w_mi.setter
    def w_mi(self, value: Optional[float]) -> None:
        self.w_intrinsic = value

    @property
    def mi(self) -> Dict[str, Any]:
        """The old name of :attr:`intrinsic` (deprecated)."""
        return self.intrinsic

    @mi.setter
    def mi(self, value: Dict[str, Any]) -> None:
        self.intrinsic = value

    # -- construction --------------------------------------------------------------
    @classmethod
    def field_names(cls):
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, d: Dict[str, Any], source: Optional[str] = None) -> "TrainConfig":
        """Build from a plain dict. Unknown keys are a ValueError listing the valid ones, a
        value that breaks its field's rule (:data:`FIELD_RULES`: type, range, choices) a
        ValueError naming the field; both name ``source`` (e.g. ``config file F``) if given."""
        where = f"{source}: " if source else ""
        if not isinstance(d, dict):
            raise ValueError(f"{where}a config must be a mapping of TrainConfig fields, got "
                             f"{type(d).__name__}")
        d = upgrade_legacy_fields(d, source)   # w_mi -> w_intrinsic, mi -> intrinsic
        valid = cls.field_names()
        unknown = sorted(set(d) - set(valid), key=str)
        if unknown:
            raise ValueError(f"{where}unknown config key(s) {unknown}; valid keys: "
                             f"{', '.join(valid)}")
        d = dict(d)
        for key in ("intrinsic", "algo_kwargs", "per"):
            if d.get(key) is None:
                d[key] = {}
        check_fields(d, source)
        if "env_id" in d:
            check_env_id(d["env_id"], source)
        return cls(**d)

    @classmethod
    def from_yaml(cls, path: Union[str, Path]) -> "TrainConfig":
        return cls.from_dict(read_config_file(path), source=f"config file {path}")

    def to_dict(self) -> Dict[str, Any]:
        return _to_plain(dataclasses.asdict(self))

    def to_yaml(self, path: Union[str, Path]) -> Path:
        """Write atomically (:func:`misc.core.fsio.atomic_open`)."""
        import yaml

        from misc.core.fsio import atomic_open

        path = Path(path)
        with atomic_open(path, "w") as f:
            f.write(yaml.safe_dump(self.to_dict(), sort_keys=False))
        return path

    def replace(self, **changes) -> "TrainConfig":
        return dataclasses.replace(copy.deepcopy(self), **changes)

    # -- checks and defaults -------------------------------------------------------
    def _check_choices(self) -> None:
        check_fields({name: getattr(self, name) for name in self.field_names()})
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algo {self.algo!r}; choose one of {', '.join(ALGOS)}")
        from misc.configuration.modes import get_mode

        mode = get_mode(self.reward)  # ValueError listing the modes
        if self.preset is not None and self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; choose one of "
                             f"{', '.join(PRESETS)} (or none)")
        if self.engine is not None and self.engine not in _engine_names():
            raise ValueError(f"unknown engine {self.engine!r}; choose one of "
                             f"{', '.join(_engine_names())}")
        if self.vec_env not in VEC_ENVS:
            raise ValueError(f"unknown vec_env {self.vec_env!r}; choose one of {', '.join(VEC_ENVS)}")
        check_env_id(self.env_id)
        if self.her and self.algo not in OFFPOLICY_ALGOS:
            raise ValueError(f"her=True needs an off-policy algo ({', '.join(OFFPOLICY_ALGOS)}), "
                             f"not {self.algo!r}")
        if mode.offpolicy_only and self.algo not in OFFPOLICY_ALGOS:
            raise ValueError(f"reward {self.reward!r} ({mode.summary}) needs an off-policy algo")
        if mode.prioritised and self.her:
            raise ValueError(f"reward {self.reward!r} (prioritised replay) cannot be combined with "
                             "HER: HER relabels the goals of sampled transitions, whose stored TD-error "
                             "priorities were measured for another goal; drop --her")
        if mode.source == "estimator_from" and not self.estimator_from:
            raise ValueError(f"reward {self.reward!r} needs estimator_from (the run dir of a "
                             "MISC run whose estimator is loaded and frozen)")
        if mode.source == "policy_from" and not self.policy_from:
            raise ValueError(f"reward {self.reward!r} needs policy_from (the run dir of a MISC run)")

    def resolve(self) -> "TrainConfig":
        """A copy with every ``None`` filled (preset, then defaults) and the choices checked.
        Does not make the env; :meth:`validate` does (objective names)."""
        self._check_choices()
        cfg = copy.deepcopy(self)
        from misc.configuration.engines import default_engine, get_engine

        if cfg.physics_version is None:  # recorded: the physics env_id builds today
            from misc.configuration.physics import current_physics_version

            cfg.physics_version = current_physics_version(cfg.env_id)

        if cfg.engine is None:
            cfg.engine = default_engine(cfg)
        preset = PRESETS.get(cfg.preset, {}) if cfg.preset else {}
        layers = [dict(preset.get("fields", {})),
                  dict(preset.get("by_algo", {}).get(cfg.algo, {}))]
        preset_fields: Dict[str, Any] = {}
        for layer in layers:
            for k, v in layer.items():
                if k == "algo_kwargs" and isinstance(v, tuple) and v[0] == "paper":
                    v = _merge(_paper_algo_kwargs(cfg.algo, cfg.engine), v[1])
                elif k == "algo_kwargs" and v == "paper":
                    v = _paper_algo_kwargs(cfg.algo, cfg.engine)
                if k in ("algo_kwargs", "intrinsic"):
                    preset_fields[k] = _merge(preset_fields.get(k, {}), v)
                else:
                    preset_fields[k] = v
        for k, v in preset_fields.items():
            if k in ("algo_kwargs", "intrinsic"):
                setattr(cfg, k, _merge(v, getattr(cfg, k)))
            elif getattr(cfg, k) is None:
                setattr(cfg, k, copy.deepcopy(v))
        for k, v in BASE_DEFAULTS.items():
            if getattr(cfg, k) is None:
                setattr(cfg, k, v)
        from misc.configuration.modes import get_mode

        mode = get_mode(cfg.reward)
        cfg._objective_by_default = False  # validate_env: who chose the objective
        if cfg.objective is None and mode.intrinsic != "none" and (
                mode.method in (None, "misc") or _method_needs(mode.method, "objective")):
            cfg.objective = _default_objective(cfg.env_id)
            cfg._objective_by_default = cfg.objective is not None
        if mode.intrinsic == "fresh" and mode.method == "misc" and (
                cfg.intrinsic.get("cls") in (None, "misc", "misc.rewards.misc_reward:MISCReward")):
            # every estimator setting is recorded in config.yaml (the paper's by default)
            from misc.core.presets import PAPER_MISC

            cfg.intrinsic = {**copy.deepcopy(PAPER_MISC), "seed": cfg.seed, **cfg.intrinsic}
        if cfg.w_task is None:
            cfg.w_task = mode.w_task
        if cfg.w_intrinsic is None:
            cfg.w_intrinsic = mode.w_intrinsic
        if cfg.zero_goals is None:
            cfg.zero_goals = mode.zero_goals
        for name in ("run_dir", "estimator_from", "policy_from"):  # Path objects -> str
            if isinstance(getattr(cfg, name), os.PathLike):
                setattr(cfg, name, os.fspath(getattr(cfg, name)))
        if cfg.run_dir is None:
            cfg.run_dir = default_run_dir(cfg)
        cfg.w_task, cfg.w_intrinsic = float(cfg.w_task), float(cfg.w_intrinsic)
        get_engine(cfg.engine).configure(cfg)  # the engine's settings (all of them, or as given)
        cfg.algo_kwargs = _to_plain(cfg.algo_kwargs)
        check_algo_kwargs(cfg.algo_kwargs)
        cfg.intrinsic = _to_plain(cfg.intrinsic)
        if mode.fixed_skill:
            # DIAYN-init: which skill is fixed, every setting recorded (misc.run.skills)
            from misc.core.presets import diayn_init_settings

            cfg.intrinsic = diayn_init_settings(cfg.intrinsic)
        if mode.prioritised:
            # every PER setting is recorded in config.yaml (the paper's by default)
            from misc.estimators.per import PERSettings

            cfg.per = PERSettings.from_dict(cfg.per).to_dict()
        elif cfg.per:
            raise ValueError(f"per settings {sorted(cfg.per)} given, but reward {cfg.reward!r} "
                             "does not replay by priority (use reward per)")
        cfg._check_choices()
        if cfg.her and cfg.zero_goals:
            raise ValueError(f"her=True relabels the goals the policy pursues, and zero_goals "
                             f"(the default of reward {cfg.reward!r}) hides them from it; drop "
                             "--her, or pass --no-zero-goals with a reward that uses the goal")
        if cfg.her and cfg.w_task == 0 and not (
                mode.method not in (None, "misc") and _method_needs(mode.method, "goal")):
            raise ValueError(f"her=True relabels the goals of the task reward, which reward "
                             f"{cfg.reward!r} weighs 0 (w_task 0) and its intrinsic reward "
                             "does not use; drop --her, or give the task reward a weight "
                             "(--w-task)")
        if mode.trains_intrinsic and cfg.w_intrinsic == 0 and cfg.w_task == 0:
            raise ValueError(f"reward {cfg.reward!r} with w_intrinsic=0 and w_task=0 trains on no "
                             "reward at all")
        return cfg

    def needs_intrinsic(self) -> bool:
        """Whether the run builds an intrinsic reward (trained or frozen)."""
        from misc.configuration.modes import get_mode

        return get_mode(self.reward).needs_intrinsic(self.w_intrinsic or 0.0)

    def validate(self, make_env: bool = True) -> "TrainConfig":
        """Resolve, then (``make_env``) check the run as training would: the device exists
        on this machine, one env is made and the objective's state names are checked
        against its ``obs_layout`` (and a method's needs against the env), and the engine's
        own rules (:func:`misc.configuration.plan.make_plan`). Returns the resolved config; raises
        ValueError (messages name the valid choices)."""
        if not make_env:
            return self.resolve()
        from misc.configuration.plan import make_plan

        return make_plan(self).config

    def check_device(self) -> None:
        """ValueError when this config's device does not exist on this machine."""
        check_device_available(self.device)

    def validate_env(self, facts) -> "TrainConfig":
        """The checks of a resolved config against its env (``facts``: the
        :class:`misc.configuration.plan.EnvFacts` of its env, with the method's wrapper): the objective's
        state names against the layout, a method's needs and settings (recorded here, in
        ``intrinsic``: every setting of the method), and the memory of ``n_envs`` envs.
        Returns this config; ValueError naming what does not fit."""
        cfg = self
        layout, act_dim = facts.layout, facts.action_dim
        cls_name = (cfg.intrinsic or {}).get("cls")
        if cls_name is not None:
            from misc.rewards.registry import canonical_name

            cls_name = canonical_name(cls_name)  # a registered name, never a path
        from misc.configuration.modes import get_mode

        method = get_mode(cfg.reward).method
        source_method = None
        if method is None and cfg.needs_intrinsic():
            source_method = estimator_method(cfg)  # a frozen estimator: its source's
        if cfg.needs_intrinsic() and method not in (None, "misc"):
            from misc.rewards.registry import BuildContext, spec

            method_spec = spec(method)
            method_spec.check_context(BuildContext(layout=layout, action_dim=act_dim,
                                                   objective=cfg.objective, env_id=cfg.env_id,
                                                   goal_dim=facts.goal_dim))
            if "goal" in method_spec.needs and cfg.zero_goals:
                raise ValueError(f"reward {cfg.reward!r} scores states against the goal the "
                                 "policy pursues, and zero_goals hides it from the policy: "
                                 "drop --zero-goals")
            # every setting of the method is recorded (config.yaml); unknown ones are
            # an error naming the valid ones
            cfg.intrinsic = _to_plain(dataclasses.asdict(method_spec.make_settings(cfg.intrinsic)))
        elif cfg.needs_intrinsic() and cls_name in (None, "misc") and \
                source_method in (None, "misc"):
            check_misc_settings(cfg.intrinsic)
            if layout is None:
                raise ValueError(_no_layout_message(cfg))
            if cfg.objective is None:
                raise ValueError(_no_objective_message(cfg, layout))
            try:
                check_objective(cfg.objective, layout, act_dim, env_id=cfg.env_id)
            except ValueError as e:
                if not getattr(self, "_objective_by_default", False):
                    raise
                # the objective is the env family's default, which the user never gave
                raise ValueError(
                    f"the default objective {cfg.objective!r} of {cfg.env_id}'s env family "
                    f"does not fit its obs layout; {_objective_request(cfg, layout)}"
                ) from e
        check_env_memory(cfg)
        return cfg


#: the memory one env takes: a bullet_envs env is a PyBullet client of about 28 MiB
#: (Fetch and PlayGround alike, measured as the RSS growth per env made and reset); any
#: other env is counted at 1 MiB. A SubprocVecEnv worker process adds about 200 MiB.
BULLET_ENV_MEMORY = 28 * 2 ** 20
OTHER_ENV_MEMORY = 2 ** 20
SUBPROC_WORKER_MEMORY = 200 * 2 ** 20


def available_memory() -> Optional[int]:
    """Bytes of memory available to new processes (MemAvailable), None when unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_env_memory(cfg: "TrainConfig") -> None:
    """ValueError when the ``n_envs`` training envs (and the evaluation env) of ``cfg``
    would take more than 80% of the memory available, naming the largest n_envs that
    fits."""
    avail = available_memory()
    if avail is None:
        return
    n = int(cfg.n_envs) + 1
    per_env = BULLET_ENV_MEMORY if cfg.env_id.startswith("bullet_envs/") else OTHER_ENV_MEMORY
    if cfg.vec_env == "subproc" and cfg.n_envs > 1:
        per_env += SUBPROC_WORKER_MEMORY
    budget = int(avail * 0.8)
    if n * per_env > budget:
        most = max(1, budget // per_env - 1)
        raise ValueError(f"n_envs {cfg.n_envs}: {n} envs of {cfg.env_id} (with the evaluation "
                         f"env) need about {n * per_env / 2 ** 30:.1f} GiB of memory "
                         f"({per_env / 2 ** 20:.0f} MiB each) and "
                         f"{avail / 2 ** 30:.1f} GiB is available; use at most n_envs {most}")


def _real(v) -> bool:
    import math
    import numbers

    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def check_misc_settings(settings: Dict[str, Any]) -> None:
    """ValueError for MISC estimator settings (``intrinsic``) that make no estimator:
    ``alpha`` and ``lr`` positive finite numbers, ``ema_rate`` in (0, 1], ``clip`` null or
    two finite numbers low <= high, ``hidden`` positive widths (misc.rewards.misc_reward
    checks the same when it builds one; this reports it before training starts)."""
    for name in ("alpha", "lr"):
        if name in settings and not (_real(settings[name]) and settings[name] > 0):
            raise ValueError(f"intrinsic {name} must be a positive finite number, got "
                             f"{short_repr(settings[name])}")
    if "ema_rate" in settings and not (_real(settings["ema_rate"])
                                       and 0 < settings["ema_rate"] <= 1):
        raise ValueError(f"intrinsic ema_rate must be in (0, 1], got "
                         f"{short_repr(settings['ema_rate'])}")
    clip = settings.get("clip")
    if clip is not None and not (isinstance(clip, (list, tuple)) and len(clip) == 2
                                 and all(_real(c) for c in clip) and clip[0] <= clip[1]):
        raise ValueError(f"intrinsic clip must be null or [low, high] (finite, low <= high), "
                         f"got {short_repr(clip)}")
    hidden = settings.get("hidden", [1])
    if not (isinstance(hidden, (list, tuple)) and all(
            isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in hidden)):
        raise ValueError(f"intrinsic hidden must be a list of positive widths, got "
                         f"{short_repr(hidden)}")


#: algo_kwargs that must be positive, and those in [0, 1] (any number must be finite)
_POSITIVE_ALGO_KWARGS = ("learning_rate", "buffer_size", "batch_size", "n_steps", "n_epochs")
_UNIT_ALGO_KWARGS = ("gamma", "tau", "gae_lambda")


def check_algo_kwargs(algo_kwargs: Dict[str, Any]) -> None:
    """ValueError for an ``algo_kwargs`` number that is not finite (anywhere in it), a
    learning rate or size that is not positive, or a discount / rate outside [0, 1]."""
    import math
    import numbers

    def walk(value, where):
        if isinstance(value, dict):
            for k, v in value.items():
                walk(v, f"{where}.{k}" if where else str(k))
        elif isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                walk(v, f"{where}[{i}]")
        elif isinstance(value, numbers.Real) and not isinstance(value, bool) \
                and not math.isfinite(value):
            raise ValueError(f"algo_kwargs {where} must be a finite number, got {value!r}")

    walk(algo_kwargs, "")
    for name in _POSITIVE_ALGO_KWARGS:
        v = algo_kwargs.get(name)
        if isinstance(v, numbers.Real) and not isinstance(v, bool) and not v > 0:
            raise ValueError(f"algo_kwargs {name} must be positive, got {v!r}")
    for name in _UNIT_ALGO_KWARGS:
        v = algo_kwargs.get(name)
        if isinstance(v, numbers.Real) and not isinstance(v, bool) and not 0 <= v <= 1:
            raise ValueError(f"algo_kwargs {name} must be in [0, 1], got {v!r}")


#: the file of a run directory that holds its resolved config (= misc.run.checkpoint.CONFIG_FILE)
RUN_CONFIG_FILE = "config.yaml"
#: how many runs deep estimator_method follows estimator_from / policy_from
_MAX_SOURCE_DEPTH = 8


def source_config(cfg: "TrainConfig") -> Optional["TrainConfig"]:
    """The config of the run whose estimator ``cfg``'s reward mode loads frozen
    (``estimator_from`` / ``policy_from``), or None: a mode that loads none, or a source
    directory without a config.yaml (moved, or not shared with the run)."""
    from misc.configuration.modes import FROM_RUN, get_mode

    mode = get_mode(cfg.reward)
    source = getattr(cfg, mode.source, None) if mode.intrinsic == FROM_RUN else None
    path = Path(source) / RUN_CONFIG_FILE if source else None
    if path is None or not path.is_file():
        return None
    try:
        return TrainConfig.from_yaml(path)
    except ValueError as e:
        raise ValueError(f"corrupt run config {path}: {e}") from None


def estimator_method(cfg: "TrainConfig", _depth: int = 0) -> Optional[str]:
    """The registry name of the intrinsic reward a run trains or loads (``misc``, ``icm``,
    ``constant`` ...): its mode's method, else (a frozen estimator) the method of its
    source run, followed through chains of runs; ``intrinsic.cls`` when given. None when
    the run has none, or its source run is not there to ask."""
    from misc.configuration.modes import FRESH, FROM_RUN, get_mode
    from misc.rewards.registry import canonical_name

    mode = get_mode(cfg.reward)
    if mode.intrinsic == FRESH:
        if mode.method == "misc" and (cfg.intrinsic or {}).get("cls") is not None:
            return canonical_name(cfg.intrinsic["cls"])
        return mode.method
    if mode.intrinsic != FROM_RUN:
        return None
    src = source_config(cfg)
    if src is not None and _depth < _MAX_SOURCE_DEPTH:
        found = estimator_method(src, _depth + 1)
        if found is not None:
            return found
    cls = (cfg.intrinsic or {}).get("cls")
    return canonical_name(cls) if cls is not None else None


def _method_needs(method: str, what: str) -> bool:
    """Whether the registered method ``method`` needs ``what`` (RewardSpec.needs)."""
    from misc.rewards.registry import spec

    return what in spec(method).needs


def _objective_request(cfg: "TrainConfig", layout) -> str:
    from misc.estimators.objective import names_hint

    return (f"give one with --objective CONTROLLABLE:GOAL (or objective: in the config "
            f"file); {names_hint(layout)}")


def _no_objective_message(cfg: "TrainConfig", layout) -> str:
    return (f"reward {cfg.reward!r} needs an objective for {cfg.env_id} (this env has no "
            f"default objective); {_objective_request(cfg, layout)}")


def _no_layout_message(cfg: "TrainConfig") -> str:
    import bullet_envs

    return (f"env {cfg.env_id} publishes no obs_layout (the named state slices an MI "
            f"objective refers to), so reward {cfg.reward!r} cannot be used with it; use "
            f"--reward task, or an env with a layout: {', '.join(bullet_envs.ALL_IDS)}")


def check_device_available(device: str) -> None:
    """ValueError when ``device`` (``cuda``, ``cuda:N``, ``mps``) does not exist on this
    machine; ``auto`` and ``cpu`` always do (torch is only imported for the others)."""
    if device in ("auto", "cpu"):
        return
    import torch

    if device.startswith("cuda"):
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        index = int(device.split(":")[1]) if ":" in device else 0
        if count == 0:
            raise ValueError(f"device {device!r}: this machine has no CUDA device available "
                             f"to torch {torch.__version__}; use device cpu or auto")
        if index >= count:
            raise ValueError(f"device {device!r}: this machine has {count} CUDA device(s) "
                             f"(cuda:0 .. cuda:{count - 1})")
    elif device == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise ValueError("device 'mps': not available on this machine; use device cpu "
                             "or auto")


def check_objective(spec: str, layout, action_dim: Optional[int] = None,
                    env_id: Optional[str] = None):
    """Parse ``spec`` against ``layout``; a ValueError naming the bad state name and the
    valid names of ``layout`` (only those) otherwise."""
    from misc.estimators.objective import Objective

    try:
        return Objective.parse(spec, layout, action_dim=action_dim)
    except (KeyError, ValueError) as e:
        msg = str(e.args[0] if e.args else e)
        if msg.startswith("objective: "):
            msg = msg[len("objective: "):]
        where = f" for {env_id}" if env_id else ""
        raise ValueError(f"bad objective {spec!r}{where}: {msg}") from None


__all__ = ["TrainConfig", "PRESETS", "ALGOS", "REWARDS", "FIELD_RULES", "FieldRule",
           "LEGACY_FIELDS", "upgrade_legacy_fields", "source_config", "estimator_method",
           "check_fields", "check_env_id", "check_env_memory", "available_memory", "check_objective", "check_device_available", "read_config_file"]
