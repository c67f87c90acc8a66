"""Two evaluation protocols, logged side by side at every evaluation of a run.

* **held-out** (ours, eval.csv's ``success_rate``): the same ``eval_episodes`` episodes at
  every evaluation, seeds ``HELDOUT_SEED_BASE + 1000 * seed + i``. Its "best" over training
  is the best of K evaluations of one fixed set, so a policy that never changes scores the
  same at every evaluation: a do-nothing policy's best is its rate on that set.
* **fresh** (the paper's: the original's baselines HER/DDPG evaluated new episodes at every
  epoch, 10 test rollouts of 2 envs on each of 16 MPI workers = 320 episodes, and reported
  the best epoch): ``eval_fresh_episodes`` new episodes per evaluation (eval.csv's
  ``fresh_success`` over ``fresh_episodes``), whose seeds never repeat across the
  evaluations of a run (:func:`fresh_seeds`). Its best over K evaluations is a maximum of K
  noisy draws: a do-nothing policy with population rate ``p`` scores above ``p``
  (:func:`expected_best_of_k`).

:func:`protocol_summary` reads both from a run directory (an eval.csv written before the
fresh columns existed has the held-out protocol only); :func:`zero_action_levels` is what
a do-nothing (zero-action) policy scores under each protocol on an env.

Seeds, by range (so no two protocols, and no training reset, share an episode): training
resets ``seed + i``, ``seed + step + i`` and ``100_003 * seed + step + i`` (below 2**48 for
any seed and step < 2**40); held-out ``1_000_000 + 1000 * seed + i`` and the lean engine's
random baseline ``2_000_000 + 1000 * seed + i`` (below 2**42); the zero-action population
sample ``2**49 + i``; fresh episodes from ``2**50`` up.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Callable, Dict, List, Sequence

import numpy as np

#: held-out episodes: seed HELDOUT_SEED_BASE + HELDOUT_SEED_STRIDE * run seed + i (every engine)
HELDOUT_SEED_BASE = 1_000_000
HELDOUT_SEED_STRIDE = 1_000
#: fresh episodes: FRESH_SEED_BASE + (run seed * FRESH_STEP_SPAN + step) * FRESH_EPISODE_SPAN + i
FRESH_SEED_BASE = 2 ** 50
FRESH_STEP_SPAN = 2 ** 40          # an evaluation's env step is below this
FRESH_EPISODE_SPAN = 2 ** 17       # episodes per evaluation below this (> EVAL_EPISODES_MAX)
#: the zero-action population sample: ZERO_ACTION_SEED_BASE + i, i < ZERO_ACTION_EPISODES_MAX
ZERO_ACTION_SEED_BASE = 2 ** 49
ZERO_ACTION_EPISODES_MAX = 2 ** 40
#: the original's fresh episodes per evaluation: n_test_rollouts 10 x rollout_batch_size 2
#: per MPI worker, averaged over num_cpu 16 workers (baselines HER, as the MISC code ran it)
PAPER_FRESH_EPISODES = 320
#: the original's evaluations per run: one per epoch, 50 epochs
PAPER_EVALUATIONS = 50
#: the eval.csv columns of the fresh protocol (empty where a run did not evaluate it)
FRESH_COLUMNS = ("fresh_success", "fresh_episodes")


def _nonneg_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


def heldout_seeds(run_seed: int, episodes: int) -> List[int]:
    """The seeds of a run's held-out episodes, the same at every evaluation."""
    run_seed, episodes = _nonneg_int("run seed", run_seed), _nonneg_int("episodes", episodes)
    base = HELDOUT_SEED_BASE + HELDOUT_SEED_STRIDE * run_seed
    return [base + i for i in range(episodes)]


