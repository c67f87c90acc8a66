"""The lean PPO trainer: :mod:`misc.lean.ppo` in one process, one run directory out, in
the formats of the lean DDPG trainer (:mod:`misc.lean.trainer`) and of the SB3 engine's
PPO runs (:mod:`misc.run.train`).

The loop is SB3's ``learn``: a rollout of ``n_steps`` steps in each of the ``n_envs``
envs (the intrinsic reward added before GAE), then the PPO update, until ``total_steps``.
The settings are SB3 PPO's, read from ``cfg.algo_kwargs`` (``--preset paper``:
``misc.core.presets.PAPER_PPO``); the intrinsic reward's ``mi_epochs`` (passes over the
episodes a rollout completes, default 1) and ``mi_batch_episodes`` (episodes per
estimator step, default 64) are ``algo_kwargs`` extras, as for ``MISCPPO``. The reward
methods are built by :func:`misc.run.intrinsic.make_intrinsic` (misc, icm, empowerment, ...;
misc-r/-t frozen from ``estimator_from``; misc-f: the policy and normaliser of
``policy_from``, a lean PPO or SB3 PPO run). Only flat Box observations (PlayGround-v1,
PlayGroundTwoBalls-v1) and Box actions; anything else is :class:`LeanUnsupported`. The
engine runs on the CPU (``device: cuda`` is refused; an estimator may use the GPU).

Evaluation (every ``eval_every`` env steps, checked after every step as SB3's callback
does, and at the end): ``misc.run.evaluate.evaluate`` of the deterministic policy on
``make_env(cfg)``, episodes seeded ``1_000_000 + 1000 * seed + i``; a row of eval.csv
with SB3's PPO columns (step, episodes, success_rate, mean_task_reward, the intrinsic
reward's mi_* statistics over the 32 most recent training episodes, wall_time) and the
fresh episodes' success (``eval_fresh_episodes``, :mod:`misc.run.protocols`).

TensorBoard (``tb/lean``): SB3's tags ``rollout/ep_rew_mean``, ``rollout/ep_len_mean``,
``rollout/success_rate``, ``time/fps`` after each rollout, ``train/*`` (policy_gradient_loss,
value_loss, entropy_loss, approx_kl, clip_fraction, loss, explained_variance, std,
clip_range) and MISCPPO's ``misc/mi_reward_mean|std|max``, ``misc/<estimator stats>``,
``misc/task_reward_mean`` after each update (at the step the update follows; SB3 writes
them one rollout later), ``eval/*`` at evaluations.

Checkpoints (every ``checkpoint_every`` steps, checked after each update; at the end; on
SIGTERM / Ctrl-C) hold ``agent.pt`` (policy, Adam, normaliser, the generators of torch
and numpy, episode statistics, the recent episodes; tensors and plain values, loaded with
``weights_only=True``) and ``estimator.pt``; state.json says ``engine: lean-ppo``. A
resume restores all of it. When every env had just finished an episode at the checkpoint
(``n_steps`` a multiple of the episode length, no early terminations, no method wrapper)
the envs' last resets are redone from their saved generator states and the run continues
bit for bit as if never stopped (state.json ``continuation: exact``); otherwise the envs
start fresh episodes seeded ``seed + step + i`` (``continuation: fresh episodes``), as the
SB3 engine does. A stop mid-rollout drops that partial rollout (as SB3 does).
"""
from __future__ import annotations

import math
import os
import random
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

import bullet_envs  # noqa: F401  (registers the env ids)
from misc.run import checkpoint as ck
from misc.configuration.config import TrainConfig
from misc.lean.ppo import (FlatVecEnv, LeanPPO, PPOSettings, UnsupportedSetting, rng_state,
                           set_rng_state)
from misc.lean.trainer import EVAL_SEED_BASE, LeanUnsupported
from misc.configuration.modes import get_mode
from misc.configuration.plan import RunPlan, make_plan
from misc.run.skills import method_wrapper

AGENT_FILE = "agent.pt"
AGENT_FORMAT = "misc-lean-ppo-v1"
ENGINE = "lean-ppo"
TB_DIR = "lean"


