"""MISC(v): MISC with a variational, noise-contrastive estimate of I(S^c; S^g) instead of MINE.

The MISC paper's variant scores ``(s^c, s^g)`` pairs with a discriminator that tells the
true pairing from shuffled ones. Here that is InfoNCE (van den Oord et al. 2018): for every
goal state of the :class:`~misc.estimators.objective.Objective` a critic ``f(c, g)`` is trained to pick
the goal state that belongs to each controllable state among ``K`` candidates::

    I(S^c; S^g) >= log K + E[ log softmax_j f(c_i, g_j) |_(j = i) ]

which is at most ``log K`` whatever the true MI is. Candidates (``negatives``):

* ``"time"`` (default): the other states of the same trajectory, ``K`` = its number of
  states (51 for Fetch's 50-step episodes: ``log K = 3.93`` nats) -- the contrastive
  counterpart of MINE's within-trajectory shuffles in :mod:`misc.estimators.mine`;
* ``"batch"``: the states of the other trajectories at the same time step, ``K`` = the
  number of trajectories in the batch.

Critic (our choice): separable, ``f(c, g) = u(c) . v(g) + s(g)``, two MLPs (``hidden``
ReLU layers, default one of 64 each: as many hidden units as MINE's one network of 128) to
``embed_dim`` (32) features, ``v`` with one extra output ``s(g)`` (a goal-only term the
optimal critic ``log p(g | c) + const(c)`` has and a plain dot product could only
approximate). Separable, all ``K x K`` scores of a trajectory are one batched matrix
product; a concatenated critic would evaluate its MLP on all ``K^2`` pairs. Two MLPs of
128 made an update about 2.5x as slow as MISC's (its fused step, :mod:`misc.estimators.mine`); two of
64 cost about 1.3x (benchmarks/reward_throughput.py).

Reward of a transition ``(s_t, a_t, s_t+1)``, per goal state: the same bound on the
transition's two states ``{s_t, s_t+1}`` (``K = 2``), as MISC's pair surrogate is MINE's bound
on them::

    0.5 * sum over i in {t, t+1} of  [ log 2 + log softmax f(c_i, {g_t, g_t+1}) at g_i ]
    = 0.5 * (h(f(c_t, g_t+1) - f(c_t, g_t)) + h(f(c_t+1, g_t) - f(c_t+1, g_t+1))),
    h(d) = log 2 - softplus(d) = -d/2 - log cosh(d/2)

in ``(-inf, log 2)``, exactly 0 when the goal state does not change (both scores are
computed alike, so ``d`` is 0 bit for bit), positive where the critic prefers the true
pairing. Then the MISC post-processing: times ``alpha``, clipped to ``clip``, summed over
goal states (defaults 5000 and ``[0, 1]``, MISC's). ``action`` objectives pair ``a_t``
with the goal state it produced, as MISC does: trajectory bound on ``(a_t, s^g_t+1)``;
transition value ``h(f(c, g_t) - f(c, g_t+1))``, ``c = a_t`` (with any state fields of
``s_t+1``) -- the two-candidate bound with the previous goal state as the negative.

All inputs are flat, raw (un-normalised) state vectors laid out as ``objective.layout``,
as for :class:`~misc.rewards.misc_reward.MISCReward`, whose interface this class shares
(``reward``, ``transition_mi``, ``mi_estimate``, ``episode_priorities`` for MISC-p,
``save``/``load`` of a self-describing estimator file, ``freeze``). ``--reward misc-v``
pre-trains it like ``misc`` (MI reward only, goals hidden); ``misc-r``/``-p``/``-t`` load
it from a run with ``--estimator-from`` (by its registry name ``misc-v``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np
import torch
from torch import nn

from bullet_envs.layout import ObsLayout
from misc.estimators.mine import ACTIVATIONS
from misc.estimators.objective import Objective
from misc.core.presets import PAPER_MISC
from misc.rewards.base import IntrinsicReward
from misc.rewards.common import (ObjectiveInputs, SettingsMixin, finite_float, positive_int,
                                 save_state, widths)
from misc.rewards.registry import BuildContext, RewardSpec, register_spec

FORMAT = "misc-v-reward-v1"
NEGATIVES = ("time", "batch")
PRIORITY_CLIP = 2e-4  # MISC-p: per-transition MI clipped to [0, 2e-4] before summing (as MISC)
LOG2 = math.log(2.0)


class InfoNCECritic(nn.Module):
    """``f(c, g) = u(c) . v(g)[:E] + v(g)[E]`` with MLPs ``u: c_dim -> hidden -> E`` and
    ``v: g_dim -> hidden -> E + 1``."""

    def __init__(self, c_dim: int, g_dim: int, hidden: Sequence[int] = (128,),
                 embed_dim: int = 32, activation: str = "relu"):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; choose from "
                             f"{', '.join(ACTIVATIONS)}")
        self.embed_dim = int(embed_dim)

        def net(n_in, n_out):
            layers, width = [], n_in
            for h in hidden:
                layers += [nn.Linear(width, h), ACTIVATIONS[activation]()]
                width = h
            return nn.Sequential(*layers, nn.Linear(width, n_out))

        self.u = net(int(c_dim), self.embed_dim)
        self.v = net(int(g_dim), self.embed_dim + 1)

    def embed_c(self, c: torch.Tensor) -> torch.Tensor:
        return self.u(c)

    def embed_g(self, g: torch.Tensor) -> torch.Tensor:
        return self.v(g)

    def score(self, uc: torch.Tensor, vg: torch.Tensor) -> torch.Tensor:
        """``f`` of matching rows: ``(..., E)``, ``(..., E + 1)`` -> ``(...)``."""
        return (uc * vg[..., :self.embed_dim]).sum(-1) + vg[..., self.embed_dim]

    def score_matrix(self, uc: torch.Tensor, vg: torch.Tensor) -> torch.Tensor:
        """All pairings within each batch row: ``(B, K, E)``, ``(B, K, E + 1)`` ->
        ``(B, K, K)``, entry ``[b, i, j] = f(c_bi, g_bj)``."""
        e = self.embed_dim
        return torch.baddbmm(vg[..., e].unsqueeze(1), uc, vg[..., :e].transpose(1, 2))

    def forward(self, c: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        return self.score(self.embed_c(c), self.embed_g(g))


def infonce_bound(critic: InfoNCECritic, c: torch.Tensor, g: torch.Tensor,
                  negatives: str = "time") -> torch.Tensor:
    """InfoNCE bound ``(B,)`` (nats) per trajectory of ``c (B, T, c_dim)``, ``g (B, T, g_dim)``:
    ``log K + mean_t log softmax_j f(c_t, g_j)`` at the true ``g_t``; candidates ``j`` are the
    ``K = T`` states of the trajectory (``"time"``) or the ``K = B`` trajectories' states at
    the same step (``"batch"``, each trajectory's value is then its mean over its steps)."""
    if c.dim() != 3 or g.dim() != 3 or c.shape[:2] != g.shape[:2]:
        raise ValueError(f"infonce_bound: expected c (B, T, dc), g (B, T, dg); got "
                         f"{tuple(c.shape)}, {tuple(g.shape)}")
    if negatives == "batch":
        c, g = c.transpose(0, 1), g.transpose(0, 1)             # (T, B, .): candidates over B
    elif negatives != "time":
        raise ValueError(f"negatives must be one of {', '.join(NEGATIVES)}, got {negatives!r}")
    k = c.shape[1]
    if k < 2:
        raise ValueError(f"InfoNCE needs at least 2 candidates (negatives={negatives!r}), "
                         f"got {k}")
    s = critic.score_matrix(critic.embed_c(c), critic.embed_g(g))
    log_p = torch.diagonal(s, dim1=1, dim2=2) - torch.logsumexp(s, dim=2)   # (., K)
    if negatives == "batch":
        log_p = log_p.transpose(0, 1)                            # (B, T)
    return math.log(k) + log_p.mean(dim=1)


def _logcosh(x: torch.Tensor) -> torch.Tensor:
    """``log cosh(x)``, exactly 0 at 0, without overflow for large ``|x|``."""
    a = x.abs()
    return torch.where(a < 15.0, torch.log(torch.cosh(a.clamp(max=15.0))), a - LOG2)


def _h(d: torch.Tensor) -> torch.Tensor:
    """``log 2 - softplus(d)`` as ``-d/2 - log cosh(d/2)``: exactly 0 at ``d = 0``."""
    return -0.5 * d - _logcosh(0.5 * d)


def pair_nce(critic: InfoNCECritic, c0: torch.Tensor, g0: torch.Tensor,
             c1: torch.Tensor, g1: torch.Tensor) -> torch.Tensor:
    """Transition value ``(N,)`` (nats): the ``K = 2`` InfoNCE bound on the states ``s_t``
    (``c0, g0``) and ``s_t+1`` (``c1, g1``), each ``(N, dim)`` (module docstring)."""
    u0, u1 = critic.embed_c(c0), critic.embed_c(c1)
    v0, v1 = critic.embed_g(g0), critic.embed_g(g1)
    d0 = critic.score(u0, v1) - critic.score(u0, v0)
    d1 = critic.score(u1, v0) - critic.score(u1, v1)
    return 0.5 * (_h(d0) + _h(d1))


def action_pair_nce(critic: InfoNCECritic, c: torch.Tensor, g0: torch.Tensor,
                    g1: torch.Tensor) -> torch.Tensor:
    """Transition value ``(N,)`` of an ``action`` objective: ``c`` (the action with any state
    fields of ``s_t+1``) picks the goal state it produced, ``g1``, against ``g0``."""
    u = critic.embed_c(c)
    return _h(critic.score(u, critic.embed_g(g0)) - critic.score(u, critic.embed_g(g1)))


class MISCVReward(SettingsMixin, ObjectiveInputs, IntrinsicReward):
    """MISC(v) intrinsic reward (module docstring).

    Args:
        objective: which state is controllable and which are goal states.
        alpha: reward scale (MISC's 5000).
        clip: ``(low, high)`` clip of ``alpha * MI`` per goal state (MISC's ``(0, 1)``);
            ``None`` for no clipping.
        hidden: hidden widths of each of the critic's two MLPs.
        embed_dim: size of the critic's embeddings.
        lr: Adam learning rate (MISC's 1e-3).
        negatives: ``"time"`` or ``"batch"`` (module docstring).
        activation: hidden activation of the critic's MLPs.
        seed: seeds the initialisation (the global torch RNG is left untouched).
        device: torch device. chunk_size: :meth:`reward` processes at most this many
            transitions at a time (default 2048 on CPU, 262144 on GPU, as MISC).
    """

    #: constructor arguments that define the estimator (saved with it)
    SETTINGS = ("alpha", "clip", "hidden", "embed_dim", "lr", "negatives", "activation", "seed")

    def __init__(self, objective: Objective, alpha: float = PAPER_MISC["alpha"],
                 clip: Optional[Tuple[float, float]] = tuple(PAPER_MISC["clip"]),
                 hidden: Sequence[int] = (64,), embed_dim: int = 32,
                 lr: float = PAPER_MISC["lr"], negatives: str = "time",
                 activation: str = PAPER_MISC["activation"], seed: int = 0, device="cpu",
                 chunk_size: Optional[int] = None):
        if not isinstance(objective, Objective):
            raise TypeError(f"objective must be a misc.estimators.objective.Objective, got "
                            f"{type(objective).__name__} (use Objective.parse(spec, layout))")
        self.alpha = finite_float(alpha, "misc-v alpha")
        if clip is not None:
            if not isinstance(clip, (list, tuple)) or len(clip) != 2:
                raise ValueError(f"misc-v clip must be (low, high) or None, got {clip!r}")
            lo = finite_float(clip[0], "misc-v clip low")
            hi = finite_float(clip[1], "misc-v clip high")
            if lo > hi:
                raise ValueError(f"misc-v clip must be (low, high) with low <= high, got {clip!r}")
            clip = (lo, hi)
        self.clip = clip
        self.hidden = widths(hidden, "misc-v hidden")
        self.embed_dim = positive_int(embed_dim, "misc-v embed_dim")
        self.lr = finite_float(lr, "misc-v lr", 0.0, low_open=True)
        if negatives not in NEGATIVES:
            raise ValueError(f"misc-v negatives must be one of {', '.join(NEGATIVES)}, got "
                             f"{negatives!r}")
        self.negatives = negatives
        if activation not in ACTIVATIONS:
            raise ValueError(f"misc-v activation must be one of {', '.join(ACTIVATIONS)}, "
                             f"got {activation!r}")
        self.activation = activation
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"misc-v seed must be an int, got {seed!r}")
        self.seed = int(seed)
        self.device = torch.device(device)
        if chunk_size is None:
            chunk_size = 2048 if self.device.type == "cpu" else 1 << 18
        self.chunk_size = positive_int(chunk_size, "misc-v chunk_size")
        self.objective = objective
        self.frozen = False
        self.n_updates = 0
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.nets = nn.ModuleList(
                InfoNCECritic(objective.controllable_dim, gd, self.hidden, self.embed_dim,
                              activation) for gd in objective.goal_dims).to(self.device)
        self.optimizer = torch.optim.Adam(self.nets.parameters(), lr=self.lr)

    @property
    def n_goals(self) -> int:
        return self.objective.n_goals


    # ---------------------------------------------------------------------- inputs
    def _trajectory_inputs(self, trajectories, traj_actions):
        tr = self._tensor(trajectories, "trajectories", 3, self.objective.obs_dim)
        acts = None
        if self.objective.uses_action:
            acts = self._tensor(traj_actions, "traj_actions", 3, self.objective.action_dim)
            if acts.shape[:2] != (tr.shape[0], tr.shape[1] - 1):
                raise ValueError(f"traj_actions must be (B, T, act_dim) for trajectories "
                                 f"(B, T+1, obs_dim); got {tuple(acts.shape)} and {tuple(tr.shape)}")
        length = tr.shape[1] - 1 if self.objective.uses_action else tr.shape[1]
        k = length if self.negatives == "time" else tr.shape[0]
        if k < 2 or length < 1:
            what = ("trajectories of at least 2 states (2 transitions for 'action' objectives)"
                    if self.negatives == "time" else "at least 2 trajectories")
            raise ValueError(f"the InfoNCE bound (negatives={self.negatives!r}) needs {what}; "
                             f"got trajectories of shape {tuple(tr.shape)}")
        return tr, acts

    # --------------------------------------------------------------------- rewards
    def _transition_mi_t(self, o, o1, a) -> torch.Tensor:
        obj = self.objective
        out = torch.empty((o.shape[0], obj.n_goals), dtype=torch.float32, device=self.device)
        with torch.inference_mode():
            for start in range(0, o.shape[0], self.chunk_size):
                sl = slice(start, start + self.chunk_size)
                if obj.uses_action:
                    c = obj.controllable_state(o1[sl], a[sl])
                    for i, (net, g0, g1) in enumerate(zip(self.nets, obj.goal_states(o[sl]),
                                                          obj.goal_states(o1[sl]))):
                        out[sl, i] = action_pair_nce(net, c, g0, g1)
                else:
                    c0, g0s = obj.split(o[sl])
                    c1, g1s = obj.split(o1[sl])
                    for i, (net, g0, g1) in enumerate(zip(self.nets, g0s, g1s)):
                        out[sl, i] = pair_nce(net, c0, g0, c1, g1)
        return out

    def transition_mi(self, obs, next_obs, actions=None) -> np.ndarray:
        """Unscaled, unclipped per-goal value of each transition: ``(N, n_goals)`` float32
        (nats; the two-state InfoNCE bound)."""
        o, o1, a = self._transition_inputs(obs, next_obs, actions)
        return self._transition_mi_t(o, o1, a).cpu().numpy()

    def reward(self, obs, next_obs, actions=None) -> np.ndarray:
        """``(N,)`` float32: per goal ``clip(alpha * transition_mi)``, summed over goal
        states. No gradient, no change of state."""
        o, o1, a = self._transition_inputs(obs, next_obs, actions)
        mi = self._transition_mi_t(o, o1, a).mul_(self.alpha)
        if self.clip is not None:
            mi.clamp_(self.clip[0], self.clip[1])
        return mi.sum(dim=1).cpu().numpy()

    def episode_priorities(self, trajectories, traj_actions=None) -> np.ndarray:
        """MISC-p priorities ``(B,)``: sum over t and goal states of the transition value
        clipped to ``[0, 2e-4]`` (as MISC's)."""
        tr = self._tensor(trajectories, "trajectories", 3, self.objective.obs_dim)
        b, t1, d = tr.shape
        if t1 < 2:
            raise ValueError(f"an episode needs at least 2 states, got shape {tuple(tr.shape)}")
        acts = None
        if self.objective.uses_action:
            acts = self._tensor(traj_actions, "traj_actions", 3, self.objective.action_dim)
            if acts.shape[:2] != (b, t1 - 1):
                raise ValueError(f"traj_actions must be (B, T, act_dim) = ({b}, {t1 - 1}, "
                                 f"act_dim), got {tuple(acts.shape)}")
            acts = acts.reshape(b * (t1 - 1), -1)
        mi = self._transition_mi_t(tr[:, :-1].reshape(-1, d), tr[:, 1:].reshape(-1, d), acts)
        return mi.clamp_(0.0, PRIORITY_CLIP).reshape(b, -1).sum(dim=1).cpu().numpy()

    def episode_priority(self, trajectory, actions=None) -> float:
        """MISC-p priority of one episode ``(T+1, obs_dim)`` with actions ``(T, act_dim)``."""
        tr = torch.as_tensor(trajectory, dtype=torch.float32)
        if tr.dim() != 2:
            raise ValueError(f"trajectory: expected shape (T+1, obs_dim), got {tuple(tr.shape)}")
        acts = None if actions is None else torch.as_tensor(actions, dtype=torch.float32)[None]
        return float(self.episode_priorities(tr[None], acts)[0])

    # -------------------------------------------------------------------- the bound
    def _bounds(self, tr, acts, grad: bool):
        c, gs = self.objective.split_trajectories(tr, acts)
        with torch.set_grad_enabled(grad):
            return [infonce_bound(net, c, g, self.negatives) for net, g in zip(self.nets, gs)]

    def goal_mi_estimates(self, trajectories, traj_actions=None) -> np.ndarray:
        """InfoNCE bound per goal state, batch mean: ``(n_goals,)`` (nats). No gradient."""
        tr, acts = self._trajectory_inputs(trajectories, traj_actions)
        with torch.inference_mode():
            return np.array([float(b.mean()) for b in self._bounds(tr, acts, grad=False)])

    def mi_estimate(self, trajectories, traj_actions=None) -> float:
        """The InfoNCE bound on ``trajectories (B, T+1, obs_dim)``, batch mean, summed over
        goal states (nats). No gradient, no change of state."""
        return float(self.goal_mi_estimates(trajectories, traj_actions).sum())

    def update(self, trajectories, traj_actions=None) -> Dict[str, float]:
        """One Adam step maximising the batch mean of the InfoNCE bound, summed over goal
        states. Returns ``{"mi_loss", "mi_estimate"}`` (the estimate on this batch before
        the step); a frozen estimator makes no step and returns ``{"mi_estimate"}``."""
        if self.frozen:
            return {"mi_estimate": self.mi_estimate(trajectories, traj_actions)}
        tr, acts = self._trajectory_inputs(trajectories, traj_actions)
        bounds = self._bounds(tr, acts, grad=True)
        estimate = sum(b.mean() for b in bounds)
        loss = -estimate
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.n_updates += 1
        return {"mi_loss": float(loss.detach()), "mi_estimate": float(estimate.detach())}

    # ----------------------------------------------------------------- persistence
    def _sizes(self) -> Dict[str, Any]:
        o = self.objective
        return {"spec": o.spec, "obs_dim": o.obs_dim, "action_dim": o.action_dim,
                "controllable_dim": o.controllable_dim, "goal_dims": list(o.goal_dims),
                "hidden": list(self.hidden), "embed_dim": self.embed_dim,
                "activation": self.activation}

    def state_dict(self) -> Dict[str, Any]:
        """Weights, optimiser, update count, settings and the objective's spec and sizes
        (tensors and plain values only)."""
        return {"format": FORMAT, **self._sizes(),
                "alpha": self.alpha, "clip": None if self.clip is None else list(self.clip),
                "lr": self.lr, "negatives": self.negatives, "seed": self.seed,
                "nets": [{k: t.detach().cpu().clone() for k, t in net.state_dict().items()}
                         for net in self.nets],
                "optimizer": self.optimizer.state_dict(),
                "n_updates": self.n_updates}

    def load_state_dict(self, state: Dict[str, Any]) -> None:
        """Restore weights and optimiser from :meth:`state_dict`. The objective spec and
        sizes must match (ValueError naming what differs); this object's alpha, clip, lr,
        negatives and frozen flag are kept."""
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            got = state.get("format") if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"not a MISC(v) state (expected format {FORMAT!r}, got {got!r})")
        norm = lambda v: [norm(x) for x in v] if isinstance(v, (list, tuple)) else v  # noqa: E731
        diffs = [f"{k}: saved {state.get(k)!r}, this estimator {v!r}"
                 for k, v in self._sizes().items() if norm(state.get(k)) != norm(v)]
        if diffs:
            raise ValueError("saved MISC(v) estimator does not fit this one: " + "; ".join(diffs))
        for net, sd in zip(self.nets, state["nets"]):
            net.load_state_dict(sd)
        self.optimizer.load_state_dict(state["optimizer"])
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr
        self.n_updates = int(state["n_updates"])

    def save(self, path) -> Path:
        """Write :meth:`state_dict` to ``path`` atomically (temp file + ``os.replace``)."""
        return save_state(self.state_dict(), path)

    @classmethod
    def load(cls, path, layout: ObsLayout, action_dim: Optional[int] = None,
             **overrides) -> "MISCVReward":
        """An estimator written by :meth:`save`, its objective bound to ``layout``;
        ``overrides`` replace saved constructor arguments (``device``, ``alpha``, ...). Not
        frozen. FileNotFoundError / ValueError (corrupt file, objective that does not fit)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"MISC(v) estimator file not found: {path}")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # truncated, not a torch file, ...
            raise ValueError(f"cannot read MISC(v) estimator file {path}: corrupt or not an "
                             f"estimator ({type(e).__name__}: {e})") from None
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise ValueError(f"{path} is not a MISC(v) estimator file (format {FORMAT!r})")
        if action_dim is None:
            action_dim = state.get("action_dim")
        try:
            objective = Objective.parse(state["spec"], layout, action_dim)
        except ValueError as e:
            raise ValueError(f"estimator {path} (objective {state['spec']!r}) does not fit "
                             f"this layout: {e}") from None
        kwargs = {k: state[k] for k in cls.SETTINGS}
        kwargs.update(overrides)
        est = cls(objective, **kwargs)
        try:
            est.load_state_dict(state)
        except ValueError as e:
            raise ValueError(f"estimator {path}: {e}") from None
        return est


@dataclass
class MISCVSettings:
    """Settings of ``--reward misc-v`` (MISC's where MISC has them, see
    :mod:`misc.rewards.misc_v`). ``seed``/``device`` ``None``: the run's."""

    alpha: float = PAPER_MISC["alpha"]
    clip: Optional[Tuple[float, float]] = tuple(PAPER_MISC["clip"])
    hidden: Tuple[int, ...] = (64,)
    embed_dim: int = 32
    lr: float = PAPER_MISC["lr"]
    negatives: str = "time"
    activation: str = PAPER_MISC["activation"]
    seed: Optional[int] = None
    device: Optional[str] = None
    chunk_size: Optional[int] = None


