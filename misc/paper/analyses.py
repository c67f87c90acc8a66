"""The MISC paper's analyses of what an agent controls, with the project's MINE estimator.

* :func:`controllable_states` -- appendix "Automatic discovery of controllable states and
  potential goal states": from uniformly random rollouts, ``I(A; S^i)`` for every named
  state slice ``S^i`` of the env's ``obs_layout``. High: the agent controls the slice
  directly (``grip_pos``); low: a candidate goal state (``object_pos``).
  :func:`suggest_objective` turns the table into a ``"CONTROLLABLE:GOAL"`` objective,
  :func:`to_markdown` prints it.
* :func:`mi_before_after` -- appendix "Skill discovery": ``I(S^c; S^g)`` for state pairs on
  rollouts of a random policy ("before") and of a trained run's deterministic policy
  ("after").
* :func:`mi_trajectory` -- the figure of the MI reward over one episode of a trained run:
  the run's own estimator's per-step reward under a strip of frames, with the object's
  height and speed returned beside it.

How the numbers are made (our choices where the paper says nothing):

* Every estimate is a :class:`~misc.rewards.misc_reward.MISCReward` (the same statistics
  network, DV bound over whole trajectories and Adam step as MISC training) trained from
  scratch, one per slice or pair, ``steps`` updates on batches of ``batch_episodes``
  random training episodes; the paper's network (one layer of 128, raw inputs).
* ``I(A; S^i)`` uses the objective ``action:S^i`` of :mod:`misc.estimators.objective` (action
  ``a_t`` paired with step ``t+1``) on the slice's change ``s^i_t+1 - s^i_t``
  (``target="delta"``, the default: the paper's appendix on empowerment takes the Fetch
  action to be "the change of the gripper position", ``S^c = F(A)``), or on its next
  value ``s^i_t+1`` (``target="next"``, the objective's own convention; a position is then
  a random walk of which ``a_t`` is one step of many, and only its velocity scores high).
* Inputs are standardised per coordinate over the training episodes (``standardize``,
  on by default; MI is unchanged by such a map; standard deviations floored at
  :data:`STD_FLOOR`). On raw inputs the paper's network
  learns velocities, which move by centimetres per step, far more slowly than positions:
  at 300 updates on FetchPickAndPlace MI(action; grip_velp) was 0.06 nats raw, 1.5
  standardised.
* The reported value is measured on *held-out* episodes (a quarter of them, never used for
  training, so an estimator that memorised its batch does not report MI that is not there):
  per episode, the DV bound with the marginal term averaged over all ``T^2`` pairings
  ``(c_t, g_s)`` of that episode (the expectation over the within-episode time shuffles
  the estimator was trained with, without the noise of one shuffle). ``mi`` is the mean
  over held-out episodes, ``std`` their standard deviation (the paper's "+-" is of this
  kind: its spreads are as large as its means) and ``sem`` the standard error of ``mi``.
  A slice that never changes within an episode gets at most 0 (DV bound on identical
  joint and marginal samples); small negative values are estimation noise around 0.
* Random rollouts: ``env.action_space.sample()`` (seeded), episode ``i`` reset with seed
  ``seed + i``; the trained policy of :func:`mi_before_after` is reset with the same seeds,
  so "before" and "after" start from the same states.
"""
from __future__ import annotations

import json
import math
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

# the episodes the analyses measure (re-exported: Rollouts, collect_rollouts lived here)
from misc.run.rollouts import (MAX_STEPS, Rollouts, collect_rollouts, flat_states, int_arg,
                               layout_of)

DEFAULT_ENV = "bullet_envs/FetchPickAndPlace-v1"
#: the paper's Table "MI between action and state" (FetchPickAndPlace, random rollouts)
PAPER_CONTROLLABLE = {"grip_pos": 0.202, "grip_velp": 0.048, "object_pos": 0.000,
                      "object_velp": 0.034, "object_rot": 0.018, "object_velr": 0.006}
#: the paper's Table "MI prior and post to the training": (c, g) -> (before, after)
PAPER_BEFORE_AFTER = {
    ("grip_pos", "object_pos"): (0.003, 0.164), ("grip_pos", "object_rot"): (0.017, 0.461),
    ("grip_pos", "object_velp"): (0.005, 0.157), ("grip_pos", "object_velr"): (0.016, 0.438),
    ("grip_velp", "object_pos"): (0.004, 0.351), ("grip_velp", "object_rot"): (0.019, 0.420),
    ("grip_velp", "object_velp"): (0.005, 0.001), ("grip_velp", "object_velr"): (0.015, 0.102),
}
PAPER_PAIRS: Tuple[Tuple[str, str], ...] = tuple(PAPER_BEFORE_AFTER)
TARGETS = ("next", "delta")
HOLDOUT = 0.25          # share of the episodes held out for the reported estimate
MIN_EPISODES = 4        # at least 3 to train on and 1 to measure on
#: least standard deviation of the standardised inputs, in the state's own units (the
#: original's observation normaliser used the same floor)
STD_FLOOR = 0.01


# ----------------------------------------------------------------------------- checks
def _make_env(env_id: str, **kwargs):
    """``gym.make(env_id)``; ValueError (one line) for an id that is not registered."""
    import gymnasium as gym

    import bullet_envs  # noqa: F401  (registers the env ids)

    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"env id must be a non-empty string, got {env_id!r}")
    from misc.configuration.config import check_env_id

    check_env_id(env_id)  # a registered id; never module:id (an import)
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as e:
        raise ValueError(f"unknown env {env_id!r}: {e}; e.g. {DEFAULT_ENV}") from None


# ------------------------------------------------------------------------- estimation
def _split(n: int, seed: int) -> Tuple[np.ndarray, np.ndarray]:
    """Train / held-out episode indices (a seeded shuffle; HOLDOUT of them held out)."""
    order = np.random.default_rng(seed).permutation(n)
    n_eval = max(1, int(round(n * HOLDOUT)))
    return np.sort(order[n_eval:]), np.sort(order[:n_eval])


