"""Deterministic evaluation of a policy: success at the last step over seeded episodes;
for a run whose policy never sees the goal, the MI reward and the object's path beside a
random policy's (:func:`goal_blind_figures`)."""
from __future__ import annotations

from typing import Any, Callable, Dict, Optional, Sequence

import numpy as np


def evaluate(policy: Callable[[Any], np.ndarray], env, episodes: int, seed: int = 0,
             seeds: Optional[Sequence[int]] = None) -> Dict[str, Any]:
    """Run ``episodes`` episodes of ``env`` (a single gymnasium env, not a VecEnv).

    Episode ``i`` starts from ``env.reset(seed=seed + i)``, so two calls with the same
    ``seed`` see the same initial states; with ``seeds`` (``episodes`` of them), from
    ``env.reset(seed=seeds[i])`` (the fresh episodes of :mod:`misc.run.protocols`).
    ``policy`` maps one raw observation (what the env returns) to one action; use a
    deterministic policy for the paper's protocol.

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
    if seeds is None:
        seeds = [int(seed) + i for i in range(episodes)]
    else:
        seeds = [int(x) for x in seeds]
        if len(seeds) != episodes or any(x < 0 for x in seeds):
            raise ValueError(f"seeds must be {episodes} non-negative integers, got "
                             f"{len(seeds)}")
    successes = np.zeros(episodes, dtype=np.float64)
    returns = np.zeros(episodes, dtype=np.float64)
    lengths = np.zeros(episodes, dtype=np.int64)
    for i in range(episodes):
        obs, info = env.reset(seed=seeds[i])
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


def object_path(states: np.ndarray, layout) -> float:
    """Mean over episodes of the object's path, the summed ``|object_pos_{t+1} -
    object_pos_t|`` (m), of flat states ``(B, T+1, D)``; NaN for a layout without
    ``object_pos`` (PlayGround). The figure of eval.csv's ``object_motion``."""
    if layout is None or "object_pos" not in getattr(layout, "names", ()):
        return float("nan")
    obj = layout.get(states, "object_pos")
    return float(np.linalg.norm(np.diff(obj, axis=1), axis=-1).sum(axis=1).mean())


def goal_blind_figures(loaded, episodes: int, seed: int = 0) -> Dict[str, float]:
    """What a run whose policy never sees the goal (zero_goals) learns, where its success
    cannot show it: over ``episodes`` episodes of the run's deterministic policy and as
    many of uniformly random actions (episode ``i`` reset with ``seed + i`` for both),
    the mean MI reward per step of the run's own estimator (``mi_reward_mean``, NaN
    without one) and the object's path per episode (``object_motion``, NaN without an
    object), the random policy's as ``random_mi_reward_mean`` / ``random_object_motion``.
    ``loaded``: a :class:`misc.run.runs.LoadedRun`."""
    from misc.run.metrics import mi_stats
    from misc.run.rollouts import collect_rollouts, layout_of

    env = loaded.make_env()
    try:
        layout, _ = layout_of(env)
        runs = {"": collect_rollouts(env, episodes, seed=seed, policy=loaded.predict),
                "random_": collect_rollouts(env, episodes, seed=seed)}
    finally:
        env.close()
    out: Dict[str, float] = {}
    for prefix, ro in runs.items():
        out[prefix + "mi_reward_mean"] = (
            mi_stats(loaded.intrinsic, (ro.states, ro.actions))["mi_reward_mean"]
            if loaded.intrinsic is not None else float("nan"))
        out[prefix + "object_motion"] = object_path(ro.states, layout)
    return out


__all__ = ["evaluate", "goal_blind_figures", "object_path"]
