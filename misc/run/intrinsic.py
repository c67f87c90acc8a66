"""Building a run's intrinsic reward: fresh (MISC from its objective, or a registered
method from its RewardSpec) or loaded, frozen, from another run's checkpoint."""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Optional

from misc.run import checkpoint as ck
from misc.configuration.config import TrainConfig, estimator_method, source_config  # noqa: F401 (re-exported)
from misc.rewards.base import IntrinsicReward


def _device(cfg: TrainConfig) -> str:
    if cfg.device != "auto":
        return cfg.device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def make_intrinsic_from_config(cfg: TrainConfig, layout, action_dim) -> IntrinsicReward:
    """A fresh intrinsic reward from ``cfg.intrinsic``: MISCReward(objective, **settings) by
    default; ``intrinsic["cls"] = NAME`` builds the registered class ``NAME`` (:mod:`misc.rewards.registry`,
    e.g. ``constant``) from the remaining keys instead."""
    from misc.rewards.registry import canonical_name, get_reward_class

    mi = dict(cfg.intrinsic or {})
    cls_name = mi.pop("cls", None)
    if cls_name is not None and canonical_name(cls_name) != "misc":
        cls = get_reward_class(cls_name)
        try:
            return cls(**mi)
        except TypeError as e:
            raise ValueError(f"intrinsic settings {sorted(mi)} do not fit intrinsic reward "
                             f"{canonical_name(cls_name)!r}: {e}") from None
    from misc.estimators.objective import Objective
    from misc.rewards.misc_reward import MISCReward

    if layout is None:
        raise ValueError(f"env {cfg.env_id} has no obs_layout: MISC needs named state slices")
    if cfg.objective is None:
        raise ValueError(f"reward {cfg.reward!r} needs an objective for {cfg.env_id}")
    objective = Objective.parse(cfg.objective, layout, action_dim=action_dim)
    if "clip" in mi and mi["clip"] is not None:
        mi["clip"] = tuple(mi["clip"])
    if "hidden" in mi:
        mi["hidden"] = tuple(mi["hidden"])
    mi.setdefault("seed", cfg.seed)
    mi.setdefault("device", _device(cfg))
    return MISCReward(objective, **mi)


def load_run_estimator(run_dir, cfg: TrainConfig, layout, action_dim) -> IntrinsicReward:
    """The estimator of another run's latest checkpoint, frozen, bound to this env's
    layout. ValueError when its objective does not fit (MISC-t across tasks).

    A frozen estimator keeps the settings it was trained with: every key of this run's
    ``cfg.intrinsic`` must equal the source estimator's value (MISCReward: ``alpha``, ``clip``,
    ``hidden``, ``lr``, ``bias_correction``, ``ema_rate``, ``seed``, ``activation``; other
    classes: their attribute, else the source config's ``intrinsic``; ``cls`` the source's
    class), else ValueError naming the key, both values and the source run. Keys left out
    take the source's values. ``device`` and ``chunk_size`` say where and in what pieces
    this run evaluates it, and are applied."""
    src_cfg = ck.load_config(run_dir)
    ckpt = ck.find_checkpoint(run_dir, "latest")
    state = ck.read_state(ckpt)
    path = ck.checkpoint_file(ckpt, state, "estimator")
    if path is None:
        raise FileNotFoundError(f"run {run_dir} has no estimator in {ckpt} (was it a MISC run?)")
    wanted = dict(cfg.intrinsic or {})
    src_mi = dict(src_cfg.intrinsic or {})
    device = wanted.pop("device", None)
    device = _device(cfg) if device in (None, "auto") else device
    chunk_size = wanted.pop("chunk_size", None)
    from misc.rewards.registry import canonical_name

    def cls_of(mi):
        return canonical_name(mi["cls"]) if mi.get("cls") is not None else "misc"

    src_method = estimator_method(src_cfg) or cls_of(src_mi)
    if "cls" in wanted and cls_of(wanted) != src_method:
        raise ValueError(f"intrinsic.cls of this run is {wanted.get('cls')!r} but the estimator of "
                         f"{run_dir} is {src_mi.get('cls', state.get('intrinsic_class'))!r}; "
                         "a frozen estimator keeps its class: remove cls from intrinsic or match it")
    wanted.pop("cls", None)
    template = template_for(src_cfg, layout, action_dim)
    try:
        est = ck.load_intrinsic(path, state.get("intrinsic_class"), layout, action_dim,
                                template=template, device=device)
    except ValueError as e:
        raise ValueError(f"estimator of {run_dir} does not fit {cfg.env_id}: {e}") from None
    obj = getattr(est, "objective", None)
    if obj is not None and cfg.objective is not None and obj.spec != cfg.objective:
        raise ValueError(f"objective {cfg.objective!r} of this run differs from the loaded "
                         f"estimator's {obj.spec!r} ({run_dir}); set objective to match")

    if hasattr(est, "settings"):
        have = est.settings()
    else:
        have = {k: getattr(est, k, src_mi.get(k)) for k in wanted
                if hasattr(est, k) or k in src_mi}

    def same(a, b) -> bool:
        if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        if isinstance(a, (int, float)) and isinstance(b, (int, float)):
            return float(a) == float(b)
        return a == b

    for key, value in wanted.items():
        if key not in have:
            raise ValueError(f"intrinsic.{key} of this run is not a setting of the estimator of "
                             f"{run_dir} ({type(est).__name__}: {', '.join(have) or 'none'})")
        if not same(value, have[key]):
            raise ValueError(f"intrinsic.{key} = {value!r} of this run differs from the estimator of "
                             f"{run_dir} ({key} = {have[key]!r}); a frozen estimator keeps its "
                             f"settings: remove {key} from intrinsic or set it to {have[key]!r}")
    if chunk_size is not None:
        if not hasattr(est, "chunk_size") or int(chunk_size) <= 0:
            raise ValueError(f"intrinsic.chunk_size = {chunk_size!r}: needs a positive int and an "
                             f"estimator with chunk_size ({type(est).__name__})")
        est.chunk_size = int(chunk_size)
    return est.freeze()


