"""ICM: curiosity as the prediction error of a forward model in a learned feature space
(Pathak et al. 2017, "Curiosity-driven exploration by self-supervised prediction").

Networks (all MLPs on the flat state, restricted to the named slices of ``state``):

* encoder ``phi(s)``: ``state_dim -> encoder_hidden -> feature_dim``, ELU after every
  layer including the last (the original's convolutional head has an ELU after each of
  its layers; its output, 3x3x32 = 288 features, gives ``feature_dim``'s default);
* inverse model ``g(phi(s_t), phi(s_t+1)) -> a_t``: ``2 feature_dim -> inverse_hidden ->
  action_dim``, ReLU hidden layers, linear output (a regression of the continuous action);
* forward model ``f(phi(s_t), a_t) -> phi(s_t+1)``: ``feature_dim + action_dim ->
  forward_hidden -> feature_dim``, ReLU hidden layers, linear output.

Loss of one update, averaged over the transitions used::

    (1 - beta) * L_inv + beta * L_fwd
    L_inv = 0.5 * ||g(phi(s_t), phi(s_t+1)) - a_t||^2
    L_fwd = 0.5 * ||f(sg[phi(s_t)], a_t) - sg[phi(s_t+1)]||^2        (sg: stop gradient)

so the encoder learns only through the inverse loss (the features keep what the agent's
action can explain and drop what it cannot), and the forward model learns to predict those
features. Both squared norms are sums over dimensions (the original multiplies its mean
over the 288 features by 288). The reward is the forward error itself::

    r_t = eta * 0.5 * ||f(phi(s_t), a_t) - phi(s_t+1)||^2

``eta`` defaults to the original's 0.01 (its ``PREDICTION_BETA``, set for pixel inputs;
rescale for other tasks). Other defaults follow the original too: 256 hidden units in the
inverse and forward models, Adam with learning rate 1e-3 (the original's 1e-4 times its
prediction-LR scale 10), beta = 0.2. The encoder's 256-unit hidden layer stands in for the
convolutional stack, which has no counterpart on state vectors (our choice).

All inputs are flat, raw state vectors laid out as ``layout`` (numpy arrays or torch
tensors of any float dtype; NaN/inf raise ValueError). The small helpers the state-based
methods share (:func:`~misc.rewards.common.select_state`, ``checked`` ...) live in
:mod:`misc.rewards.common` and are importable from here as before.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np
import torch
from torch import nn

from bullet_envs.layout import ObsLayout
from misc.rewards.base import IntrinsicReward
from misc.rewards.common import (Index, SettingsMixin, check_saved, checked,  # noqa: F401
                                 checked_episodes, checked_transitions, default_chunk,
                                 finite_float, mlp, positive_int, restore_generator,
                                 restore_nets, select_state, take, widths)
from misc.rewards.registry import BuildContext, RewardSpec, register_spec

FORMAT = "icm-reward-v1"

# -------------------------------------------------------------------------------- ICM
class ICMReward(SettingsMixin, IntrinsicReward):
    """ICM intrinsic reward (module docstring).

    Args:
        layout: the flat state's :class:`ObsLayout` (``env.unwrapped.obs_layout``).
        action_dim: size of the (continuous) action vector.
        state: ``'+'``-joined slice names the encoder sees (e.g. ``"grip_pos+object_pos"``);
            ``None``: the whole flat state.
        feature_dim, encoder_hidden, inverse_hidden, forward_hidden: network sizes.
        lr: Adam learning rate of all three networks.
        beta: weight of the forward loss (the inverse loss has ``1 - beta``).
        eta: reward scale.
        batch_size: transitions per update: ``None`` uses every transition of the given
            trajectories; an int draws that many without replacement (all when fewer).
        seed: network initialisation and minibatch draws (global RNG untouched).
        device: torch device. chunk_size: rows per network pass in :meth:`reward`.
    """

    SETTINGS = ("state", "feature_dim", "encoder_hidden", "inverse_hidden", "forward_hidden",
                "lr", "beta", "eta", "batch_size", "seed")

    def __init__(self, layout: ObsLayout, action_dim: int, state: Optional[str] = None,
                 feature_dim: int = 288, encoder_hidden: Sequence[int] = (256,),
                 inverse_hidden: Sequence[int] = (256,), forward_hidden: Sequence[int] = (256,),
                 lr: float = 1e-3, beta: float = 0.2, eta: float = 0.01,
                 batch_size: Optional[int] = None, seed: int = 0, device="cpu",
                 chunk_size: Optional[int] = None):
        self.state_names, self._index, self.state_dim = select_state(layout, state, "ICM state")
        self.layout = layout
        self.obs_dim = layout.size
        self.action_dim = positive_int(action_dim, "ICM action_dim")
        self.state = None if self.state_names is None else "+".join(self.state_names)
        self.feature_dim = positive_int(feature_dim, "ICM feature_dim")
        self.encoder_hidden = widths(encoder_hidden, "ICM encoder_hidden")
        self.inverse_hidden = widths(inverse_hidden, "ICM inverse_hidden")
        self.forward_hidden = widths(forward_hidden, "ICM forward_hidden")
        self.lr = finite_float(lr, "ICM lr", 0.0, low_open=True)
        self.beta = finite_float(beta, "ICM beta", 0.0, 1.0)
        self.eta = finite_float(eta, "ICM eta", 0.0)
        self.batch_size = None if batch_size is None else positive_int(batch_size, "ICM batch_size")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"ICM seed must be an int, got {seed!r}")
        self.seed = int(seed)
        self.device = torch.device(device)
        self.chunk_size = default_chunk(self.device, chunk_size)
        if isinstance(self._index, torch.Tensor):
            self._index = self._index.to(self.device)
        self.frozen = False
        self.n_updates = 0

        F, A = self.feature_dim, self.action_dim
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.encoder = mlp((self.state_dim, *self.encoder_hidden, F), nn.ELU,
                               last_activation=True)
            self.inverse = mlp((2 * F, *self.inverse_hidden, A))
            self.forward_model = mlp((F + A, *self.forward_hidden, F))
        self.nets = nn.ModuleDict({"encoder": self.encoder, "inverse": self.inverse,
                                   "forward_model": self.forward_model}).to(self.device)
        self.optimizer = torch.optim.Adam(self.nets.parameters(), lr=self.lr)
        self._gen = torch.Generator(device=self.device)
        self._gen.manual_seed(self.seed)

    # ----------------------------------------------------------------------- inputs
    def _transitions(self, obs, next_obs, actions):
        return checked_transitions(obs, next_obs, actions, self.obs_dim, self.action_dim,
                                   self.device, "ICM")

    def _trajectories(self, trajectories, traj_actions):
        return checked_episodes(trajectories, traj_actions, self.obs_dim, self.action_dim,
                                self.device, "ICM needs the actions of the trajectories "
                                             "(traj_actions=None)")

    # -------------------------------------------------------------------- the model
    def _features(self, tr, acts, pick=None):
        """``(phi(s_t), phi(s_t+1), a_t)`` of the transitions of ``tr``/``acts`` (all,
        or the flat transition indices ``pick``). All transitions: each state is encoded
        once (s_t+1 of one transition is s_t of the next)."""
        b, t1, d = tr.shape
        a = acts.reshape(-1, self.action_dim)
        if pick is None:
            phi_all = self.encoder(take(tr, self._index))
            phi, phi1 = phi_all[:, :-1], phi_all[:, 1:]
            return phi.reshape(-1, self.feature_dim), phi1.reshape(-1, self.feature_dim), a
        o = tr[:, :-1].reshape(-1, d)[pick]
        o1 = tr[:, 1:].reshape(-1, d)[pick]
        return self.encoder(take(o, self._index)), self.encoder(take(o1, self._index)), a[pick]

    def forward_error(self, obs, next_obs, actions) -> np.ndarray:
        """``0.5 ||f(phi(s), a) - phi(s')||^2`` per transition (the reward without eta)."""
        o, o1, a = self._transitions(obs, next_obs, actions)
        return self._forward_error_t(o, o1, a).cpu().numpy()

    def _forward_error_t(self, o, o1, a) -> torch.Tensor:
        out = torch.empty(o.shape[0], dtype=torch.float32, device=self.device)
        with torch.inference_mode():
            for start in range(0, o.shape[0], self.chunk_size):
                sl = slice(start, start + self.chunk_size)
                phi = self.encoder(take(o[sl], self._index))
                phi1 = self.encoder(take(o1[sl], self._index))
                f = self.forward_model(torch.cat([phi, a[sl]], dim=-1))
                out[sl] = 0.5 * (f - phi1).pow(2).sum(dim=-1)
        return out

    def reward(self, obs, next_obs, actions=None) -> np.ndarray:
        """``eta * 0.5 ||f(phi(s_t), a_t) - phi(s_t+1)||^2``, shape (N,), float32; no
        gradient, no change of state."""
        o, o1, a = self._transitions(obs, next_obs, actions)
        return self._forward_error_t(o, o1, a).mul_(self.eta).cpu().numpy()

    def _losses(self, phi, phi1, a):
        a_hat = self.inverse(torch.cat([phi, phi1], dim=-1))
        f = self.forward_model(torch.cat([phi.detach(), a], dim=-1))
        inv = 0.5 * (a_hat - a).pow(2).sum(dim=-1).mean()
        fwd = 0.5 * (f - phi1.detach()).pow(2).sum(dim=-1).mean()
        loss = (1.0 - self.beta) * inv + self.beta * fwd
        return loss, inv, fwd

    def update(self, trajectories, traj_actions=None) -> Dict[str, float]:
        """One Adam step on ``(1 - beta) L_inv + beta L_fwd`` over the transitions of
        ``trajectories (B, T+1, obs_dim)`` with ``traj_actions (B, T, act_dim)`` (all of
        them, or ``batch_size`` drawn without replacement).

        Returns ``{"icm_loss", "icm_inverse_loss", "icm_forward_loss", "icm_reward"}``
        on the transitions used, before the step (``icm_reward`` = ``eta * icm_forward_loss``,
        the mean reward). A frozen ICM makes no step and draws nothing: the same figures
        on all the transitions."""
        tr, acts = self._trajectories(trajectories, traj_actions)
        if self.frozen:
            with torch.no_grad():
                loss, inv, fwd = self._losses(*self._features(tr, acts))
            return self._stats(loss, inv, fwd)
        n = acts.shape[0] * acts.shape[1]
        pick = None
        if self.batch_size is not None and self.batch_size < n:
            pick = torch.randperm(n, generator=self._gen, device=self.device)[:self.batch_size]
        loss, inv, fwd = self._losses(*self._features(tr, acts, pick))
        if not bool(torch.isfinite(loss)):
            raise FloatingPointError(f"ICM loss is not finite ({float(loss)}); lower lr?")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.n_updates += 1
        return self._stats(loss, inv, fwd)

    def _stats(self, loss, inv, fwd) -> Dict[str, float]:
        fwd = float(fwd.detach())
        return {"icm_loss": float(loss.detach()), "icm_inverse_loss": float(inv.detach()),
                "icm_forward_loss": fwd, "icm_reward": self.eta * fwd}

    # ------------------------------------------------------------------ persistence
    def _sizes(self) -> Dict[str, Any]:
        return {"obs_dim": self.obs_dim, "action_dim": self.action_dim, "state": self.state,
                "state_dim": self.state_dim, "feature_dim": self.feature_dim,
                "encoder_hidden": list(self.encoder_hidden),
                "inverse_hidden": list(self.inverse_hidden),
                "forward_hidden": list(self.forward_hidden)}

    def state_dict(self) -> Dict[str, Any]:
        """Weights, optimiser, minibatch generator, update count, sizes and settings
        (tensors and plain values only)."""
        return {"format": FORMAT, **self._sizes(),
                "lr": self.lr, "beta": self.beta, "eta": self.eta,
                "batch_size": self.batch_size, "seed": self.seed,
                "nets": {k: {n: t.detach().cpu().clone() for n, t in m.state_dict().items()}
                         for k, m in self.nets.items()},
                "optimizer": self.optimizer.state_dict(),
                "generator": self._gen.get_state(),
                "n_updates": self.n_updates}

    def load_state_dict(self, state: Dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`; the sizes must match (ValueError naming what
        differs). This object's lr, beta, eta, batch size and frozen flag are kept."""
        restore_nets(self, state, FORMAT, "ICM reward")


@dataclass
class ICMSettings:
    """Settings of ``--reward icm`` (defaults: the original's, see :mod:`misc.rewards.icm`).
    ``seed``/``device`` ``None``: the run's."""

    state: Optional[str] = None
    feature_dim: int = 288
    encoder_hidden: Tuple[int, ...] = (256,)
    inverse_hidden: Tuple[int, ...] = (256,)
    forward_hidden: Tuple[int, ...] = (256,)
    lr: float = 1e-3
    beta: float = 0.2
    eta: float = 0.01
    # transitions per update step when trained by a run: a minibatch like the policy's
    # (256), drawn from the estimator batch of whole episodes; every transition of that
    # batch (12,800 at the paper's schedule) would make a cycle many times slower than MISC's
    batch_size: Optional[int] = 256
    seed: Optional[int] = None
    device: Optional[str] = None


def build_icm(ctx: BuildContext, s: ICMSettings) -> ICMReward:
    if ctx.layout is None:
        raise ValueError(f"intrinsic reward 'icm' needs an env with a flat state layout "
                         f"(obs_layout); {ctx.env_id or 'this env'} has none")
    return ICMReward(ctx.layout, ctx.action_dim, state=s.state, feature_dim=s.feature_dim,
                     encoder_hidden=s.encoder_hidden, inverse_hidden=s.inverse_hidden,
                     forward_hidden=s.forward_hidden, lr=s.lr, beta=s.beta, eta=s.eta,
                     batch_size=s.batch_size, seed=ctx.seed if s.seed is None else s.seed,
                     device=ctx.device if s.device is None else s.device)


SPEC = register_spec(RewardSpec(
    name="icm", cls=ICMReward, settings=ICMSettings, build=build_icm,
    needs=frozenset({"actions"}),
    summary="ICM (Pathak et al. 2017): eta/2 * forward-model error in inverse-model features"))