def build_misc_v(ctx: BuildContext, s: MISCVSettings) -> MISCVReward:
    """From the run's objective, or its env family's default one (as ``misc``)."""
    from misc.core.presets import default_objective as _default_objective

    if ctx.layout is None:
        raise ValueError(f"intrinsic reward 'misc-v' needs an env with named state slices "
                         f"(obs_layout); {ctx.env_id or 'this env'} has none")
    spec = ctx.objective or _default_objective(ctx.env_id or "")
    if spec is None:
        from misc.estimators.objective import names_hint

        raise ValueError(f"intrinsic reward 'misc-v' needs an objective for "
                         f"{ctx.env_id or 'this env'} (no default one): give --objective "
                         f"CONTROLLABLE:GOAL; {names_hint(ctx.layout)}")
    try:
        objective = Objective.parse(spec, ctx.layout, action_dim=ctx.action_dim)
    except ValueError as e:
        raise ValueError(f"misc-v objective for {ctx.env_id or 'this env'}: {e}") from None
    return MISCVReward(objective, alpha=s.alpha, clip=None if s.clip is None else tuple(s.clip),
                       hidden=s.hidden, embed_dim=s.embed_dim, lr=s.lr, negatives=s.negatives,
                       activation=s.activation, seed=ctx.seed if s.seed is None else s.seed,
                       device=ctx.device if s.device is None else s.device,
                       chunk_size=s.chunk_size)


SPEC = register_spec(RewardSpec(
    name="misc-v", cls=MISCVReward, settings=MISCVSettings, build=build_misc_v,
    needs=frozenset({"objective"}),
    summary="MISC(v) pre-training: MISC with an InfoNCE estimate of I(S^c; S^g) instead of "
            "MINE (MI reward only, goals hidden from the policy)"))
