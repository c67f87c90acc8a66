"""DDPG as the original trains it: the networks, one gradient step, one target update.

* actor ``pi(x) = tanh(MLP(x))`` and critic ``Q(x, a) = MLP([x, a])``, hidden layers of
  ReLU units (the paper: 3 x 256); ``x`` is the normalised policy input.
* one gradient step (:meth:`DDPG.update`) on a batch:
  ``y = clip(r + gamma * Q'(x', pi'(x')), lo, hi)`` (no terminal states: Fetch episodes
  only end by the time limit), critic loss ``mean (Q(x, a) - y)^2`` (prioritised replay:
  ``mean w (Q(x, a) - y)^2`` with importance weights ``w``), then actor loss
  ``-mean Q(x, pi(x)) + action_l2 * mean pi(x)^2`` on the updated critic (as SB3 does;
  the original computes both gradients from the pre-update critic, a difference of one
  Adam step).
* :meth:`DDPG.update_targets`: ``target <- polyak * target + (1 - polyak) * online``,
  called once per cycle of gradient steps by the trainer.

The actor's gradient does not flow into the critic's parameters (their ``requires_grad``
is switched off for the actor step), which saves the critic's weight gradients that SB3
computes and throws away. Adam is the fused CPU/GPU kernel when torch offers it.
"""
from __future__ import annotations

import copy
from typing import Dict, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn as nn


def mlp(inp: int, out: int, hidden: Sequence[int]) -> nn.Sequential:
    layers, last = [], int(inp)
    for h in hidden:
        layers += [nn.Linear(last, int(h)), nn.ReLU()]
        last = int(h)
    layers.append(nn.Linear(last, int(out)))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    def __init__(self, in_dim: int, act_dim: int, hidden: Sequence[int]):
        super().__init__()
        self.net = mlp(in_dim, act_dim, hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(x))


class Critic(nn.Module):
    def __init__(self, in_dim: int, act_dim: int, hidden: Sequence[int]):
        super().__init__()
        self.net = mlp(in_dim + act_dim, 1, hidden)

    def forward(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([x, a], dim=-1))


def _adam(params, lr: float, device: torch.device) -> torch.optim.Adam:
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):  # a device or build without the fused kernel
        return torch.optim.Adam(params, lr=lr)