def train_estimator(spec: str, layout, states: np.ndarray, actions: Optional[np.ndarray],
                    steps: int, batch_episodes: int = 64, seed: int = 0,
                    hidden: Sequence[int] = (128,), lr: float = 1e-3,
                    on_step: Optional[Callable[[int], None]] = None):
    """A fresh :class:`~misc.rewards.misc_reward.MISCReward` for objective ``spec`` on
    ``layout`` after ``steps`` updates, each on ``batch_episodes`` episodes drawn from
    ``states (B, T+1, d)`` / ``actions (B, T, a)`` (all of them when there are fewer).
    ``on_step(n)`` is called after each update with the number done so far."""
    import torch

    from misc.estimators.objective import Objective
    from misc.rewards.misc_reward import MISCReward

    steps = int_arg(steps, "steps", 1)
    batch_episodes = int_arg(batch_episodes, "batch_episodes", 1)
    action_dim = None if actions is None else int(actions.shape[-1])
    est = MISCReward(Objective.parse(spec, layout, action_dim), hidden=tuple(hidden), lr=lr,
                     seed=seed)
    tr = torch.as_tensor(states, dtype=torch.float32)
    acts = None if actions is None else torch.as_tensor(actions, dtype=torch.float32)
    n = tr.shape[0]
    rng = np.random.default_rng(seed)
    for k in range(steps):
        if n <= batch_episodes:
            est.update(tr, acts)
        else:
            idx = torch.as_tensor(rng.choice(n, batch_episodes, replace=False))
            est.update(tr[idx], None if acts is None else acts[idx])
        if on_step is not None:
            on_step(k + 1)
    return est


def episode_bounds(est, states: np.ndarray, actions: Optional[np.ndarray] = None,
                   chunk: int = 8) -> np.ndarray:
    """Per-episode DV bound ``(n_goals, B)`` (nats) of estimator ``est`` on ``states
    (B, T+1, d)`` (``actions (B, T, a)`` for ``action`` objectives): ``mean_t T(c_t, g_t)
    - log mean_{t,s} exp T(c_t, g_s)``, the marginal term over all pairings of the
    episode's time steps. No gradient, no change of ``est``."""
    import torch

    tr = torch.as_tensor(states, dtype=torch.float32, device=est.device)
    acts = None if actions is None else torch.as_tensor(actions, dtype=torch.float32,
                                                        device=est.device)
    c, gs = est.objective.split_trajectories(tr, acts)
    length = c.shape[1]
    out = np.empty((len(gs), c.shape[0]), dtype=np.float64)
    with torch.inference_mode():
        for i, (net, g) in enumerate(zip(est.nets, gs)):
            for b0 in range(0, c.shape[0], chunk):
                hc = net.project_c(c[b0:b0 + chunk])           # (b, T, H)
                hg = net.project_g(g[b0:b0 + chunk])
                joint = net.head(hc + hg).mean(dim=1)
                pairs = net.head(hc[:, :, None, :] + hg[:, None, :, :])   # (b, T, T)
                log_den = torch.logsumexp(pairs.flatten(1), dim=1) - 2 * math.log(length)
                out[i, b0:b0 + chunk] = (joint - log_den).double().cpu().numpy()
    return out


def standardized(states: np.ndarray, train: np.ndarray, floor: float = STD_FLOOR) -> np.ndarray:
    """``states`` with every coordinate shifted by its mean and divided by its standard
    deviation over the training episodes ``train``, at least ``floor``. MI is unchanged
    by such a map; the estimator learns faster when a slice that moves by centimetres
    (velocities) is on the scale of one that moves by decimetres. The floor keeps
    simulator jitter (an object settling by 1e-5 rad after reset) from being blown up to
    the scale of real motion."""
    flat = states[train].reshape(-1, states.shape[-1]).astype(np.float64)
    mean, std = flat.mean(axis=0), flat.std(axis=0)
    return ((states - mean) / np.maximum(std, float(floor))).astype(np.float32)


def _summary(values: np.ndarray) -> Tuple[float, float, float]:
    v = np.asarray(values, dtype=np.float64)
    std = float(v.std(ddof=1)) if len(v) > 1 else 0.0
    return float(v.mean()), std, std / math.sqrt(len(v))


# ---------------------------------------------------------------- controllable states
@dataclass
class SliceMI:
    """One row of :func:`controllable_states`: ``slice`` (its name), ``dim`` (its size),
    ``mi`` (nats, mean per-episode bound on held-out episodes), ``std`` (over those
    episodes), ``sem`` (standard error of ``mi``), ``paper`` (the paper's figure, None
    where it has none), ``episodes`` (held-out episodes measured), ``target``."""

    slice: str
    dim: int
    mi: float
    std: float
    sem: float
    paper: Optional[float] = None
    episodes: int = 0
    target: str = "delta"

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)


def _delta_states(states: np.ndarray) -> np.ndarray:
    """States whose step ``t+1`` holds ``s_t+1 - s_t`` (step 0: zeros), so that the
    ``action:`` objective pairs ``a_t`` with the change it made."""
    out = np.zeros_like(states)
    out[:, 1:] = states[:, 1:] - states[:, :-1]
    return out


def controllable_states(env_id: str = DEFAULT_ENV, slices: Optional[Sequence[str]] = None,
                        episodes: int = 200, steps_per_estimate: int = 500, seed: int = 0,
                        batch_episodes: int = 64, target: str = "delta",
                        standardize: bool = True,
                        rollouts: Optional[Rollouts] = None,
                        progress: bool = False) -> List[SliceMI]:
    """``I(A; S^i)`` for every slice ``S^i`` (default: all of the env's ``obs_layout``)
    from ``episodes`` uniformly random episodes, one estimator per slice trained for
    ``steps_per_estimate`` updates (module docstring); rows sorted by ``mi``, highest
    first. ``rollouts`` reuses episodes collected by :func:`collect_rollouts`.
    ``progress``: report both phases (the episodes, then the estimators' updates) on
    stderr with :class:`misc.run.progress.Progress` (a line in place on a terminal, periodic
    log lines otherwise) and each slice's MI as it is measured.

    Raises ValueError: an unknown env or slice name, an env without ``obs_layout``,
    fewer than :data:`MIN_EPISODES` episodes, a non-positive budget, a bad ``target``."""
    if target not in TARGETS:
        raise ValueError(f"target must be one of {', '.join(TARGETS)}, got {target!r}")
    episodes = int_arg(episodes, "episodes", MIN_EPISODES)
    steps_per_estimate = int_arg(steps_per_estimate, "steps_per_estimate", 1)
    batch_episodes = int_arg(batch_episodes, "batch_episodes", 1)
    seed = int_arg(seed, "seed", 0)
    if rollouts is None:
        env = _make_env(env_id)
        try:
            layout, _ = layout_of(env)
            names = _check_slices(slices, layout)
            with _progress(progress, episodes, f"discover {env_id}: random episodes",
                           "episodes") as bar:
                rollouts = collect_rollouts(env, episodes, seed=seed,
                                            on_episode=bar.update if bar else None)
        finally:
            env.close()
    else:
        if rollouts.episodes < MIN_EPISODES:
            raise ValueError(f"need at least {MIN_EPISODES} episodes, got {rollouts.episodes}")
        names = _check_slices(slices, rollouts.layout)
    layout = rollouts.layout
    states = rollouts.states if target == "next" else _delta_states(rollouts.states)
    train, held = _split(rollouts.episodes, seed)
    if standardize:
        states = standardized(states, train)
    rows = []
    with _progress(progress, len(names) * steps_per_estimate,
                   f"discover: {len(names)} estimators", "updates") as bar:
        for k, name in enumerate(names):
            done = k * steps_per_estimate
            on_step = None
            if bar is not None:
                bar.update(done, slice=f"{name} ({k + 1}/{len(names)})")

                def on_step(n, done=done):
                    bar.update(done + n)
            est = train_estimator(f"action:{name}", layout, states[train],
                                  rollouts.actions[train], steps_per_estimate, batch_episodes,
                                  seed=seed + k, on_step=on_step)
            vals = episode_bounds(est, states[held], rollouts.actions[held])[0]
            mi, std, sem = _summary(vals)
            sl = layout.slices[name]
            rows.append(SliceMI(name, sl.stop - sl.start, mi, std, sem,
                                PAPER_CONTROLLABLE.get(name), len(held), target))
            if bar is not None:
                bar.note(f"MI(action; {name}) = {mi:.3f} +- {sem:.3f} nats")
        if bar is not None:
            bar.update(len(names) * steps_per_estimate, slice=None)
    rows.sort(key=lambda r: -r.mi)
    return rows


