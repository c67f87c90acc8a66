"""What a run records: the recent training episodes (for MI statistics), the MI
statistics of an evaluation, and ``eval.csv`` (one flushed row per evaluation)."""
from __future__ import annotations

import csv
import math
from collections import deque
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from misc.core.fsio import atomic_open
from misc.rewards.base import IntrinsicReward
from misc.run.rollouts import flat_states
from misc.run.wrappers import raw_step_states

EVAL_COLUMNS = ("step", "episodes", "success_rate", "mean_task_reward", "mi_estimate",
                # the run's intrinsic reward (any method) over recent training episodes
                "mi_reward_mean", "mi_reward_std", "mi_reward_max", "wall_time",
                # lean engine only (empty for sb3 runs): object path length per training
                # episode, and the same and the MI reward of uniformly random episodes
                "object_motion", "random_object_motion", "random_mi_reward_mean",
                # the paper's protocol (misc.run.protocols): success over fresh episodes,
                # new ones at every evaluation (empty where eval_fresh_episodes is 0; older
                # eval.csv files end before these columns)
                "fresh_success", "fresh_episodes")
#: fields that may differ between a run's stored config and the config resuming it


class EpisodeRecorder:
    """Raw flat states and env actions of the most recent completed training episodes
    (``maxlen`` of them), fed from an SB3 callback's ``locals`` each step. With
    ``goal_key`` (``desired_goal``: for a reward of a goal, DISCERN) also the raw goal the
    policy pursued at each step (the goal of the observation the action was taken in)."""

    def __init__(self, n_envs: int, obs_key: Optional[str], maxlen: int = 32,
                 goal_key: Optional[str] = None):
        self.n_envs, self.obs_key, self.goal_key = n_envs, obs_key, goal_key
        self.episodes: deque = deque(maxlen=maxlen)
        self.count = 0
        self._states: List[List[np.ndarray]] = [[] for _ in range(n_envs)]
        self._acts: List[List[np.ndarray]] = [[] for _ in range(n_envs)]
        self._goals: List[List[np.ndarray]] = [[] for _ in range(n_envs)]
        self._last: Optional[np.ndarray] = None
        self._last_goal: Optional[np.ndarray] = None

    def _raw_goals(self, obs) -> Optional[np.ndarray]:
        if self.goal_key is None or obs is None:
            return None
        return np.array(obs[self.goal_key], dtype=np.float32).reshape(self.n_envs, -1)

    def reset_tracking(self, model=None) -> None:
        """Forget episodes in progress; with ``model``, start from its current raw obs."""
        self._states = [[] for _ in range(self.n_envs)]
        self._acts = [[] for _ in range(self.n_envs)]
        self._goals = [[] for _ in range(self.n_envs)]
        self._last = self._last_goal = None
        if model is not None:
            vn = model.get_vec_normalize_env()
            obs = vn.get_original_obs() if vn is not None else model._last_obs
            if obs is not None:
                self._last = flat_states(obs, self.obs_key).reshape(self.n_envs, -1).copy()
                self._last_goal = self._raw_goals(obs)

    def step(self, model, loc: Dict[str, Any]) -> None:
        dones = np.asarray(loc["dones"], dtype=bool)
        vn = model.get_vec_normalize_env()
        raw_new, raw_next = raw_step_states(vn, loc["new_obs"], dones, loc["infos"],
                                            self.obs_key, self.n_envs)
        acts = loc.get("clipped_actions", loc.get("actions"))
        acts = np.array(acts, dtype=np.float32).reshape(self.n_envs, -1)  # a copy
        goals_new = None
        if self.goal_key is not None:
            goals_new = self._raw_goals(vn.get_original_obs() if vn is not None
                                        else loc["new_obs"])
        track_goals = self.goal_key is not None and self._last_goal is not None
        if self._last is not None:
            for e in range(self.n_envs):
                self._states[e].append(self._last[e])
                self._acts[e].append(acts[e])
                if track_goals:
                    self._goals[e].append(self._last_goal[e])
                if dones[e]:
                    goals = (np.stack(self._goals[e])
                             if track_goals and len(self._goals[e]) == len(self._acts[e])
                             else None)
                    self.episodes.append((np.stack(self._states[e] + [raw_next[e]]),
                                          np.stack(self._acts[e]), goals))
                    self._states[e], self._acts[e], self._goals[e] = [], [], []
        self.count += int(dones.sum())
        self._last = raw_new
        self._last_goal = goals_new

    def batch(self) -> Optional[Tuple[np.ndarray, np.ndarray]]:
        """The recent episodes of the most common length: (B, T+1, D), (B, T, A)."""
        found = self.batch_with_goals()
        return None if found is None else found[:2]

    def batch_with_goals(self) -> Optional[Tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]]:
        """:meth:`batch` and the goals (B, T, G) of those episodes (None without
        ``goal_key``, or when an episode among them was recorded without its goals)."""
        if not self.episodes:
            return None
        lengths = [len(e[1]) for e in self.episodes]
        T = max(set(lengths), key=lengths.count)
        eps = [e for e in self.episodes if len(e[1]) == T]
        goals = (np.stack([e[2] for e in eps]) if all(e[2] is not None for e in eps)
                 else None)
        return np.stack([e[0] for e in eps]), np.stack([e[1] for e in eps]), goals


def mi_stats(intrinsic: Optional[IntrinsicReward], batch, goals=None) -> Dict[str, float]:
    """MI estimate (MISC's MINE estimate; NaN for other methods) and the intrinsic reward's
    mean/std/max over a batch of recorded episodes, for every method (the ``mi_reward_*``
    columns keep their names from when MISC was the only one). A reward of a goal
    (``uses_goals``) needs the episodes' ``goals`` (B, T, G); without them its reward
    figures are NaN."""
    nan = float("nan")
    out = {"mi_estimate": nan, "mi_reward_mean": nan, "mi_reward_std": nan,
           "mi_reward_max": nan}
    if intrinsic is None or batch is None:
        return out
    traj, acts = batch
    D, A = traj.shape[-1], acts.shape[-1]
    if hasattr(intrinsic, "mi_estimate"):
        out["mi_estimate"] = float(intrinsic.mi_estimate(traj, acts))
    kw = {}
    if intrinsic.uses_goals:
        if goals is None:
            return out
        B, T = acts.shape[0], acts.shape[1]
        kw = {"goals": np.asarray(goals).reshape(B * T, -1),
              "last": np.tile(np.arange(T) == T - 1, B)}
    r = np.asarray(intrinsic.reward(traj[:, :-1].reshape(-1, D), traj[:, 1:].reshape(-1, D),
                                    acts.reshape(-1, A), **kw), dtype=np.float64)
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
        with atomic_open(self.path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=EVAL_COLUMNS, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
        self.rows = len(rows)

    def append(self, row: Dict[str, Any]) -> None:
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=EVAL_COLUMNS, extrasaction="ignore")
            w.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v)
                        for k, v in row.items()})
            f.flush()
        self.rows += 1


def eval_rows_kept(state: Dict[str, Any]) -> Optional[int]:
    """The last eval.csv step a resume keeps: the checkpoint's last evaluation (rows written
    after the checkpoint are redone), None for a fresh run."""
    if not state:
        return None
    return int(state.get("last_eval_step", state.get("step", 0)))


__all__ = ["EVAL_COLUMNS", "EpisodeRecorder", "mi_stats", "EvalCSV", "eval_rows_kept"]