def load_source_estimator(run_dir, layout, action_dim, device, what: str) -> IntrinsicReward:
    """The estimator of ``run_dir``'s latest checkpoint, frozen, bound to ``layout`` (a
    method's own use of its source run, e.g. DIAYN's ``w_misc``: the state without the
    skill). ``what`` names the caller in the errors."""
    src_cfg = ck.load_config(run_dir)
    ckpt = ck.find_checkpoint(run_dir, "latest")
    st = ck.read_state(ckpt)
    path = ck.checkpoint_file(ckpt, st, "estimator")
    if path is None:
        raise FileNotFoundError(f"{what}: run {run_dir} has no estimator in {ckpt} "
                                "(was it a MISC run?)")
    try:
        est = ck.load_intrinsic(path, st.get("intrinsic_class"), layout, action_dim,
                                template=template_for(src_cfg, layout, action_dim),
                                device=device)
    except ValueError as e:
        raise ValueError(f"{what}: the estimator of {run_dir} does not fit: {e}") from None
    return est.freeze()


def _check_source_physics(source, cfg: TrainConfig) -> None:
    """Warn when the frozen estimator of ``source`` comes from the same task under misc-t
    (that is misc-r), or from a run on other physics than this one's (both physics
    versions named). Env ids are compared by the physics they build
    (:mod:`misc.configuration.physics`): a ``-v0`` source of a ``-v1`` run is the same task
    and, unless it recorded otherwise, the same physics."""
    from misc.configuration.physics import physics_text, same_task

    try:
        src = ck.load_config(source)
    except (FileNotFoundError, ValueError):  # the estimator's loading reports it
        return
    other = ""
    if cfg.physics_version is not None and src.physics_version != cfg.physics_version \
            and same_task(src.env_id, cfg.env_id):
        other = (f"the source run {source} was trained on "
                 f"{physics_text(src.physics_version)}, this run on "
                 f"{physics_text(cfg.physics_version)}")
    if cfg.reward == "misc-t" and same_task(src.env_id, cfg.env_id):
        warnings.warn(f"misc-t with an estimator from the same task ({cfg.env_id}; source "
                      f"{src.env_id}) is misc-r" + (f"; {other}" if other else ""))
    elif other:
        warnings.warn(f"the frozen estimator comes from other physics of {cfg.env_id}: "
                      f"{other}")


def make_intrinsic(cfg: TrainConfig, layout, action_dim) -> Optional[IntrinsicReward]:
    """The intrinsic reward of the run's reward mode (:mod:`misc.configuration.modes`), or None: built
    fresh (MISC from ``cfg.objective`` and ``cfg.intrinsic``; another method from its RewardSpec
    and ``cfg.intrinsic``), or loaded frozen from the run the mode names (``estimator_from`` /
    ``policy_from``)."""
    from misc.configuration.modes import FRESH, FROM_RUN, get_mode

    mode = get_mode(cfg.reward)
    if mode.intrinsic == FRESH:
        if mode.method == "misc":
            return make_intrinsic_from_config(cfg, layout, action_dim)
        from misc.rewards.registry import BuildContext, spec

        source = cfg.policy_from if mode.copy_policy else None
        loader = None
        if source:
            def loader(layout_, device, what, _run=source, _act=action_dim):
                return load_source_estimator(_run, layout_, _act, device, what)
        ctx = BuildContext(layout=layout, action_dim=action_dim, objective=cfg.objective,
                           seed=cfg.seed, device=_device(cfg), env_id=cfg.env_id,
                           source_run=source, load_source_estimator=loader)
        return spec(mode.method).make(ctx, cfg.intrinsic)
    if mode.intrinsic == FROM_RUN:
        source = getattr(cfg, mode.source)
        _check_source_physics(source, cfg)
        if mode.copy_policy:
            try:
                return load_run_estimator(source, cfg, layout, action_dim)
            except FileNotFoundError:
                if cfg.w_intrinsic:
                    raise
                return None
        return load_run_estimator(source, cfg, layout, action_dim)
    return None