# ------------------------------------------------------------------------------ envs
class PPOEnvSpec:
    """What the engine needs of an env id: from the env facts of a run plan
    (:class:`misc.configuration.plan.EnvFacts`), or read from one env made and closed again."""

    def __init__(self, env_id: str, wrap=None, facts=None):
        self.wrap = wrap
        if facts is not None:
            self._read(env_id, facts.observation_space, facts.action_space, facts.horizon,
                       facts.layout)
            return
        from bullet_envs.skills import obs_layout_of

        env = gym.make(env_id)
        try:
            if wrap is not None:
                env = wrap(env)
            self._read(env_id, env.observation_space, env.action_space,
                       getattr(env.spec, "max_episode_steps", None), obs_layout_of(env))
        finally:
            env.close()

    @classmethod
    def of_plan(cls, plan) -> "PPOEnvSpec":
        return cls(plan.config.env_id, plan.env_wrapper, facts=plan.env)

    def _read(self, env_id, space, act, horizon, layout) -> None:
        if not (isinstance(space, spaces.Box) and len(space.shape) == 1):
            raise LeanUnsupported(f"{env_id}: the lean PPO engine needs a flat Box observation, "
                                  f"not {space} (use engine: sb3)")
        if not (isinstance(act, spaces.Box) and len(act.shape) == 1):
            raise LeanUnsupported(f"{env_id}: the lean PPO engine needs a flat Box action "
                                  f"space, not {act} (use engine: sb3)")
        self.obs_dim, self.act_dim = int(space.shape[0]), int(act.shape[0])
        self.low = act.low.astype(np.float32)
        self.high = act.high.astype(np.float32)
        self.horizon = horizon
        self.layout = layout


def make_envs(cfg: TrainConfig, spec: PPOEnvSpec, n: int) -> FlatVecEnv:
    """``n`` envs of the run: the unwrapped envs (the reward method's wrapper on them if
    it has one), the time limit and the +-200 observation clip done by FlatVecEnv."""
    from misc.run.envs import RAW_OBS_CLIP

    made = [gym.make(cfg.env_id) for _ in range(n)]
    envs = [m.unwrapped if spec.wrap is None else spec.wrap(m.unwrapped) for m in made]
    return FlatVecEnv(envs, spec.horizon, RAW_OBS_CLIP, closers=made)


def _env_rng_state(env) -> Dict[str, Any]:
    return env.np_random.bit_generator.state


class ResetLog:
    """How to redo each env's latest reset: its seed, or its generator's state before it.
    Wraps FlatVecEnv.reset and the resets inside FlatVecEnv.step (unwrapped envs only)."""

    def __init__(self, envs: FlatVecEnv):
        self.envs = envs
        self.records: List[Optional[Dict[str, Any]]] = [None] * envs.n
        for i, env in enumerate(envs.envs):
            env.reset = self._logged(i, env, env.reset)

    def _logged(self, i, env, reset):
        def logged_reset(*, seed=None, options=None):
            if seed is not None:
                self.records[i] = {"seed": int(seed)}
            else:
                self.records[i] = {"state": _plain(_env_rng_state(env))}
            return reset(seed=seed, options=options)
        return logged_reset

    def redo(self, records: Optional[List[Dict[str, Any]]] = None) -> np.ndarray:
        """Redo every env's latest reset (``records``: those of a checkpoint; the
        generator put back first): the observations."""
        if records is not None:
            self.records = [dict(r) for r in records]
        obs = []
        for env, rec in zip(self.envs.envs, self.records):
            if "seed" in rec:
                o, _ = env.reset(seed=rec["seed"])
            else:
                env.np_random.bit_generator.state = rec["state"]
                o, _ = env.reset()
            obs.append(o)
        self.envs.t[:] = 0
        self.envs.ep_return = [0.0] * self.envs.n
        return self.envs._clip(np.array(obs, dtype=np.float32))


def _plain(d):
    if isinstance(d, dict):
        return {str(k): _plain(v) for k, v in d.items()}
    return d