class DDPG:
    """Actor, critic, their targets and optimisers (module docstring)."""

    def __init__(self, in_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256, 256),
                 lr_actor: float = 1e-3, lr_critic: float = 1e-3, gamma: float = 0.98,
                 polyak: float = 0.95, action_l2: float = 1.0,
                 target_clip: Optional[Tuple[float, float]] = None, device="cpu", seed: int = 0):
        if not 0.0 <= float(gamma) < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {gamma}")
        if not 0.0 <= float(polyak) <= 1.0:
            raise ValueError(f"polyak must be in [0, 1], got {polyak}")
        if float(action_l2) < 0:
            raise ValueError(f"action_l2 must be >= 0, got {action_l2}")
        for name, lr in (("lr_actor", lr_actor), ("lr_critic", lr_critic)):
            if not float(lr) > 0:
                raise ValueError(f"{name} must be positive, got {lr}")
        if target_clip is not None:
            lo, hi = (float(v) for v in target_clip)
            if not lo <= hi:
                raise ValueError(f"target_clip must be (lo, hi) with lo <= hi, got {target_clip}")
            target_clip = (lo, hi)
        self.in_dim, self.act_dim = int(in_dim), int(act_dim)
        self.hidden = tuple(int(h) for h in hidden)
        self.gamma, self.polyak, self.action_l2 = float(gamma), float(polyak), float(action_l2)
        self.target_clip = target_clip
        self.device = torch.device(device)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            self.actor = Actor(self.in_dim, self.act_dim, self.hidden).to(self.device)
            self.critic = Critic(self.in_dim, self.act_dim, self.hidden).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = _adam(self.actor.parameters(), float(lr_actor), self.device)
        self.critic_opt = _adam(self.critic.parameters(), float(lr_critic), self.device)
        self._critic_params = list(self.critic.parameters())
        self.n_updates = 0
        self.n_target_updates = 0
        self.last_td_error: Optional[torch.Tensor] = None  # y - Q(x, a) of the last update

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def act(self, x: torch.Tensor) -> torch.Tensor:
        """Deterministic actions (N, A) in [-1, 1] for normalised inputs (N, in_dim)."""
        return self.actor(x)

    # ------------------------------------------------------------------ learning
    def critic_target_value(self, r: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
        """Bellman target (N, 1), clipped to ``target_clip``."""
        with torch.no_grad():
            y = r + self.gamma * self.critic_target(x2, self.actor_target(x2))
            if self.target_clip is not None:
                y.clamp_(self.target_clip[0], self.target_clip[1])
        return y

    def update(self, x: torch.Tensor, a: torch.Tensor, r: torch.Tensor, x2: torch.Tensor,
               weights: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One critic step and one actor step. ``x, x2`` (N, in_dim), ``a`` (N, A),
        ``r`` (N, 1); ``weights`` (N, 1): importance weights of the critic's squared TD
        errors (prioritised replay). Returns detached ``(critic_loss, actor_loss, mean_q)``
        tensors (not synchronised to the host, so that a GPU keeps running); the TD errors
        ``y - Q(x, a)`` (N, 1) are kept in ``last_td_error``."""
        y = self.critic_target_value(r, x2)
        q = self.critic(x, a)
        td2 = (q - y).pow(2)
        critic_loss = (td2 * weights).mean() if weights is not None else td2.mean()
        self.last_td_error = (y - q).detach()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        for p in self._critic_params:
            p.requires_grad_(False)
        try:
            pi = self.actor(x)
            q_pi = self.critic(x, pi)
            actor_loss = -q_pi.mean()
            if self.action_l2:
                actor_loss = actor_loss + self.action_l2 * pi.pow(2).mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
        finally:
            for p in self._critic_params:
                p.requires_grad_(True)
        self.n_updates += 1
        return critic_loss.detach(), actor_loss.detach(), q.detach().mean()

    @torch.no_grad()
    def update_targets(self) -> None:
        """``target <- polyak * target + (1 - polyak) * online`` for actor and critic."""
        for net, tgt in ((self.actor, self.actor_target), (self.critic, self.critic_target)):
            src = list(net.parameters())
            dst = list(tgt.parameters())
            torch._foreach_mul_(dst, self.polyak)
            torch._foreach_add_(dst, src, alpha=1.0 - self.polyak)
        self.n_target_updates += 1

    # ------------------------------------------------------------------ saving
    def state_dict(self) -> Dict[str, object]:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "actor_target": self.actor_target.state_dict(),
                "critic_target": self.critic_target.state_dict(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "n_updates": self.n_updates, "n_target_updates": self.n_target_updates,
                "sizes": [self.in_dim, self.act_dim, *self.hidden]}

    def load_state_dict(self, state: Dict[str, object], optimizers: bool = True,
                        actor_only: bool = False) -> None:
        """Restore networks (and optimisers). A state with the actor alone (an export,
        ``misc export``) loads only with ``actor_only`` and without ``optimizers``: the
        critic and target networks then keep their fresh weights (acting needs none)."""
        sizes = [int(v) for v in state["sizes"]]
        mine = [self.in_dim, self.act_dim, *self.hidden]
        if sizes != mine:
            raise ValueError(f"saved networks have sizes (in, act, hidden...) {sizes}, this agent {mine}")
        if "critic" not in state:
            if optimizers or not actor_only:
                raise ValueError("the saved agent holds the actor only (an export, misc export): "
                                 "it can act, not be trained on; use the full run")
            self.actor.load_state_dict(state["actor"])
            return
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critic_target.load_state_dict(state["critic_target"])
        if optimizers:
            self.actor_opt.load_state_dict(state["actor_opt"])
            self.critic_opt.load_state_dict(state["critic_opt"])
            self.n_updates = int(state["n_updates"])
            self.n_target_updates = int(state["n_target_updates"])


def explore(actions: np.ndarray, noise: float, random_eps: float,
            rng: np.random.Generator) -> np.ndarray:
    """The original's exploration: Gaussian noise of std ``noise`` added and clipped to
    [-1, 1], then each row replaced with probability ``random_eps`` by a uniform action."""
    u = np.asarray(actions, dtype=np.float32)
    if noise:
        u = u + noise * rng.standard_normal(u.shape).astype(np.float32)
        np.clip(u, -1.0, 1.0, out=u)
    if random_eps:
        mask = rng.random(u.shape[0]) < random_eps
        if mask.any():
            u[mask] = rng.uniform(-1.0, 1.0, size=(int(mask.sum()), u.shape[1])).astype(np.float32)
    return u


__all__ = ["DDPG", "Actor", "Critic", "mlp", "explore"]
