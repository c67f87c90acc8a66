"""Empowerment: a variational bound on the mutual information between an action and the
next state it leads to (Mohamed & Rezende 2015, "Variational information maximisation for
intrinsically motivated reinforcement learning").

Empowerment at a state s is ``max_w I(A; S' | s)`` over a *source* distribution ``w(a|s)``.
With an inverse ("planning") distribution ``q(a | s, s')``::

    I(A; S' | s) >= E_{a ~ w(.|s), s' ~ p(.|s, a)} [ log q(a | s, s') - log w(a | s) ]

and ``q`` and ``w`` are trained jointly to maximise the right-hand side. In the goal-state
form ``I(A; S^g)`` (the MISC paper's comparison) the next-state variable is restricted to
the slices named by ``state`` (e.g. ``ball_pos``, ``object_pos``), and ``s`` in ``w(a|s)``
and ``q(a|s, s'^g)`` is the context named by ``context`` (default: the whole flat state).

The estimator (our choices)
---------------------------
The bound is a property of the source ``w``, not of the behaviour policy that collected
the trajectories: it needs next states of actions drawn from ``w`` at the batch's states,
and the env only shows the behaviour actions' next states. Importance weighting would need
the behaviour policy's density (not available, and high variance). Instead we **learn the
dynamics**: a Gaussian forward model ``p_theta(s'^g | s, a)`` (mean and diagonal log-std,
the mean a residual ``s^g + delta`` when the ``state`` slices are part of the context) fitted
by maximum likelihood to the behaviour transitions. That fit is valid whatever the
behaviour policy, because the model conditions on the action; the policy only decides
where the model is accurate. One :meth:`EmpowermentReward.update` then does one Adam step
on::

    NLL_theta(behaviour transitions)  -  E_{s ~ batch, a ~ w(.|s), s' ~ p_theta(.|s, a)}
                                           [ log q(a | s, s') - log w(a | s) ]

States ``s`` are the batch's visited states; ``a`` and ``s'`` are reparameterised samples
(so the gradient reaches ``w`` through the model, pathwise); the model's parameters are
held fixed inside the bound (the bound trains ``w`` and ``q`` only, the NLL the model only).

Source ``w`` (``source``):

* ``"tanh"`` (default): ``a = action_bound * tanh(u)``, ``u ~ N(mu(s), sigma(s)^2)``, so
  the source lives in the action box ``[-action_bound, action_bound]^A`` that box-action
  envs (Fetch, PlayGround: [-1, 1]) accept. Since ``u -> a`` is a bijection,
  ``I(A; S') = I(U; S')`` and the bound is evaluated on ``u`` (``q`` is a Gaussian over
  ``u``; the tanh Jacobians of ``q`` and ``w`` cancel). This is an amplitude constraint: a
  Gaussian ``q`` over ``u`` cannot represent the near-binary inputs that are optimal for an
  amplitude-limited channel, so the bound sits below that channel's capacity.
* ``"gaussian"``: ``a ~ N(mu(s), sigma(s)^2)`` with a per-dimension power bound
  ``mu^2 + sigma^2 <= power`` (enforced by rescaling ``(mu, sigma)`` onto that circle
  when outside it). Unbounded support: for envs that accept any action, or that clip
  (the model is then asked about unclipped actions). With an additive-Gaussian channel
  ``s' = s + a + noise`` (noise variance N) the optimum (``mu = 0``, ``sigma^2 = P``, the
  exact Gaussian posterior as ``q``) lies in this family, so the learned bound reaches the
  capacity ``0.5 log(1 + P/N)`` per dimension -- the known-answer test.

Reward (``reward_mode``):

* ``"state"`` (default): the bound's value at the state the transition reached,
  ``E(s_t+1)``, a Monte-Carlo average over ``n_samples`` draws ``a ~ w``, ``s' ~ p_theta``
  (a fixed seed per call, so the same inputs give the same rewards). The agent is paid
  for reaching states from which its actions decide the goal state.
* ``"transition"``: the bound's integrand at the visited transition with the real next
  state, ``log q(a_t | s_t, s^g_t+1) - log w(a_t | s_t)``. Its average over transitions
  whose actions follow ``w`` is the bound; with behaviour actions it is a plug-in score of
  how well ``a_t`` is told by its outcome, and can be very negative (or large) for actions
  that ``w`` rarely takes. For the tanh source behaviour actions are pulled into
  ``|a| <= (1 - 1e-3) action_bound`` first (saturated DDPG actions sit on the box edge,
  where ``u`` is infinite).

Both are multiplied by ``scale``. ``min_std`` floors the model's noise: deterministic
continuous dynamics have unbounded empowerment and this floor sets the resolution at
which next states count as different (default 1e-3, e.g. 1 mm for Fetch positions).

Network sizes (two hidden layers of 128 ReLU units for the model, source and inverse),
Adam at 1e-3 and the number of samples are ours; the original gives no state-vector
architecture.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np
import torch
from torch import nn
from torch.func import functional_call

from bullet_envs.layout import ObsLayout
from misc.rewards.base import IntrinsicReward
from misc.rewards.common import (SettingsMixin, checked, checked_episodes, default_chunk,
                                 finite_float, mlp, positive_int, restore_nets, select_state,
                                 take, widths)
from misc.rewards.registry import BuildContext, RewardSpec, register_spec

FORMAT = "empowerment-reward-v1"
SOURCES = ("tanh", "gaussian")
REWARD_MODES = ("state", "transition")
EDGE = 1e-3                                   # tanh source: |a| <= (1 - EDGE) * bound
LOG_2PI = math.log(2.0 * math.pi)
# soft bounds of the log standard deviations
SOURCE_LOG_STD = (-5.0, 1.0)
INVERSE_LOG_STD = (-9.0, 2.0)
MODEL_LOG_STD_MAX = 2.0


def _soft_clamp(x: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """A smooth map of ``x`` into ``(lo, hi)`` with 0 -> 0 (``lo < 0 < hi``): fresh
    networks start at unit standard deviations."""
    return lo + (hi - lo) * torch.sigmoid(x + math.log(-lo / hi))


def _gauss_logp(x, mean, log_std) -> torch.Tensor:
    """log N(x; mean, exp(log_std)^2), summed over the last dimension."""
    z = (x - mean) * torch.exp(-log_std)
    return (-0.5 * z * z - log_std - 0.5 * LOG_2PI).sum(dim=-1)


class EmpowermentReward(SettingsMixin, IntrinsicReward):
    """Variational one-step empowerment ``I(A; S^g | context)`` (module docstring).

    Args:
        layout: the flat state's :class:`ObsLayout`.
        action_dim: size of the (continuous) action vector.
        state: ``'+'``-joined slice names of the next-state variable (``None``: all).
        context: ``'+'``-joined slice names ``w``, ``q`` and the model condition on
            (``None``: the whole flat state).
        hidden: hidden widths of each of the three networks.
        lr: Adam learning rate.
        source: ``"tanh"`` (box ``[-action_bound, action_bound]``) or ``"gaussian"``
            (power bound ``power`` per dimension; default ``action_bound ** 2``).
        reward_mode: ``"state"`` (empowerment of ``s_t+1``) or ``"transition"``.
        n_samples: Monte-Carlo draws per state for ``"state"`` rewards and
            :meth:`empowerment`.
        batch_size: transitions per update (``None``: all of the given trajectories).
        min_std: floor of the model's noise standard deviation.
        scale: reward multiplier.
        seed: initialisation and the training samples (global RNG untouched).
        device, chunk_size: where and in what pieces it is evaluated.
    """

    SETTINGS = ("state", "context", "hidden", "lr", "source", "action_bound", "power",
                "reward_mode", "n_samples", "batch_size", "min_std", "scale", "seed")

    def __init__(self, layout: ObsLayout, action_dim: int, state: Optional[str] = None,
                 context: Optional[str] = None, hidden: Sequence[int] = (128, 128),
                 lr: float = 1e-3, source: str = "tanh", action_bound: float = 1.0,
                 power: Optional[float] = None, reward_mode: str = "state",
                 n_samples: int = 16, batch_size: Optional[int] = None,
                 min_std: float = 1e-3, scale: float = 1.0, seed: int = 0, device="cpu",
                 chunk_size: Optional[int] = None):
        self.state_names, self._g_index, self.state_dim = select_state(
            layout, state, "empowerment state")
        self.context_names, self._c_index, self.context_dim = select_state(
            layout, context, "empowerment context")
        self.layout = layout
        self.obs_dim = layout.size
        self.state = None if self.state_names is None else "+".join(self.state_names)
        self.context = None if self.context_names is None else "+".join(self.context_names)
        self.action_dim = positive_int(action_dim, "empowerment action_dim")
        self.hidden = widths(hidden, "empowerment hidden")
        self.lr = finite_float(lr, "empowerment lr", 0.0, low_open=True)
        if source not in SOURCES:
            raise ValueError(f"empowerment source must be one of {', '.join(SOURCES)}, got {source!r}")
        self.source = source
        self.action_bound = finite_float(action_bound, "empowerment action_bound", 0.0,
                                         low_open=True)
        if source == "tanh":
            if power is not None:
                raise ValueError("empowerment power applies to source='gaussian' only (the "
                                 "tanh source is bounded by action_bound)")
            self.power = None
        else:
            self.power = (self.action_bound ** 2 if power is None else
                          finite_float(power, "empowerment power", 0.0, low_open=True))
        if reward_mode not in REWARD_MODES:
            raise ValueError(f"empowerment reward_mode must be one of {', '.join(REWARD_MODES)}, "
                             f"got {reward_mode!r}")
        self.reward_mode = reward_mode
        self.n_samples = positive_int(n_samples, "empowerment n_samples")
        self.batch_size = (None if batch_size is None
                           else positive_int(batch_size, "empowerment batch_size"))
        self.min_std = finite_float(min_std, "empowerment min_std", 0.0, low_open=True)
        if self.min_std >= 1.0:
            raise ValueError(f"empowerment min_std must be below 1, got {min_std!r}")
        self.scale = finite_float(scale, "empowerment scale")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"empowerment seed must be an int, got {seed!r}")
        self.seed = int(seed)
        self.device = torch.device(device)
        self.chunk_size = default_chunk(self.device, chunk_size)
        self.frozen = False
        self.n_updates = 0

        # residual model mean when the goal slices are part of the context
        c_pos = np.arange(self.obs_dim)[self._c_index] if isinstance(self._c_index, slice) \
            else self._c_index.numpy()
        g_pos = np.arange(self.obs_dim)[self._g_index] if isinstance(self._g_index, slice) \
            else self._g_index.numpy()
        where = {int(p): i for i, p in enumerate(c_pos)}
        self._residual = (torch.as_tensor([where[int(p)] for p in g_pos], dtype=torch.long,
                                          device=self.device)
                          if all(int(p) in where for p in g_pos) else None)
        if isinstance(self._c_index, torch.Tensor):
            self._c_index = self._c_index.to(self.device)
        if isinstance(self._g_index, torch.Tensor):
            self._g_index = self._g_index.to(self.device)

        C, G, A, H = self.context_dim, self.state_dim, self.action_dim, self.hidden
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.model = mlp((C + A, *H, 2 * G))
            self.source_net = mlp((C, *H, 2 * A))
            self.inverse = mlp((C + G, *H, 2 * A))
        self.nets = nn.ModuleDict({"model": self.model, "source": self.source_net,
                                   "inverse": self.inverse}).to(self.device)
        self.optimizer = torch.optim.Adam(self.nets.parameters(), lr=self.lr)
        self._gen = torch.Generator(device=self.device)
        self._gen.manual_seed(self.seed)

    # ------------------------------------------------------------------ distributions
    def _source(self, c) -> Tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-std of ``w``: over ``u`` (tanh source) or over ``a`` (gaussian)."""
        m, s = self.source_net(c).chunk(2, dim=-1)
        log_std = _soft_clamp(s, *SOURCE_LOG_STD)
        if self.source == "gaussian":
            std = torch.exp(log_std)
            r = torch.sqrt(m * m + std * std)
            k = torch.clamp(math.sqrt(self.power) / r, max=1.0)
            m, log_std = m * k, log_std + torch.log(k)
        return m, log_std

    def _squash(self, u):
        return self.action_bound * torch.tanh(u) if self.source == "tanh" else u

    def _unsquash(self, a):
        if self.source == "gaussian":
            return a
        return torch.atanh(torch.clamp(a / self.action_bound, -1.0 + EDGE, 1.0 - EDGE))

    def _model(self, c, a, params=None):
        x = torch.cat([c, a], dim=-1)
        out = self.model(x) if params is None else functional_call(self.model, params, (x,))
        mean, s = out.chunk(2, dim=-1)
        if self._residual is not None:
            mean = mean + c.index_select(-1, self._residual)
        return mean, _soft_clamp(s, math.log(self.min_std), MODEL_LOG_STD_MAX)

    def _inverse(self, c, g):
        m, s = self.inverse(torch.cat([c, g], dim=-1)).chunk(2, dim=-1)
        return m, _soft_clamp(s, *INVERSE_LOG_STD)

    def _sampled_bound(self, c, gen, model_params=None) -> torch.Tensor:
        """``log q(u | c, g') - log w(u | c)`` per row of ``c`` for one reparameterised
        draw ``u ~ w(.|c)``, ``g' ~ p_theta(.|c, squash(u))``."""
        m, ls = self._source(c)
        eps = torch.randn(m.shape, generator=gen, device=self.device)
        u = m + torch.exp(ls) * eps
        log_w = (-0.5 * eps * eps - ls - 0.5 * LOG_2PI).sum(dim=-1)
        mu, lsg = self._model(c, self._squash(u), model_params)
        g = mu + torch.exp(lsg) * torch.randn(mu.shape, generator=gen, device=self.device)
        qm, qls = self._inverse(c, g)
        return _gauss_logp(u, qm, qls) - log_w

    # ------------------------------------------------------------------------ inputs
    def _obs(self, x, name):
        return checked(x, name, 2, self.obs_dim, self.device)

    def _trajectories(self, trajectories, traj_actions):
        tr, acts = checked_episodes(trajectories, traj_actions, self.obs_dim, self.action_dim,
                                    self.device, "empowerment needs the actions of the "
                                                 "trajectories (traj_actions=None) to learn "
                                                 "its dynamics model")
        d = self.obs_dim
        return (tr[:, :-1].reshape(-1, d), tr[:, 1:].reshape(-1, d),
                acts.reshape(-1, self.action_dim))

    def _eval_gen(self, offset: int = 0) -> torch.Generator:
        gen = torch.Generator(device=self.device)
        gen.manual_seed(self.seed + 7919 + offset)
        return gen

    # --------------------------------------------------------------------- estimates
    def empowerment(self, obs, n_samples: Optional[int] = None) -> np.ndarray:
        """The bound at each state of ``obs (N, obs_dim)``: the mean over ``n_samples``
        draws ``a ~ w``, ``s' ~ p_theta`` (nats; a fixed seed, no change of state)."""
        o = self._obs(obs, "obs")
        k = self.n_samples if n_samples is None else positive_int(n_samples, "n_samples")
        return self._empowerment_t(take(o, self._c_index), k).cpu().numpy()

    def _empowerment_t(self, c, k: int) -> torch.Tensor:
        gen = self._eval_gen()
        out = torch.empty(c.shape[0], dtype=torch.float32, device=self.device)
        rows = max(1, self.chunk_size // k)
        with torch.inference_mode():
            for start in range(0, c.shape[0], rows):
                cc = c[start:start + rows]
                rep = cc.repeat_interleave(k, dim=0)
                out[start:start + rows] = self._sampled_bound(rep, gen).view(-1, k).mean(dim=1)
        return out

    def transition_value(self, obs, next_obs, actions) -> np.ndarray:
        """``log q(a_t | s_t, s^g_t+1) - log w(a_t | s_t)`` per transition (nats)."""
        o, o1 = self._obs(obs, "obs"), self._obs(next_obs, "next_obs")
        if actions is None:
            raise ValueError("reward_mode='transition' needs the actions (actions=None)")
        a = checked(actions, "actions", 2, self.action_dim, self.device)
        if not o.shape[0] == o1.shape[0] == a.shape[0]:
            raise ValueError(f"obs, next_obs and actions have different lengths: "
                             f"{o.shape[0]}, {o1.shape[0]}, {a.shape[0]}")
        return self._transition_value_t(o, o1, a).cpu().numpy()

    def _transition_value_t(self, o, o1, a) -> torch.Tensor:
        out = torch.empty(o.shape[0], dtype=torch.float32, device=self.device)
        with torch.inference_mode():
            for start in range(0, o.shape[0], self.chunk_size):
                sl = slice(start, start + self.chunk_size)
                c, g1 = take(o[sl], self._c_index), take(o1[sl], self._g_index)
                u = self._unsquash(a[sl])
                m, ls = self._source(c)
                qm, qls = self._inverse(c, g1)
                out[sl] = _gauss_logp(u, qm, qls) - _gauss_logp(u, m, ls)
        return out

    def sample_actions(self, obs, seed: int = 0) -> np.ndarray:
        """Actions ``(N, action_dim)`` drawn from the source ``w(.|s)`` (a generator
        seeded with ``seed``; no change of state)."""
        o = self._obs(obs, "obs")
        gen = torch.Generator(device=self.device)
        gen.manual_seed(int(seed))
        with torch.inference_mode():
            m, ls = self._source(take(o, self._c_index))
            u = m + torch.exp(ls) * torch.randn(m.shape, generator=gen, device=self.device)
            return self._squash(u).cpu().numpy()

    def reward(self, obs, next_obs, actions=None) -> np.ndarray:
        """``scale`` times the empowerment of ``next_obs`` (``reward_mode="state"``; the
        actions are not needed) or the transition's integrand (``"transition"``). Shape
        (N,), float32; no gradient, no change of state."""
        if self.reward_mode == "transition":
            r = torch.as_tensor(self.transition_value(obs, next_obs, actions))
        else:
            o, o1 = self._obs(obs, "obs"), self._obs(next_obs, "next_obs")
            if o.shape[0] != o1.shape[0]:
                raise ValueError(f"obs and next_obs have different lengths: {o.shape[0]} vs "
                                 f"{o1.shape[0]}")
            r = self._empowerment_t(take(o1, self._c_index), self.n_samples)
        return (r * self.scale).cpu().numpy().astype(np.float32, copy=False)

    # ----------------------------------------------------------------------- learning
    def _losses(self, o, o1, a, gen):
        c, g1 = take(o, self._c_index), take(o1, self._g_index)
        mu, ls = self._model(c, a)
        nll = -_gauss_logp(g1, mu, ls).mean()
        fixed = {k: v.detach() for k, v in self.model.named_parameters()}
        bound = self._sampled_bound(c, gen, fixed).mean()
        return nll - bound, nll, bound

    def update(self, trajectories, traj_actions=None) -> Dict[str, float]:
        """One Adam step on ``NLL(model) - bound(w, q)`` (module docstring) over the
        transitions of ``trajectories (B, T+1, obs_dim)``, ``traj_actions (B, T, act_dim)``
        (all, or ``batch_size`` drawn without replacement).

        Returns ``{"emp_loss", "emp_model_nll", "emp_bound"}`` on this batch before the
        step (``emp_bound``: the one-sample estimate of the bound, nats, averaged over the
        batch's states). A frozen reward makes no step and leaves the training generator
        alone (the figures come from a fixed seed)."""
        o, o1, a = self._trajectories(trajectories, traj_actions)
        if self.frozen:
            with torch.no_grad():
                loss, nll, bound = self._losses(o, o1, a, self._eval_gen(1))
            return self._stats(loss, nll, bound)
        n = o.shape[0]
        if self.batch_size is not None and self.batch_size < n:
            pick = torch.randperm(n, generator=self._gen, device=self.device)[:self.batch_size]
            o, o1, a = o[pick], o1[pick], a[pick]
        loss, nll, bound = self._losses(o, o1, a, self._gen)
        if not bool(torch.isfinite(loss)):
            raise FloatingPointError(f"empowerment loss is not finite ({float(loss)}); lower lr?")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.n_updates += 1
        return self._stats(loss, nll, bound)

    @staticmethod
    def _stats(loss, nll, bound) -> Dict[str, float]:
        return {"emp_loss": float(loss.detach()), "emp_model_nll": float(nll.detach()),
                "emp_bound": float(bound.detach())}

    # ---------------------------------------------------------------------- persistence
    def _sizes(self) -> Dict[str, Any]:
        return {"obs_dim": self.obs_dim, "action_dim": self.action_dim, "state": self.state,
                "context": self.context, "state_dim": self.state_dim,
                "context_dim": self.context_dim, "hidden": list(self.hidden),
                "source": self.source}

    def state_dict(self) -> Dict[str, Any]:
        """Weights, optimiser, training generator, update count, sizes and settings
        (tensors and plain values only)."""
        return {"format": FORMAT, **self._sizes(),
                "lr": self.lr, "action_bound": self.action_bound, "power": self.power,
                "reward_mode": self.reward_mode, "n_samples": self.n_samples,
                "batch_size": self.batch_size, "min_std": self.min_std, "scale": self.scale,
                "seed": self.seed,
                "nets": {k: {n: t.detach().cpu().clone() for n, t in m.state_dict().items()}
                         for k, m in self.nets.items()},
                "optimizer": self.optimizer.state_dict(),
                "generator": self._gen.get_state(),
                "n_updates": self.n_updates}

    def load_state_dict(self, state: Dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`; sizes and source must match (ValueError naming
        what differs). This object's other settings and frozen flag are kept (note that
        ``action_bound``, ``power``, ``min_std`` and ``seed`` change what the weights mean
        or which samples the rewards use: keep them as saved to reproduce rewards)."""
        restore_nets(self, state, FORMAT, "empowerment reward")


@dataclass
class EmpowermentSettings:
    """Settings of ``--reward empowerment`` (see :mod:`misc.rewards.empowerment`).
    ``seed``/``device`` ``None``: the run's."""

    state: Optional[str] = None
    context: Optional[str] = None
    hidden: Tuple[int, ...] = (128, 128)
    lr: float = 1e-3
    source: str = "tanh"
    action_bound: float = 1.0
    power: Optional[float] = None
    reward_mode: str = "state"
    n_samples: int = 16
    # transitions per update step when trained by a run: a minibatch like the policy's
    # (256), drawn from the estimator batch of whole episodes; every transition of that
    # batch (12,800 at the paper's schedule) would make a cycle many times slower than MISC's
    batch_size: Optional[int] = 256
    min_std: float = 1e-3
    scale: float = 1.0
    seed: Optional[int] = None
    device: Optional[str] = None


def build_empowerment(ctx: BuildContext, s: EmpowermentSettings) -> EmpowermentReward:
    if ctx.layout is None:
        raise ValueError(f"intrinsic reward 'empowerment' needs an env with a flat state "
                         f"layout (obs_layout); {ctx.env_id or 'this env'} has none")
    return EmpowermentReward(
        ctx.layout, ctx.action_dim, state=s.state, context=s.context, hidden=s.hidden,
        lr=s.lr, source=s.source, action_bound=s.action_bound, power=s.power,
        reward_mode=s.reward_mode, n_samples=s.n_samples, batch_size=s.batch_size,
        min_std=s.min_std, scale=s.scale, seed=ctx.seed if s.seed is None else s.seed,
        device=ctx.device if s.device is None else s.device)


SPEC = register_spec(RewardSpec(
    name="empowerment", cls=EmpowermentReward, settings=EmpowermentSettings,
    build=build_empowerment, needs=frozenset({"actions"}),
    summary="empowerment (Mohamed & Rezende 2015): variational I(A; S^g | s) with a learned "
            "dynamics model"))
