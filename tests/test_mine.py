"""MINE pieces: the statistics network, permutations, the DV bound against naive
per-sample references, the pair surrogate, and the bound on data with known MI."""
import math

import numpy as np
import pytest
import torch

from bullet_envs.layout import ObsLayout
from misc.estimators.mine import StatisticsNetwork, dv_bound, dv_terms, pair_mi, within_permutations
from misc.estimators.objective import Objective
from misc.rewards import MISCReward


def _net(c_dim=3, g_dim=2, hidden=(16,), seed=0, activation="relu"):
    torch.manual_seed(seed)
    return StatisticsNetwork(c_dim, g_dim, hidden, activation)


def _naive_T(net, c, g):
    """T on one sample through the layers on the concatenated input."""
    with torch.no_grad():
        x = torch.cat([c, g])
        return torch.tanh(net.rest(net.first(x))).squeeze(-1)


# ------------------------------------------------------------------ network
@pytest.mark.parametrize("hidden, act", [((16,), "relu"), ((8, 8), "tanh"), ((4, 6, 5), "elu")])
def test_network_equals_mlp_on_concat_and_is_bounded(hidden, act):
    net = _net(3, 2, hidden, activation=act)
    c, g = torch.randn(7, 3) * 50, torch.randn(7, 2) * 50     # large inputs: tanh saturates
    out = net(c, g)
    assert out.shape == (7,) and out.dtype == torch.float32
    assert bool((out.abs() <= 1).all())     # tanh output (exactly +-1 only when saturated)
    ref = torch.stack([_naive_T(net, c[i], g[i]) for i in range(7)])
    torch.testing.assert_close(out, ref)
    assert net(c[None], g[None]).shape == (1, 7)             # arbitrary leading dims


def test_network_argument_errors():
    with pytest.raises(ValueError, match="activation"):
        StatisticsNetwork(2, 2, activation="nope")
    with pytest.raises(ValueError, match="hidden"):
        StatisticsNetwork(2, 2, hidden=())
    with pytest.raises(ValueError, match="positive"):
        StatisticsNetwork(0, 2)


# ------------------------------------------------------------- permutations
@pytest.mark.parametrize("length", [2, 3, 5, 51])
def test_permutations_are_permutations_never_identity(length):
    gen = torch.Generator().manual_seed(0)
    perm = within_permutations(2000, length, gen)
    assert perm.shape == (2000, length) and perm.dtype == torch.long
    assert bool((perm.sort(dim=1).values == torch.arange(length)).all())
    assert not bool((perm == torch.arange(length)).all(dim=1).any())
    if length == 2:
        assert bool((perm == torch.tensor([1, 0])).all())     # always the swap
    else:
        assert len({tuple(p) for p in perm.tolist()}) > 1    # independent per trajectory


def test_permutations_reproducible():
    a = within_permutations(64, 10, torch.Generator().manual_seed(3))
    b = within_permutations(64, 10, torch.Generator().manual_seed(3))
    c = within_permutations(64, 10, torch.Generator().manual_seed(4))
    assert torch.equal(a, b) and not torch.equal(a, c)
    with pytest.raises(ValueError, match="at least 2"):
        within_permutations(3, 1)


# --------------------------------------------------------------- DV bound
def test_dv_bound_equals_naive_reference():
    net = _net(3, 2)
    B, T = 5, 9
    c, g = torch.randn(B, T, 3), torch.randn(B, T, 2)
    perm = within_permutations(B, T, torch.Generator().manual_seed(1))
    out = dv_bound(net, c, g, perm)
    assert out.shape == (B,)
    ref = []
    for b in range(B):
        joint = sum(float(_naive_T(net, c[b, t], g[b, t])) for t in range(T)) / T
        den = sum(math.exp(float(_naive_T(net, c[b, t], g[b, int(perm[b, t])]))) for t in range(T)) / T
        ref.append(joint - math.log(den))
    np.testing.assert_allclose(out.detach().numpy(), ref, rtol=1e-5, atol=1e-6)


def test_dv_bound_shape_errors():
    net = _net(3, 2)
    with pytest.raises(ValueError, match="expected"):
        dv_terms(net, torch.randn(4, 3), torch.randn(4, 2), torch.zeros(4, dtype=torch.long))


def test_pair_mi_equals_naive_formula_and_two_state_dv_bound():
    net = _net(3, 2)
    N = 11
    c0, g0, c1, g1 = torch.randn(N, 3), torch.randn(N, 2), torch.randn(N, 3), torch.randn(N, 2)
    out = pair_mi(net, c0, g0, c1, g1).detach()
    assert out.shape == (N,)
    for i in range(N):
        a, b = float(_naive_T(net, c0[i], g0[i])), float(_naive_T(net, c1[i], g1[i]))
        c, d = float(_naive_T(net, c0[i], g1[i])), float(_naive_T(net, c1[i], g0[i]))
        ref = 0.5 * (a + b) - math.log(0.5 * (math.exp(c) + math.exp(d)))
        assert abs(float(out[i]) - ref) < 1e-5
    # the pair surrogate is the DV bound on the 2-state trajectory with the swap
    cs, gs = torch.stack([c0, c1], 1), torch.stack([g0, g1], 1)
    swap = torch.tensor([[1, 0]]).expand(N, 2)
    torch.testing.assert_close(out, dv_bound(net, cs, gs, swap), rtol=1e-5, atol=1e-6)


