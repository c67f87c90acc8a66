"""Deterministic evaluation of a policy: success at the last step over seeded episodes."""
from __future__ import annotations

from typing import Any, Callable, Dict

import numpy as np


def evaluate(policy: Callable[[Any], np.ndarray], env, episodes: int, seed: int = 0) -> Dict[str, Any]:
    """Run ``episodes`` episodes of ``env`` (a single gymnasium env, not a VecEnv).

    Episode ``i`` starts from ``env.reset(seed=seed + i)``, so two calls with the same
    ``seed`` see the same initial states. ``policy`` maps one raw observation (what the
    env returns) to one action; use a deterministic policy for the paper's protocol.

    Returns ``dict(success_rate, mean_task_reward, episodes, successes, returns, lengths)``:
    success of an episode = ``info["is_success"]`` at its *last* step (0 when the env
    reports none); ``mean_task_reward`` = mean over episodes of the summed env reward.
    """
    if not callable(policy):
        raise TypeError(f"policy must be a callable obs -> action, got {type(policy).__name__}")
    episodes = int(episodes)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer (episode i is reset with "
                         f"seed + i), got {seed!r}")
    if hasattr(env, "num_envs"):
        raise TypeError("evaluate() takes a single gymnasium env, not a VecEnv")
    successes = np.zeros(episodes, dtype=np.float64)
    returns = np.zeros(episodes, dtype=np.float64)
    lengths = np.zeros(episodes, dtype=np.int64)
    for i in range(episodes):
        obs, info = env.reset(seed=int(seed) + i)
        done, total, steps = False, 0.0, 0
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += float(reward)
            steps += 1
            done = bool(terminated or truncated)
        successes[i] = float(info.get("is_success", 0.0))
        returns[i] = total
        lengths[i] = steps
    return {"success_rate": float(successes.mean()), "mean_task_reward": float(returns.mean()),
            "episodes": episodes, "successes": successes.tolist(), "returns": returns.tolist(),
            "lengths": lengths.tolist()}


__all__ = ["evaluate"]