@contextmanager
def _progress(enabled: bool, total: int, label: str, unit: str):
    """A :class:`misc.run.progress.Progress` on stderr (None when not ``enabled``), closed
    with its summary line when the block ends, or ended without one on an error."""
    if not enabled:
        yield None
        return
    from misc.run.progress import Progress

    with Progress(total=max(int(total), 1), label=label, unit=unit) as bar:
        yield bar


def _check_slices(slices, layout) -> List[str]:
    if slices is None:
        return list(layout.names)
    if isinstance(slices, str):
        slices = [s for s in slices.split(",") if s]
    names = list(slices)
    if not names:
        raise ValueError("slices: give at least one state name")
    bad = [n for n in names if n not in layout]
    if bad:
        raise ValueError(f"unknown state name(s) {', '.join(map(repr, bad))}; valid names: "
                         f"{', '.join(layout.names)}")
    if len(set(names)) != len(names):
        raise ValueError(f"slices: repeated name in {names}")
    return names


@dataclass
class Suggestion:
    """What :func:`suggest_objective` proposes: ``spec`` ("CONTROLLABLE:GOAL"), the two
    slice names, their MI, and ``reasoning`` (sentences saying why)."""

    spec: str
    controllable: str
    goal: str
    controllable_mi: float
    goal_mi: float
    reasoning: str

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)


def _relative(name: str) -> bool:
    return "rel" in name.split("_")


def suggest_objective(rows: Sequence[SliceMI]) -> Suggestion:
    """A MISC objective from :func:`controllable_states`' rows, the paper's rule: the
    slice with the highest ``I(A; S)`` is the controllable state, a low-MI position is the
    goal state. Our additions: both sides are taken among position slices (names ending
    in ``_pos``; MISC's objectives pair positions, as grip_pos:object_pos) where there are
    at least two, and slices relative to the agent (``*_rel_*``: they mix the
    controllable state into the goal) are left out; the goal is the lowest-MI such slice
    other than the controllable one."""
    rows = sorted(rows, key=lambda r: -r.mi)
    if len(rows) < 2:
        raise ValueError("suggest_objective needs the MI of at least two slices")
    pool = [r for r in rows if not _relative(r.slice)] or list(rows)
    positions = [r for r in pool if r.slice.endswith("_pos")]
    cands = positions if len(positions) >= 2 else pool
    c = cands[0]
    g = [r for r in cands if r.slice != c.slice][-1]
    top = rows[0]
    why = [f"{c.slice} has the highest MI with the action"
           + (" among the position slices" if cands is positions else "")
           + f" ({c.mi:.3f} nats): the agent controls it directly, so it is the "
             f"controllable state."]
    if top.slice != c.slice:
        why.append(f"({top.slice} scores higher overall, {top.mi:.3f}, but "
                   + ("it is relative to the agent" if _relative(top.slice)
                      else "it is not a position")
                   + ".)")
    why.append(f"{g.slice} has the lowest ({g.mi:.3f} +- {g.sem:.3f} nats): random actions "
               f"barely move it, so it is a potential goal state for the agent to learn to "
               f"control.")
    margin = c.mi - g.mi
    noise = 2.0 * math.hypot(c.sem, g.sem)
    if margin <= noise:
        why.append(f"Caution: the gap ({margin:.3f}) is within twice its standard error "
                   f"({noise:.3f}); measure with more episodes or estimator steps.")
    return Suggestion(f"{c.slice}:{g.slice}", c.slice, g.slice, c.mi, g.mi, " ".join(why))


def to_markdown(rows: Sequence[SliceMI], paper: bool = True) -> str:
    """The controllable-states table as Markdown: MI(action; slice), +- std over held-out
    episodes, the standard error, and the paper's figure (``paper=True``)."""
    head = "| MI | value (nats) | +- std | sem |" + (" paper |" if paper else "")
    rule = "|---|---:|---:|---:|" + ("---:|" if paper else "")
    lines = [head, rule]
    for r in rows:
        name = f"MI(action; {r.slice})" + (" (change)" if r.target == "delta" else "")
        line = f"| {name} | {r.mi:.3f} | {r.std:.3f} | {r.sem:.3f} |"
        if paper:
            line += f" {'' if r.paper is None else f'{r.paper:.3f}'} |"
        lines.append(line)
    return "\n".join(lines)


# ------------------------------------------------------------------- before / after
@dataclass
class PairMI:
    """One row of :func:`mi_before_after`: the ``pair`` (controllable, goal) as
    ``spec`` ``"c:g"``, ``before`` / ``after`` (nats, mean per-episode bound on held-out
    episodes of the random / the trained policy) with their ``*_std`` over episodes and
    ``*_sem``; ``paper`` the paper's (before, after) or None; ``episodes`` per policy."""

    spec: str
    controllable: str
    goal: str
    before: float
    before_std: float
    before_sem: float
    after: float
    after_std: float
    after_sem: float
    paper: Optional[Tuple[float, float]] = None
    episodes: int = 0

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)