def test_static_goal_gives_nonpositive_values_exactly():
    net = _net(3, 2, hidden=(32,))
    N = 4096
    c0, c1 = torch.randn(N, 3), torch.randn(N, 3)
    g = torch.randn(N, 2)
    val = pair_mi(net, c0, g, c1, g.clone()).detach()
    assert float(val.max()) <= 0.0          # exact: no rounding-error positives
    # same for a static goal along a whole trajectory (up to float rounding)
    B, T = 16, 50
    gt = torch.randn(B, 1, 2).expand(B, T, 2)
    bound = dv_bound(net, torch.randn(B, T, 3), gt, within_permutations(B, T)).detach()
    assert float(bound.max()) <= 1e-6


# ------------------------------------------------------- known-MI estimates
XY = ObsLayout((("x", 1), ("y", 1)))


def _gaussian_pairs(rng, rho, B, T):
    """B trajectories of T i.i.d. (x, y) with corr rho: shuffling time gives the product of
    marginals exactly. True I = -0.5 log(1 - rho^2) nats."""
    x = rng.normal(size=(B, T))
    y = rho * x + math.sqrt(1 - rho ** 2) * rng.normal(size=(B, T))
    return np.stack([x, y], -1).astype(np.float32)


def _tanh_ceiling(rho, n=400_000, seed=0):
    """Largest DV value reachable with T bounded to [-1, 1]: the constrained optimum is
    clip(log p/(p_x p_y) + k, -1, 1) for some shift k (KKT), evaluated by Monte Carlo."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=n)
    y = rho * x + math.sqrt(1 - rho ** 2) * rng.normal(size=n)
    yq = rng.normal(size=n)
    s = 1 - rho ** 2

    def log_ratio(x, y):
        return -0.5 * math.log(s) - (rho ** 2 * (x ** 2 + y ** 2) - 2 * rho * x * y) / (2 * s)
    lp, lq = log_ratio(x, y), log_ratio(x, yq)
    return max(np.mean(np.clip(lp + k, -1, 1)) - np.log(np.mean(np.exp(np.clip(lq + k, -1, 1))))
               for k in np.linspace(-1.0, 1.0, 41))


def _train_and_estimate(true_mi, steps, hidden, lr, seed=0):
    rho = math.sqrt(1 - math.exp(-2 * true_mi))
    est = MISCReward(Objective.parse("x:y", XY), hidden=hidden, lr=lr, seed=seed)
    rng = np.random.default_rng(seed + 1)
    for _ in range(steps):                       # fresh data every step: no overfitting
        est.update(_gaussian_pairs(rng, rho, 64, 64))
    held_out = _gaussian_pairs(np.random.default_rng(seed + 1000), rho, 200, 256)
    return est.mi_estimate(held_out), rho


def test_bound_approaches_known_mi_fast():
    """True I = 0.2 nats (rho = 0.574). The tanh output caps what any T can reach at
    ~0.174 nats (Monte Carlo, _tanh_ceiling), so the trained bound is compared with that
    ceiling (within 0.02 nats; seeds 0-4 gave 0.169-0.174 against a ceiling of 0.172)
    and with the true value (never more than 0.01 above it: it is a lower bound,
    evaluated on held-out data)."""
    true_mi = 0.2
    value, rho = _train_and_estimate(true_mi, steps=300, hidden=(64,), lr=3e-3)
    ceiling = _tanh_ceiling(rho)
    assert 0.16 < ceiling < 0.19
    assert abs(value - ceiling) < 0.02, (value, ceiling)
    assert value < true_mi + 0.01
    assert true_mi - value < 0.05


def test_independent_variables_give_zero():
    value, _ = _train_and_estimate(0.0, steps=150, hidden=(64,), lr=3e-3)
    assert abs(value) < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("true_mi", [0.2, 0.5])
def test_bound_approaches_known_mi_slow(true_mi):
    """Original hyper-parameters (128 hidden, Adam 1e-3), longer training: within 0.01 nats
    of the tanh ceiling (0.174 for 0.2 nats, 0.389 for 0.5 nats)."""
    value, rho = _train_and_estimate(true_mi, steps=1500, hidden=(128,), lr=1e-3)
    ceiling = _tanh_ceiling(rho, n=2_000_000)
    assert abs(value - ceiling) < 0.01, (value, ceiling)
    assert value < true_mi
