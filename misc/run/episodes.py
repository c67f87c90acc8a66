"""Whole episodes out of on-policy rollouts, for an intrinsic reward's estimator: shared by
the PPO engines (SB3's ``IntrinsicRolloutBuffer`` and the lean PPO engine), so both hand the
estimator the same episodes in the same order."""
from __future__ import annotations

from collections import defaultdict
from typing import Dict, List, Tuple

import numpy as np

Groups = Dict[int, List[Tuple[np.ndarray, np.ndarray]]]


def pop_completed(states: List[List[np.ndarray]], acts: List[List[np.ndarray]],
                  raw_obs: np.ndarray, env_actions: np.ndarray, dones: np.ndarray,
                  raw_next_obs: np.ndarray) -> Groups:
    """Append one rollout ((n_steps, n_envs, ...) arrays) to the per-env episodes in
    progress ``states`` / ``acts`` (lists of chunks, updated in place) and pop the finished
    ones, grouped by length T: ``{T: [(states (T+1, D), actions (T, A)), ...]}``. The last
    state of an episode ending at step t is ``raw_next_obs[t]``."""
    groups: Groups = defaultdict(list)
    n_steps = len(raw_obs)
    for e in range(len(states)):
        st, ac = states[e], acts[e]
        obs_e, act_e = raw_obs[:, e].copy(), env_actions[:, e].copy()  # rows get overwritten
        start = 0
        for t in np.flatnonzero(dones[:, e]):
            st.append(obs_e[start:t + 1])
            ac.append(act_e[start:t + 1])
            traj = np.concatenate(st + [raw_next_obs[t, e][None]])
            groups[len(traj) - 1].append((traj, np.concatenate(ac)))
            st, ac, start = [], [], t + 1
        if start < n_steps:
            st.append(obs_e[start:])
            ac.append(act_e[start:])
        states[e], acts[e] = st, ac
    return groups


def train_on_episodes(intrinsic, groups: Groups, epochs: int, batch_episodes: int
                      ) -> Dict[str, float]:
    """``epochs`` passes over each length group in shuffled mini-batches of
    ``batch_episodes`` episodes (numpy's global generator draws the order); the mean of
    each statistic ``intrinsic.update`` returned. Nothing for a missing or frozen one."""
    if intrinsic is None or getattr(intrinsic, "frozen", False):
        return {}
    stats: Dict[str, List[float]] = defaultdict(list)
    for _ in range(epochs):
        for eps in groups.values():
            order = np.random.permutation(len(eps))
            for start in range(0, len(eps), batch_episodes):
                idx = order[start:start + batch_episodes]
                traj = np.stack([eps[i][0] for i in idx])
                acts = np.stack([eps[i][1] for i in idx])
                for k, v in (intrinsic.update(traj, acts) or {}).items():
                    stats[k].append(float(v))
    return {k: float(np.mean(v)) for k, v in stats.items()}


__all__ = ["pop_completed", "train_on_episodes"]