def fresh_seeds(run_seed: int, step: int, episodes: int) -> List[int]:
    """The seeds of the fresh episodes of the evaluation a run makes at env step ``step``:
    distinct for every (run seed, step, episode), so the evaluations of a run (one per
    step) never share an episode, and all at or above :data:`FRESH_SEED_BASE`, above every
    held-out, baseline and training seed. A resumed run redoes an evaluation with the
    same seeds."""
    run_seed = _nonneg_int("run seed", run_seed)
    step = _nonneg_int("step", step)
    episodes = _nonneg_int("episodes", episodes)
    if step >= FRESH_STEP_SPAN:
        raise ValueError(f"step {step} is beyond the fresh seeds' range (< {FRESH_STEP_SPAN})")
    if episodes > FRESH_EPISODE_SPAN:
        raise ValueError(f"{episodes} fresh episodes per evaluation; at most {FRESH_EPISODE_SPAN}")
    base = FRESH_SEED_BASE + (run_seed * FRESH_STEP_SPAN + step) * FRESH_EPISODE_SPAN
    return [base + i for i in range(episodes)]


def fresh_episodes_of(cfg) -> int:
    """The fresh episodes per evaluation of a config (0: the protocol is off; a config
    written before the field existed has None)."""
    return int(getattr(cfg, "eval_fresh_episodes", None) or 0)


def fresh_columns(cfg, step: int, run_episodes: Callable[[List[int]], Sequence[float]]
                  ) -> Dict[str, Any]:
    """The fresh protocol's eval.csv cells of the evaluation at ``step``, for every
    engine: ``run_episodes(seeds)`` plays one episode of the deterministic policy per seed
    and returns each one's success (``info["is_success"]`` at its last step). With
    ``eval_fresh_episodes`` 0 (or unset) nothing is run and both cells are empty (NaN)."""
    n = fresh_episodes_of(cfg)
    if n <= 0:
        return {"fresh_success": float("nan"), "fresh_episodes": float("nan")}
    successes = np.asarray(run_episodes(fresh_seeds(cfg.seed, step, n)), dtype=np.float64)
    if successes.shape != (n,):
        raise RuntimeError(f"the fresh evaluation returned {successes.shape} successes "
                           f"for {n} episodes")
    return {"fresh_success": float(successes.mean()), "fresh_episodes": n}


def fresh_columns_on_env(cfg, step: int, policy: Callable[[Any], np.ndarray], env
                         ) -> Dict[str, Any]:
    """:func:`fresh_columns` with :func:`misc.run.evaluate.evaluate` on one gymnasium env
    (the SB3 and lean PPO engines' evaluation)."""
    from misc.run.evaluate import evaluate

    return fresh_columns(cfg, step, lambda seeds: evaluate(policy, env, len(seeds),
                                                           seeds=seeds)["successes"])


# ------------------------------------------------------------------ a run's two "best"s
def _floats(rows: List[Dict[str, str]], column: str) -> np.ndarray:
    out = np.full(len(rows), np.nan)
    for i, r in enumerate(rows):
        try:
            out[i] = float(r.get(column) or "nan")
        except (TypeError, ValueError):
            pass
    return out


def _best(steps: np.ndarray, values: np.ndarray) -> Dict[str, Any]:
    keep = np.isfinite(values)
    if not keep.any():
        return {"evaluations": 0, "final": None, "best": None, "best_step": None}
    s, v = steps[keep], values[keep]
    i = int(np.argmax(v))  # the first evaluation that reached the best
    return {"evaluations": int(keep.sum()), "final": float(v[-1]), "best": float(v[i]),
            "best_step": int(s[i]) if np.isfinite(s[i]) else None}


