"""The trainer: one :class:`~misc.config.TrainConfig` in, one run directory out.

Read top to bottom, :func:`train` does:

1. resolve and validate the config; if the run directory already holds a checkpoint,
   check the stored config is the same run and resume from the latest checkpoint;
2. build the envs: ``gym.make`` -> Monitor -> ZeroGoalWrapper (``zero_goals``, Dict goal
   envs) -> ClipObservation([-200, 200]) per env; DummyVecEnv / SubprocVecEnv;
   :class:`~misc.sb3.onpolicy.RawTerminalObservation`; VecNormalize (observations only,
   ``norm_reward=False``, clipped to ``clip_obs``) when ``norm_obs``;
3. build the intrinsic reward of the variant (``misc``: a fresh MISCReward trained
   online; ``misc-r/-p/-t``: loaded from ``estimator_from`` and frozen; ``misc-f``: the
   source run's estimator, frozen, only logged);
4. build the model (:func:`misc.sb3.build.build_model`); ``misc-f`` copies actor, critic
   and normaliser statistics from ``policy_from``;
5. ``model.learn`` with a progress line (:mod:`misc.progress`: a bar on a terminal,
   periodic log lines otherwise, each evaluation printed as it happens), TensorBoard logs under ``tb/`` and one
   callback that records recent training episodes, evaluates every ``eval_every`` env
   steps (a row of ``eval.csv``) and checkpoints every ``checkpoint_every`` env steps
   (atomically, :func:`misc.checkpoint.save_checkpoint`);
6. a final evaluation and checkpoint. The run directory is locked for the whole run and
   opened by :func:`misc.rundir.open_run_dir`; SIGTERM or Ctrl-C stops training after the
   current step with a checkpoint (:class:`misc.rundir.GracefulStop`, exit 143 / 130).

Resuming after a kill continues the step count and keeps ``eval.csv`` (rows after the
checkpoint's step are dropped, they will be redone). What a resume loses: the episodes
in progress at the checkpoint (envs restart from a reset, seeded with
``seed + step``), PPO's partial rollout, and the off-policy replay buffer when
``save_replay_buffer=False`` or its arrays exceed ``replay_buffer_max_mb`` (the paper's
1e6-transition Fetch buffer is about 0.5 GB; state.json then notes the skipped size and
the buffer refills from scratch after a resume).
"""
from __future__ import annotations

import csv
import math
import os
import sys
import time
import warnings
from collections import deque
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

import bullet_envs  # noqa: F401  (registers the env ids)
from misc import checkpoint as ck
from misc.config import TrainConfig
from misc.evaluate import evaluate
from misc.rewards.base import IntrinsicReward
from misc.sb3.build import build_model, model_intrinsics
from misc.sb3.onpolicy import RawTerminalObservation, raw_step_states

EVAL_COLUMNS = ("step", "episodes", "success_rate", "mean_task_reward", "mi_estimate",
                "mi_reward_mean", "mi_reward_std", "mi_reward_max", "wall_time",
                # lean engine only (empty for sb3 runs): object path length per training
                # episode, and the same and the MI reward of uniformly random episodes
                "object_motion", "random_object_motion", "random_mi_reward_mean")
#: fields that may differ between a run's stored config and the config resuming it
RESUMABLE_CHANGES = ("total_steps", "eval_every", "eval_episodes", "checkpoint_every",
                     "keep_checkpoints", "save_replay_buffer", "replay_buffer_max_mb", "device",
                     "run_dir", "vec_env", "torch_threads")
RAW_OBS_CLIP = 200.0
EVAL_SEED_BASE = 1_000_000


def set_torch_threads(n: int) -> None:
    """torch's intra-op threads for this process (0 leaves torch's default). One thread per
    run is the measured best for these small networks when runs share the cores (see
    docs/results/train_throughput.md)."""
    if n:
        import torch

        torch.set_num_threads(int(n))


