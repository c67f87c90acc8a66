"""The SB3 engine's trainer (``engine: sb3``): one :class:`~misc.configuration.plan.RunPlan` in, one run
directory out (:mod:`misc.sb3.engine` is the engine object; :func:`misc.run.train.train` the
entry point that plans the run).

Read top to bottom, :func:`train` does:

1. (the plan: the config resolved and validated, the env facts read once); if the run
   directory already holds a checkpoint, check the stored config is the same run and
   resume from the latest checkpoint;
2. build the envs: ``gym.make`` -> Monitor -> ZeroGoalWrapper (``zero_goals``, Dict goal
   envs) -> ClipObservation([-200, 200]) per env; DummyVecEnv / SubprocVecEnv;
   :class:`~misc.sb3.onpolicy.RawTerminalObservation`; VecNormalize (observations only,
   ``norm_reward=False``, clipped to ``clip_obs``) when ``norm_obs``;
3. build the intrinsic reward of the variant (``misc``: a fresh MISCReward trained
   online; ``misc-r/-p/-t``: loaded from ``estimator_from`` and frozen; ``misc-f``: the
   source run's estimator, frozen, only logged);
4. build the model (:func:`misc.sb3.build.build_model`); ``misc-f`` copies actor, critic
   and normaliser statistics from ``policy_from``;
5. ``model.learn`` with a progress line (:mod:`misc.run.progress`: a bar on a terminal,
   periodic log lines otherwise, each evaluation printed as it happens), TensorBoard logs under ``tb/`` and one
   callback that records recent training episodes, evaluates every ``eval_every`` env
   steps (a row of ``eval.csv``) and checkpoints every ``checkpoint_every`` env steps
   (atomically, :func:`misc.run.checkpoint.save_checkpoint`);
6. a final evaluation and checkpoint. The run directory is locked for the whole run and
   opened by :func:`misc.run.rundir.open_run_dir`; SIGTERM or Ctrl-C stops training after the
   current step with a checkpoint (:class:`misc.run.rundir.GracefulStop`, exit 143 / 130).

Resuming after a kill continues the step count and keeps ``eval.csv`` (rows after the
checkpoint's step are dropped, they will be redone). What a resume loses: the episodes
in progress at the checkpoint (envs restart from a reset, seeded with
``seed + step``), PPO's partial rollout, and the off-policy replay buffer when
``save_replay_buffer=False`` or its arrays exceed ``replay_buffer_max_mb`` (the paper's
1e6-transition Fetch buffer is about 0.5 GB; state.json then notes the skipped size and
the buffer refills from scratch after a resume).
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any, Dict, Optional

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecNormalize

from misc.run import checkpoint as ck
from misc.run.envs import make_env, make_vec_env, normalize
from misc.run.evaluate import evaluate
from misc.run.intrinsic import build_estimators
from misc.run.metrics import EpisodeRecorder, EvalCSV, eval_rows_kept, mi_stats
from misc.run.protocols import fresh_columns_on_env
from misc.configuration.plan import RunPlan, estimator_plan, make_plan, resolve_device
from misc.run.rundir import start_run
from misc.sb3.build import build_model, load_model, model_counters

#: the engine's registry name (misc.configuration.engines); its checkpoints' state.json name no engine
#: (misc.configuration.engines.UNNAMED_CHECKPOINT_ENGINE)
ENGINE_NAME = "sb3"
EVAL_SEED_BASE = 1_000_000


# --------------------------------------------------------------------- callbacks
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
def _goal_key(venv, uses_goals: bool) -> Optional[str]:
    """``desired_goal`` when the intrinsic reward scores states against the goal
    (``uses_goals``: DISCERN, misc.run.intrinsic.Estimators) and the observations carry one,
    else None."""
    from gymnasium import spaces

    space = getattr(venv, "observation_space", None)
    if uses_goals and isinstance(space, spaces.Dict) and "desired_goal" in space.spaces:
        return "desired_goal"
    return None


class _Run:
    """The state of one training run shared by train() and its callback."""

    def __init__(self, cfg, run_dir, model, venv, intrinsic, obs_key, state=None,
                 uses_goals: bool = False):
        self.cfg, self.run_dir, self.model, self.venv = cfg, Path(run_dir), model, venv
        self.intrinsic = intrinsic
        state = state or {}
        self.recorder = EpisodeRecorder(cfg.n_envs, obs_key, goal_key=_goal_key(venv, uses_goals))
        self.recorder.count = int(state.get("episodes", 0))
        self.last_eval = int(state.get("last_eval_step", 0))
        self.last_ckpt = int(state.get("step", 0))
        self.elapsed0 = float(state.get("wall_time", 0.0))
        self.t0 = time.time()
        self.eval_csv = EvalCSV(self.run_dir / ck.EVAL_FILE, keep_upto=eval_rows_kept(state))
        self.stop = None  # a misc.run.rundir.GracefulStop while training
        self.eval_env = make_env(cfg, monitor=False)
        self.bar = None  # a misc.run.progress.Progress while training with progress

    def wall_time(self) -> float:
        return self.elapsed0 + (time.time() - self.t0)

    def normalizer(self) -> Optional[VecNormalize]:
        return self.model.get_vec_normalize_env()

    def policy(self, obs):
        vn = self.normalizer()
        if vn is not None:
            obs = vn.normalize_obs(obs)
        return self.model.predict(obs, deterministic=True)[0]

    def _intrinsic_stats(self) -> Dict[str, float]:
        found = self.recorder.batch_with_goals()
        if found is None:
            return mi_stats(self.intrinsic, None)
        traj, acts, goals = found
        return mi_stats(self.intrinsic, (traj, acts), goals=goals)

    def evaluate(self, step: int) -> Dict[str, Any]:
        res = evaluate(self.policy, self.eval_env, self.cfg.eval_episodes,
                       seed=EVAL_SEED_BASE + 1000 * self.cfg.seed)
        row = {"step": int(step), "episodes": self.recorder.count,
               "success_rate": res["success_rate"], "mean_task_reward": res["mean_task_reward"],
               # the paper's protocol beside it: new episodes at every evaluation
               **fresh_columns_on_env(self.cfg, int(step), self.policy, self.eval_env),
               **self._intrinsic_stats(),
               "wall_time": round(self.wall_time(), 3)}
        self.eval_csv.append(row)
        logger = self.model.logger
        for k in ("success_rate", "mean_task_reward", "mi_estimate", "mi_reward_mean",
                  "fresh_success"):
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
            # only an env with a goal in its observation has one to hide (PlayGround has none)
            has_goal = "desired_goal" in getattr(self.venv.observation_space, "spaces", {})
            self.bar.show_eval(int(step), row,
                               goal_blind=bool(self.cfg.zero_goals) and has_goal)
        return row

    def checkpoint(self, step: int) -> Path:
        extra = {"episodes": self.recorder.count, "last_eval_step": self.last_eval,
                 "wall_time": self.wall_time(), "env_id": self.cfg.env_id,
                 "algo": self.cfg.algo, "reward": self.cfg.reward,
                 "counters": model_counters(self.model)}
        path = ck.save_checkpoint(self.run_dir, step, self.model, intrinsic=self.intrinsic,
                                  normalizer=self.normalizer(),
                                  save_replay_buffer=self.cfg.save_replay_buffer,
                                  extra=extra, keep=self.cfg.keep_checkpoints,
                                  replay_max_bytes=int(self.cfg.replay_buffer_max_mb * 2**20))
        self.last_ckpt = int(step)
        return path

    def close(self) -> None:
        self.eval_env.close()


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


def _copy_policy(model, plan: RunPlan, venv) -> None:
    """MISC-f: actor, critic and normaliser statistics from ``cfg.policy_from`` (misc+diayn:
    widened for skill inputs; diayn-f: narrowed, the source's skill fixed; misc.run.skills).
    ``plan``: the run's plan (a resolved TrainConfig is planned here)."""
    from misc.run.runs import load_run

    if not isinstance(plan, RunPlan):
        plan = make_plan(plan, resolved=True)
    cfg = plan.config
    src = load_run(cfg.policy_from, device=str(model.device))
    from misc.run.export import refuse_policy_source

    refuse_policy_source(cfg.policy_from, src.state)
    if src.config.algo != cfg.algo:
        raise ValueError(f"policy_from {cfg.policy_from} is a {src.config.algo} run; "
                         f"this run is {cfg.algo}")
    state = src.model.policy.state_dict()
    obs_key, k = _skill_inputs(plan)
    narrowed = 0
    if k:  # misc+diayn: zero-weight skill inputs added to the source policy (misc.run.skills)
        from misc.run.skills import widen_sb3_policy

        state = widen_sb3_policy(state, model, obs_key, k)
    elif plan.mode.fixed_skill:  # diayn-f: the skill input fixed and folded in
        from misc.run.skills import (SKILL_SELECT_SEED_BASE, choose_skill, diayn_init_settings,
                                 narrow_sb3_policy, sb3_skill_values, source_skills)

        obs_key = plan.env.obs_key
        narrowed = source_skills(src.config)
        skill = choose_skill(src.config, src.run_dir, src.predict,
                             lambda: make_env(src.config, monitor=False),
                             diayn_init_settings(cfg.intrinsic),
                             seed=SKILL_SELECT_SEED_BASE + 1000 * cfg.seed, run_dir=cfg.run_dir)
        z = sb3_skill_values(src.normalizer, obs_key, skill, narrowed)
        state = narrow_sb3_policy(state, src.model.observation_space, model, obs_key, z)
    try:
        model.policy.load_state_dict(state)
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
        if k:
            from misc.run.skills import widen_sb3_normalizer

            widen_sb3_normalizer(venv, obs_key, k)
        if narrowed:
            from misc.run.skills import narrow_sb3_normalizer

            narrow_sb3_normalizer(venv, obs_key, narrowed)


def _skill_inputs(plan: RunPlan):
    """``(obs_key, K)`` of the run's env: K > 0 when its method appends a skill."""
    from misc.run.skills import skill_size

    if plan.env_wrapper is None:
        return None, 0
    return plan.env.obs_key, skill_size(plan.env.layout)


def _attach(model, intrinsic, priority) -> None:
    if hasattr(model, "set_intrinsic"):
        model.set_intrinsic(intrinsic)
    rb = getattr(model, "replay_buffer", None)
    if rb is not None and priority is not None and hasattr(rb, "priority_reward"):
        rb.priority_reward = priority


def train(plan: RunPlan, resume: bool = True, progress: bool = True, restart: bool = False,
          trust_pickles: bool = False) -> Path:
    """Train ``plan`` (a :class:`misc.configuration.plan.RunPlan` of ``engine: sb3``; a TrainConfig is
    planned first); returns its run directory (see the module docstring).

    ``resume``: continue from the latest checkpoint when the run directory holds one
    (with ``resume=False`` such a directory is an error). ``restart``: delete the results
    of a run directory first and start from step 0 (needed for a directory with results
    but no checkpoint). ``trust_pickles``: admit the pickled files of checkpoints written
    by older versions (:mod:`misc.run.checkpoint`). A SIGTERM or SIGINT stops the run after the
    current step with a checkpoint (exit 143 / 130, via SystemExit)."""
    if not isinstance(plan, RunPlan):
        plan = make_plan(plan)
    cfg = plan.config
    handle, ckpt, state = start_run(cfg, resume, restart, engine=ENGINE_NAME)
    run_dir = Path(cfg.run_dir)
    venv = None
    try:
        set_random_seed(cfg.seed + int(state.get("step", 0)))
        est = build_estimators(plan)
        intrinsic = est.intrinsic
        venv = make_vec_env(cfg)
        if ckpt is None:
            venv = normalize(venv, cfg)
            model = build_model(cfg, venv, intrinsic, plan=plan)
            if plan.mode.copy_policy:
                _copy_policy(model, plan, venv)
        else:
            model, venv = _restore(cfg, ckpt, state, venv, intrinsic, trust_pickles, plan=plan)
        model.set_logger(sb3_logger(run_dir, int(state["step"]) + 1 if state else None))
        cfg.to_yaml(run_dir / ck.CONFIG_FILE)
    except BaseException:
        if venv is not None:
            venv.close()
        handle.abandon() if ckpt is None else handle.close()
        raise
    from misc.run.rundir import GracefulStop

    run = _Run(cfg, run_dir, model, venv, intrinsic, plan.env.obs_key, state,
               uses_goals=est.uses_goals)
    if progress:
        from misc.run.progress import Progress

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


def _restore(cfg, ckpt, state, venv, intrinsic, trust_pickles: bool = False,
             plan: Optional[RunPlan] = None):
    """Model, normaliser, estimator state and replay buffer from checkpoint ``ckpt``
    (``plan``: the run's plan, for the estimators' roles and the device)."""
    npath = ck.checkpoint_file(ckpt, state, "normalizer")
    if npath is not None:
        venv = ck.load_normalizer(npath, venv, trust_pickles=trust_pickles)
        venv.training, venv.norm_reward = True, False
    epath = ck.checkpoint_file(ckpt, state, "estimator")
    if intrinsic is not None and epath is not None:
        frozen = getattr(intrinsic, "frozen", False)
        ck.load_intrinsic(epath, state.get("intrinsic_class"), None, None, template=intrinsic,
                          trust_pickles=trust_pickles)
        intrinsic.frozen = frozen
    device = plan.device if plan is not None else resolve_device(cfg.device)
    model = load_model(ckpt, state, cfg, venv, intrinsic, device=device)
    rpath = ck.checkpoint_file(ckpt, state, "replay_buffer")
    if rpath is not None and getattr(model, "replay_buffer", None) is not None:
        # only a .npz is read without unpickling (SB3 unpickles any other name)
        ck.require_suffix(rpath, ".npz", "replay buffer", trust_pickles)
        try:
            model.load_replay_buffer(rpath)
        except (ValueError, FileNotFoundError):
            raise
        except Exception as e:
            raise ValueError(f"corrupt replay buffer file {rpath} ({type(e).__name__}: {e})") \
                from None
    estimators = plan.estimators if plan is not None else estimator_plan(cfg)
    reward_intr, priority = estimators.split(intrinsic)
    _attach(model, reward_intr, priority)
    # start from fresh episodes (the saved last observation belongs to the killed envs)
    venv.seed(cfg.seed + int(state["step"]))
    model._last_obs = None
    if hasattr(model, "_last_original_obs"):
        model._last_original_obs = None
    return model, venv


def load_policy(cfg, ckpt: Path, state: Dict[str, Any], *, facts=None, intrinsic=None,
                device: str = "cpu", trust_pickles: bool = False):
    """``(model, normalizer)`` of an SB3 checkpoint, for inference (:func:`misc.run.runs.load_run`):
    the model rebuilt from ``cfg`` on one env and its weights read safely
    (:func:`misc.sb3.build.load_model`), the observation normaliser if the run had one."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    normalizer = None
    npath = ck.checkpoint_file(ckpt, state, "normalizer")
    if npath is not None:
        normalizer = ck.load_normalizer(npath, trust_pickles=trust_pickles)
    venv = DummyVecEnv([lambda: make_env(cfg, monitor=False)])  # the spaces (and HER's env)
    try:
        model = load_model(ckpt, state, cfg, venv, intrinsic, device=device)
    finally:
        if not cfg.her:
            venv.close()
    return model, normalizer


__all__ = ["train", "load_policy", "sb3_logger", "RunCallback", "ENGINE_NAME"]