@dataclass
class Estimators:
    """A run's intrinsic reward built from its plan (:func:`build_estimators`), with what
    the engines need to know about it (read once here, not asked of the object again):

    * ``intrinsic``: the estimator, built fresh or loaded frozen (None: the run has none);
    * ``reward``: the one whose reward is a term of the run's reward (None for misc-p and
      ``w_intrinsic`` 0); ``priority``: the one that sets episode priorities (misc-p);
    * ``trains``: the engine trains ``intrinsic`` online;
    * ``uses_goals``: its rewards and updates take the goals the policy saw (DISCERN).

    ``target_clip(setting, gamma, task_high)``: the Bellman target clip of an engine
    setting (``"auto"``, None or ``(lo, hi)``), ``auto`` from the estimator's own clip
    (:func:`misc.estimators.returns.auto_target_clip`)."""

    intrinsic: Optional[IntrinsicReward] = None
    reward: Optional[IntrinsicReward] = None
    priority: Optional[IntrinsicReward] = None
    trains: bool = False
    uses_goals: bool = False
    w_task: float = 1.0
    w_intrinsic: float = 0.0

    def target_clip(self, setting, gamma: float, task_high: Optional[float]):
        from misc.estimators.returns import auto_target_clip

        return auto_target_clip(setting, gamma, self.w_task, self.w_intrinsic, self.reward,
                                task_high)


def build_estimators(plan) -> Estimators:
    """The estimators of a :class:`misc.configuration.plan.RunPlan`: built fresh or loaded frozen as its
    ``estimators`` say (:func:`make_intrinsic`, bound to the plan's env facts)."""
    cfg, env, est = plan.config, plan.env, plan.estimators
    intrinsic = make_intrinsic(cfg, env.layout, env.action_dim)
    reward, priority = est.split(intrinsic)
    return Estimators(intrinsic=intrinsic, reward=reward, priority=priority,
                      trains=est.trains and intrinsic is not None and not intrinsic.frozen,
                      uses_goals=intrinsic is not None and intrinsic.uses_goals,
                      w_task=float(cfg.w_task), w_intrinsic=float(cfg.w_intrinsic))


#: how many runs deep template_for follows estimator_from / policy_from (misc-r of misc-r ...)
_MAX_SOURCE_DEPTH = 8


def template_for(cfg, layout, action_dim, _depth: int = 0):
    """A fresh intrinsic reward built from the config when the saved one is not in
    MISCReward's file format (a registered method, or ``intrinsic["cls"]``), else None
    (MISCReward.load rebuilds it). A run with a frozen estimator (misc-r, misc-p, misc-t,
    misc-f) saves the estimator of its source run: the template is then built from the
    source run's config (followed through chains of such runs), so that the estimator of
    any registered method (ICM, empowerment, ...) loads in ``misc eval`` and on resume.
    When the source run is not there, the run's own ``intrinsic.cls`` (if any) decides."""
    from misc.configuration.modes import FRESH, FROM_RUN, get_mode
    from misc.rewards.registry import canonical_name

    mode = get_mode(cfg.reward)
    if mode.intrinsic == FRESH and mode.method != "misc":  # a registered method
        return make_intrinsic(cfg, layout, action_dim)
    if mode.intrinsic == FROM_RUN and _depth < _MAX_SOURCE_DEPTH:
        src = source_config(cfg)
        if src is not None:
            return template_for(src, layout, action_dim, _depth + 1)
    if (cfg.intrinsic or {}).get("cls") is None or canonical_name(cfg.intrinsic["cls"]) == "misc":
        return None
    return make_intrinsic_from_config(cfg, layout, action_dim)


__all__ = ["make_intrinsic", "make_intrinsic_from_config", "load_run_estimator", "template_for",
           "load_source_estimator", "Estimators", "build_estimators",
           "source_config", "estimator_method"]