# ------------------------------------------------------------------------------ envs
def _has_goal(space) -> bool:
    return isinstance(space, spaces.Dict) and "desired_goal" in space.spaces


def _all_box(space) -> bool:
    if isinstance(space, spaces.Dict):
        return all(isinstance(s, spaces.Box) for s in space.spaces.values())
    return isinstance(space, spaces.Box)


def make_env(cfg: TrainConfig, seed: Optional[int] = None, render_mode: Optional[str] = None,
             monitor: bool = True, **env_kwargs) -> gym.Env:
    """One env with the training wrappers: Monitor, ZeroGoalWrapper (when ``zero_goals``
    and the env has a ``desired_goal``; without one there is no goal to hide) and
    ClipObservation to [-200, 200] (Box / Dict-of-Box observations)."""
    from misc.sb3.wrappers import ClipObservation, ZeroGoalWrapper

    if render_mode is not None:
        env_kwargs["render_mode"] = render_mode
    env = gym.make(cfg.env_id, **env_kwargs)
    if monitor:
        env = Monitor(env)
    if cfg.zero_goals and _has_goal(env.observation_space):
        env = ZeroGoalWrapper(env)
    if _all_box(env.observation_space) and not _is_image(env.observation_space):
        env = ClipObservation(env, -RAW_OBS_CLIP, RAW_OBS_CLIP)
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env


def _is_image(space) -> bool:
    boxes = space.spaces.values() if isinstance(space, spaces.Dict) else [space]
    return any(len(b.shape) >= 3 for b in boxes if isinstance(b, spaces.Box))


def probe_env(cfg: TrainConfig) -> Tuple[Any, Optional[str], Optional[int]]:
    """``(obs_layout, obs_key, action_dim)`` of the config's env (made once, closed)."""
    env = gym.make(cfg.env_id)
    try:
        layout = getattr(env.unwrapped, "obs_layout", None)
        obs_key = getattr(env.unwrapped, "obs_key", None)
        shape = env.action_space.shape
        action_dim = int(np.prod(shape)) if shape else None
    finally:
        env.close()
    return layout, obs_key, action_dim


def make_vec_env(cfg: TrainConfig):
    """``n_envs`` training envs (Dummy/Subproc), RawTerminalObservation on top. Not normalised."""
    fns = [(lambda i=i: make_env(cfg)) for i in range(cfg.n_envs)]
    venv = SubprocVecEnv(fns) if cfg.vec_env == "subproc" and cfg.n_envs > 1 else DummyVecEnv(fns)
    venv.seed(cfg.seed)
    return RawTerminalObservation(venv)


def _norm_keys(space) -> Optional[List[str]]:
    if not isinstance(space, spaces.Dict):
        return None
    return [k for k, s in space.spaces.items() if isinstance(s, spaces.Box) and len(s.shape) == 1]


def normalize(venv, cfg: TrainConfig):
    """VecNormalize of observations only (rewards untouched: the paper's set-up and the
    intrinsic reward is added later anyway), clipped to ``cfg.clip_obs``, with the
    original's std floor of 0.01 (:class:`~misc.sb3.wrappers.FlooredVecNormalize`)."""
    if not cfg.norm_obs:
        return venv
    from misc.sb3.wrappers import STD_FLOOR, FlooredVecNormalize

    return FlooredVecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=cfg.clip_obs,
                               norm_obs_keys=_norm_keys(venv.observation_space),
                               std_floor=STD_FLOOR)


