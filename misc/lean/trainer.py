"""The lean DDPG trainer: the original's schedule in one process, one run directory out.

One **cycle** (the original's, with all of its 16 workers x 2 envs in one process):

1. every one of the ``n_envs`` envs plays one whole episode (``T`` steps); the policy's
   forward pass is batched over the envs; exploration is the original's (Gaussian noise,
   then a uniform random action with probability ``random_eps``);
2. the episodes go into the episode buffer and their states and goals into the running
   normalisers (std floor 0.01);
3. ``gradient_steps`` times: one estimator step on ``mi_batch_episodes`` whole episodes
   (reward ``misc`` only: the estimator is trained online), then one actor/critic step on
   ``batch_size`` transitions whose reward is computed now
   (``w_task * task + w_intrinsic * intrinsic(current estimator)``); reward ``per`` draws them
   by TD-error priority and weights the critic loss (:mod:`misc.lean.per_buffer`);
4. ONE polyak update of the target networks.

With the paper's ``n_envs = 32`` a cycle is 1,600 env steps and 40 gradient steps; 50
cycles are one epoch (80,000 steps) and 50 epochs the paper's 4 M steps.

Evaluation (every ``eval_every`` env steps and at the end): ``eval_episodes`` episodes of
the deterministic policy, run in parallel envs, seeded ``1_000_000 + 1000 * seed + i``;
success is ``info["is_success"]`` at the last step. Then ``eval_fresh_episodes`` new
episodes (the paper's protocol, :mod:`misc.run.protocols`). A row of ``eval.csv`` also holds the
MI estimate and MI reward of the latest training episodes, the object's path length per
episode (envs whose layout names ``object_pos``), and the same two figures for uniformly
random episodes (recorded once per run, scored with the current estimator) as a baseline.

Checkpoints (every ``checkpoint_every`` steps, at the end, on Ctrl-C and SIGTERM) hold
``agent.pt`` (networks, optimisers, normalisers, random generators; tensors and plain
values only, loaded with ``weights_only=True``), ``estimator.pt`` and the episode buffer
as ``replay_buffer.npz`` (no pickle). A run directory with a checkpoint is resumed.
"""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

import bullet_envs  # noqa: F401  (registers the env ids: a run may be loaded in a fresh process)
from misc.run import checkpoint as ck
from misc.configuration.config import TrainConfig
from misc.lean.buffer import EpisodeBuffer
from misc.lean.ddpg import DDPG, explore
from misc.lean.normalizer import Normalizer
from misc.lean.settings import ENGINE_NAME, LeanDDPGSettings
from misc.configuration.plan import RunPlan, make_plan
from misc.run.protocols import fresh_columns
from misc.run.skills import method_wrapper, skill_size, widen_lean_agent

AGENT_FILE = "agent.pt"
REPLAY_FILE = "replay_buffer.npz"
AGENT_FORMAT = "misc-lean-ddpg-v1"
EVAL_SEED_BASE = 1_000_000
RANDOM_SEED_BASE = 2_000_000
RANDOM_EPISODES = 32


class LeanUnsupported(ValueError):
    """The config asks for something the lean engine does not do (use engine: sb3)."""


# ------------------------------------------------------------------------------ envs
class EnvSpec:
    """What the engine needs to know about an env id: from the env facts of a run plan
    (:class:`misc.configuration.plan.EnvFacts`), or read from one env made and closed again."""

    def __init__(self, env_id: str, wrap=None, facts=None):
        # ``wrap``: the reward method's env wrapper (misc.run.skills.method_wrapper: DIAYN's
        # skills), put on the batch's unwrapped envs too
        self.wrap = wrap
        if facts is None:
            from misc.configuration.plan import probe_env_id

            facts = probe_env_id(env_id, wrap)
        space = facts.observation_space
        self.horizon = facts.horizon
        self.layout = facts.layout
        if isinstance(space, spaces.Dict):
            self.obs_key = facts.obs_key or "observation"
            if self.obs_key not in space.spaces:
                raise LeanUnsupported(f"{env_id}: Dict observation without key {self.obs_key!r}")
            self.goal_key = "desired_goal" if "desired_goal" in space.spaces else None
            bad = [k for k in space.spaces if k not in (self.obs_key, self.goal_key, "achieved_goal")]
            if bad:
                raise LeanUnsupported(f"{env_id}: the lean engine feeds the policy "
                                      f"{self.obs_key!r} and 'desired_goal' only; other keys {bad}")
            self.obs_dim = int(np.prod(space[self.obs_key].shape))
            self.goal_dim = int(np.prod(space[self.goal_key].shape)) if self.goal_key else 0
        elif isinstance(space, spaces.Box) and len(space.shape) == 1:
            self.obs_key, self.goal_key = None, None
            self.obs_dim, self.goal_dim = int(space.shape[0]), 0
        else:
            raise LeanUnsupported(f"{env_id}: the lean engine needs a flat Box or a goal Dict "
                                  f"observation, not {space}")
        act = facts.action_space
        if not isinstance(act, spaces.Box) or len(act.shape) != 1:
            raise LeanUnsupported(f"{env_id}: DDPG needs a flat Box action space, got {act}")
        if not (np.allclose(act.low, -1) and np.allclose(act.high, 1)):
            raise LeanUnsupported(f"{env_id}: the lean engine expects actions in [-1, 1]")
        self.act_dim = int(act.shape[0])
        # best per-step task reward when known (the Fetch envs: -1/0 and -distance), for
        # the automatic Bellman target clip (misc.estimators.returns); None: unknown, no clip
        self.task_high = facts.task_high
        if not self.horizon:
            raise LeanUnsupported(f"{env_id}: the lean engine needs fixed-length episodes "
                                  "(a registered max_episode_steps)")
        self.horizon = int(self.horizon)

    @classmethod
    def of_plan(cls, plan) -> "EnvSpec":
        return cls(plan.config.env_id, plan.env_wrapper, facts=plan.env)


