"""MINE (Belghazi et al. 2018) pieces used by MISC: the statistics network and the
Donsker-Varadhan (DV) lower bound on mutual information, batched in torch.

* :class:`StatisticsNetwork` -- T_phi(s^c, s^g): an MLP on ``concat(s^c, s^g)`` with a
  tanh output, so T is in (-1, 1) and ``exp(T)`` cannot overflow.
* :func:`dv_bound` -- the bound over whole trajectories, marginal samples made by
  permuting time *within* each trajectory:
  ``I(tau) = mean_t T(c_t, g_t) - log mean_t exp T(c_t, g_pi(t))`` (per trajectory, nats).
* :func:`pair_mi` -- the O(1) transition surrogate: the same bound on the two states
  ``{s_t, s_t+1}`` with pi the swap (always the swap; the original implementation drew a
  random shuffle of two elements, which is the identity half the time).
* :func:`within_permutations` -- reproducible per-trajectory permutations, never the
  identity.

Implementation note: the first layer of T acts on ``concat(c, g)``, i.e.
``W [c; g] + b = W_c c + W_g g + b``. The two half-projections are computed once and
added for every (c, g) pairing, so the joint and the shuffled terms share the first-layer
work and no concatenated (or permuted) input copies are made.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU,
                "silu": nn.SiLU}


class StatisticsNetwork(nn.Module):
    """T_phi(c, g) in (-1, 1).

    Args:
        c_dim: size of the controllable state s^c.
        g_dim: size of the goal state s^g.
        hidden: hidden layer widths (original: one layer of 128).
        activation: one of ``relu``, ``tanh``, ``elu``, ``leaky_relu``, ``silu``.

    ``forward(c (..., c_dim), g (..., g_dim)) -> (...)``.
    """

    def __init__(self, c_dim: int, g_dim: int, hidden: Sequence[int] = (128,),
                 activation: str = "relu"):
        super().__init__()
        if int(c_dim) <= 0 or int(g_dim) <= 0:
            raise ValueError(f"StatisticsNetwork: c_dim and g_dim must be positive, got "
                             f"{c_dim}, {g_dim}")
        hidden = tuple(int(h) for h in hidden)
        if not hidden or any(h <= 0 for h in hidden):
            raise ValueError(f"StatisticsNetwork: hidden must be a non-empty list of positive "
                             f"widths, got {hidden}")
        if activation not in ACTIVATIONS:
            raise ValueError(f"StatisticsNetwork: unknown activation {activation!r}; choose "
                             f"from {', '.join(ACTIVATIONS)}")
        self.c_dim, self.g_dim, self.hidden, self.activation = int(c_dim), int(g_dim), hidden, activation
        self.first = nn.Linear(self.c_dim + self.g_dim, hidden[0])
        layers = []
        for a, b in zip(hidden[:-1], hidden[1:]):
            layers += [ACTIVATIONS[activation](), nn.Linear(a, b)]
        layers += [ACTIVATIONS[activation](), nn.Linear(hidden[-1], 1)]
        self.rest = nn.Sequential(*layers)

    # The first layer split into its c and g halves (views of the weight, no copies).
    def project_c(self, c: torch.Tensor) -> torch.Tensor:
        """``W_c c + b``: (..., c_dim) -> (..., hidden[0])."""
        return F.linear(c, self.first.weight[:, :self.c_dim], self.first.bias)

    def project_g(self, g: torch.Tensor) -> torch.Tensor:
        """``W_g g``: (..., g_dim) -> (..., hidden[0])."""
        return F.linear(g, self.first.weight[:, self.c_dim:])

    def head(self, pre: torch.Tensor) -> torch.Tensor:
        """Rest of the network on first-layer pre-activations: (..., h0) -> (...)."""
        return torch.tanh(self.rest(pre)).squeeze(-1)

    def forward(self, c: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        return self.head(self.project_c(c) + self.project_g(g))


def within_permutations(batch: int, length: int, generator: Optional[torch.Generator] = None,
                        device=None) -> torch.Tensor:
    """``(batch, length)`` long tensor: an independent random permutation of
    ``range(length)`` per row, none of them the identity (for ``length >= 2``; with
    ``length == 2`` every row is the swap). Rows that come out as the identity are redrawn
    (vectorised; expected draws ``1 / (1 - 1/length!)``)."""
    if length < 2:
        raise ValueError(f"a permutation of time needs at least 2 steps, got length {length}")
    gen_device = generator.device if generator is not None else torch.device("cpu")
    if length == 2:  # the only non-identity permutation; redrawing would take ~log2(batch) rounds
        perm = torch.tensor([1, 0], device=gen_device).expand(batch, 2).clone()
        return perm.to(device) if device is not None else perm
    ident = torch.arange(length, device=gen_device)
    perm = torch.argsort(torch.rand(batch, length, generator=generator, device=gen_device), dim=1)
    bad = (perm == ident).all(dim=1)
    while bool(bad.any()):
        n = int(bad.sum())
        perm[bad] = torch.argsort(torch.rand(n, length, generator=generator, device=gen_device), dim=1)
        bad = (perm == ident).all(dim=1)
    return perm.to(device) if device is not None else perm


def dv_terms(net: StatisticsNetwork, c: torch.Tensor, g: torch.Tensor,
             perm: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """The two parts of the DV bound per trajectory.

    Args:
        c: ``(B, T, c_dim)``, g: ``(B, T, g_dim)``, perm: ``(B, T)`` long.

    Returns:
        ``(joint (B,), log_denominator (B,))`` with ``joint = mean_t T(c_t, g_t)`` and
        ``log_denominator = log mean_t exp T(c_t, g_perm(t))`` (via logsumexp). The bound
        is ``joint - log_denominator``.
    """
    if c.dim() != 3 or g.dim() != 3 or c.shape[:2] != g.shape[:2] or perm.shape != c.shape[:2]:
        raise ValueError(f"dv_terms: expected c (B,T,dc), g (B,T,dg), perm (B,T); got "
                         f"{tuple(c.shape)}, {tuple(g.shape)}, {tuple(perm.shape)}")
    length = c.shape[1]
    hc = net.project_c(c)
    hg = net.project_g(g)
    hg_perm = torch.gather(hg, 1, perm.unsqueeze(-1).expand_as(hg))
    joint = net.head(hc + hg).mean(dim=1)
    log_den = torch.logsumexp(net.head(hc + hg_perm), dim=1) - math.log(length)
    return joint, log_den


def dv_bound(net: StatisticsNetwork, c: torch.Tensor, g: torch.Tensor,
             perm: torch.Tensor) -> torch.Tensor:
    """Per-trajectory DV bound ``(B,)`` in nats (see :func:`dv_terms` for shapes)."""
    joint, log_den = dv_terms(net, c, g, perm)
    return joint - log_den


def pair_mi(net: StatisticsNetwork, c0: torch.Tensor, g0: torch.Tensor,
            c1: torch.Tensor, g1: torch.Tensor) -> torch.Tensor:
    """Transition surrogate ``(N,)`` in nats for states ``s_t`` (c0, g0) and ``s_t+1``
    (c1, g1), each ``(N, dim)``:

    ``0.5 (T(c0,g0) + T(c1,g1)) - log(0.5 (exp T(c0,g1) + exp T(c1,g0)))``

    (the DV bound on the two-state trajectory with the swap permutation). It is <= 0
    whenever the joint and swapped pairs score alike, e.g. when s^g does not change.
    """
    hc0, hc1 = net.project_c(c0), net.project_c(c1)
    hg0, hg1 = net.project_g(g0), net.project_g(g1)
    a, b = net.head(hc0 + hg0), net.head(hc1 + hg1)      # joint pairs
    c, d = net.head(hc0 + hg1), net.head(hc1 + hg0)      # swapped pairs
    # log(0.5 (e^c + e^d)) = (c + d) / 2 + log cosh((c - d) / 2), so
    # r = ((a - c) + (b - d)) / 2 - log cosh((c - d) / 2). This form is exact when s^g does
    # not change (a == c and b == d bit for bit => r = -log cosh(...) <= 0, never a
    # rounding-error positive that alpha = 5000 would blow up). |c - d| < 2, so cosh is safe.
    return 0.5 * ((a - c) + (b - d)) - torch.log(torch.cosh(0.5 * (c - d)))


def fused_supported(net: StatisticsNetwork) -> bool:
    """Whether :func:`dv_backward` handles ``net``: one hidden ReLU layer (the paper's)."""
    return len(net.hidden) == 1 and net.activation == "relu"


@torch.no_grad()
def dv_backward(net: StatisticsNetwork, c: torch.Tensor, g: torch.Tensor, perm: torch.Tensor,
                batch_scale: Optional[int] = None, chunk: int = 64) -> Tuple[float, float]:
    """Gradient of ``-mean_b DV_b`` (the estimator's loss) written into ``net``'s ``.grad``
    (accumulated), without autograd. For a one-hidden-layer ReLU network (see
    :func:`fused_supported`); the same value as autograd on :func:`dv_terms` up to float
    rounding (tested).

    Why: autograd over ``(B, T, 128)`` activations makes about a dozen passes over
    arrays far larger than the cache (gathers, concatenations, masks). Here the joint and
    shuffled inputs (``6`` numbers per state) are built once, trajectories are processed
    in chunks whose activations stay in cache, the loss's gradient with respect to the
    network outputs is written in closed form (``-1 / (B T)`` for joint terms, the softmax
    over time divided by ``B`` for shuffled terms), and the ReLU's backward pass is folded
    into one matrix product: with ``M = [H > 0]``,
    ``dW1 = w2 * (M^T (ds * X))`` and ``db1 = w2 * (M^T ds)``.

    Returns ``(estimate, den_mean)``: the batch-mean bound (nats, before the step) and
    the batch mean of the denominators ``mean_t exp T(c_t, g_perm(t))``. ``batch_scale``: divide the gradient by this many
    trajectories instead of ``B`` (for a batch split across calls).
    """
    if not fused_supported(net):
        raise ValueError("dv_backward needs a one-hidden-layer ReLU StatisticsNetwork")
    if c.dim() != 3 or g.dim() != 3 or c.shape[:2] != g.shape[:2] or perm.shape != c.shape[:2]:
        raise ValueError(f"dv_backward: expected c (B,T,dc), g (B,T,dg), perm (B,T); got "
                         f"{tuple(c.shape)}, {tuple(g.shape)}, {tuple(perm.shape)}")
    B, T = int(c.shape[0]), int(c.shape[1])
    scale = int(batch_scale or B)
    W1, b1 = net.first.weight, net.first.bias
    lin2 = net.rest[-1]
    w2, b2 = lin2.weight[0], lin2.bias
    d = W1.shape[1]
    g_perm = torch.gather(g, 1, perm.unsqueeze(-1).expand_as(g))
    X = torch.stack([torch.cat([c, g], -1), torch.cat([c, g_perm], -1)], 1)  # (B, 2, T, d)
    acc = torch.zeros(W1.shape[0], d + 1, dtype=W1.dtype, device=W1.device)
    gw2 = torch.zeros_like(w2)
    gb2 = torch.zeros((), dtype=W1.dtype, device=W1.device)
    bound = torch.zeros((), dtype=W1.dtype, device=W1.device)
    den_sum = torch.zeros((), dtype=W1.dtype, device=W1.device)
    W1t = W1.t()
    log_t = math.log(T)
    for b0 in range(0, B, int(chunk)):
        Xc = X[b0:b0 + chunk]
        m = Xc.shape[0]
        Xf = Xc.reshape(-1, d)
        H = torch.addmm(b1, Xf, W1t).relu_()
        t = torch.tanh(torch.addmv(b2, H, w2)).view(m, 2, T)
        log_den = torch.logsumexp(t[:, 1], 1) - log_t
        bound += (t[:, 0].mean(1) - log_den).sum()
        den_sum += log_den.exp().sum()
        dt = torch.empty_like(t)
        dt[:, 0] = -1.0 / (scale * T)
        dt[:, 1] = torch.softmax(t[:, 1], 1).div_(scale)
        ds = dt.mul_(1.0 - t * t).view(-1)            # dLoss / d(pre-tanh output)
        gw2.add_(H.t().mv(ds))
        gb2 += ds.sum()
        y = torch.cat([Xf * ds[:, None], ds[:, None]], 1)
        acc.add_(torch.sign(H).t().mm(y))             # H >= 0 after the ReLU: sign = mask
    grads = (acc[:, :d] * w2[:, None], acc[:, d] * w2, gw2.view(1, -1), gb2.view(1))
    for p, gr in zip((W1, b1, lin2.weight, lin2.bias), grads):
        if p.grad is None:
            p.grad = gr.clone()
        else:
            p.grad.add_(gr)
    return float(bound) / B, float(den_sum) / B