# ------------------------------------------------------------------- intrinsic reward
def _device(cfg: TrainConfig) -> str:
    if cfg.device != "auto":
        return cfg.device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def make_intrinsic_from_config(cfg: TrainConfig, layout, action_dim) -> IntrinsicReward:
    """A fresh intrinsic reward from ``cfg.mi``: MISCReward(objective, **mi) by default;
    ``mi["cls"] = NAME`` builds the registered class ``NAME`` (:mod:`misc.rewards.registry`,
    e.g. ``constant``) from the remaining keys instead."""
    from misc.rewards.registry import canonical_name, get_reward_class

    mi = dict(cfg.mi or {})
    cls_name = mi.pop("cls", None)
    if cls_name is not None and canonical_name(cls_name) != "misc":
        cls = get_reward_class(cls_name)
        try:
            return cls(**mi)
        except TypeError as e:
            raise ValueError(f"mi settings {sorted(mi)} do not fit intrinsic reward "
                             f"{canonical_name(cls_name)!r}: {e}") from None
    from misc.objective import Objective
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
    ``cfg.mi`` must equal the source estimator's value (MISCReward: ``alpha``, ``clip``,
    ``hidden``, ``lr``, ``bias_correction``, ``ema_rate``, ``seed``, ``activation``; other
    classes: their attribute, else the source config's ``mi``; ``cls`` the source's
    class), else ValueError naming the key, both values and the source run. Keys left out
    take the source's values. ``device`` and ``chunk_size`` say where and in what pieces
    this run evaluates it, and are applied."""
    src_cfg = ck.load_config(run_dir)
    ckpt = ck.find_checkpoint(run_dir, "latest")
    state = ck.read_state(ckpt)
    path = ck._file(ckpt, state, "estimator")
    if path is None:
        raise FileNotFoundError(f"run {run_dir} has no estimator in {ckpt} (was it a MISC run?)")
    wanted = dict(cfg.mi or {})
    src_mi = dict(src_cfg.mi or {})
    device = wanted.pop("device", None)
    device = _device(cfg) if device in (None, "auto") else device
    chunk_size = wanted.pop("chunk_size", None)
    from misc.rewards.registry import canonical_name

    def cls_of(mi):
        return canonical_name(mi["cls"]) if mi.get("cls") is not None else "misc"

    if "cls" in wanted and cls_of(wanted) != cls_of(src_mi):
        raise ValueError(f"mi.cls of this run is {wanted.get('cls')!r} but the estimator of "
                         f"{run_dir} is {src_mi.get('cls', state.get('intrinsic_class'))!r}; "
                         "a frozen estimator keeps its class: remove cls from mi or match it")
    wanted.pop("cls", None)
    template = ck._template_for(src_cfg, layout, action_dim)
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
            raise ValueError(f"mi.{key} of this run is not a setting of the estimator of "
                             f"{run_dir} ({type(est).__name__}: {', '.join(have) or 'none'})")
        if not same(value, have[key]):
            raise ValueError(f"mi.{key} = {value!r} of this run differs from the estimator of "
                             f"{run_dir} ({key} = {have[key]!r}); a frozen estimator keeps its "
                             f"settings: remove {key} from mi or set it to {have[key]!r}")
    if chunk_size is not None:
        if not hasattr(est, "chunk_size") or int(chunk_size) <= 0:
            raise ValueError(f"mi.chunk_size = {chunk_size!r}: needs a positive int and an "
                             f"estimator with chunk_size ({type(est).__name__})")
        est.chunk_size = int(chunk_size)
    return est.freeze()


def make_intrinsic(cfg: TrainConfig, layout, action_dim) -> Optional[IntrinsicReward]:
    """The intrinsic reward of the run's reward mode (:mod:`misc.modes`), or None: built
    fresh (MISC from ``cfg.objective`` and ``cfg.mi``; another method from its RewardSpec
    and ``cfg.mi``), or loaded frozen from the run the mode names (``estimator_from`` /
    ``policy_from``)."""
    from misc.modes import FRESH, FROM_RUN, get_mode

    mode = get_mode(cfg.reward)
    if mode.intrinsic == FRESH:
        if mode.method == "misc":
            return make_intrinsic_from_config(cfg, layout, action_dim)
        from misc.rewards.registry import BuildContext, spec

        ctx = BuildContext(layout=layout, action_dim=action_dim, objective=cfg.objective,
                           seed=cfg.seed, device=_device(cfg), env_id=cfg.env_id)
        return spec(mode.method).make(ctx, cfg.mi)
    if mode.intrinsic == FROM_RUN:
        source = getattr(cfg, mode.source)
        if cfg.reward == "misc-t":
            src = ck.load_config(source)
            if src.env_id == cfg.env_id:
                warnings.warn(f"misc-t with an estimator from the same task ({cfg.env_id}) "
                              "is misc-r")
        if mode.copy_policy:
            try:
                return load_run_estimator(source, cfg, layout, action_dim)
            except FileNotFoundError:
                if cfg.w_mi:
                    raise
                return None
        return load_run_estimator(source, cfg, layout, action_dim)
    return None


# --------------------------------------------------------------------- callbacks
class EpisodeRecorder:
    """Raw flat states and env actions of the most recent completed training episodes
    (``maxlen`` of them), fed from an SB3 callback's ``locals`` each step."""

    def __init__(self, n_envs: int, obs_key: Optional[str], maxlen: int = 32):
        self.n_envs, self.obs_key = n_envs, obs_key
        self.episodes: deque = deque(maxlen=maxlen)
        self.count = 0
        self._states: List[List[np.ndarray]] = [[] for _ in range(n_envs)]
        self._acts: List[List[np.ndarray]] = [[] for _ in range(n_envs)]
        self._last: Optional[np.ndarray] = None

    def reset_tracking(self, model=None) -> None:
        """Forget episodes in progress; with ``model``, start from its current raw obs."""
        self._states = [[] for _ in range(self.n_envs)]
        self._acts = [[] for _ in range(self.n_envs)]
        self._last = None
        if model is not None:
            vn = model.get_vec_normalize_env()
            obs = vn.get_original_obs() if vn is not None else model._last_obs
            if obs is not None:
                from misc.sb3.onpolicy import _flat

                self._last = _flat(obs, self.obs_key).reshape(self.n_envs, -1).copy()

    def step(self, model, loc: Dict[str, Any]) -> None:
        dones = np.asarray(loc["dones"], dtype=bool)
        vn = model.get_vec_normalize_env()
        raw_new, raw_next = raw_step_states(vn, loc["new_obs"], dones, loc["infos"],
                                            self.obs_key, self.n_envs)
        acts = loc.get("clipped_actions", loc.get("actions"))
        acts = np.array(acts, dtype=np.float32).reshape(self.n_envs, -1)  # a copy
        if self._last is not None:
            for e in range(self.n_envs):
                self._states[e].append(self._last[e])
                self._acts[e].append(acts[e])
                if dones[e]:
                    self.episodes.append((np.stack(self._states[e] + [raw_next[e]]),
                                          np.stack(self._acts[e])))
                    self._states[e], self._acts[e] = [], []
        self.count += int(dones.sum())
        self._last = raw_new

    def batch(self) -> Optional[Tuple[np.ndarray, np.ndarray]]:
        """The recent episodes of the most common length: (B, T+1, D), (B, T, A)."""
        if not self.episodes:
            return None
        lengths = [len(a) for _, a in self.episodes]
        T = max(set(lengths), key=lengths.count)
        eps = [e for e in self.episodes if len(e[1]) == T]
        return np.stack([e[0] for e in eps]), np.stack([e[1] for e in eps])