def _pairs(pairs, layout, objective=None) -> List[Tuple[str, str]]:
    if pairs is None:
        out = [p for p in PAPER_PAIRS if p[0] in layout and p[1] in layout]
        if not out and objective is not None:   # the run's own objective's pairs
            c = ",".join(objective.controllable)
            if "action" not in objective.controllable:
                out = [(c, ",".join(g)) for g in objective.goals]
        if not out:
            raise ValueError(f"none of the paper's state pairs exists in this layout; give "
                             f"pairs (valid names: {', '.join(layout.names)})")
        return out
    out = []
    for p in pairs:
        if isinstance(p, str):
            if p.count(":") != 1:
                raise ValueError(f"pair {p!r}: expected 'controllable:goal'")
            p = tuple(p.split(":"))
        if len(p) != 2:
            raise ValueError(f"pair {p!r}: expected (controllable, goal)")
        for n in p:
            for part in str(n).split(","):
                if part not in layout:
                    raise ValueError(f"pair {p!r}: unknown state name {part!r}; valid names: "
                                     f"{', '.join(layout.names)}")
        out.append((str(p[0]), str(p[1])))
    if not out:
        raise ValueError("pairs: give at least one (controllable, goal) pair")
    return out


def mi_before_after(run_dir: Union[str, Path], pairs=None, episodes: int = 100,
                    steps: int = 300, seed: int = 10_000, batch_episodes: int = 64,
                    standardize: bool = True, checkpoint: str = "latest") -> List[PairMI]:
    """``I(S^c; S^g)`` per pair before training (uniformly random actions) and after
    (the run's deterministic policy), each from ``episodes`` episodes of the run's env
    (its training wrappers; episode ``i`` reset with ``seed + i`` for both policies) and
    a fresh estimator per controllable state and policy (one statistics network per
    goal state, ``steps`` updates, the same for both), inputs standardised per policy's
    rollouts (``standardize``).

    ``pairs``: ``(c, g)`` tuples or ``"c:g"`` strings; default the paper's pairs that
    exist in the env's layout (else the run's own objective). Raises what
    :func:`misc.run.runs.load_run` raises and ValueError for bad settings."""
    from misc.run.runs import load_run

    episodes = int_arg(episodes, "episodes", MIN_EPISODES)
    steps = int_arg(steps, "steps", 1)
    seed = int_arg(seed, "seed", 0)
    batch_episodes = int_arg(batch_episodes, "batch_episodes", 1)
    loaded = load_run(run_dir, which=checkpoint)
    env = loaded.make_env()
    try:
        layout, _ = layout_of(env)
        todo = _pairs(pairs, layout, getattr(loaded.intrinsic, "objective", None))
        before = collect_rollouts(env, episodes, seed=seed)
        after = collect_rollouts(env, episodes, seed=seed, policy=loaded.predict)
    finally:
        env.close()
    train, held = _split(episodes, seed)
    groups: Dict[str, List[str]] = {}
    for c, g in todo:                   # one estimator per controllable side, a net per goal
        groups.setdefault(c, []).append(g)
    values: Dict[Tuple[str, str, str], np.ndarray] = {}
    for k, (c, goals) in enumerate(groups.items()):
        spec = f"{c}:{'+'.join(goals)}"
        for name, ro in (("before", before), ("after", after)):
            states = standardized(ro.states, train) if standardize else ro.states
            est = train_estimator(spec, layout, states[train], None, steps,
                                  batch_episodes, seed=seed + k)
            per_goal = episode_bounds(est, states[held])
            for g, v in zip(goals, per_goal):
                values[(c, g, name)] = v
    rows = []
    for c, g in todo:
        b = _summary(values[(c, g, "before")])
        a = _summary(values[(c, g, "after")])
        rows.append(PairMI(f"{c}:{g}", c, g, *b, *a, PAPER_BEFORE_AFTER.get((c, g)),
                           len(held)))
    return rows


def before_after_markdown(rows: Sequence[PairMI]) -> str:
    """:func:`mi_before_after`'s rows as a Markdown table beside the paper's figures."""
    lines = ["| MI | before (nats) | after (nats) | paper before | paper after |",
             "|---|---:|---:|---:|---:|"]
    for r in rows:
        pb, pa = r.paper if r.paper is not None else ("", "")
        lines.append(f"| MI({r.controllable}; {r.goal}) | {r.before:.3f} +- {r.before_std:.3f} "
                     f"| {r.after:.3f} +- {r.after_std:.3f} | {pb} | {pa} |")
    return "\n".join(lines)


# -------------------------------------------------------------------- MI trajectory
@dataclass
class Trajectory:
    """What :func:`mi_trajectory` measured on one episode of ``T`` steps:

    * ``rewards (T,)``: the run's MI reward of each transition (``intrinsic.reward`` on
      ``(s_t, s_t+1, a_t)``: alpha-scaled and clipped as in training);
    * ``mi (T, n_goals)``: the unscaled per-transition MI (nats) where the estimator
      gives it (``transition_mi``), else None;
    * ``object_height (T+1,)``: the goal state's last coordinate (z of a position) at
      every state; ``object_speed (T,)``: the norm of its change per step divided by the
      env's ``dt`` where it has one (m/s), else per step;
    * ``distance (T+1,)``: distance between controllable and goal state where both have
      the same size (gripper to object), else None;
    * ``controllable`` / ``goal``: the slice names used; ``frame_steps``: the steps whose
      frames are drawn; ``png``: the written figure; ``success``, ``task_return``.
    """

    rewards: np.ndarray
    mi: Optional[np.ndarray]
    object_height: np.ndarray
    object_speed: np.ndarray
    distance: Optional[np.ndarray]
    controllable: str
    goal: str
    frame_steps: List[int] = field(default_factory=list)
    png: Optional[Path] = None
    success: bool = False
    task_return: float = 0.0

    def to_dict(self) -> Dict[str, Any]:
        d = {k: getattr(self, k) for k in ("controllable", "goal", "frame_steps", "success",
                                           "task_return")}
        for k in ("rewards", "mi", "object_height", "object_speed", "distance"):
            v = getattr(self, k)
            d[k] = None if v is None else np.asarray(v).tolist()
        d["png"] = None if self.png is None else str(self.png)
        return d