# ------------------------------------------------------------------------- the policy
class LeanPPOPolicy:
    """The deterministic policy of a lean PPO run for one raw observation of ``make_env``'s
    env (normalised with the run's statistics, mean action clipped to the bounds)."""

    def __init__(self, cfg: TrainConfig, state: Dict[str, Any], facts=None):
        spec = PPOEnvSpec(cfg.env_id, method_wrapper(cfg), facts=facts)
        s = PPOSettings.from_kwargs(cfg.algo_kwargs, cfg.n_envs)
        self.engine = LeanPPO(FlatVecEnv([], None), spec.obs_dim, spec.act_dim, s,
                              norm_obs=cfg.norm_obs, clip_obs=cfg.clip_obs,
                              action_low=spec.low, action_high=spec.high)
        _check_dims(state, spec)
        self.engine.load_state_dict(state["engine"], optimizer=False)

    def __call__(self, obs) -> np.ndarray:
        return self.engine.predict(np.asarray(obs, np.float32))

    def predict(self, obs, deterministic: bool = True):
        """SB3-style ``(action, None)`` (always the deterministic action)."""
        return self(obs), None


def _check_dims(state, spec) -> None:
    dims = [int(v) for v in state["dims"]]
    if dims != [spec.obs_dim, spec.act_dim]:
        raise ValueError(f"saved agent has (obs, action) sizes {dims}, this env "
                         f"{[spec.obs_dim, spec.act_dim]}")


def load_agent_state(path) -> Dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"agent file not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"corrupt agent file {path} ({type(e).__name__}: {e})") from None
    if not isinstance(state, dict) or state.get("format") != AGENT_FORMAT:
        raise ValueError(f"{path} is not a lean PPO agent file")
    return state


def export_agent(agent_path, out_dir) -> Dict[str, Any]:
    """Write ``out_dir/agent.pt`` with what acting needs of the agent file ``agent_path``:
    the policy (actor and value net) and its observation normaliser (``policy_only``; no
    Adam state, generators, episode statistics or recent episodes). Returns the export's
    record of the policy."""
    state = load_agent_state(agent_path)
    e = state["engine"]
    out = {"format": AGENT_FORMAT, "policy_only": True,
           "engine": {"policy": e["policy"], "normalizer": e.get("normalizer"),
                      "num_timesteps": e.get("num_timesteps", 0),
                      "n_updates": e.get("n_updates", 0), "n_episodes": e.get("n_episodes", 0)},
           "dims": state["dims"], "settings": state.get("settings")}
    with open(Path(out_dir) / AGENT_FILE, "wb") as f:
        torch.save(out, f)
    return {"file": AGENT_FILE, "whole": True,
            "holds": "the PPO policy (actor and value net) and its observation normaliser "
                     "(agent.pt)",
            "left_out": ["the Adam state", "the random generators", "the episode statistics "
                         "and the recent training episodes"]}


def load_policy(cfg: TrainConfig, agent_path, facts=None) -> LeanPPOPolicy:
    """The policy of a lean PPO checkpoint's ``agent.pt`` (``misc eval`` / ``misc video``
    through :mod:`misc.lean.ppo_engine`). ``facts``: the env facts of ``cfg``'s env (with
    its method's wrapper) when the caller has them; else one env is made to read them."""
    return LeanPPOPolicy(cfg, load_agent_state(agent_path), facts=facts)