def mi_stats(intrinsic: Optional[IntrinsicReward], batch) -> Dict[str, float]:
    """MI estimate and MI-reward mean/std/max over a batch of recorded episodes."""
    nan = float("nan")
    out = {"mi_estimate": nan, "mi_reward_mean": nan, "mi_reward_std": nan,
           "mi_reward_max": nan}
    if intrinsic is None or batch is None:
        return out
    traj, acts = batch
    D, A = traj.shape[-1], acts.shape[-1]
    if hasattr(intrinsic, "mi_estimate"):
        out["mi_estimate"] = float(intrinsic.mi_estimate(traj, acts))
    r = np.asarray(intrinsic.reward(traj[:, :-1].reshape(-1, D), traj[:, 1:].reshape(-1, D),
                                    acts.reshape(-1, A)), dtype=np.float64)
    out.update(mi_reward_mean=float(r.mean()), mi_reward_std=float(r.std()),
               mi_reward_max=float(r.max()))
    return out


class EvalCSV:
    """eval.csv with the columns of :data:`EVAL_COLUMNS`, one flushed row at a time."""

    def __init__(self, path: Path, keep_upto: Optional[int] = None):
        self.path = Path(path)
        rows: List[Dict[str, str]] = []
        if self.path.is_file() and keep_upto is not None:
            with open(self.path, newline="") as f:
                for row in csv.DictReader(f):
                    try:
                        if int(float(row["step"])) <= keep_upto:
                            rows.append(row)
                    except (KeyError, ValueError):
                        continue
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=EVAL_COLUMNS, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
        os.replace(tmp, self.path)
        self.rows = len(rows)

    def append(self, row: Dict[str, Any]) -> None:
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=EVAL_COLUMNS, extrasaction="ignore")
            w.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v)
                        for k, v in row.items()})
            f.flush()
        self.rows += 1