def _render_env(loaded, size):
    try:
        return loaded.make_env(render_mode="rgb_array", width=size[0], height=size[1])
    except TypeError:               # an env without width / height arguments
        return loaded.make_env(render_mode="rgb_array")


def mi_trajectory(run_dir: Union[str, Path], out_png: Union[str, Path],
                  episode_seed: int = 0, n_frames: int = 5,
                  frame_size: Tuple[int, int] = (240, 240),
                  checkpoint: str = "latest") -> Trajectory:
    """Roll out the run's deterministic policy for one episode (reset seed
    ``episode_seed``), compute the per-step MI reward with the run's own estimator and
    write ``out_png``: ``n_frames`` (2..8) frames of the episode above the reward curve,
    the goal state's speed on a second axis. Returns the :class:`Trajectory`.

    Raises ValueError for a run without an MI estimator or bad settings, and what
    :func:`misc.run.runs.load_run` raises."""
    from misc.run.runs import load_run

    episode_seed = int_arg(episode_seed, "episode_seed", 0)
    n_frames = int_arg(n_frames, "n_frames", 2, 8)
    out_png = Path(out_png)
    if out_png.is_dir():
        raise ValueError(f"out_png {out_png} is a directory; give a file name")
    loaded = load_run(run_dir, which=checkpoint)
    est = loaded.intrinsic
    objective = getattr(est, "objective", None)
    if est is None or objective is None:
        raise ValueError(f"run {run_dir} has no MI estimator (an objective's intrinsic "
                         f"reward), so there is no MI reward to plot")
    env = _render_env(loaded, frame_size)
    try:
        layout, key = layout_of(env)
        horizon = int(getattr(env.spec, "max_episode_steps", None) or MAX_STEPS)
        planned = set(np.linspace(0, horizon, n_frames).round().astype(int).tolist())
        obs, _ = env.reset(seed=episode_seed)
        states, actions, frames = [flat_states(obs, key).reshape(-1)], [], {0: env.render()}
        info: dict = {}
        task_return = 0.0
        for t in range(1, horizon + 1):
            action = np.asarray(loaded.predict(obs), dtype=np.float32).reshape(-1)
            obs, r, terminated, truncated, info = env.step(action)
            task_return += float(r)
            states.append(flat_states(obs, key).reshape(-1))
            actions.append(action)
            done = bool(terminated or truncated)
            if t in planned or done:
                frames[t] = env.render()
            if done:
                break
        dt = getattr(env.unwrapped, "dt", None)
    finally:
        env.close()
    s = np.stack(states)
    a = np.stack(actions)
    rewards = np.asarray(est.reward(s[:-1], s[1:], a), dtype=np.float64).reshape(-1)
    mi = (np.asarray(est.transition_mi(s[:-1], s[1:], a), dtype=np.float64)
          if hasattr(est, "transition_mi") else None)
    goal_names = list(objective.goals[0])
    goal = s[:, layout.indices(goal_names)]
    c_names = [n for n in objective.controllable if n != "action"]
    distance = None
    if c_names:
        ctrl = s[:, layout.indices(c_names)]
        if ctrl.shape[1] == goal.shape[1]:
            distance = np.linalg.norm(ctrl - goal, axis=1)
    step = np.linalg.norm(np.diff(goal, axis=0), axis=1)
    speed = step / float(dt) if dt else step
    traj = Trajectory(rewards=rewards, mi=mi, object_height=goal[:, -1].copy(),
                      object_speed=speed, distance=distance,
                      controllable=",".join(objective.controllable), goal=",".join(goal_names),
                      frame_steps=sorted(frames), png=out_png,
                      success=bool(info.get("is_success", False)), task_return=task_return)
    _plot_trajectory(traj, frames, out_png, speed_unit="m/s" if dt else "per step")
    return traj


def _plot_trajectory(traj: Trajectory, frames: Dict[int, np.ndarray], out_png: Path,
                     speed_unit: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = sorted(frames)
    n = len(steps)
    fig = plt.figure(figsize=(2.2 * max(n, 3), 5.2))
    grid = fig.add_gridspec(2, n, height_ratios=[1.0, 1.1], hspace=0.25)
    for i, k in enumerate(steps):
        ax = fig.add_subplot(grid[0, i])
        ax.imshow(np.asarray(frames[k])[:, :, :3])
        ax.set_title(f"step {k}", fontsize=9)
        ax.axis("off")
    ax = fig.add_subplot(grid[1, :])
    t = np.arange(1, len(traj.rewards) + 1)
    ax.plot(t, traj.rewards, color="tab:green", lw=1.6, label="MI reward")
    ax.set_xlabel("step")
    ax.set_ylabel("MI reward", color="tab:green")
    ax.set_xlim(0, max(len(traj.rewards), 1))
    for k in steps:
        ax.axvline(k, color="0.8", lw=0.8, ls=":")
    ax2 = ax.twinx()
    ax2.plot(t, traj.object_speed, color="tab:blue", lw=1.0, alpha=0.8,
             label=f"{traj.goal} speed")
    ax2.set_ylabel(f"{traj.goal} speed ({speed_unit})", color="tab:blue")
    ax.set_title(f"MI reward of {traj.controllable}:{traj.goal} over one episode "
                 f"(total {float(np.sum(traj.rewards)):.3g})", fontsize=10)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=100, bbox_inches="tight")
    plt.close(fig)


# ----------------------------------------------------------------------------- CLI
def discover_report(rows: Sequence[SliceMI], env_id: str, as_json: bool = False) -> str:
    """The text ``misc discover`` prints: the table and the suggested objective (or one
    JSON object with ``env``, ``rows`` and ``suggestion``)."""
    sug = suggest_objective(rows) if len(rows) >= 2 else None
    if as_json:
        return json.dumps({"env": env_id, "rows": [r.to_dict() for r in rows],
                           "suggestion": None if sug is None else sug.to_dict()}, indent=2)
    if sug is None:
        return f"{to_markdown(rows)}\n\n(one slice: no objective to suggest)"
    return f"{to_markdown(rows)}\n\nsuggested objective: {sug.spec}\n{sug.reasoning}"


__all__ = ["DEFAULT_ENV", "PAPER_CONTROLLABLE", "PAPER_BEFORE_AFTER", "PAPER_PAIRS",
           "Rollouts", "collect_rollouts", "train_estimator", "episode_bounds", "SliceMI",
           "controllable_states", "Suggestion", "suggest_objective", "to_markdown", "PairMI",
           "mi_before_after", "before_after_markdown", "Trajectory", "mi_trajectory",
           "discover_report"]