class BatchEnv:
    """``n`` envs of one id stepped in turn in this process (the unwrapped envs: the time
    limit is the batch's own, goals are zeroed here when asked, raw states clipped)."""

    def __init__(self, env_id: str, n: int, spec: EnvSpec, zero_goals: bool, obs_clip: float,
                 **env_kwargs):
        self.spec, self.n = spec, int(n)
        self.zero_goals, self.obs_clip = bool(zero_goals), float(obs_clip)
        self._wrapped = [gym.make(env_id, **env_kwargs) for _ in range(self.n)]
        self.envs = [e.unwrapped if spec.wrap is None else spec.wrap(e.unwrapped)
                     for e in self._wrapped]

    def _split(self, obs_list) -> Tuple[np.ndarray, np.ndarray]:
        sp = self.spec
        if sp.obs_key is None:
            o = np.asarray(obs_list, dtype=np.float32)
            g = np.zeros((len(obs_list), 0), np.float32)
        else:
            o = np.asarray([ob[sp.obs_key] for ob in obs_list], dtype=np.float32)
            if sp.goal_key is None or self.zero_goals:
                g = np.zeros((len(obs_list), sp.goal_dim), np.float32)
            else:
                g = np.asarray([ob[sp.goal_key] for ob in obs_list], dtype=np.float32)
        np.clip(o, -self.obs_clip, self.obs_clip, out=o)
        np.clip(g, -self.obs_clip, self.obs_clip, out=g)
        return o.reshape(len(obs_list), -1), g.reshape(len(obs_list), -1)

    def reset(self, seeds: Optional[List[Optional[int]]] = None, count: Optional[int] = None):
        count = self.n if count is None else int(count)
        seeds = seeds if seeds is not None else [None] * count
        return self._split([self.envs[i].reset(seed=seeds[i])[0] for i in range(count)])

    def step(self, actions: np.ndarray, count: Optional[int] = None):
        count = self.n if count is None else int(count)
        obs_list, rew, succ = [], np.empty(count, np.float32), np.empty(count, np.float32)
        for i in range(count):
            ob, r, terminated, truncated, info = self.envs[i].step(actions[i])
            if terminated:
                raise LeanUnsupported("an episode terminated before its time limit: the lean "
                                      "engine needs fixed-length episodes (use engine: sb3)")
            obs_list.append(ob)
            rew[i] = r
            succ[i] = float(info.get("is_success", 0.0))
        o, g = self._split(obs_list)
        return o, g, rew, succ

    def close(self) -> None:
        for e in self._wrapped:
            e.close()