class RunCallback(BaseCallback):
    """Records episodes, evaluates every ``eval_every`` and checkpoints every
    ``checkpoint_every`` env steps."""

    def __init__(self, run: "_Run"):
        super().__init__(verbose=0)
        self.run = run

    def _on_training_start(self) -> None:
        self.run.recorder.reset_tracking(self.model)

    def _on_step(self) -> bool:
        run = self.run
        run.recorder.step(self.model, self.locals)
        step = self.model.num_timesteps
        if run.bar is not None:
            run.bar.update(step)
        if run.cfg.eval_every and step - run.last_eval >= run.cfg.eval_every:
            run.evaluate(step)
        if run.cfg.checkpoint_every and step - run.last_ckpt >= run.cfg.checkpoint_every:
            run.checkpoint(step)
        return not (run.stop is not None and run.stop.requested)


# ----------------------------------------------------------------------------- run
class _Run:
    """The state of one training run shared by train() and its callback."""

    def __init__(self, cfg, run_dir, model, venv, intrinsic, obs_key, state=None):
        self.cfg, self.run_dir, self.model, self.venv = cfg, Path(run_dir), model, venv
        self.intrinsic = intrinsic
        state = state or {}
        self.recorder = EpisodeRecorder(cfg.n_envs, obs_key)
        self.recorder.count = int(state.get("episodes", 0))
        self.last_eval = int(state.get("last_eval_step", 0))
        self.last_ckpt = int(state.get("step", 0))
        self.elapsed0 = float(state.get("wall_time", 0.0))
        self.t0 = time.time()
        self.eval_csv = EvalCSV(self.run_dir / ck.EVAL_FILE, keep_upto=eval_rows_kept(state))
        self.stop = None  # a misc.rundir.GracefulStop while training
        self.eval_env = make_env(cfg, monitor=False)
        self.bar = None  # a misc.progress.Progress while training with progress

    def wall_time(self) -> float:
        return self.elapsed0 + (time.time() - self.t0)

    def normalizer(self) -> Optional[VecNormalize]:
        return self.model.get_vec_normalize_env()

    def policy(self, obs):
        vn = self.normalizer()
        if vn is not None:
            obs = vn.normalize_obs(obs)
        return self.model.predict(obs, deterministic=True)[0]

    def evaluate(self, step: int) -> Dict[str, Any]:
        res = evaluate(self.policy, self.eval_env, self.cfg.eval_episodes,
                       seed=EVAL_SEED_BASE + 1000 * self.cfg.seed)
        row = {"step": int(step), "episodes": self.recorder.count,
               "success_rate": res["success_rate"], "mean_task_reward": res["mean_task_reward"],
               **mi_stats(self.intrinsic, self.recorder.batch()),
               "wall_time": round(self.wall_time(), 3)}
        self.eval_csv.append(row)
        logger = self.model.logger
        for k in ("success_rate", "mean_task_reward", "mi_estimate", "mi_reward_mean"):
            if not (isinstance(row[k], float) and math.isnan(row[k])):
                logger.record(f"eval/{k}", row[k])
        logger.dump(int(step))  # at the evaluation's step (SB3 dumps at its own intervals)
        self.last_eval = int(step)
        if self.bar is not None:
            text = (f"eval step {int(step):,}: success {row['success_rate']:.3f}, "
                    f"task reward {row['mean_task_reward']:.2f}")
            if not (isinstance(row["mi_reward_mean"], float) and math.isnan(row["mi_reward_mean"])):
                text += f", MI reward {row['mi_reward_mean']:.3f}"
            self.bar.note(text)
            self.bar.update(int(step), success=row["success_rate"])
        return row

    def checkpoint(self, step: int) -> Path:
        extra = {"episodes": self.recorder.count, "last_eval_step": self.last_eval,
                 "wall_time": self.wall_time(), "env_id": self.cfg.env_id,
                 "algo": self.cfg.algo, "reward": self.cfg.reward,
                 "counters": ck.model_counters(self.model)}
        path = ck.save_checkpoint(self.run_dir, step, self.model, intrinsic=self.intrinsic,
                                  normalizer=self.normalizer(),
                                  save_replay_buffer=self.cfg.save_replay_buffer,
                                  extra=extra, keep=self.cfg.keep_checkpoints,
                                  replay_max_bytes=int(self.cfg.replay_buffer_max_mb * 2**20))
        self.last_ckpt = int(step)
        return path

    def close(self) -> None:
        self.eval_env.close()