# ------------------------------------------------------------ PlayGround: wheel balance
#: the envs of :func:`wheel_balance` and :func:`two_ball`
PLAYGROUND = "bullet_envs/PlayGround-v1"
PLAYGROUND_TWO = "bullet_envs/PlayGroundTwoBalls-v1"
#: the objective of the paper's wheel-balance run (MI reward only, no task reward)
WHEEL_OBJECTIVE = "right_wheel:left_wheel"
#: the objectives of the paper's two-ball runs (both balls; the red one only)
TWO_BALL_OBJECTIVE = "robot_pos:ball_pos+blue_ball_pos"
ONE_BALL_OBJECTIVE = "robot_pos:ball_pos"
#: planar robot-ball distance (m) within which a step counts as a contact. Our choice: the
#: robot's chassis reaches about 0.25 m from its centre and the ball's radius is 0.127 m,
#: so 0.5 m is "touching or about to touch" (the observation holds the centres only).
CONTACT_RADIUS = 0.5
#: two balls touch when their centres are this close (m) in the plane: twice the radius of
#: PlayGround's balls (``bullet_envs.playground.scene.BALL``, 0.127 m) plus 1 cm of slack
#: for the solver's penetration and the 0.1 s between observations
BALL_TOUCH = 2 * 0.127 + 0.01
WHEEL_POLICIES = ("run", "task", "random")


def _wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles mapped to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + math.pi) % (2.0 * math.pi) - math.pi


def heading_drift(yaw: np.ndarray) -> Tuple[float, float]:
    """``(total, net)`` change of heading (radians) over a sequence of yaw angles ``(T+1,)``:
    ``total = sum_t |dyaw_t|`` (how much the robot turned, either way) and ``net =
    sum_t dyaw_t``, each step's change taken the short way round (wrapped to [-pi, pi),
    so crossing +-pi is a small turn, not a jump of 2 pi)."""
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    if len(yaw) < 1 or not np.all(np.isfinite(yaw)):
        raise ValueError("yaw must be a non-empty sequence of finite angles")
    d = _wrap_angle(np.diff(yaw))
    return float(np.abs(d).sum()), float(d.sum())


def _planar(xy: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] < 2 or len(xy) < 1 or not np.all(np.isfinite(xy)):
        raise ValueError(f"a path must be a (T+1, >=2) array of finite positions, got shape "
                         f"{xy.shape}")
    return xy[:, :2]


def path_length(xy: np.ndarray) -> float:
    """Length (m) of the planar path ``xy (T+1, 2+)`` (only x and y are used)."""
    return float(np.linalg.norm(np.diff(_planar(xy), axis=0), axis=1).sum())


def path_straightness(xy: np.ndarray, min_length: float = 1e-6) -> float:
    """Net planar displacement over path length of ``xy (T+1, 2+)``, in [0, 1]: 1 for a
    straight line, ~0 for a closed loop. NaN for a path shorter than ``min_length`` (a
    robot that did not move has no direction to keep)."""
    p = _planar(xy)
    length = path_length(p)
    if length < min_length:
        return float("nan")
    return float(min(1.0, np.linalg.norm(p[-1] - p[0]) / length))


def _episodes(env, episodes: int, seed: int, policy=None) -> List[np.ndarray]:
    """Flat states ``(T_i+1, d)`` of ``episodes`` whole episodes (each to its own end) of
    ``policy`` (None: seeded uniform random actions); episode ``i`` reset with ``seed+i``."""
    _, key = layout_of(env)
    limit = int(getattr(getattr(env, "spec", None), "max_episode_steps", None) or MAX_STEPS)
    if policy is None:
        env.action_space.seed(seed)

        def policy(_obs):
            return env.action_space.sample()
    out = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        states = [flat_states(obs, key).reshape(-1)]
        for _ in range(limit):
            obs, _r, terminated, truncated, _info = env.step(
                np.asarray(policy(obs), dtype=np.float32).reshape(-1))
            states.append(flat_states(obs, key).reshape(-1))
            if terminated or truncated:
                break
        out.append(np.stack(states))
    return out