# ------------------------------------------------------------------------------ the run
class LeanPPORun:
    """State and steps of one lean PPO run (see the module docstring). ``plan``: the run's
    :class:`misc.configuration.plan.RunPlan` (a resolved TrainConfig is planned here)."""

    def __init__(self, plan: RunPlan, progress: bool = True):
        from misc.run.intrinsic import build_estimators  # the shared variant logic

        if not isinstance(plan, RunPlan):
            plan = make_plan(plan, resolved=True)
        self.plan = plan
        self.cfg = cfg = plan.config
        self.s = PPOSettings.from_kwargs(cfg.algo_kwargs, cfg.n_envs)
        self.spec = spec = PPOEnvSpec.of_plan(plan)
        est = build_estimators(plan)
        if est.uses_goals:
            raise LeanUnsupported(f"reward {cfg.reward!r} scores goals; the lean PPO engine has none")
        self.intrinsic, self.reward_intr = est.intrinsic, est.reward
        # the policy's initial weights from the run's seed, as SB3's PPO(seed=...) does
        random.seed(cfg.seed)
        np.random.seed(cfg.seed % 2 ** 32)
        torch.manual_seed(cfg.seed)
        self.envs = make_envs(cfg, spec, cfg.n_envs)
        self.resets = ResetLog(self.envs) if spec.wrap is None else None
        self.engine = LeanPPO(self.envs, spec.obs_dim, spec.act_dim, self.s,
                              intrinsic=self.reward_intr, w_task=cfg.w_task,
                              w_intrinsic=cfg.w_intrinsic, norm_obs=cfg.norm_obs,
                              clip_obs=cfg.clip_obs, action_low=spec.low, action_high=spec.high)
        self.episodes = 0
        self.last_eval = 0
        self.last_ckpt = 0
        self.elapsed0 = 0.0
        self.t0 = time.time()
        self.start_step = 0
        self.timers: Dict[str, float] = {"collect": 0.0, "env": 0.0, "intrinsic": 0.0,
                                         "update": 0.0, "eval": 0.0, "checkpoint": 0.0}
        self.progress = progress
        self._eval_env = None
        self._tb = None
        self._pending_reset = True
        self._restored_resets: Optional[List[Dict[str, Any]]] = None
        self.bar = None
        self.stop = None
        self.eval_csv = None

    @property
    def step(self) -> int:
        return self.engine.num_timesteps

    def wall_time(self) -> float:
        return self.elapsed0 + (time.time() - self.t0)

    # ------------------------------------------------------------------ the loop
    def start(self) -> None:
        """The envs' first observations: a fresh run resets with ``seed + i`` (SB3's
        ``venv.seed(seed)``), a resume redoes the saved resets or starts seeded episodes."""
        eng = self.engine
        if self._restored_resets is not None:
            obs = self.resets.redo(self._restored_resets)
            eng._last_raw, eng._last_obs = obs, eng.normalize(obs)
            eng._last_starts = np.ones(self.envs.n, bool)
            eng.episodes.reset_episodes()
        else:
            base = self.cfg.seed + self.step
            eng.reset([base + i for i in range(self.envs.n)])
        self._pending_reset = False
        self.start_step = self.step
        self.t_learn = time.perf_counter()

    def iteration(self) -> bool:
        """One rollout and update; False when a stop was requested during the rollout."""
        if self._pending_reset:
            self.start()
        eng, tm = self.engine, self.timers
        env0, eval0, collect0, intr0 = (self.envs.env_time, tm["eval"], eng.timers["collect"],
                                        eng.timers["intrinsic"])
        ok = eng.collect_rollout(self._on_step)
        # collection without the evaluations made during it; the env's own share of it
        tm["collect"] += eng.timers["collect"] - collect0 - (tm["eval"] - eval0)
        tm["env"] += self.envs.env_time - env0
        tm["intrinsic"] += eng.timers["intrinsic"] - intr0
        if not ok:
            return False
        self.log_rollout()
        t1 = time.perf_counter()
        stats = eng.train()
        tm["update"] += time.perf_counter() - t1
        self.log_train(stats)
        return True

    def _on_step(self) -> bool:
        step = self.engine.num_timesteps
        if self.bar is not None:
            self.bar.update(step)
        if self.cfg.eval_every and step - self.last_eval >= self.cfg.eval_every:
            self.eval_row()
        return not (self.stop is not None and self.stop.requested)

    # ------------------------------------------------------------------ evaluation
    def eval_env(self):
        if self._eval_env is None:
            from misc.run.envs import make_env

            self._eval_env = make_env(self.cfg, monitor=False)
        return self._eval_env

    def evaluate(self) -> Dict[str, Any]:
        from misc.run.evaluate import evaluate
        from misc.run.metrics import mi_stats
        from misc.run.protocols import fresh_columns_on_env

        t0 = time.perf_counter()
        eng = self.engine
        res = evaluate(eng.predict, self.eval_env(), self.cfg.eval_episodes,
                       seed=EVAL_SEED_BASE + 1000 * self.cfg.seed)
        row = {"step": int(self.step), "episodes": int(eng.n_episodes),
               "success_rate": res["success_rate"], "mean_task_reward": res["mean_task_reward"],
               # the paper's protocol beside it: new episodes at every evaluation
               **fresh_columns_on_env(self.cfg, int(self.step), eng.predict, self.eval_env()),
               **mi_stats(self.intrinsic, eng.recent_batch()),
               "wall_time": round(self.wall_time(), 3)}
        self.last_eval = int(self.step)
        self.timers["eval"] += time.perf_counter() - t0
        return row

    def eval_row(self) -> Dict[str, Any]:
        row = self.evaluate()
        if self.eval_csv is not None:
            self.eval_csv.append(row)
        w = self.tb()
        if w is not None:
            for k in ("success_rate", "mean_task_reward", "mi_estimate", "mi_reward_mean",
                      "fresh_success"):
                if isinstance(row[k], float) and math.isfinite(row[k]):
                    w.add_scalar(f"eval/{k}", row[k], row["step"])
        if self.bar is not None:
            text = (f"eval step {row['step']:,}: success {row['success_rate']:.3f}, "
                    f"task reward {row['mean_task_reward']:.2f}")
            if isinstance(row["mi_reward_mean"], float) and math.isfinite(row["mi_reward_mean"]):
                text += f", MI reward {row['mi_reward_mean']:.3f}"
            self.bar.note(text)
            self.bar.update(row["step"], success=row["success_rate"])
        return row

    # ------------------------------------------------------------------ logging
    def tb(self):
        if self._tb is None:
            try:
                from torch.utils.tensorboard import SummaryWriter

                # a resumed run hides the events the interrupted one wrote after its checkpoint
                self._tb = SummaryWriter(str(Path(self.cfg.run_dir) / "tb" / TB_DIR),
                                         purge_step=self.last_ckpt + 1 if self.last_ckpt else None)
            except Exception:  # tensorboard missing or broken: logs are optional
                self._tb = False
        return self._tb or None

    def log_rollout(self) -> None:
        w = self.tb()
        if w is None:
            return
        eng, step = self.engine, self.step
        if eng.ep_info:
            w.add_scalar("rollout/ep_rew_mean", float(np.mean([e[0] for e in eng.ep_info])), step)
            w.add_scalar("rollout/ep_len_mean", float(np.mean([e[1] for e in eng.ep_info])), step)
        if eng.ep_success:
            w.add_scalar("rollout/success_rate", float(np.mean(eng.ep_success)), step)
        elapsed = max(time.perf_counter() - self.t_learn, sys.float_info.epsilon)
        w.add_scalar("time/fps", int((step - self.start_step) / elapsed), step)

    def log_train(self, stats: Dict[str, float]) -> None:
        w = self.tb()
        if w is None:
            return
        step, ep = self.step, self.engine.episodes
        for k, v in stats.items():
            if k != "n_updates" and isinstance(v, (int, float)) and math.isfinite(v):
                w.add_scalar(f"train/{k}", v, step)
        for k, v in ep.last_intrinsic_stats.items():
            w.add_scalar(f"misc/mi_reward_{k}", v, step)
        for k, v in ep.last_mi_stats.items():
            w.add_scalar(f"misc/{k}", v, step)
        w.add_scalar("misc/task_reward_mean", float(self.engine.rollout.task_rewards.mean()), step)

    # ------------------------------------------------------------------ saving
    def agent_state(self) -> Dict[str, Any]:
        eng = self.engine
        exact = (self.resets is not None and eng.at_boundary
                 and bool(np.all(self.envs.t == 0)) and all(r is not None for r in self.resets.records))
        # (a resumed run saved again before its first rollout keeps the resets it restored)
        return {"format": AGENT_FORMAT, "engine": eng.state_dict(), "rng": rng_state(),
                "dims": [self.spec.obs_dim, self.spec.act_dim],
                "settings": self.s.to_dict(),
                "env_resets": (list(self.resets.records) if exact else
                               self._restored_resets if self._pending_reset else None),
                "recent": [[torch.from_numpy(np.ascontiguousarray(o)), torch.from_numpy(np.ascontiguousarray(a))]
                           for o, a in eng.recent]}

    def checkpoint(self) -> Path:
        t0 = time.perf_counter()
        state = self.agent_state()
        extra = {"engine": ENGINE, "episodes": int(self.engine.n_episodes),
                 "last_eval_step": self.last_eval, "wall_time": self.wall_time(),
                 "env_id": self.cfg.env_id, "algo": self.cfg.algo, "reward": self.cfg.reward,
                 "n_updates": int(self.engine.n_updates),
                 "continuation": "exact" if state["env_resets"] is not None else "fresh episodes",
                 "timers": dict(self.timers)}
        path = ck.save_checkpoint(self.cfg.run_dir, self.step, _Saver(state),
                                  intrinsic=self.intrinsic, save_replay_buffer=False,
                                  extra=extra, keep=self.cfg.keep_checkpoints,
                                  model_file=AGENT_FILE)
        self.last_ckpt = self.step
        self.timers["checkpoint"] += time.perf_counter() - t0
        return path

    def restore(self, ckpt: Path, state: Dict[str, Any]) -> None:
        agent = load_agent_state(ck.checkpoint_file(ckpt, state, "model"))
        if agent.get("policy_only"):
            from misc.run.export import refusal_message

            raise ValueError(refusal_message(ckpt.parent.parent))
        _check_dims(agent, self.spec)
        eng = self.engine
        eng.load_state_dict(agent["engine"])
        eng.recent.clear()
        for o, a in agent.get("recent") or []:
            eng.recent.append((o.numpy().copy(), a.numpy().copy()))
        epath = ck.checkpoint_file(ckpt, state, "estimator")
        if self.intrinsic is not None and epath is not None:
            frozen = getattr(self.intrinsic, "frozen", False)
            ck.load_intrinsic(epath, state.get("intrinsic_class"), None, None, template=self.intrinsic)
            self.intrinsic.frozen = frozen
        set_rng_state(agent["rng"])
        if agent.get("env_resets") is not None and self.resets is not None:
            self._restored_resets = agent["env_resets"]
            eng.at_boundary = True
        step = int(state["step"])
        if eng.num_timesteps != step:
            raise ValueError(f"checkpoint {ckpt}: agent at step {eng.num_timesteps}, state.json {step}")
        self.last_eval = int(state.get("last_eval_step", 0))
        self.last_ckpt = step
        self.elapsed0 = float(state.get("wall_time", 0.0))
        for k, v in (state.get("timers") or {}).items():
            if k in self.timers:
                self.timers[k] = float(v)

    def copy_policy_from(self, run_dir) -> None:
        """misc-f: the policy and normaliser of a lean PPO or SB3 PPO run (fresh Adam)."""
        src_cfg = ck.load_config(run_dir)
        if src_cfg.algo != "ppo":
            raise ValueError(f"policy_from {run_dir} is a {src_cfg.algo} run; this run is PPO")
        c = ck.find_checkpoint(run_dir, "latest")
        st = ck.read_state(c)
        eng = self.engine
        try:
            if st.get("engine") == ENGINE:
                agent = load_agent_state(ck.checkpoint_file(c, st, "model"))
                _check_dims(agent, self.spec)
                eng.ac.load_state_dict(agent["engine"]["policy"])
                if eng.norm is not None and agent["engine"].get("normalizer") is not None:
                    eng.norm.load_state_dict(agent["engine"]["normalizer"])
            else:
                from misc.run.runs import load_run

                src = load_run(run_dir, device="cpu")
                eng.ac.load_state_dict(src.model.policy.state_dict())
                if eng.norm is not None and src.normalizer is not None:
                    rms = src.normalizer.obs_rms
                    if isinstance(rms, dict):
                        raise ValueError(f"policy_from {run_dir} normalises Dict observations")
                    eng.norm.load_state_dict({"mean": rms.mean, "var": rms.var, "count": rms.count})
        except (RuntimeError, KeyError) as e:
            raise ValueError(f"policy of {run_dir} does not fit this run's networks "
                             f"(different env or net_arch?): {e}") from None

    def close(self) -> None:
        self.envs.close()
        if self._eval_env is not None:
            self._eval_env.close()
        if self._tb:
            self._tb.close()