def _check_resumable(stored: TrainConfig, cfg: TrainConfig, run_dir: Path) -> None:
    a, b = stored.to_dict(), cfg.to_dict()
    diffs = [k for k in a if k not in RESUMABLE_CHANGES and a[k] != b.get(k)]
    if diffs:
        detail = "; ".join(f"{k}: stored {a[k]!r}, given {b.get(k)!r}" for k in diffs)
        raise ValueError(f"run directory {run_dir} holds a different run ({detail}); "
                         "use another run_dir or pass the stored config")


def resume_point(cfg: TrainConfig, resume: bool, engine: str) -> Tuple[Optional[Path], Dict[str, Any]]:
    """``(latest checkpoint, its state)`` of ``cfg.run_dir``, or ``(None, {})`` for a fresh
    run. RunDirError when there is one and ``resume`` is False; ValueError when the
    directory holds another run (:func:`_check_resumable`) or another engine's checkpoint."""
    from misc.rundir import RunDirError

    run_dir = Path(cfg.run_dir)
    ckpt = ck.latest_checkpoint(run_dir) if run_dir.is_dir() else None
    if ckpt is None:
        return None, {}
    if not resume:
        raise RunDirError(f"run directory {run_dir} already holds checkpoint "
                          f"{ckpt.name}; resume it or choose another run_dir")
    _check_resumable(ck.load_config(run_dir), cfg, run_dir)
    state = ck.read_state(ckpt)
    if state.get("engine", "sb3") != engine:
        raise ValueError(f"run directory {run_dir} holds a checkpoint of another engine "
                         f"({state.get('engine', 'sb3')})")
    return ckpt, state


def start_run(cfg: TrainConfig, resume: bool, restart: bool, engine: str):
    """Open ``cfg.run_dir`` for training (:func:`misc.rundir.open_run_dir`: lock, clean-up,
    refuse-rather-than-wipe) and find the resume point. Returns ``(handle, ckpt, state)``;
    the caller closes the handle (``abandon()`` when its set-up fails)."""
    from misc.rundir import open_run_dir

    handle = open_run_dir(cfg.run_dir, restart=restart)
    try:
        ckpt, state = resume_point(cfg, resume, engine)
    except BaseException:
        handle.abandon() if handle.created else handle.close()
        raise
    return handle, ckpt, state


