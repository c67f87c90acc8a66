"""VIME: exploration by the information gain about a learned dynamics model
(Houthooft et al. 2016, "VIME: Variational information maximizing exploration").

The model is a Bayesian neural network ``p(s_t+1 | s_t, a_t; theta)`` with a fully
factorised Gaussian posterior ``q(theta; phi)``: every weight and bias has a mean ``mu``
and a ``rho`` with ``sigma = softplus(rho) = log(1 + exp(rho))``. The prior is
``N(0, prior_sd^2)`` on every parameter and the likelihood a Gaussian of fixed standard
deviation ``likelihood_sd`` around the network's output.

Training (:meth:`VIMEReward.update`): one Adam step on the negative ELBO of a minibatch of
transitions drawn from the trajectories it is given::

    loss = mean_n E_q[ -log p(y_n | x_n, theta) ]  +  KL[ q(theta; phi) || p(theta) ] / dataset_size

(``n_samples`` Monte-Carlo weight draws ``theta = mu + sigma * eps``, shared by the
minibatch; the KL in closed form). ``dataset_size`` is how many transitions the
likelihood term stands for: the original divides the KL by its 5 "batches" of 10
transitions, i.e. 50 (kept as the default).

Reward: the information gain of one update step on the transition, the KL between the
posterior after and before the step, ``KL[q(theta; phi') || q(theta; phi)]``. The original
takes the step ``phi' = phi - lambda H^-1 g`` on the transition's loss
``l(phi') = KL[q(phi') || q(phi)] - E_q(phi')[log p(y | x, theta)]`` with ``g`` its gradient
at ``phi`` (the KL term's gradient is 0 there) and ``H`` the diagonal Hessian of the KL term
at ``phi``::

    d2 KL / d mu^2  = 1 / sigma^2
    d2 KL / d rho^2 = 2 sigmoid(rho)^2 / sigma^2       (sigma = softplus(rho))

so that, to second order, the information gain is ``0.5 lambda^2 g^T H^-1 g`` -- a sum over
parameters, computed for a whole batch at once from per-transition gradients written out
by hand (backpropagation through the ReLU MLP with the batch and the weight draws as
batch dimensions; tested against autograd). ``lambda`` is ``step_size`` (0.01, the
original's). The original's code drops the 0.5 (it cancels in the normalisation below).
The gains are clipped to ``[0, max_gain]`` (the original's 1000) and divided by the mean of
the medians of the gains of the latest ``median_window`` update batches (10, the original's
``kl_q_len``; each :meth:`update` records the median over its minibatch before its step),
then scaled by ``eta``. Before the first update, the median of the labelled batch itself.

Model inputs and target (our choices): the input is ``(s_t, a_t)`` and the target the
change ``s_t+1 - s_t``, each standardised by running means and standard deviations of what
:meth:`update` has seen (floor ``STD_FLOOR``). The original predicts ``s_t+1`` standardised
by its replay pool's statistics; on Fetch states the change is the informative part (the
next state is the current one plus a few millimetres). ``state`` restricts ``s`` to named
slices (default: the whole flat state).

Defaults are the original's where it has one: one hidden layer of 32 ReLU units,
``prior_sd`` 0.5, ``likelihood_sd`` 5, 10 weight draws, Adam 1e-4, ``lambda`` 0.01, window
10, clip 1000; weights initialised ``N(0, 0.1^2)``, biases 0, every ``rho`` at the prior's
``sigma``. ``eta`` is 0.1, the top of the original's tuning range 1e-4 ... 1e-1 (a run with
the intrinsic reward only needs rewards large enough not to drown in DDPG's action
penalty); the minibatch of 256 transitions per update (the original: 500 steps of 10 per
iteration) matches the policy's batch, as ICM's does.

All inputs are flat, raw state vectors laid out as ``layout`` (numpy arrays or torch
tensors of any float dtype; NaN/inf raise ValueError). :meth:`reward` draws its weight
noise from a fixed seed, so the same inputs give the same rewards and nothing changes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from bullet_envs.layout import ObsLayout
from misc.rewards.base import IntrinsicReward
from misc.rewards.common import (SettingsMixin, check_saved, checked_episodes,
                                 checked_transitions, finite_float, positive_int,
                                 restore_generator, save_state, select_state, take, widths)
from misc.rewards.registry import BuildContext, RewardSpec, register_spec

FORMAT = "vime-reward-v1"
STD_FLOOR = 1e-3            # floor of the running standard deviations of inputs and targets
INIT_MU_STD = 0.1           # weight means start N(0, 0.1^2) (the original's)
LOG_2PI = math.log(2.0 * math.pi)


# ------------------------------------------------------------------- Gaussian pieces
def diag_gaussian_kl(mu_p, sd_p, mu_q, sd_q) -> torch.Tensor:
    """Elementwise ``KL[N(mu_p, sd_p^2) || N(mu_q, sd_q^2)]`` (sum it for a factorised
    Gaussian)::

        log(sd_q / sd_p) + (sd_p^2 + (mu_p - mu_q)^2) / (2 sd_q^2) - 1/2
    """
    return (torch.log(sd_q) - torch.log(sd_p)
            + (sd_p * sd_p + (mu_p - mu_q) ** 2) / (2.0 * sd_q * sd_q) - 0.5)


def kl_hessian_diag(rho: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """Diagonal of the Hessian of ``KL[q(mu', rho') || q(mu, rho)]`` with respect to
    ``(mu', rho')`` at ``(mu, rho)``: ``(1 / sigma^2, 2 sigmoid(rho)^2 / sigma^2)``."""
    sigma = F.softplus(rho)
    inv_var = 1.0 / (sigma * sigma)
    return inv_var, 2.0 * torch.sigmoid(rho) ** 2 * inv_var


def _median(x: torch.Tensor) -> float:
    """The median of ``x`` (the mean of the two middle values for an even count)."""
    return float(torch.quantile(x.detach().reshape(-1).to(torch.float64), 0.5))


def _softplus_inv(y: float) -> float:
    return float(y + math.log(-math.expm1(-y)))   # log(exp(y) - 1), stable


class RunningStats:
    """Count, mean and sum of squared deviations (float64) of the rows seen, merged batch
    by batch (Chan et al.); ``std`` is floored at :data:`STD_FLOOR`, and is 1 (mean 0)
    before any data."""

    def __init__(self, dim: int, device):
        self.dim = int(dim)
        self.count = 0.0
        self.mean = torch.zeros(self.dim, dtype=torch.float64, device=device)
        self.m2 = torch.zeros(self.dim, dtype=torch.float64, device=device)
        self._refresh()

    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.dim).to(torch.float64)
        n = float(x.shape[0])
        if n == 0:
            return
        mean_b = x.mean(0)
        m2_b = ((x - mean_b) ** 2).sum(0)
        total = self.count + n
        delta = mean_b - self.mean
        self.mean = self.mean + delta * (n / total)
        self.m2 = self.m2 + m2_b + delta * delta * (self.count * n / total)
        self.count = total
        self._refresh()

    def _refresh(self) -> None:
        if self.count > 0:
            std = torch.sqrt(self.m2 / self.count).clamp_min(STD_FLOOR)
            self.mean32 = self.mean.to(torch.float32)
        else:
            std = torch.ones_like(self.mean)
            self.mean32 = torch.zeros_like(self.mean, dtype=torch.float32)
        self.inv_std32 = (1.0 / std).to(torch.float32)

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean32) * self.inv_std32

    def state_dict(self) -> Dict[str, Any]:
        return {"count": self.count, "mean": self.mean.cpu().clone(), "m2": self.m2.cpu().clone()}

    def load_state_dict(self, state: Dict[str, Any]) -> None:
        dev = self.mean.device
        self.count = float(state["count"])
        self.mean = torch.as_tensor(state["mean"], dtype=torch.float64).to(dev).clone()
        self.m2 = torch.as_tensor(state["m2"], dtype=torch.float64).to(dev).clone()
        if self.mean.shape != (self.dim,) or self.m2.shape != (self.dim,):
            raise ValueError(f"running statistics of size {tuple(self.mean.shape)}, "
                             f"expected ({self.dim},)")
        self._refresh()


# ----------------------------------------------------------------------- the network
class BayesianMLP(nn.Module):
    """A ReLU MLP ``sizes[0] -> ... -> sizes[-1]`` (linear output) whose weights and
    biases are independent Gaussians ``N(mu, softplus(rho)^2)``. Parameters are listed
    layer by layer as ``(mu_w, rho_w, mu_b, rho_b)``."""

    def __init__(self, sizes: Sequence[int], prior_sd: float):
        super().__init__()
        self.sizes = tuple(int(s) for s in sizes)
        rho0 = _softplus_inv(prior_sd)
        self.mu_w = nn.ParameterList()
        self.rho_w = nn.ParameterList()
        self.mu_b = nn.ParameterList()
        self.rho_b = nn.ParameterList()
        for i, o in zip(self.sizes[:-1], self.sizes[1:]):
            self.mu_w.append(nn.Parameter(torch.randn(o, i) * INIT_MU_STD))
            self.rho_w.append(nn.Parameter(torch.full((o, i), rho0)))
            self.mu_b.append(nn.Parameter(torch.zeros(o)))
            self.rho_b.append(nn.Parameter(torch.full((o,), rho0)))

    @property
    def n_layers(self) -> int:
        return len(self.mu_w)

    def pairs(self) -> List[Tuple[str, nn.Parameter, nn.Parameter]]:
        """``(name, mu, rho)`` of every Gaussian parameter tensor, in a fixed order."""
        out = []
        for i in range(self.n_layers):
            out.append((f"w{i}", self.mu_w[i], self.rho_w[i]))
            out.append((f"b{i}", self.mu_b[i], self.rho_b[i]))
        return out

    def noise(self, k: int, gen: torch.Generator) -> List[Tuple[torch.Tensor, torch.Tensor]]:
        """``k`` standard-normal draws per layer: ``[(eps_w (k, out, in), eps_b (k, out))]``."""
        dev = self.mu_w[0].device
        return [(torch.randn((k, *w.shape), generator=gen, device=dev),
                 torch.randn((k, *b.shape), generator=gen, device=dev))
                for w, b in zip(self.mu_w, self.mu_b)]

    def weights(self, eps) -> List[Tuple[torch.Tensor, torch.Tensor]]:
        """Sampled ``(W (k, out, in), b (k, out))`` per layer (reparameterised)."""
        out = []
        for i, (ew, eb) in enumerate(eps):
            out.append((self.mu_w[i] + F.softplus(self.rho_w[i]) * ew,
                        self.mu_b[i] + F.softplus(self.rho_b[i]) * eb))
        return out

    def forward_sampled(self, x: torch.Tensor, weights) -> Tuple[torch.Tensor, list, list]:
        """Outputs ``(k, N, out)`` of ``x (N, in)`` under each of the ``k`` weight draws, with
        the layer inputs ``a_l (k, N, in_l)`` and pre-activations ``z_l``."""
        k = weights[0][0].shape[0]
        a = x.unsqueeze(0).expand(k, *x.shape)
        inputs, pre = [], []
        for i, (w, b) in enumerate(weights):
            inputs.append(a)
            z = torch.baddbmm(b.unsqueeze(1), a, w.transpose(1, 2))
            pre.append(z)
            a = torch.relu(z) if i < len(weights) - 1 else z
        return a, inputs, pre

    def kl_to_prior(self, prior_sd: float) -> torch.Tensor:
        """``KL[q || N(0, prior_sd^2)]`` over every parameter (closed form)."""
        total = torch.zeros((), device=self.mu_w[0].device)
        prior = torch.tensor(prior_sd, device=total.device)
        for _, mu, rho in self.pairs():
            total = total + diag_gaussian_kl(mu, F.softplus(rho), torch.zeros_like(mu), prior).sum()
        return total


# ----------------------------------------------------------------------------- VIME
class VIMEReward(SettingsMixin, IntrinsicReward):
    """VIME intrinsic reward (module docstring).

    Args:
        layout: the flat state's :class:`ObsLayout` (``env.unwrapped.obs_layout``).
        action_dim: size of the (continuous) action vector.
        state: ``'+'``-joined slice names the model sees and predicts (``None``: the
            whole flat state).
        hidden: hidden widths of the BNN (ReLU).
        prior_sd: standard deviation of the prior on every weight and bias.
        likelihood_sd: standard deviation of the Gaussian likelihood (standardised units).
        n_samples: Monte-Carlo weight draws per loss / gradient.
        lr: Adam learning rate of ``(mu, rho)``.
        batch_size: transitions per update (``None``: all of the given trajectories).
        dataset_size: the KL to the prior is divided by this (see the module docstring).
        step_size: ``lambda`` of the second-order step.
        eta: reward scale.
        median_window: update batches whose median gains normalise the reward.
        max_gain: gains are clipped to ``[0, max_gain]`` before normalising.
        seed: initialisation, minibatch and noise draws (the global RNG is untouched).
        device: torch device. chunk_size: transitions per pass in :meth:`reward`.
    """

    SETTINGS = ("state", "hidden", "prior_sd", "likelihood_sd", "n_samples", "lr",
                "batch_size", "dataset_size", "step_size", "eta", "median_window",
                "max_gain", "seed")

    def __init__(self, layout: ObsLayout, action_dim: int, state: Optional[str] = None,
                 hidden: Sequence[int] = (32,), prior_sd: float = 0.5,
                 likelihood_sd: float = 5.0, n_samples: int = 10, lr: float = 1e-4,
                 batch_size: Optional[int] = 256, dataset_size: float = 50.0,
                 step_size: float = 0.01, eta: float = 0.1, median_window: int = 10,
                 max_gain: float = 1000.0, seed: int = 0, device="cpu",
                 chunk_size: Optional[int] = None):
        self.state_names, self._index, self.state_dim = select_state(layout, state, "VIME state")
        self.layout = layout
        self.obs_dim = layout.size
        self.action_dim = positive_int(action_dim, "VIME action_dim")
        self.state = None if self.state_names is None else "+".join(self.state_names)
        self.hidden = widths(hidden, "VIME hidden")
        self.prior_sd = finite_float(prior_sd, "VIME prior_sd", 0.0, low_open=True)
        self.likelihood_sd = finite_float(likelihood_sd, "VIME likelihood_sd", 0.0, low_open=True)
        self.n_samples = positive_int(n_samples, "VIME n_samples")
        self.lr = finite_float(lr, "VIME lr", 0.0, low_open=True)
        self.batch_size = None if batch_size is None else positive_int(batch_size, "VIME batch_size")
        self.dataset_size = finite_float(dataset_size, "VIME dataset_size", 0.0, low_open=True)
        self.step_size = finite_float(step_size, "VIME step_size", 0.0, low_open=True)
        self.eta = finite_float(eta, "VIME eta", 0.0)
        self.median_window = positive_int(median_window, "VIME median_window")
        self.max_gain = finite_float(max_gain, "VIME max_gain", 0.0, low_open=True)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"VIME seed must be an int, got {seed!r}")
        self.seed = int(seed)
        self.device = torch.device(device)
        if chunk_size is None:
            chunk_size = 256 if self.device.type == "cpu" else 4096
        self.chunk_size = positive_int(chunk_size, "VIME chunk_size")
        if isinstance(self._index, torch.Tensor):
            self._index = self._index.to(self.device)
        self.frozen = False
        self.n_updates = 0

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.model = BayesianMLP((self.state_dim + self.action_dim, *self.hidden,
                                      self.state_dim), self.prior_sd).to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=self.lr)
        self._gen = torch.Generator(device=self.device)
        self._gen.manual_seed(self.seed)
        self.in_stats = RunningStats(self.state_dim + self.action_dim, self.device)
        self.out_stats = RunningStats(self.state_dim, self.device)
        self.recent_medians: List[float] = []

    # ----------------------------------------------------------------------- inputs
    def _transitions(self, obs, next_obs, actions):
        return checked_transitions(obs, next_obs, actions, self.obs_dim, self.action_dim,
                                   self.device, "VIME")

    def _trajectories(self, trajectories, traj_actions):
        tr, acts = checked_episodes(trajectories, traj_actions, self.obs_dim, self.action_dim,
                                    self.device, "VIME needs the actions of the trajectories "
                                                 "(traj_actions=None)")
        d = self.obs_dim
        return (tr[:, :-1].reshape(-1, d), tr[:, 1:].reshape(-1, d),
                acts.reshape(-1, self.action_dim))

    def _raw_io(self, o, o1, a) -> Tuple[torch.Tensor, torch.Tensor]:
        s = take(o, self._index)
        return torch.cat([s, a], dim=-1), take(o1, self._index) - s

    def _model_io(self, o, o1, a) -> Tuple[torch.Tensor, torch.Tensor]:
        """Standardised model input ``(s, a)`` and target ``s' - s``."""
        x, y = self._raw_io(o, o1, a)
        return self.in_stats.normalise(x), self.out_stats.normalise(y)

    def _eval_gen(self) -> torch.Generator:
        gen = torch.Generator(device=self.device)
        gen.manual_seed(self.seed + 7919)
        return gen

    # ------------------------------------------------------------ information gain
    def per_sample_gradients(self, x: torch.Tensor, y: torch.Tensor, eps
                             ) -> List[Tuple[str, torch.Tensor, torch.Tensor]]:
        """``[(name, d l_n / d mu (N, *shape), d l_n / d rho (N, *shape))]``: the gradient of
        each transition's loss ``l_n = mean_k -log p(y_n | x_n, mu + sigma eps_k)`` (the
        weight draws ``eps`` of :meth:`BayesianMLP.noise`) with respect to every ``mu`` and
        ``rho``, by hand (no autograd), for ``x (N, in)`` and ``y (N, out)`` standardised."""
        return list(self._grads(x, y, eps))

    @torch.no_grad()
    def _grads(self, x, y, eps):
        m = self.model
        k = eps[0][0].shape[0]
        weights = m.weights(eps)
        f, inputs, pre = m.forward_sampled(x, weights)
        delta = (f - y.unsqueeze(0)) / (self.likelihood_sd ** 2 * k)    # dl/dz_L (k, N, out)
        for i in reversed(range(m.n_layers)):
            a = inputs[i]                                              # (k, N, in)
            outer = delta.unsqueeze(-1) * a.unsqueeze(-2)              # (k, N, out, in)
            sig_w, sig_b = torch.sigmoid(m.rho_w[i]), torch.sigmoid(m.rho_b[i])
            g_mu_w = outer.sum(0)
            g_rho_w = (outer * eps[i][0].unsqueeze(1)).sum(0) * sig_w
            g_mu_b = delta.sum(0)
            g_rho_b = (delta * eps[i][1].unsqueeze(1)).sum(0) * sig_b
            yield f"b{i}", g_mu_b, g_rho_b
            yield f"w{i}", g_mu_w, g_rho_w
            if i > 0:
                delta = torch.bmm(delta, weights[i][0]) * (pre[i - 1] > 0)

    @torch.no_grad()
    def _info_gain_t(self, x, y, eps) -> torch.Tensor:
        """Second-order information gain ``(N,)`` of ``x``/``y`` (standardised), unclipped:
        ``0.5 lambda^2 sum(g_mu^2 sigma^2 + g_rho^2 / H_rho)``, the sums of
        :meth:`per_sample_gradients` without forming them all: with ``H_rho = 2 sigmoid(rho)^2
        / sigma^2`` and ``g_rho = sigmoid(rho) * r`` the ``rho`` term is ``0.5 sigma^2 r^2``; the
        first layer's input is the same under every draw, so its gradients factor into a
        product with ``x``; deeper layers accumulate ``r`` draw by draw (in cache)."""
        m = self.model
        k = eps[0][0].shape[0]
        weights = m.weights(eps)
        var_w = [F.softplus(r) ** 2 for r in m.rho_w]
        var_b = [F.softplus(r) ** 2 for r in m.rho_b]
        scale = 1.0 / (self.likelihood_sd ** 2 * k)
        out = torch.empty(x.shape[0], dtype=torch.float32, device=self.device)
        for start in range(0, x.shape[0], self.chunk_size):
            sl = slice(start, start + self.chunk_size)
            xc = x[sl]
            f, inputs, pre = m.forward_sampled(xc, weights)
            delta = (f - y[sl].unsqueeze(0)).mul_(scale)               # dl/dz_L (k, n, out)
            ig = torch.zeros(xc.shape[0], dtype=torch.float32, device=self.device)
            for i in reversed(range(m.n_layers)):
                ew, eb = eps[i]
                g_b = delta.sum(0)                                     # (n, out)
                r_b = (delta * eb.unsqueeze(1)).sum(0)
                ig += (g_b * g_b + 0.5 * r_b * r_b).mul_(var_b[i]).sum(1)
                if i == 0:                     # a_0 = x under every draw: g_mu_w = g_b x^T
                    x2 = xc * xc
                    ig += (g_b * g_b * (x2 @ var_w[0].t())).sum(1)
                    r_w = torch.bmm(delta.permute(2, 1, 0), ew.permute(1, 0, 2))  # (out, n, in)
                    ig += 0.5 * (r_w.mul_(r_w).mul_(var_w[0].unsqueeze(1)) * x2).sum((0, 2))
                else:
                    a = inputs[i]                                      # (k, n, in)
                    g_w = torch.bmm(delta.permute(1, 2, 0), a.permute(1, 0, 2))  # (n, out, in)
                    r_w = torch.mul(delta[0].unsqueeze(2), a[0].unsqueeze(1)).mul_(ew[0])
                    t = torch.empty_like(r_w)
                    for j in range(1, k):
                        torch.mul(delta[j].unsqueeze(2), a[j].unsqueeze(1), out=t)
                        r_w.add_(t.mul_(ew[j]))
                    ig += (g_w.mul_(g_w).add_(r_w.mul_(r_w), alpha=0.5)).mul_(var_w[i]).sum((1, 2))
                    delta = torch.bmm(delta, weights[i][0]).mul_(pre[i - 1] > 0)
            out[sl] = ig * (0.5 * self.step_size ** 2)
        return out

    def information_gain(self, obs, next_obs, actions) -> np.ndarray:
        """The unnormalised, unclipped information gain ``(N,)`` of each transition (nats;
        ``0.5 lambda^2 g^T H^-1 g``, fixed weight draws, no change of state)."""
        o, o1, a = self._transitions(obs, next_obs, actions)
        x, y = self._model_io(o, o1, a)
        eps = self.model.noise(self.n_samples, self._eval_gen())
        return self._info_gain_t(x, y, eps).cpu().numpy()

    def normaliser(self, gains: Optional[torch.Tensor] = None) -> float:
        """What the clipped gains are divided by: the mean of the recent update batches'
        medians; before any update, the median of ``gains``."""
        if self.recent_medians:
            den = float(np.mean(self.recent_medians))
        elif gains is not None and gains.numel():
            den = _median(gains)
        else:
            den = 1.0
        return den if den > 1e-30 and math.isfinite(den) else 1e-30

    def reward(self, obs, next_obs, actions=None) -> np.ndarray:
        """``eta * clip(info gain, 0, max_gain) / normaliser``, shape (N,), float32; no
        gradient, no change of state."""
        o, o1, a = self._transitions(obs, next_obs, actions)
        x, y = self._model_io(o, o1, a)
        eps = self.model.noise(self.n_samples, self._eval_gen())
        ig = self._info_gain_t(x, y, eps).clamp_(0.0, self.max_gain)
        return ig.mul_(self.eta / self.normaliser(ig)).cpu().numpy()

    # ----------------------------------------------------------------------- learning
    def _losses(self, x, y, eps) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        f, _, _ = self.model.forward_sampled(x, self.model.weights(eps))
        sq = ((f - y.unsqueeze(0)) ** 2).sum(-1)                        # (k, N)
        nll = (sq.mean() / (2.0 * self.likelihood_sd ** 2)
               + self.state_dim * (math.log(self.likelihood_sd) + 0.5 * LOG_2PI))
        kl = self.model.kl_to_prior(self.prior_sd)
        return nll + kl / self.dataset_size, nll, kl

    def update(self, trajectories, traj_actions=None) -> Dict[str, float]:
        """One Adam step on the negative ELBO (module docstring) of ``batch_size``
        transitions of ``trajectories (B, T+1, obs_dim)`` / ``traj_actions (B, T, act_dim)``
        (all of them with ``batch_size=None``), after adding every transition to the running
        input and target statistics. Before the step, the median information gain of the
        minibatch joins the normalisation window.

        Returns ``{"vime_loss", "vime_nll", "vime_kl", "vime_info_gain"}`` (the median gain,
        unnormalised). A frozen VIME makes no step, changes no statistics and draws nothing:
        the same figures on all the transitions, with the fixed draws of :meth:`reward`."""
        o, o1, a = self._trajectories(trajectories, traj_actions)
        if self.frozen:
            x, y = self._model_io(o, o1, a)
            eps = self.model.noise(self.n_samples, self._eval_gen())
            with torch.no_grad():
                loss, nll, kl = self._losses(x, y, eps)
            ig = self._info_gain_t(x, y, eps)
            return self._stats(loss, nll, kl, ig)
        raw_x, raw_y = self._raw_io(o, o1, a)
        self.in_stats.update(raw_x)
        self.out_stats.update(raw_y)
        n = raw_x.shape[0]
        if self.batch_size is not None and self.batch_size < n:
            pick = torch.randperm(n, generator=self._gen, device=self.device)[:self.batch_size]
            raw_x, raw_y = raw_x[pick], raw_y[pick]
        x, y = self.in_stats.normalise(raw_x), self.out_stats.normalise(raw_y)
        eps = self.model.noise(self.n_samples, self._gen)
        ig = self._info_gain_t(x, y, eps)
        self.recent_medians.append(_median(ig.clamp(0.0, self.max_gain)))
        del self.recent_medians[:-self.median_window]
        loss, nll, kl = self._losses(x, y, eps)
        if not bool(torch.isfinite(loss)):
            raise FloatingPointError(f"VIME loss is not finite ({float(loss)}); lower lr?")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.n_updates += 1
        return self._stats(loss, nll, kl, ig)

    @staticmethod
    def _stats(loss, nll, kl, ig) -> Dict[str, float]:
        return {"vime_loss": float(loss.detach()), "vime_nll": float(nll.detach()),
                "vime_kl": float(kl.detach()), "vime_info_gain": _median(ig)}

    # ------------------------------------------------------------------ persistence
    def _sizes(self) -> Dict[str, Any]:
        return {"obs_dim": self.obs_dim, "action_dim": self.action_dim, "state": self.state,
                "state_dim": self.state_dim, "hidden": list(self.hidden)}

    def state_dict(self) -> Dict[str, Any]:
        """Posterior, optimiser, generator, running statistics, normalisation window,
        update count, sizes and settings (tensors and plain values only)."""
        return {"format": FORMAT, **self._sizes(),
                **{k: getattr(self, k) for k in self.SETTINGS if k not in self._sizes()},
                "model": {n: t.detach().cpu().clone() for n, t in self.model.state_dict().items()},
                "optimizer": self.optimizer.state_dict(),
                "generator": self._gen.get_state(),
                "in_stats": self.in_stats.state_dict(),
                "out_stats": self.out_stats.state_dict(),
                "recent_medians": list(self.recent_medians),
                "n_updates": self.n_updates}

    def load_state_dict(self, state: Dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`; the sizes must match (ValueError naming what
        differs). This object's other settings and frozen flag are kept."""
        check_saved(state, FORMAT, self._sizes(), "VIME reward")
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr
        self.in_stats.load_state_dict(state["in_stats"])
        self.out_stats.load_state_dict(state["out_stats"])
        self.recent_medians = [float(v) for v in state["recent_medians"]][-self.median_window:]
        self.n_updates = int(state["n_updates"])
        restore_generator(self._gen, state["generator"], self.seed + self.n_updates)


    def save(self, path) -> Path:
        """Write :meth:`state_dict` to ``path`` atomically (temp file + ``os.replace``): a
        self-describing file, so a run that loaded this reward frozen (misc-r) can be
        loaded back by :meth:`load` without the source run's config."""
        return save_state(self.state_dict(), path)

    @classmethod
    def load(cls, path, layout: ObsLayout, action_dim: Optional[int] = None,
             **overrides) -> "VIMEReward":
        """A reward written by :meth:`save`, rebuilt on ``layout`` with its saved settings
        (``overrides`` replace some, e.g. ``device``). Not frozen. FileNotFoundError /
        ValueError (corrupt file, sizes that do not fit)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"VIME file not found: {path}")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # truncated, not a torch file, ...
            raise ValueError(f"cannot read VIME file {path}: corrupt or not a VIME reward "
                             f"({type(e).__name__}: {e})") from None
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise ValueError(f"{path} is not a VIME file (format {FORMAT!r})")
        kwargs = {k: state[k] for k in cls.SETTINGS}
        kwargs.update(overrides)
        try:
            est = cls(layout, state["action_dim"] if action_dim is None else action_dim, **kwargs)
            est.load_state_dict(state)
        except ValueError as e:
            raise ValueError(f"VIME file {path} does not fit this env: {e}") from None
        return est


@dataclass
class VIMESettings:
    """Settings of ``--reward vime`` (defaults: the original's where it has one, see
    :mod:`misc.rewards.vime`). ``seed``/``device`` ``None``: the run's."""

    state: Optional[str] = None
    hidden: Tuple[int, ...] = (32,)
    prior_sd: float = 0.5
    likelihood_sd: float = 5.0
    n_samples: int = 10
    lr: float = 1e-4
    batch_size: Optional[int] = 256
    dataset_size: float = 50.0
    step_size: float = 0.01
    eta: float = 0.1
    median_window: int = 10
    max_gain: float = 1000.0
    seed: Optional[int] = None
    device: Optional[str] = None


def build_vime(ctx: BuildContext, s: VIMESettings) -> VIMEReward:
    if ctx.layout is None:
        raise ValueError(f"intrinsic reward 'vime' needs an env with a flat state layout "
                         f"(obs_layout); {ctx.env_id or 'this env'} has none")
    return VIMEReward(ctx.layout, ctx.action_dim, state=s.state, hidden=s.hidden,
                      prior_sd=s.prior_sd, likelihood_sd=s.likelihood_sd,
                      n_samples=s.n_samples, lr=s.lr, batch_size=s.batch_size,
                      dataset_size=s.dataset_size, step_size=s.step_size, eta=s.eta,
                      median_window=s.median_window, max_gain=s.max_gain,
                      seed=ctx.seed if s.seed is None else s.seed,
                      device=ctx.device if s.device is None else s.device)


SPEC = register_spec(RewardSpec(
    name="vime", cls=VIMEReward, settings=VIMESettings, build=build_vime,
    needs=frozenset({"actions"}),
    summary="VIME (Houthooft et al. 2016): eta * information gain of a Bayesian dynamics "
            "model, over the median of recent gains"))