def protocol_summary(run_dir) -> Dict[str, Any]:
    """Final and best success of a run under both protocols, from its eval.csv:

    * ``heldout``: ``final`` (last evaluation) and ``best`` (best evaluation) of the fixed
      held-out episodes (``episodes``: how many per evaluation, from config.yaml);
    * ``fresh``: the same of the fresh evaluations (the paper's "best" is ``best``), with
      ``episodes`` per evaluation; ``evaluations`` 0 and None figures when the run
      recorded none (an eval.csv written before the fresh columns, or the protocol off).

    Each has ``evaluations`` (how many rows had the figure) and ``best_step``."""
    run_dir = Path(run_dir)
    path = run_dir / "eval.csv"
    if not path.is_file():
        raise FileNotFoundError(f"no evaluation log at {path}")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    steps = _floats(rows, "step")
    held = _best(steps, _floats(rows, "success_rate"))
    fresh = _best(steps, _floats(rows, "fresh_success"))
    counts = _floats(rows, "fresh_episodes")
    counts = sorted({int(c) for c in counts[np.isfinite(counts)]})
    fresh["episodes"] = (None if not counts else counts[0] if len(counts) == 1 else counts)
    held["episodes"] = None
    cfg: Dict[str, Any] = {}
    if (run_dir / "config.yaml").is_file():
        from misc.configuration.config import read_config_file

        try:
            cfg = read_config_file(run_dir / "config.yaml") or {}
        except ValueError:
            cfg = {}
    if isinstance(cfg, dict):
        held["episodes"] = cfg.get("eval_episodes")
    return {"run_dir": str(run_dir), "env_id": cfg.get("env_id") if isinstance(cfg, dict) else None,
            "seed": cfg.get("seed") if isinstance(cfg, dict) else None,
            "evaluations": len(rows), "heldout": held, "fresh": fresh}


# ------------------------------------------------------------- best of K evaluations
def binomial_pmf(n: int, p: float) -> np.ndarray:
    """P(X = j), j = 0..n, of X ~ Binomial(n, p) (log-space: exact to float precision
    for any n)."""
    n = _nonneg_int("n", n)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"p must be in [0, 1], got {p!r}")
    j = np.arange(n + 1)
    if p in (0.0, 1.0):
        return (j == (0 if p == 0.0 else n)).astype(np.float64)
    logc = np.array([math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1)
                     for k in j])
    pmf = np.exp(logc + j * math.log(p) + (n - j) * math.log1p(-p))
    return pmf / pmf.sum()


def best_of_k_distribution(p: float, n: int, k: int) -> np.ndarray:
    """P(max = j), j = 0..n, of the most successes among ``k`` independent evaluations of
    ``n`` episodes each, every episode a success with probability ``p``:
    ``P(max <= j) = F(j) ** k`` with F the Binomial(n, p) CDF."""
    k = _nonneg_int("k", k)
    if k < 1 or n < 1:
        raise ValueError(f"need k >= 1 evaluations of n >= 1 episodes, got k={k}, n={n}")
    cdf = np.minimum(np.cumsum(binomial_pmf(n, p)), 1.0)
    at_most = cdf ** k
    return np.diff(np.concatenate([[0.0], at_most]))


def expected_best_of_k(p: float, n: int, k: int) -> float:
    """E[max over ``k`` evaluations of the success rate over ``n`` fresh episodes] for a
    policy whose episodes succeed independently with probability ``p`` (a do-nothing
    policy: ``p`` is the env's zero-action rate): ``sum_j (1 - F(j-1) ** k) / n``."""
    dist = best_of_k_distribution(p, n, k)
    return float(np.dot(np.arange(n + 1), dist) / n)


def best_of_k_quantile(p: float, n: int, k: int, q: float) -> float:
    """The ``q`` quantile of that best rate (the smallest j / n with P(max <= j) >= q)."""
    cdf = np.cumsum(best_of_k_distribution(p, n, k))
    return float(int(np.searchsorted(cdf, q - 1e-12)) / n)