def eval_rows_kept(state: Dict[str, Any]) -> Optional[int]:
    """The last eval.csv step a resume keeps: the checkpoint's last evaluation (rows written
    after the checkpoint are redone), None for a fresh run."""
    if not state:
        return None
    return int(state.get("last_eval_step", state.get("step", 0)))


def sb3_logger(run_dir: Path, purge_step: Optional[int]):
    """An SB3 logger writing TensorBoard events to ``run_dir/tb/sb3``. On a resume
    (``purge_step``), events at or after the checkpoint's step that the interrupted run had
    already written are hidden, so curves have no duplicate points."""
    from stable_baselines3.common.logger import Logger, TensorBoardOutputFormat

    folder = str(Path(run_dir) / "tb" / "sb3")
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard missing: logs are optional
        return Logger(folder=folder, output_formats=[])
    fmt = TensorBoardOutputFormat.__new__(TensorBoardOutputFormat)
    fmt.writer = SummaryWriter(log_dir=folder, purge_step=purge_step)
    fmt._is_closed = False
    return Logger(folder=folder, output_formats=[fmt])


def _copy_policy(model, cfg: TrainConfig, venv) -> None:
    """MISC-f: actor, critic and normaliser statistics from ``cfg.policy_from``."""
    src = ck.load_run(cfg.policy_from, device=str(model.device))
    if src.config.algo != cfg.algo:
        raise ValueError(f"policy_from {cfg.policy_from} is a {src.config.algo} run; "
                         f"this run is {cfg.algo}")
    try:
        model.policy.load_state_dict(src.model.policy.state_dict())
    except RuntimeError as e:
        raise ValueError(f"policy of {cfg.policy_from} does not fit this run's networks "
                         f"(different env or net_arch?): {e}") from None
    if isinstance(venv, VecNormalize) and src.normalizer is not None:
        from stable_baselines3.common.running_mean_std import RunningMeanStd
        import copy

        venv.obs_rms = copy.deepcopy(src.normalizer.obs_rms)
        if (src.config.zero_goals and not cfg.zero_goals and isinstance(venv.obs_rms, dict)
                and "desired_goal" in venv.obs_rms):
            # the source policy only ever saw zero goals: their statistics are meaningless
            shape = venv.observation_space["desired_goal"].shape
            venv.obs_rms["desired_goal"] = RunningMeanStd(shape=shape)


def _attach(model, intrinsic, priority) -> None:
    if hasattr(model, "set_intrinsic"):
        model.set_intrinsic(intrinsic)
    rb = getattr(model, "replay_buffer", None)
    if rb is not None and priority is not None and hasattr(rb, "priority_reward"):
        rb.priority_reward = priority