class _Saver:
    """What misc.run.checkpoint.save_checkpoint needs of a model."""

    replay_buffer = None

    def __init__(self, state: Dict[str, Any]):
        self.state = state

    def save(self, path) -> None:
        with open(path, "wb") as f:
            torch.save(self.state, f)
            f.flush()
            os.fsync(f.fileno())


def _check_config(cfg: TrainConfig) -> None:
    if cfg.algo != "ppo":
        raise LeanUnsupported(f"the lean PPO engine trains PPO, not {cfg.algo!r}")
    if cfg.her:
        raise LeanUnsupported("PPO has no HER")
    if str(cfg.device).startswith("cuda"):
        raise LeanUnsupported("the lean PPO engine runs on the CPU (device: cpu or auto)")
    mode = get_mode(cfg.reward)
    if mode.fixed_skill or (mode.copy_policy and mode.intrinsic == "fresh"):
        raise LeanUnsupported(f"reward {cfg.reward!r} (skill inputs of a copied policy) is not "
                              "supported by the lean PPO engine (use engine: sb3)")
    try:
        PPOSettings.from_kwargs(cfg.algo_kwargs, cfg.n_envs)
    except UnsupportedSetting as e:
        raise LeanUnsupported(f"{e} (use engine: sb3)") from None


def check_plan(plan: RunPlan) -> None:
    """LeanUnsupported (a ValueError) when the lean PPO engine cannot run ``plan`` (its env
    facts, no env made)."""
    _check_config(plan.config)
    if "goal" in plan.estimators.needs:
        raise LeanUnsupported(f"reward {plan.config.reward!r} scores goals; the lean PPO engine "
                              "has none (use engine: sb3)")
    PPOEnvSpec.of_plan(plan)