def _stat(values) -> Tuple[float, float]:
    """Mean and standard deviation (ddof 1; 0 for one value) of the finite values (NaN
    when there are none)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def _load_for(run_dir, env_id: str, what: str, checkpoint: str = "latest"):
    """:func:`misc.run.runs.load_run` of ``run_dir``; ValueError when it was trained on
    another env than ``env_id`` (its policy would not fit the observations). The ids are
    compared by the physics they build (:func:`misc.configuration.physics.same_env`): a run
    of ``PlayGround-v1`` is a run of ``PlayGround-v1``; another physics version of the task
    is named in the error."""
    from misc.configuration.physics import mismatch
    from misc.run.runs import load_run

    loaded = load_run(run_dir, which=checkpoint)
    got = getattr(loaded.config, "env_id", None)
    why = mismatch(got, env_id) if isinstance(got, str) else f"{got!r} is no env id"
    if why is not None:
        raise ValueError(f"{what} run {run_dir} was trained on {got!r}; this analysis needs "
                         f"a run on {env_id!r} ({why})")
    return loaded


def _objective_of(loaded) -> Optional[str]:
    obj = getattr(loaded.config, "objective", None)
    return None if obj is None else str(obj)


def _policy_episodes(policies, env_id: str, episodes: int, seed: int, checkpoint: str):
    """For each ``(name, run_dir)`` (run_dir None: uniform random actions): the loaded run
    (or None), the env's observation layout and ``episodes`` flat-state trajectories of its
    deterministic policy, episode ``i`` reset with ``seed + i``. Every run is loaded (and
    checked to be on ``env_id``) before any episode is played."""
    loaded = {p: _load_for(d, env_id, p, checkpoint) for p, d in policies if d is not None}
    out = []
    for p, d in policies:
        run = loaded.get(p)
        env = run.make_env() if run is not None else _make_env(env_id)
        try:
            layout, _ = layout_of(env)
            trajs = _episodes(env, episodes, seed, None if run is None else run.predict)
        finally:
            env.close()
        out.append((p, d, run, layout, trajs))
    return out


@dataclass
class WheelRow:
    """One row of :func:`wheel_balance`, per ``policy`` ("run", "task" or "random"), mean
    and standard deviation over ``episodes``: ``drift`` (total absolute yaw change, rad),
    ``net_yaw`` (net yaw change, rad), ``straightness`` (net displacement / path length of
    the robot in the plane; episodes where it did not move are left out), ``length`` (path
    length, m); ``run_dir`` and ``objective`` of the measured run (None for random)."""

    policy: str
    episodes: int
    drift: float
    drift_std: float
    net_yaw: float
    net_yaw_std: float
    straightness: float
    straightness_std: float
    length: float
    length_std: float
    run_dir: Optional[str] = None
    objective: Optional[str] = None

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)


def wheel_rows(policy: str, trajectories: Sequence[np.ndarray], layout,
               run_dir=None, objective: Optional[str] = None) -> WheelRow:
    """A :class:`WheelRow` from flat-state episodes ``(T_i+1, d)`` laid out by ``layout``
    (which must hold ``robot_pos`` and ``robot_rpy``)."""
    for name in ("robot_pos", "robot_rpy"):
        if name not in layout:
            raise ValueError(f"the layout has no {name!r} (names: {', '.join(layout.names)})")
    if not trajectories:
        raise ValueError("no episodes to measure")
    pos, rpy = layout.indices(["robot_pos"]), layout.indices(["robot_rpy"])
    drift, net, straight, length = [], [], [], []
    for s in trajectories:
        tot, nt = heading_drift(s[:, rpy][:, 2])
        xy = s[:, pos][:, :2]
        drift.append(tot)
        net.append(nt)
        straight.append(path_straightness(xy))
        length.append(path_length(xy))
    return WheelRow(policy, len(trajectories), *_stat(drift), *_stat(net), *_stat(straight),
                    *_stat(length), None if run_dir is None else str(run_dir), objective)


def wheel_balance(run_dir: Union[str, Path, None] = None, episodes: int = 20, seed: int = 0,
                  policies: Sequence[str] = ("run", "random"),
                  task_run_dir: Union[str, Path, None] = None,
                  checkpoint: str = "latest") -> List[WheelRow]:
    """The paper's wheel-balance analysis on ``bullet_envs/PlayGround-v1``: heading drift,
    path straightness and path length of the robot, per policy, over ``episodes``
    episodes (episode ``i`` reset with ``seed + i`` for every policy, so all start from
    the same states).

    ``policies``: names out of ``"run"`` (the deterministic policy of ``run_dir``, the
    paper's: PPO with the MI reward of ``right_wheel:left_wheel`` only), ``"task"`` (that
    of ``task_run_dir``, e.g. a task-reward run) and ``"random"`` (uniform random
    actions). A run policy whose directory is None is skipped; ``"task"`` is measured
    whenever ``task_run_dir`` is given. Rows in the order run, task, random.

    Raises ValueError for bad settings (unknown policy, ``episodes < 1``, a run on another
    env, nothing to measure) and what :func:`misc.run.runs.load_run` raises."""
    episodes = int_arg(episodes, "episodes", 1)
    seed = int_arg(seed, "seed", 0)
    if isinstance(policies, str):
        policies = (policies,)
    names = list(policies)
    for p in names:
        if p not in WHEEL_POLICIES:
            raise ValueError(f"unknown policy {p!r}; choose from {', '.join(WHEEL_POLICIES)}")
    if task_run_dir is not None and "task" not in names:
        names.append("task")
    dirs = {"run": run_dir, "task": task_run_dir, "random": None}
    todo = [p for p in WHEEL_POLICIES if p in names and (p == "random" or dirs[p] is not None)]
    if not todo:
        raise ValueError(f"nothing to measure: policies {tuple(policies)} without their run "
                         f"directories; add 'random' or give run_dir / task_run_dir")
    return [wheel_rows(p, trajs, layout, d, None if run is None else _objective_of(run))
            for p, d, run, layout, trajs in _policy_episodes(
                [(p, dirs[p]) for p in todo], PLAYGROUND, episodes, seed, checkpoint)]


def _pm(mean: float, std: float, fmt: str = ".3f") -> str:
    return "n/a" if not math.isfinite(mean) else f"{mean:{fmt}} +- {std:{fmt}}"


def wheel_balance_markdown(rows: Sequence[WheelRow]) -> str:
    """:func:`wheel_balance`'s rows as a Markdown table (mean +- std over episodes)."""
    lines = ["| policy | episodes | heading drift (rad) | net yaw (rad) | straightness "
             "| path length (m) |", "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        name = r.policy + (f" ({r.objective})" if r.objective else "")
        lines.append(f"| {name} | {r.episodes} | {_pm(r.drift, r.drift_std)} "
                     f"| {_pm(r.net_yaw, r.net_yaw_std)} "
                     f"| {_pm(r.straightness, r.straightness_std)} "
                     f"| {_pm(r.length, r.length_std)} |")
    return "\n".join(lines)


# ---------------------------------------------------------------- PlayGround: two balls
def ball_contacts(robot_xy: np.ndarray, ball_xy: np.ndarray,
                  radius: float = CONTACT_RADIUS) -> int:
    """Number of states of an episode at which the robot's centre is within ``radius`` (m)
    of the ball's in the plane (``robot_xy``, ``ball_xy``: ``(T+1, 2+)``, only x and y
    used; ``radius`` inclusive)."""
    r, b = _planar(robot_xy), _planar(ball_xy)
    if r.shape != b.shape:
        raise ValueError(f"robot and ball paths differ in length: {len(r)} vs {len(b)}")
    if not (isinstance(radius, (int, float)) and math.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive number of metres, got {radius!r}")
    return int((np.linalg.norm(r - b, axis=1) <= float(radius)).sum())


def ball_hits(a_xy: np.ndarray, b_xy: np.ndarray, touch: float = BALL_TOUCH) -> int:
    """Number of ball-on-ball hits in an episode: the steps at which two balls (centres
    ``a_xy``, ``b_xy``: ``(T+1, 2+)``, x and y used) come into contact, i.e. their planar
    distance goes from above ``touch`` to at most ``touch``. Balls touching from the first
    state on count no hit until they part and meet again."""
    a, b = _planar(a_xy), _planar(b_xy)
    if a.shape != b.shape:
        raise ValueError(f"the two balls' paths differ in length: {len(a)} vs {len(b)}")
    if not (isinstance(touch, (int, float)) and math.isfinite(touch) and touch > 0):
        raise ValueError(f"touch must be a positive number of metres, got {touch!r}")
    near = np.linalg.norm(a - b, axis=1) <= float(touch)
    return int((near[1:] & ~near[:-1]).sum())


@dataclass
class TwoBallRow:
    """One row of :func:`two_ball`, per ``policy`` ("two": the run of both balls, "one":
    the run of the red ball, "random"), over ``episodes``: ``red`` / ``blue`` (mean
    contact steps per episode with each ball, see :func:`ball_contacts`) with their
    ``*_std`` and ``*_share`` (share of the episodes with at least one contact);
    ``run_dir`` / ``objective`` of the measured run (None for random); ``both_share``
    (share of the episodes with contacts with both balls), ``hits`` / ``hits_std`` (ball-on-ball
    hits per episode, :func:`ball_hits`) and ``hit_share`` (share of the episodes with a
    hit)."""

    policy: str
    episodes: int
    red: float
    red_std: float
    red_share: float
    blue: float
    blue_std: float
    blue_share: float
    run_dir: Optional[str] = None
    objective: Optional[str] = None
    both_share: float = math.nan
    hits: float = math.nan
    hits_std: float = math.nan
    hit_share: float = math.nan

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)


def two_ball_rows(policy: str, trajectories: Sequence[np.ndarray], layout,
                  radius: float = CONTACT_RADIUS, run_dir=None,
                  objective: Optional[str] = None) -> TwoBallRow:
    """A :class:`TwoBallRow` from flat-state episodes laid out by ``layout`` (which must
    hold ``robot_pos``, ``ball_pos`` and ``blue_ball_pos``)."""
    for name in ("robot_pos", "ball_pos", "blue_ball_pos"):
        if name not in layout:
            raise ValueError(f"the layout has no {name!r} (names: {', '.join(layout.names)})"
                             + ("; use bullet_envs/PlayGroundTwoBalls-v1"
                                if name == "blue_ball_pos" else ""))
    if not trajectories:
        raise ValueError("no episodes to measure")
    idx = {n: layout.indices([n]) for n in ("robot_pos", "ball_pos", "blue_ball_pos")}
    red, blue, hits = [], [], []
    for s in trajectories:
        red.append(ball_contacts(s[:, idx["robot_pos"]], s[:, idx["ball_pos"]], radius))
        blue.append(ball_contacts(s[:, idx["robot_pos"]], s[:, idx["blue_ball_pos"]], radius))
        hits.append(ball_hits(s[:, idx["ball_pos"]], s[:, idx["blue_ball_pos"]]))
    red_a, blue_a, hits_a = np.asarray(red), np.asarray(blue), np.asarray(hits)
    (red_m, red_s), (blue_m, blue_s), (hits_m, hits_s) = _stat(red_a), _stat(blue_a), _stat(hits_a)
    return TwoBallRow(policy=policy, episodes=len(trajectories), red=red_m, red_std=red_s,
                      red_share=float((red_a > 0).mean()), blue=blue_m, blue_std=blue_s,
                      blue_share=float((blue_a > 0).mean()),
                      run_dir=None if run_dir is None else str(run_dir), objective=objective,
                      both_share=float(((red_a > 0) & (blue_a > 0)).mean()),
                      hits=hits_m, hits_std=hits_s, hit_share=float((hits_a > 0).mean()))


def two_ball(run_dir_two: Union[str, Path, None], run_dir_one: Union[str, Path, None] = None,
             episodes: int = 20, seed: int = 0, radius: float = CONTACT_RADIUS,
             checkpoint: str = "latest") -> List[TwoBallRow]:
    """The paper's two-ball analysis on ``bullet_envs/PlayGroundTwoBalls-v1``: contacts of
    the robot with the red and the blue ball per episode (steps within ``radius`` m in the
    plane; the observation holds the centres, so no simulator contact query is needed)
    for the deterministic policy of ``run_dir_two`` (the paper's: MISC with objective
    ``robot_pos:ball_pos+blue_ball_pos``), of ``run_dir_one`` (MISC on the red ball only,
    ``robot_pos:ball_pos``; optional) and of uniform random actions, each over
    ``episodes`` episodes reset with seeds ``seed + i``. A None run directory is skipped;
    both runs must have been trained on PlayGroundTwoBalls-v1. Rows: two, one, random.

    Raises ValueError for bad settings and what :func:`misc.run.runs.load_run` raises."""
    episodes = int_arg(episodes, "episodes", 1)
    seed = int_arg(seed, "seed", 0)
    if not (isinstance(radius, (int, float)) and not isinstance(radius, bool)
            and math.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive number of metres, got {radius!r}")
    todo = [(p, d) for p, d in (("two", run_dir_two), ("one", run_dir_one)) if d is not None]
    todo.append(("random", None))
    return [two_ball_rows(p, trajs, layout, radius, d,
                          None if run is None else _objective_of(run))
            for p, d, run, layout, trajs in _policy_episodes(
                todo, PLAYGROUND_TWO, episodes, seed, checkpoint)]


def two_ball_markdown(rows: Sequence[TwoBallRow]) -> str:
    """:func:`two_ball`'s rows as a Markdown table: contact steps per episode with each
    ball (mean +- std), the share of episodes with any contact with red, with blue and
    with both, and the ball-on-ball hits per episode (mean +- std) with the share of
    episodes with a hit."""
    lines = ["| policy | episodes | red contacts | blue contacts | episodes touching red "
             "| episodes touching blue | episodes touching both | ball-on-ball hits "
             "| episodes with a hit |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def share(x: float) -> str:
        return "n/a" if not math.isfinite(x) else f"{x:.0%}"

    for r in rows:
        name = r.policy + (f" ({r.objective})" if r.objective else "")
        lines.append(f"| {name} | {r.episodes} | {_pm(r.red, r.red_std, '.1f')} "
                     f"| {_pm(r.blue, r.blue_std, '.1f')} | {r.red_share:.0%} "
                     f"| {r.blue_share:.0%} | {share(r.both_share)} "
                     f"| {_pm(r.hits, r.hits_std, '.2f')} | {share(r.hit_share)} |")
    return "\n".join(lines)


__all__ += ["PLAYGROUND", "PLAYGROUND_TWO", "WHEEL_OBJECTIVE", "TWO_BALL_OBJECTIVE",
            "ONE_BALL_OBJECTIVE", "CONTACT_RADIUS", "BALL_TOUCH", "ball_hits", "heading_drift", "path_length",
            "path_straightness", "WheelRow", "wheel_rows", "wheel_balance",
            "wheel_balance_markdown", "ball_contacts", "TwoBallRow", "two_ball_rows",
            "two_ball", "two_ball_markdown"]