# ------------------------------------------------------------------------ the agent
class LeanAgent:
    """DDPG, its normalisers and the run's random generators: what ``agent.pt`` holds."""

    def __init__(self, spec: EnvSpec, s: LeanDDPGSettings, clip: Optional[Tuple[float, float]],
                 device: str, seed: int):
        self.spec, self.settings = spec, s
        self.device = torch.device(device)
        self.o_norm = Normalizer(spec.obs_dim, eps=s.norm_eps, device=self.device)
        self.g_norm = Normalizer(spec.goal_dim, eps=s.norm_eps, device=self.device)
        self.ddpg = DDPG(spec.obs_dim + spec.goal_dim, spec.act_dim, hidden=s.net_arch,
                         lr_actor=s.learning_rate, lr_critic=s.learning_rate, gamma=s.gamma,
                         polyak=1.0 - s.tau, action_l2=s.action_l2, target_clip=clip,
                         device=self.device, seed=seed)
        self.rng = np.random.default_rng(seed)

    def inputs_t(self, o: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        x = self.o_norm.normalize_t(o)
        if self.spec.goal_dim:
            x = torch.cat([x, self.g_norm.normalize_t(g)], dim=-1)
        return x

    def act(self, o: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Deterministic actions for raw (clipped) states and goals (N, .)."""
        x = self.inputs_t(torch.as_tensor(o, device=self.device),
                          torch.as_tensor(g, device=self.device))
        return self.ddpg.act(x).cpu().numpy()

    def state_dict(self) -> Dict[str, Any]:
        return {"format": AGENT_FORMAT, "ddpg": self.ddpg.state_dict(),
                "o_norm": self.o_norm.state_dict(), "g_norm": self.g_norm.state_dict(),
                "rng": _plain(self.rng.bit_generator.state),
                "torch_rng": torch.get_rng_state(),
                "dims": [self.spec.obs_dim, self.spec.goal_dim, self.spec.act_dim]}

    def load_state_dict(self, state: Dict[str, Any], optimizers: bool = True, rng: bool = True,
                        policy_only: bool = False) -> None:
        """``policy_only``: admit an export's agent (the actor and the normalisers alone,
        :func:`export_agent`), for acting."""
        if state.get("format") != AGENT_FORMAT:
            raise ValueError(f"not a lean DDPG agent (format {state.get('format')!r})")
        dims = [int(v) for v in state["dims"]]
        mine = [self.spec.obs_dim, self.spec.goal_dim, self.spec.act_dim]
        if dims != mine:
            raise ValueError(f"saved agent has (obs, goal, action) sizes {dims}, this env {mine}")
        if state.get("policy_only") and (rng or optimizers or not policy_only):
            raise ValueError("the saved agent holds the actor and normalisers only (an export, "
                             "misc export): it can act, not be trained on; use the full run")
        self.ddpg.load_state_dict(state["ddpg"], optimizers=optimizers,
                                  actor_only=policy_only)
        self.o_norm.load_state_dict(state["o_norm"])
        self.g_norm.load_state_dict(state["g_norm"])
        if rng:
            self.rng.bit_generator.state = state["rng"]
            torch.set_rng_state(state["torch_rng"])

    def save(self, path) -> None:
        with open(path, "wb") as f:
            torch.save(self.state_dict(), f)
            f.flush()
            os.fsync(f.fileno())


def _plain(d):
    if isinstance(d, dict):
        return {str(k): _plain(v) for k, v in d.items()}
    return d


def load_agent_state(path) -> Dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"agent file not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"corrupt agent file {path} ({type(e).__name__}: {e})") from None
    if not isinstance(state, dict) or state.get("format") != AGENT_FORMAT:
        raise ValueError(f"{path} is not a lean DDPG agent file")
    return state


class LeanPolicy:
    """The deterministic policy of a lean run for one raw observation of the run's env
    (``misc.run.envs.make_env``: goals already zeroed when the run hid them)."""

    def __init__(self, spec: EnvSpec, s: LeanDDPGSettings, state: Dict[str, Any], zero_goals: bool,
                 device: str = "cpu"):
        self.agent = LeanAgent(spec, s, None, device, 0)
        self.agent.load_state_dict(state, optimizers=False, rng=False, policy_only=True)
        self.spec, self.zero_goals, self.obs_clip = spec, zero_goals, s.obs_clip

    def __call__(self, obs) -> np.ndarray:
        sp = self.spec
        if sp.obs_key is None:
            o = np.asarray(obs, np.float32).reshape(1, -1)
            g = np.zeros((1, 0), np.float32)
        else:
            o = np.asarray(obs[sp.obs_key], np.float32).reshape(1, -1)
            if sp.goal_key is None or self.zero_goals:
                g = np.zeros((1, sp.goal_dim), np.float32)
            else:
                g = np.asarray(obs[sp.goal_key], np.float32).reshape(1, -1)
        o, g = np.clip(o, -self.obs_clip, self.obs_clip), np.clip(g, -self.obs_clip, self.obs_clip)
        return self.agent.act(o, g)[0]

    def predict(self, obs, deterministic: bool = True):
        """SB3-style ``(action, None)``."""
        return self(obs), None


def export_agent(agent_path, out_dir) -> Dict[str, Any]:
    """Write ``out_dir/agent.pt`` with what acting needs of the agent file ``agent_path``:
    the actor and the observation and goal normalisers (``policy_only``; no critic, target
    networks, Adam states or generators). Returns the export's record of the policy."""
    state = load_agent_state(agent_path)
    d = state["ddpg"]
    out = {"format": AGENT_FORMAT, "policy_only": True,
           "ddpg": {"actor": d["actor"], "sizes": d["sizes"], "n_updates": d["n_updates"],
                    "n_target_updates": d["n_target_updates"]},
           "o_norm": state["o_norm"], "g_norm": state["g_norm"], "dims": state["dims"]}
    with open(Path(out_dir) / AGENT_FILE, "wb") as f:
        torch.save(out, f)
    return {"file": AGENT_FILE, "whole": False,
            "holds": "the DDPG actor and the observation and goal normalisers (agent.pt)",
            "left_out": ["the critic and the target networks", "the Adam states of actor and "
                         "critic", "the random generators"]}


def load_policy(cfg: TrainConfig, agent_path, device: str = "cpu", facts=None) -> LeanPolicy:
    """The policy of a lean run of ``cfg`` from its agent file (``facts``: the env facts of
    the run's env when known, else read from one env)."""
    spec = EnvSpec(cfg.env_id, None, facts=facts) if facts is not None else \
        EnvSpec(cfg.env_id, method_wrapper(cfg))
    return LeanPolicy(spec, LeanDDPGSettings.from_kwargs(cfg.algo_kwargs),
                      load_agent_state(agent_path), bool(cfg.zero_goals), device)


# --------------------------------------------------------------------------- metrics
def object_path_length(traj: np.ndarray, layout) -> float:
    """Mean over episodes of the summed |object_pos_{t+1} - object_pos_t| (m); NaN when the
    layout has no ``object_pos``."""
    if layout is None or "object_pos" not in getattr(layout, "names", ()):
        return float("nan")
    obj = layout.get(traj, "object_pos")
    return float(np.linalg.norm(np.diff(obj, axis=1), axis=-1).sum(axis=1).mean())


def reward_stats(intrinsic, traj: np.ndarray, acts: np.ndarray, goals=None) -> Dict[str, float]:
    from misc.run.metrics import mi_stats

    return mi_stats(intrinsic, (traj, acts), goals=goals)


# ------------------------------------------------------------------------------ the run
class LeanRun:
    """State and steps of one lean run (see the module docstring). ``plan``: the run's
    :class:`misc.configuration.plan.RunPlan` (a resolved TrainConfig is planned here)."""

    def __init__(self, plan: RunPlan, progress: bool = True):
        from misc.run.intrinsic import build_estimators  # the shared variant logic

        if not isinstance(plan, RunPlan):
            plan = make_plan(plan, resolved=True)
        self.plan = plan
        self.cfg = cfg = plan.config
        self.s = LeanDDPGSettings.from_kwargs(cfg.algo_kwargs)
        self.spec = spec = EnvSpec.of_plan(plan)
        self.device = plan.device
        self.est = est = build_estimators(plan)
        self.intrinsic, self.reward_intr, self.priority = est.intrinsic, est.reward, est.priority
        self.train_estimator = est.trains
        # the Bellman target clip, "auto" from the estimator's own clip (misc.estimators.returns)
        self.target_clip = clip = est.target_clip(self.s.target_clip, self.s.gamma, spec.task_high)
        self.agent = LeanAgent(spec, self.s, clip, self.device, cfg.seed)
        self.per = None  # reward per: misc.estimators.per.PERSettings, transitions by TD-error priority
        if plan.estimators.per:
            from misc.lean.per_buffer import PEREpisodeBuffer
            from misc.estimators.per import PERSettings

            self.per = PERSettings.from_dict(cfg.per)
            self.buffer = PEREpisodeBuffer(self.s.buffer_size, spec.horizon, spec.obs_dim,
                                           spec.goal_dim, spec.act_dim, self.per)
        else:
            self.buffer = EpisodeBuffer(self.s.buffer_size, spec.horizon, spec.obs_dim,
                                        spec.goal_dim, spec.act_dim,
                                        prioritised=self.priority is not None)
        self.envs = BatchEnv(cfg.env_id, cfg.n_envs, spec, cfg.zero_goals, self.s.obs_clip)
        self._eval_envs: Optional[BatchEnv] = None
        self.step = 0
        self.episodes = 0
        self.cycles = 0
        self.last_eval = 0
        self.last_ckpt = 0
        self.elapsed0 = 0.0
        self.t0 = time.time()
        self._mi_debt = 0.0
        self._seed_next_reset: Optional[int] = cfg.seed * 100_003
        self.timers: Dict[str, float] = {"collect": 0.0, "estimator": 0.0, "reward": 0.0,
                                         "update": 0.0, "eval": 0.0, "checkpoint": 0.0}
        self.last_train: Dict[str, float] = {}
        self.random_episodes: Optional[Tuple[np.ndarray, np.ndarray]] = None
        self.progress = progress
        self._tb = None

    # ------------------------------------------------------------------ pieces
    def wall_time(self) -> float:
        return self.elapsed0 + (time.time() - self.t0)

    def collect(self, policy: str = "explore") -> Tuple[np.ndarray, ...]:
        """One episode in every env: states (N, T+1, D), goals (N, T, G), actions (N, T, A),
        task rewards (N, T), final success (N,). ``policy``: explore | random."""
        n, T, sp = self.envs.n, self.spec.horizon, self.spec
        O = np.empty((n, T + 1, sp.obs_dim), np.float32)
        G = np.empty((n, T, sp.goal_dim), np.float32)
        A = np.empty((n, T, sp.act_dim), np.float32)
        R = np.empty((n, T), np.float32)
        seeds = None
        if self._seed_next_reset is not None:
            seeds = [self._seed_next_reset + i for i in range(n)]
            self._seed_next_reset = None
        o, g = self.envs.reset(seeds)
        rng, s = self.agent.rng, self.s
        succ = np.zeros(n, np.float32)
        for t in range(T):
            O[:, t], G[:, t] = o, g
            if policy == "random" or self.step < s.learning_starts:
                u = rng.uniform(-1.0, 1.0, size=(n, sp.act_dim)).astype(np.float32)
            else:
                u = explore(self.agent.act(o, g), s.noise, s.random_eps, rng)
            A[:, t] = u
            o, g, R[:, t], succ = self.envs.step(u)
        O[:, T] = o
        return O, G, A, R, succ

    def store(self, O, G, A, R) -> None:
        prio = None
        if self.priority is not None:
            prio = self.priority.episode_priorities(O, A)
        self.buffer.store(O, G, A, R, prio)
        self.agent.o_norm.update(O[:, :-1])
        if self.spec.goal_dim:
            self.agent.g_norm.update(G)

    def train_cycle(self) -> None:
        s, ag, dev = self.s, self.agent, self.device
        rng = ag.rng
        n_mi = 0
        if self.train_estimator and s.mi_updates_per_step:
            self._mi_debt += s.gradient_steps * s.mi_updates_per_step
            n_mi = int(self._mi_debt + 1e-9)
            self._mi_debt -= n_mi
        mi_sums: Dict[str, float] = {}
        closs = aloss = qmean = None
        steps = s.gradient_steps
        mi_per = [n_mi // steps + (1 if k < n_mi % steps else 0) for k in range(steps)]
        intr_r = []
        for k in range(steps):
            if mi_per[k]:
                t0 = time.perf_counter()
                for _ in range(mi_per[k]):
                    if self.est.uses_goals:  # DISCERN: + the goals
                        traj, acts, goals = self.buffer.sample_episodes(
                            s.mi_batch_episodes, rng, goals=True)
                        stats = self.intrinsic.update(traj, acts, goals=goals)
                    else:
                        traj, acts = self.buffer.sample_episodes(s.mi_batch_episodes, rng)
                        stats = self.intrinsic.update(traj, acts)
                    for key, v in (stats or {}).items():
                        mi_sums[key] = mi_sums.get(key, 0.0) + float(v)
                self.timers["estimator"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            w = None
            if self.per is not None:  # prioritised replay: importance weights, beta annealed
                from misc.estimators.per import beta_at

                beta = beta_at(self.per.beta0, self.step, self.cfg.total_steps)
                ep, t, w = self.buffer.sample_prioritised(s.batch_size, rng, beta)
                w = torch.as_tensor(w.reshape(-1, 1), device=dev)
            else:
                ep, t = self.buffer.sample_indices(s.batch_size, rng)
            tr = self.buffer.transitions(ep, t)
            r = tr["rew"] * self.cfg.w_task if self.cfg.w_task != 1.0 else tr["rew"]
            if self.reward_intr is not None and self.cfg.w_intrinsic:
                kw = ({"goals": tr["goal"], "last": t == self.buffer.T - 1}
                      if self.est.uses_goals else {})
                ri = np.asarray(self.reward_intr.reward(tr["obs"], tr["next_obs"], tr["acts"],
                                                        **kw), np.float32)
                intr_r.append(ri)
                r = r + self.cfg.w_intrinsic * ri
            t1 = time.perf_counter()
            self.timers["reward"] += t1 - t0
            x = ag.inputs_t(torch.as_tensor(tr["obs"], device=dev), torch.as_tensor(tr["goal"], device=dev))
            x2 = ag.inputs_t(torch.as_tensor(tr["next_obs"], device=dev),
                             torch.as_tensor(tr["next_goal"], device=dev))
            a = torch.as_tensor(tr["acts"], device=dev)
            rt = torch.as_tensor(np.asarray(r, np.float32).reshape(-1, 1), device=dev)
            c, a_l, q = ag.ddpg.update(x, a, rt, x2, weights=w)
            if w is not None:  # the sampled transitions' new priorities: |TD error| + eps
                self.buffer.update_priorities(ep, t, ag.ddpg.last_td_error.cpu().numpy().reshape(-1))
            closs = c if closs is None else closs + c
            aloss = a_l if aloss is None else aloss + a_l
            qmean = q if qmean is None else qmean + q
            self.timers["update"] += time.perf_counter() - t1
        t1 = time.perf_counter()
        ag.ddpg.update_targets()
        self.timers["update"] += time.perf_counter() - t1
        sums = {"critic_loss": float(closs) / steps, "actor_loss": float(aloss) / steps,
                "q_mean": float(qmean) / steps}
        if self.per is not None:
            sums["per_beta"] = beta
        if n_mi:
            sums.update({f"mi_{k}" if not k.startswith("mi_") else k: v / n_mi for k, v in mi_sums.items()})
        if intr_r:
            allr = np.concatenate(intr_r)
            sums.update(mi_reward_batch_mean=float(allr.mean()), mi_reward_batch_max=float(allr.max()))
            clip = getattr(self.reward_intr, "clip", None)
            if clip is not None:  # the share of rewards at the clip's top
                sums["mi_reward_clip_rate"] = float(np.mean(allr >= float(clip[1]) - 1e-6))
        self.last_train = sums

    def cycle(self) -> None:
        t0 = time.perf_counter()
        O, G, A, R, succ = self.collect()
        self.store(O, G, A, R)
        self.timers["collect"] += time.perf_counter() - t0
        self.step += self.envs.n * self.spec.horizon
        self.episodes += self.envs.n
        self.cycles += 1
        trained = self.step > self.s.learning_starts
        if trained:
            self.train_cycle()
        self.log_cycle(R, succ, self.envs.n * self.spec.horizon / (time.perf_counter() - t0),
                       trained)

    # ------------------------------------------------------------------ evaluation
    def eval_envs(self) -> BatchEnv:
        if self._eval_envs is None:
            n = max(1, min(self.cfg.eval_episodes, self.cfg.n_envs))
            self._eval_envs = BatchEnv(self.cfg.env_id, n, self.spec, self.cfg.zero_goals, self.s.obs_clip)
        return self._eval_envs

    def run_policy(self, seeds: List[int], random_actions: bool = False, goals: bool = False):
        """Episodes from ``seeds`` with the deterministic policy (or uniform actions):
        success (E,), summed task reward (E,), states (E, T+1, D), actions (E, T, A)
        (and, with ``goals``, the goals the policy saw (E, T, G))."""
        env, T, sp = self.eval_envs(), self.spec.horizon, self.spec
        succ, ret, trajs, actss, goalss = [], [], [], [], []
        rng = np.random.default_rng(seeds[0] if seeds else 0)
        for start in range(0, len(seeds), env.n):
            chunk = seeds[start:start + env.n]
            m = len(chunk)
            o, g = env.reset(list(chunk), count=m)
            O = np.empty((m, T + 1, sp.obs_dim), np.float32)
            A = np.empty((m, T, sp.act_dim), np.float32)
            G = np.empty((m, T, sp.goal_dim), np.float32)
            total = np.zeros(m, np.float64)
            for t in range(T):
                O[:, t], G[:, t] = o, g
                u = (rng.uniform(-1, 1, size=(m, sp.act_dim)).astype(np.float32) if random_actions
                     else self.agent.act(o, g))
                A[:, t] = u
                o, g, r, s = env.step(u, count=m)
                total += r
            O[:, T] = o
            succ.append(s)
            ret.append(total)
            trajs.append(O)
            actss.append(A)
            goalss.append(G)
        out = (np.concatenate(succ), np.concatenate(ret), np.concatenate(trajs), np.concatenate(actss))
        return out + (np.concatenate(goalss),) if goals else out

    def record_random_baseline(self) -> None:
        seeds = [RANDOM_SEED_BASE + 1000 * self.cfg.seed + i for i in range(RANDOM_EPISODES)]
        _, _, traj, acts, goals = self.run_policy(seeds, random_actions=True, goals=True)
        self.random_episodes = (traj, acts)
        self.random_goals = goals

    def evaluate(self) -> Dict[str, Any]:
        t0 = time.perf_counter()
        seeds = [EVAL_SEED_BASE + 1000 * self.cfg.seed + i for i in range(self.cfg.eval_episodes)]
        succ, ret, _, _ = self.run_policy(seeds)
        traj, acts, goals = self.buffer.recent(min(self.envs.n, 64), goals=True)
        row: Dict[str, Any] = {"step": self.step, "episodes": self.episodes,
                               "success_rate": float(succ.mean()), "mean_task_reward": float(ret.mean())}
        # the paper's protocol beside it: new episodes at every evaluation (misc.run.protocols)
        row.update(fresh_columns(self.cfg, self.step, lambda s: self.run_policy(s)[0]))
        row.update(reward_stats(self.intrinsic, traj, acts, goals))
        row["object_motion"] = object_path_length(traj, self.spec.layout)
        if self.random_episodes is None:
            self.record_random_baseline()
        rtraj, racts = self.random_episodes
        row["random_object_motion"] = object_path_length(rtraj, self.spec.layout)
        row["random_mi_reward_mean"] = reward_stats(self.intrinsic, rtraj, racts,
                                                    getattr(self, "random_goals", None))["mi_reward_mean"]
        row["wall_time"] = round(self.wall_time(), 3)
        self.last_eval = self.step
        self.timers["eval"] += time.perf_counter() - t0
        return row

    # ------------------------------------------------------------------ saving
    def checkpoint(self) -> Path:
        t0 = time.perf_counter()
        extra = {"engine": ENGINE_NAME, "episodes": self.episodes, "cycles": self.cycles,
                 "last_eval_step": self.last_eval, "wall_time": self.wall_time(),
                 "env_id": self.cfg.env_id, "algo": self.cfg.algo, "reward": self.cfg.reward,
                 "mi_debt": self._mi_debt, "timers": dict(self.timers)}
        path = ck.save_checkpoint(
            self.cfg.run_dir, self.step, _Saver(self), intrinsic=self.intrinsic,
            save_replay_buffer=self.cfg.save_replay_buffer, extra=extra,
            keep=self.cfg.keep_checkpoints,
            replay_max_bytes=int(self.cfg.replay_buffer_max_mb * 2 ** 20),
            model_file=AGENT_FILE, replay_file=REPLAY_FILE)
        self.last_ckpt = self.step
        self.timers["checkpoint"] += time.perf_counter() - t0
        return path

    def restore(self, ckpt: Path, state: Dict[str, Any]) -> None:
        self.agent.load_state_dict(load_agent_state(ck.checkpoint_file(ckpt, state, "model")))
        epath = ck.checkpoint_file(ckpt, state, "estimator")
        if self.intrinsic is not None and epath is not None:
            frozen = getattr(self.intrinsic, "frozen", False)
            ck.load_intrinsic(epath, state.get("intrinsic_class"), None, None, template=self.intrinsic)
            self.intrinsic.frozen = frozen
        rpath = ck.checkpoint_file(ckpt, state, "replay_buffer")
        if rpath is not None:
            ck.require_suffix(rpath, ".npz", "replay buffer")
            self.buffer.load(rpath)
        self.step = int(state["step"])
        self.episodes = int(state.get("episodes", 0))
        self.cycles = int(state.get("cycles", 0))
        self.last_eval = int(state.get("last_eval_step", 0))
        self.last_ckpt = self.step
        self.elapsed0 = float(state.get("wall_time", 0.0))
        self._mi_debt = float(state.get("mi_debt", 0.0))
        for k, v in (state.get("timers") or {}).items():
            self.timers[k] = float(v)
        self._seed_next_reset = self.cfg.seed * 100_003 + self.step

    def copy_policy_from(self, run_dir) -> None:
        """MISC-f: networks and normalisers of a lean run (fresh optimisers)."""
        src_cfg = ck.load_config(run_dir)
        if src_cfg.engine != ENGINE_NAME or src_cfg.algo != self.cfg.algo:
            raise ValueError(f"policy_from {run_dir} is a {src_cfg.engine} {src_cfg.algo} run; "
                             f"this run is a lean {self.cfg.algo} run")
        c = ck.find_checkpoint(run_dir, "latest")
        st = ck.read_state(c)
        from misc.run.export import refuse_policy_source

        refuse_policy_source(run_dir, st)
        state = load_agent_state(ck.checkpoint_file(c, st, "model"))
        k = skill_size(self.spec.layout)
        if k:  # misc+diayn: zero-weight skill inputs added to the source policy
            state = widen_lean_agent(state, self.spec.obs_dim, k)
        elif self.plan.mode.fixed_skill:  # diayn-f: the skill fixed, folded in
            from misc.run.envs import make_env
            from misc.run.skills import (SKILL_SELECT_SEED_BASE, choose_skill, diayn_init_settings,
                                     narrow_lean_agent)

            policy = load_policy(src_cfg, ck.checkpoint_file(c, st, "model"))
            skill = choose_skill(src_cfg, run_dir, policy, lambda: make_env(src_cfg, monitor=False),
                                 diayn_init_settings(self.cfg.intrinsic),
                                 seed=SKILL_SELECT_SEED_BASE + 1000 * self.cfg.seed,
                                 run_dir=self.cfg.run_dir)
            state = narrow_lean_agent(state, self.spec.obs_dim, skill)
        try:
            self.agent.load_state_dict(state, optimizers=False, rng=False)
        except ValueError as e:
            raise ValueError(f"policy of {run_dir} does not fit this run: {e}") from None
        if src_cfg.zero_goals and not self.cfg.zero_goals and self.spec.goal_dim:
            self.agent.g_norm = Normalizer(self.spec.goal_dim, eps=self.s.norm_eps, device=self.device)

    def tb(self):
        if self._tb is None:
            try:
                from torch.utils.tensorboard import SummaryWriter
                # a resumed run hides the events the interrupted one wrote after its checkpoint
                self._tb = SummaryWriter(str(Path(self.cfg.run_dir) / "tb" / ENGINE_NAME),
                                         purge_step=self.last_ckpt + 1 if self.last_ckpt else None)
            except Exception:  # tensorboard missing or broken: logs are optional
                self._tb = False
        return self._tb or None

    #: train/ figures of a cycle written under SB3's tag names (the rest under misc/)
    SB3_TAGS = {"critic_loss": "train/critic_loss", "actor_loss": "train/actor_loss",
                "q_mean": "train/q_mean", "per_beta": "train/per_beta"}

    def log_cycle(self, R: np.ndarray, succ: np.ndarray, fps: float, trained: bool) -> None:
        """TensorBoard points of one cycle: the collected episodes' task return and success
        (rollout/), env steps per second of the cycle (time/fps), and when it trained the
        losses and Q values (train/), the estimator's bound and the intrinsic reward's
        batch mean, max and clip rate (misc/)."""
        if not getattr(self, "dense_logging", False):  # a LeanRun driven by hand writes nothing
            return
        w = self.tb()
        if w is None:
            return
        w.add_scalar("rollout/ep_rew_mean", float(R.sum(axis=1).mean()), self.step)
        w.add_scalar("rollout/success_rate", float(np.mean(succ)), self.step)
        w.add_scalar("time/fps", float(fps), self.step)
        if trained:
            for k, v in self.last_train.items():
                if isinstance(v, float) and math.isfinite(v):
                    w.add_scalar(self.SB3_TAGS.get(k, f"misc/{k}"), v, self.step)

    def log(self, row: Optional[Dict[str, Any]] = None) -> None:
        w = self.tb()
        if w is None:
            return
        for k, v in (row or {}).items():  # train/ and misc/ are written every cycle
            if k not in ("step", "episodes") and isinstance(v, float) and math.isfinite(v):
                w.add_scalar(f"eval/{k}", v, self.step)

    def close(self) -> None:
        self.envs.close()
        if self._eval_envs is not None:
            self._eval_envs.close()
        if self._tb:
            self._tb.close()


class _Saver:
    """What misc.run.checkpoint.save_checkpoint needs of a model."""

    def __init__(self, run: LeanRun):
        self.run = run
        self.replay_buffer = run.buffer

    def save(self, path) -> None:
        self.run.agent.save(path)

    def save_replay_buffer(self, path) -> None:
        self.run.buffer.save(path)


def _check_config(cfg: TrainConfig) -> None:
    if cfg.algo != "ddpg":
        raise LeanUnsupported(f"the lean engine trains DDPG only, not {cfg.algo!r} (use engine: sb3)")
    if cfg.her:
        raise LeanUnsupported("the lean engine has no HER (the paper uses none); use engine: sb3")
    if not cfg.norm_obs:
        raise LeanUnsupported("the lean engine always normalises observations (norm_obs: true)")
    LeanDDPGSettings.from_kwargs(cfg.algo_kwargs)


def check_plan(plan: RunPlan) -> None:
    """LeanUnsupported (a ValueError) when the lean engine cannot run ``plan``."""
    _check_config(plan.config)
    EnvSpec.of_plan(plan)


def check_supported(cfg: TrainConfig) -> None:
    """LeanUnsupported (a ValueError) when the lean engine cannot run ``cfg`` (resolved;
    its env is made once to see)."""
    _check_config(cfg)
    EnvSpec(cfg.env_id, method_wrapper(cfg))


# ------------------------------------------------------------------------------ train
def train(plan: RunPlan, resume: bool = True, progress: bool = True,
          restart: bool = False) -> Path:
    """Train ``plan`` (a :class:`misc.configuration.plan.RunPlan` of ``engine: lean``; a TrainConfig is
    planned first) into its run directory; see the module docstring. Returns the run
    directory. A SIGTERM or SIGINT stops it after the current cycle with a checkpoint
    (SystemExit 143 / 130)."""
    from misc.run.rundir import GracefulStop
    from misc.run.metrics import EvalCSV, eval_rows_kept
    from misc.run.rundir import start_run

    if not isinstance(plan, RunPlan):
        plan = make_plan(plan)
    cfg = plan.config
    handle, ckpt, state = start_run(cfg, resume, restart, engine=ENGINE_NAME)
    run_dir = Path(cfg.run_dir)
    run = None
    try:
        torch.manual_seed(cfg.seed + int(state.get("step", 0)))
        np.random.seed((cfg.seed + int(state.get("step", 0))) % 2 ** 32)
        run = LeanRun(plan, progress)
        run.dense_logging = True  # TensorBoard points every cycle (the run directory is set up)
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
    eval_csv = EvalCSV(run_dir / ck.EVAL_FILE, keep_upto=eval_rows_kept(state))
    bar = _progress(cfg.total_steps, run.step, progress, f"{cfg.reward} {cfg.env_id}")
    try:
        with GracefulStop() as stop:
            try:
                while run.step < cfg.total_steps and not stop.requested:
                    run.cycle()
                    if cfg.eval_every and run.step - run.last_eval >= cfg.eval_every:
                        _eval_row(run, eval_csv, bar)
                    if cfg.checkpoint_every and run.step - run.last_ckpt >= cfg.checkpoint_every:
                        run.checkpoint()
                    if bar is not None:
                        bar.update(run.step)
                if stop.requested:
                    path = run.checkpoint()
                    print(f"stopped at step {run.step:,}: checkpoint {path}; run the same "
                          "command to resume", file=sys.stderr)
                    raise SystemExit(stop.exit_code)
                if run.last_eval != run.step or eval_csv.rows == 0:
                    _eval_row(run, eval_csv, bar)
                run.checkpoint()
            except KeyboardInterrupt:
                # a second Ctrl-C, or one outside the main thread's handler: the state of
                # the interrupted cycle is not saved; the last checkpoint is kept
                print(f"interrupted at step {run.step:,}; resume starts from the last "
                      "checkpoint", file=sys.stderr)
                raise
    finally:
        if bar is not None:
            bar.close()
        run.close()
        handle.close()
    return run_dir


def _eval_row(run: LeanRun, eval_csv, bar) -> Dict[str, Any]:
    row = run.evaluate()
    eval_csv.append(row)
    run.log(row)
    text = (f"eval step {row['step']:,}: success {row['success_rate']:.3f}, "
            f"task reward {row['mean_task_reward']:.2f}")
    if isinstance(row.get("mi_reward_mean"), float) and math.isfinite(row["mi_reward_mean"]):
        text += (f", MI reward {row['mi_reward_mean']:.3f} (random policy "
                 f"{row['random_mi_reward_mean']:.3f})")
    if math.isfinite(row.get("object_motion", float("nan"))):
        text += (f", object path {row['object_motion']:.3f} m (random "
                 f"{row['random_object_motion']:.3f} m)")
    if bar is not None:
        bar.note(text)
        bar.show_eval(run.step, row, goal_blind=bool(run.cfg.zero_goals))
    return row


def _progress(total: int, initial: int, enabled: bool, label: str):
    if not enabled:
        return None
    try:
        from misc.run.progress import Progress
    except ImportError:  # pragma: no cover - until misc.run.progress lands
        return None
    return Progress(total=total, initial=initial, label=label)


__all__ = ["train", "LeanRun", "LeanAgent", "LeanPolicy", "load_policy", "export_agent",
           "check_supported", "check_plan",
           "EnvSpec", "BatchEnv", "LeanUnsupported"]