def simulate_best_of_k(p: float, n: int, k: int, draws: int, seed: int = 0) -> float:
    """Monte-Carlo estimate of :func:`expected_best_of_k` from ``draws`` runs of ``k``
    evaluations (a check of the formula)."""
    rng = np.random.default_rng(seed)
    return float((rng.binomial(n, p, size=(draws, k)).max(axis=1) / n).mean())


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple:
    """The 95% Wilson score interval of a binomial rate."""
    if n <= 0:
        return (float("nan"), float("nan"))
    phat = successes / n
    den = 1 + z * z / n
    centre = (phat + z * z / (2 * n)) / den
    half = z * math.sqrt(phat * (1 - phat) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


# ------------------------------------------------------------------ zero-action levels
def zero_action_successes(env_id: str, seeds: Sequence[int]) -> np.ndarray:
    """Success (at the last step) of the zero action held for a whole episode, one
    episode per seed of ``env_id`` (made with gymnasium.make, as every evaluation env)."""
    import gymnasium as gym

    import bullet_envs  # noqa: F401  (registers the ids)
    from misc.run.evaluate import evaluate

    env = gym.make(env_id)
    try:
        zero = np.zeros(env.action_space.shape, dtype=env.action_space.dtype)
        return np.asarray(evaluate(lambda obs: zero, env, len(seeds), seeds=list(seeds))
                          ["successes"], dtype=np.float64)
    finally:
        env.close()


def zero_action_levels(env_id: str, episodes: int = 1000, run_seeds: Sequence[int] = (0, 1, 2),
                       heldout_episodes: int = 100, fresh_episodes: int = PAPER_FRESH_EPISODES,
                       evaluations: int = PAPER_EVALUATIONS) -> Dict[str, Any]:
    """What a do-nothing (zero-action) policy scores on ``env_id`` under each protocol:

    * ``population``: its success rate ``p`` over ``episodes`` episodes of seeds
      ``ZERO_ACTION_SEED_BASE + i`` (none a held-out, fresh or training seed), with a 95%
      Wilson interval;
    * ``heldout``: its rate on the held-out episodes of each run seed of ``run_seeds``
      (``heldout_episodes`` each, the seeds a run of that seed evaluates on): the final and
      the best of a held-out evaluation alike, since every evaluation replays them;
    * ``paper``: the expected best of ``evaluations`` evaluations of ``fresh_episodes``
      fresh episodes (exact, from Binomial(fresh_episodes, p)), its 5-95% range, and the
      expected best at the ends of p's interval; the expected final is ``p``."""
    episodes = _nonneg_int("episodes", episodes)
    if not 1 <= episodes <= ZERO_ACTION_EPISODES_MAX:
        raise ValueError(f"episodes must be in 1 .. {ZERO_ACTION_EPISODES_MAX}, got {episodes}")
    pop = zero_action_successes(env_id, [ZERO_ACTION_SEED_BASE + i for i in range(episodes)])
    s = int(pop.sum())
    p = s / episodes
    lo, hi = wilson_interval(s, episodes)
    held = {int(rs): float(zero_action_successes(env_id, heldout_seeds(rs, heldout_episodes)).mean())
            for rs in run_seeds} if heldout_episodes > 0 else {}
    paper = {"episodes": int(fresh_episodes), "evaluations": int(evaluations),
             "expected_final": p,
             "expected_best": expected_best_of_k(p, fresh_episodes, evaluations),
             "best_5": best_of_k_quantile(p, fresh_episodes, evaluations, 0.05),
             "best_95": best_of_k_quantile(p, fresh_episodes, evaluations, 0.95),
             "expected_best_at_ci": (expected_best_of_k(lo, fresh_episodes, evaluations),
                                     expected_best_of_k(hi, fresh_episodes, evaluations))}
    return {"env_id": env_id,
            "population": {"episodes": episodes, "successes": s, "rate": p, "ci95": (lo, hi),
                           "seeds": f"{ZERO_ACTION_SEED_BASE} + i"},
            "heldout": {"episodes": int(heldout_episodes), "by_seed": held,
                        "mean": float(np.mean(list(held.values()))) if held else None},
            "paper": paper}


__all__ = ["HELDOUT_SEED_BASE", "FRESH_SEED_BASE", "ZERO_ACTION_SEED_BASE",
           "PAPER_FRESH_EPISODES", "PAPER_EVALUATIONS", "FRESH_COLUMNS", "heldout_seeds",
           "fresh_seeds", "fresh_episodes_of", "fresh_columns", "fresh_columns_on_env",
           "protocol_summary", "binomial_pmf", "best_of_k_distribution", "expected_best_of_k",
           "best_of_k_quantile", "simulate_best_of_k", "wilson_interval",
           "zero_action_successes", "zero_action_levels"]