def check_supported(cfg: TrainConfig) -> None:
    """LeanUnsupported (a ValueError) when the lean PPO engine cannot run ``cfg`` (resolved;
    its env is made once to see)."""
    _check_config(cfg)
    PPOEnvSpec(cfg.env_id, method_wrapper(cfg))


# ------------------------------------------------------------------------------ train
def train(plan: RunPlan, resume: bool = True, progress: bool = True,
          restart: bool = False) -> Path:
    """Train ``plan`` (a :class:`misc.configuration.plan.RunPlan` of ``engine: lean-ppo``, ``algo: ppo``;
    a TrainConfig is planned first, with ``engine: lean-ppo`` when it names none) into its
    run directory; see the module docstring. Returns the run directory. A SIGTERM or SIGINT
    stops it after the current env step with a checkpoint (SystemExit 143 / 130)."""
    from misc.run.metrics import EvalCSV, eval_rows_kept
    from misc.run.rundir import GracefulStop, start_run

    if not isinstance(plan, RunPlan):
        cfg = plan if plan.engine is not None else plan.replace(engine=ENGINE)
        plan = make_plan(cfg)
    cfg = plan.config
    check_plan(plan)  # (make_plan ran the rules of the plan's engine)
    if cfg.torch_threads:
        torch.set_num_threads(int(cfg.torch_threads))
    handle, ckpt, state = start_run(cfg, resume, restart, engine=ENGINE)
    run_dir = Path(cfg.run_dir)
    run = None
    try:
        run = LeanPPORun(plan, progress)
        if ckpt is not None:
            run.restore(ckpt, state)
        elif plan.mode.copy_policy:
            run.copy_policy_from(cfg.policy_from)
        cfg.to_yaml(run_dir / ck.CONFIG_FILE)
    except BaseException:
        if run is not None:
            run.close()
        handle.abandon() if ckpt is None else handle.close()
        raise
    run.eval_csv = EvalCSV(run_dir / ck.EVAL_FILE, keep_upto=eval_rows_kept(state))
    run.bar = _progress(cfg.total_steps, run.step, progress, f"{cfg.reward} {cfg.env_id}")
    try:
        with GracefulStop() as stop:
            run.stop = stop
            try:
                while run.step < cfg.total_steps and not stop.requested:
                    if not run.iteration():
                        break
                    if cfg.checkpoint_every and run.step - run.last_ckpt >= cfg.checkpoint_every:
                        run.checkpoint()
                if stop.requested:
                    path = run.checkpoint()
                    print(f"stopped at step {run.step:,}: checkpoint {path}; run the same "
                          "command to resume", file=sys.stderr)
                    raise SystemExit(stop.exit_code)
                if run.last_eval != run.step or run.eval_csv.rows == 0:
                    run.eval_row()
                run.checkpoint()
            except KeyboardInterrupt:
                # a second Ctrl-C: the state of the interrupted step is not saved; the last
                # checkpoint is kept
                print(f"interrupted at step {run.step:,}; resume starts from the last "
                      "checkpoint", file=sys.stderr)
                raise
    finally:
        if run.bar is not None:
            run.bar.close()
        run.close()
        handle.close()
    return run_dir


def _progress(total: int, initial: int, enabled: bool, label: str):
    if not enabled:
        return None
    from misc.run.progress import Progress

    return Progress(total=total, initial=initial, label=label)


__all__ = ["train", "LeanPPORun", "LeanPPOPolicy", "load_policy", "load_agent_state", "export_agent",
           "check_supported", "check_plan", "PPOEnvSpec", "make_envs", "LeanUnsupported", "ENGINE",
           "AGENT_FILE", "AGENT_FORMAT"]