def train(cfg: TrainConfig, resume: bool = True, progress: bool = True, restart: bool = False,
          trust_pickles: bool = False) -> Path:
    """Train the run of ``cfg``; returns its run directory (see the module docstring).

    ``resume``: continue from the latest checkpoint when the run directory holds one
    (with ``resume=False`` such a directory is an error). ``restart``: delete the results
    of a run directory first and start from step 0 (needed for a directory with results
    but no checkpoint). ``trust_pickles``: admit the pickled files of checkpoints written
    by older versions (:mod:`misc.checkpoint`). A SIGTERM or SIGINT stops the run after the
    current step with a checkpoint (exit 143 / 130, via SystemExit)."""
    from misc.modes import get_mode

    cfg = cfg.validate()
    set_torch_threads(cfg.torch_threads)
    if cfg.engine == "lean":
        from misc.lean.trainer import train as lean_train

        return lean_train(cfg, resume=resume, progress=progress, restart=restart)
    handle, ckpt, state = start_run(cfg, resume, restart, engine="sb3")
    run_dir = Path(cfg.run_dir)
    venv = None
    try:
        set_random_seed(cfg.seed + int(state.get("step", 0)))
        layout, obs_key, action_dim = probe_env(cfg)
        intrinsic = make_intrinsic(cfg, layout, action_dim)
        venv = make_vec_env(cfg)
        if ckpt is None:
            venv = normalize(venv, cfg)
            model = build_model(cfg, venv, intrinsic)
            if get_mode(cfg.reward).copy_policy:
                _copy_policy(model, cfg, venv)
        else:
            model, venv = _restore(cfg, ckpt, state, venv, intrinsic, trust_pickles)
        model.set_logger(sb3_logger(run_dir, int(state["step"]) + 1 if state else None))
        cfg.to_yaml(run_dir / ck.CONFIG_FILE)
    except BaseException:
        if venv is not None:
            venv.close()
        handle.abandon() if ckpt is None else handle.close()
        raise
    from misc.rundir import GracefulStop

    run = _Run(cfg, run_dir, model, venv, intrinsic, obs_key, state)
    if progress:
        from misc.progress import Progress

        run.bar = Progress(total=cfg.total_steps, initial=model.num_timesteps,
                           label=f"{cfg.reward} {cfg.env_id}")
    remaining = cfg.total_steps - model.num_timesteps
    try:
        with GracefulStop() as stop:
            run.stop = stop
            try:
                if remaining > 0:
                    model.learn(total_timesteps=remaining, callback=RunCallback(run),
                                progress_bar=False, reset_num_timesteps=ckpt is None)
                step = model.num_timesteps
                if stop.requested:
                    path = run.checkpoint(step)
                    print(f"stopped at step {step:,}: checkpoint {path}; run the same "
                          "command to resume", file=sys.stderr)
                    raise SystemExit(stop.exit_code)
                if run.last_eval != step or run.eval_csv.rows == 0:
                    run.evaluate(step)
                run.checkpoint(step)
            except KeyboardInterrupt:
                path = run.checkpoint(model.num_timesteps)
                print(f"interrupted at step {model.num_timesteps:,}: checkpoint {path}",
                      file=sys.stderr)
                raise
    finally:
        if run.bar is not None:
            run.bar.close()
        run.close()
        venv.close()
        handle.close()
    return run_dir


def _restore(cfg, ckpt, state, venv, intrinsic, trust_pickles: bool = False):
    """Model, normaliser, estimator state and replay buffer from checkpoint ``ckpt``."""
    npath = ck._file(ckpt, state, "normalizer")
    if npath is not None:
        venv = ck.load_normalizer(npath, venv, trust_pickles=trust_pickles)
        venv.training, venv.norm_reward = True, False
    epath = ck._file(ckpt, state, "estimator")
    if intrinsic is not None and epath is not None:
        frozen = getattr(intrinsic, "frozen", False)
        ck.load_intrinsic(epath, state.get("intrinsic_class"), None, None, template=intrinsic,
                          trust_pickles=trust_pickles)
        intrinsic.frozen = frozen
    model = ck.load_model(ckpt, state, cfg, venv, intrinsic, device=_device(cfg))
    rpath = ck._file(ckpt, state, "replay_buffer")
    if rpath is not None and getattr(model, "replay_buffer", None) is not None:
        if rpath.suffix == ".pkl" and not trust_pickles:
            ck._refuse_pickle(rpath, "replay buffer")
        try:
            model.load_replay_buffer(rpath)
        except (ValueError, FileNotFoundError):
            raise
        except Exception as e:
            raise ValueError(f"corrupt replay buffer file {rpath} ({type(e).__name__}: {e})") \
                from None
    reward_intr, priority = model_intrinsics(cfg, intrinsic)
    _attach(model, reward_intr, priority)
    # start from fresh episodes (the saved last observation belongs to the killed envs)
    venv.seed(cfg.seed + int(state["step"]))
    model._last_obs = None
    if hasattr(model, "_last_original_obs"):
        model._last_original_obs = None
    return model, venv


__all__ = ["train", "make_env", "make_vec_env", "normalize", "make_intrinsic",
           "make_intrinsic_from_config", "probe_env", "EVAL_COLUMNS"]
