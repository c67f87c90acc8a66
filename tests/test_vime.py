"""VIME (misc.rewards.vime): the Gaussian KL and its Hessian, per-transition gradients by
hand against autograd, the second-order information gain against the exact KL of the
step it approximates, the known behaviour (repeated transitions' gain shrinks, novel ones
score higher), the median normalisation, persistence, freezing, purity of reward(), bad
settings and inputs, the registry spec, and a tiny run on both engines."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from bullet_envs.layout import ObsLayout
from misc.rewards import BuildContext, spec
from misc.rewards.vime import (SPEC, STD_FLOOR, RunningStats, VIMEReward, VIMESettings,
                               diag_gaussian_kl, kl_hessian_diag)

sys.path.insert(0, str(Path(__file__).parent))
from tiny_goal_env import tiny_config  # noqa: E402

LAYOUT = ObsLayout((("pos", 2), ("vel", 2), ("other", 3)))


def toy_episodes(rng, B=8, T=8, scale=1.0):
    """Deterministic point mass: pos' = pos + 0.3 a, vel' = 0.3 a, other constant."""
    tr = np.zeros((B, T + 1, 7), np.float32)
    acts = rng.uniform(-1, 1, (B, T, 2)).astype(np.float32)
    tr[:, 0, :2] = rng.normal(scale=scale, size=(B, 2))
    tr[:, :, 4:] = rng.normal(size=(B, 1, 3))
    for t in range(T):
        tr[:, t + 1, :2] = tr[:, t, :2] + 0.3 * acts[:, t]
        tr[:, t + 1, 2:4] = 0.3 * acts[:, t]
    return tr, acts


def flat(tr, acts):
    d = tr.shape[-1]
    return tr[:, :-1].reshape(-1, d), tr[:, 1:].reshape(-1, d), acts.reshape(-1, acts.shape[-1])


def _param(model, name, which):
    i = int(name[1:])
    table = {("w", "mu"): model.mu_w, ("w", "rho"): model.rho_w,
             ("b", "mu"): model.mu_b, ("b", "rho"): model.rho_b}
    return table[(name[0], which)][i]


# ------------------------------------------------------------------------ the pieces
def test_diagonal_gaussian_kl_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mu_p, mu_q = torch.randn(50, generator=g), torch.randn(50, generator=g)
    sd_p = torch.rand(50, generator=g) + 0.05
    sd_q = torch.rand(50, generator=g) + 0.05
    want = torch.distributions.kl_divergence(torch.distributions.Normal(mu_p, sd_p),
                                             torch.distributions.Normal(mu_q, sd_q))
    torch.testing.assert_close(diag_gaussian_kl(mu_p, sd_p, mu_q, sd_q), want, rtol=1e-5, atol=1e-6)
    assert float(diag_gaussian_kl(mu_p, sd_p, mu_p, sd_p).abs().max()) < 1e-6


def test_kl_hessian_is_the_papers_and_matches_autograd():
    rho = torch.tensor([-3.0, -0.5, 0.0, 1.2], dtype=torch.float64)
    mu = torch.tensor([0.3, -1.0, 2.0, 0.0], dtype=torch.float64)
    h_mu, h_rho = kl_hessian_diag(rho)
    sigma = torch.log1p(torch.exp(rho))
    # the paper's expressions
    torch.testing.assert_close(h_mu, 1.0 / torch.log1p(torch.exp(rho)) ** 2)
    torch.testing.assert_close(h_rho, 2 * torch.exp(2 * rho) / (1 + torch.exp(rho)) ** 2
                               / torch.log1p(torch.exp(rho)) ** 2)
    for j in range(4):
        def kl(v):
            return diag_gaussian_kl(v[0], F.softplus(v[1]), mu[j], sigma[j])
        hess = torch.autograd.functional.hessian(kl, torch.stack([mu[j], rho[j]]))
        torch.testing.assert_close(hess, torch.diag(torch.stack([h_mu[j], h_rho[j]])),
                                   rtol=1e-8, atol=1e-10)


def test_running_stats_merge_batches_exactly():
    rng = np.random.default_rng(0)
    data = rng.normal(loc=3.0, scale=2.0, size=(100, 4))
    data[:, 3] = 1.5                                       # constant: std floored
    st = RunningStats(4, "cpu")
    assert torch.equal(st.normalise(torch.ones(1, 4)), torch.ones(1, 4))  # no data: identity
    for chunk in np.array_split(data, [7, 8, 50]):
        st.update(torch.as_tensor(chunk))
    assert st.count == 100
    np.testing.assert_allclose(st.mean.numpy(), data.mean(0), rtol=1e-12)
    std = np.maximum(data.std(0), STD_FLOOR)
    got = st.normalise(torch.as_tensor(data[:3], dtype=torch.float32)).numpy()
    np.testing.assert_allclose(got, (data[:3] - data.mean(0)) / std, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("hidden", [(16,), (16, 8)])
def test_per_transition_gradients_match_autograd(hidden):
    v = VIMEReward(LAYOUT, 2, hidden=hidden, seed=1)
    g = torch.Generator().manual_seed(0)
    x, y = torch.randn(5, 9, generator=g), torch.randn(5, 7, generator=g)
    eps = v.model.noise(4, torch.Generator().manual_seed(1))
    grads = v.per_sample_gradients(x, y, eps)
    assert {n for n, _, _ in grads} == {f"{k}{i}" for k in "wb" for i in range(len(hidden) + 1)}
    m = v.model
    for n in range(5):
        m.zero_grad()
        f, _, _ = m.forward_sampled(x[n:n + 1], m.weights(eps))
        loss = (((f - y[n:n + 1]) ** 2).sum(-1) / (2 * v.likelihood_sd ** 2)).mean()
        loss.backward()
        for name, g_mu, g_rho in grads:
            torch.testing.assert_close(g_mu[n], _param(m, name, "mu").grad, rtol=1e-4, atol=1e-7)
            torch.testing.assert_close(g_rho[n], _param(m, name, "rho").grad, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("hidden", [(16,), (16, 8), (8, 8, 4)])
def test_batched_information_gain_is_half_lambda_squared_g_hinv_g(hidden):
    v = VIMEReward(LAYOUT, 2, hidden=hidden, step_size=0.05, seed=2, chunk_size=3)
    g = torch.Generator().manual_seed(3)
    x, y = torch.randn(7, 9, generator=g), torch.randn(7, 7, generator=g)
    eps = v.model.noise(5, torch.Generator().manual_seed(4))
    want = torch.zeros(7)
    for name, g_mu, g_rho in v.per_sample_gradients(x, y, eps):
        h_mu, h_rho = kl_hessian_diag(_param(v.model, name, "rho").detach())
        want += (g_mu ** 2 / h_mu).reshape(7, -1).sum(1) + (g_rho ** 2 / h_rho).reshape(7, -1).sum(1)
    want *= 0.5 * 0.05 ** 2
    torch.testing.assert_close(v._info_gain_t(x, y, eps), want, rtol=1e-5, atol=0)


@pytest.mark.parametrize("lam", [0.1, 0.01])
def test_second_order_gain_is_close_to_the_exact_kl_of_the_step(lam):
    """KL[q(phi') || q(phi)] of the step phi' = phi - lambda H^-1 g on one transition,
    computed exactly (float64, torch.distributions), against 0.5 lambda^2 g^T H^-1 g."""
    v = VIMEReward(LAYOUT, 2, step_size=lam, seed=0)
    g = torch.Generator().manual_seed(5)
    x, y = torch.randn(1, 9, generator=g), 3 * torch.randn(1, 7, generator=g)
    eps = v.model.noise(10, torch.Generator().manual_seed(6))
    approx = float(v._info_gain_t(x, y, eps)[0])
    exact = torch.zeros((), dtype=torch.float64)
    for name, g_mu, g_rho in v.per_sample_gradients(x, y, eps):
        mu = _param(v.model, name, "mu").detach().double()
        rho = _param(v.model, name, "rho").detach().double()
        h_mu, h_rho = kl_hessian_diag(rho)
        mu2, rho2 = mu - lam * g_mu[0].double() / h_mu, rho - lam * g_rho[0].double() / h_rho
        exact += torch.distributions.kl_divergence(
            torch.distributions.Normal(mu2, F.softplus(rho2)),
            torch.distributions.Normal(mu, F.softplus(rho))).sum()
    assert approx > 0
    # measured: 0.4% off at lambda 0.1, 0.04% at 0.01 (third-order terms scale with lambda)
    assert approx == pytest.approx(float(exact), rel=5e-2 * lam)


# ------------------------------------------------------------------- the known answer
def test_repeated_transitions_gain_shrinks_and_novel_ones_score_higher():
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    o, o1, a = flat(tr, acts)
    vime = VIMEReward(LAYOUT, 2, lr=1e-2, batch_size=None, seed=0)
    vime.update(tr, acts)
    first = vime.information_gain(o, o1, a).mean()
    gains = [first]
    for _ in range(3):
        for _ in range(100):
            vime.update(tr, acts)
        gains.append(vime.information_gain(o, o1, a).mean())
    assert all(b < a_ for a_, b in zip(gains, gains[1:]))        # shrinks as the model learns
    repeated = vime.information_gain(o, o1, a)
    assert repeated.mean() < 0.4 * first                           # measured about 0.2x
    ntr, nacts = toy_episodes(np.random.default_rng(1), scale=3.0)  # far from what it learnt
    novel = vime.information_gain(*flat(ntr, nacts))
    assert novel.mean() > 3 * repeated.mean()                      # measured about 8x
    assert np.median(novel) > np.max(repeated)
    r_rep, r_nov = vime.reward(o, o1, a), vime.reward(*flat(ntr, nacts))
    assert r_nov.mean() > 3 * r_rep.mean()


def test_reward_is_eta_times_clipped_gain_over_the_mean_of_recent_medians():
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    o, o1, a = flat(tr, acts)
    vime = VIMEReward(LAYOUT, 2, eta=0.3, median_window=3, batch_size=16, seed=0)
    ig = vime.information_gain(o, o1, a)
    # before any update: the median of the batch itself
    np.testing.assert_allclose(vime.reward(o, o1, a), 0.3 * ig / np.median(ig), rtol=1e-5)
    medians = [vime.update(tr, acts)["vime_info_gain"] for _ in range(5)]
    assert vime.recent_medians == pytest.approx(medians[-3:], rel=1e-6)   # window of 3
    ig = vime.information_gain(o, o1, a)
    np.testing.assert_allclose(vime.reward(o, o1, a), 0.3 * ig / np.mean(medians[-3:]), rtol=1e-5)
    vime.max_gain = float(np.median(ig))                                   # clipped first
    np.testing.assert_allclose(vime.reward(o, o1, a),
                               0.3 * np.minimum(ig, vime.max_gain) / np.mean(medians[-3:]),
                               rtol=1e-5)


def test_state_slices_restrict_what_the_model_sees():
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    o, o1, a = flat(tr, acts)
    vime = VIMEReward(LAYOUT, 2, state="pos+vel", seed=0)
    assert vime.state_dim == 4 and vime.model.sizes == (6, 32, 4)
    vime.update(tr, acts)
    o2, o12 = o.copy(), o1.copy()
    o2[:, 4:] += 5.0
    o12[:, 4:] -= 5.0
    np.testing.assert_array_equal(vime.reward(o, o1, a), vime.reward(o2, o12, a))
    assert VIMEReward(LAYOUT, 2, state="other+pos").state_dim == 5      # non-contiguous


def test_updates_are_seeded():
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    o, o1, a = flat(tr, acts)
    runs = []
    for _ in range(2):
        vime = VIMEReward(LAYOUT, 2, batch_size=16, seed=3)
        stats = [vime.update(tr, acts) for _ in range(3)]
        runs.append((stats, vime.reward(o, o1, a)))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert set(runs[0][0][0]) == {"vime_loss", "vime_nll", "vime_kl", "vime_info_gain"}
    assert all(math.isfinite(v) for v in runs[0][0][0].values())


def test_state_dict_round_trip_through_torch_save(tmp_path):
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    o, o1, a = flat(tr, acts)
    vime = VIMEReward(LAYOUT, 2, state="pos+vel", batch_size=16, seed=1)
    for _ in range(3):
        vime.update(tr, acts)
    path = tmp_path / "vime.pt"
    torch.save(vime.state_dict(), path)
    state = torch.load(path, weights_only=True)
    other = VIMEReward(LAYOUT, 2, state="pos+vel", batch_size=16, seed=1)
    other.load_state_dict(state)
    np.testing.assert_array_equal(vime.reward(o, o1, a), other.reward(o, o1, a))
    assert other.n_updates == 3 and other.recent_medians == vime.recent_medians
    assert vime.update(tr, acts) == other.update(tr, acts)      # optimiser, stats, draws restored
    np.testing.assert_array_equal(vime.reward(o, o1, a), other.reward(o, o1, a))
    with pytest.raises(ValueError, match="hidden"):
        VIMEReward(LAYOUT, 2, state="pos+vel", hidden=(8,)).load_state_dict(state)
    with pytest.raises(ValueError, match="format"):
        other.load_state_dict({"format": "icm-reward-v1"})
    # a self-describing file: rebuilt from its own settings (misc-r runs load it so)
    from misc.run.checkpoint import load_intrinsic

    back = load_intrinsic(vime.save(tmp_path / "est.pt"), "vime", LAYOUT, 2)
    assert isinstance(back, VIMEReward) and back.settings() == vime.settings()
    np.testing.assert_array_equal(back.reward(o, o1, a), vime.reward(o, o1, a))
    with pytest.raises(ValueError, match="does not fit"):
        VIMEReward.load(tmp_path / "est.pt", ObsLayout((("pos", 2), ("vel", 2))))
    (tmp_path / "bad.pt").write_bytes(b"no")
    with pytest.raises(ValueError, match="corrupt"):
        VIMEReward.load(tmp_path / "bad.pt", LAYOUT)


def test_frozen_reward_does_not_learn_and_reward_is_pure():
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    o, o1, a = flat(tr, acts)
    vime = VIMEReward(LAYOUT, 2, batch_size=16)
    vime.update(tr, acts)
    before = vime.reward(o, o1, a)
    sd = {k: v.clone() for k, v in vime.model.state_dict().items()}
    gen = vime._gen.get_state()
    stats = (vime.in_stats.count, vime.out_stats.mean.clone(), list(vime.recent_medians))
    assert np.array_equal(vime.reward(o, o1, a), before)        # reward() changes nothing
    assert all(torch.equal(v, vime.model.state_dict()[k]) for k, v in sd.items())
    vime.freeze()
    out = vime.update(tr, acts)
    assert math.isfinite(out["vime_loss"]) and vime.n_updates == 1
    np.testing.assert_array_equal(vime.reward(o, o1, a), before)
    assert torch.equal(gen, vime._gen.get_state())
    assert vime.in_stats.count == stats[0] and torch.equal(vime.out_stats.mean, stats[1])
    assert vime.recent_medians == stats[2]


@pytest.mark.parametrize("kw, match", [
    ({"state": "pos+nope"}, "unknown state name.*'nope'.*valid names: pos, vel, other"),
    ({"state": "pos+pos"}, "repeated"),
    ({"hidden": ()}, "hidden must be a non-empty list"),
    ({"prior_sd": 0.0}, "prior_sd must be finite"),
    ({"likelihood_sd": -1.0}, "likelihood_sd must be finite"),
    ({"n_samples": 0}, "n_samples must be a positive int"),
    ({"lr": float("nan")}, "lr must be finite"),
    ({"batch_size": 0}, "batch_size must be a positive int"),
    ({"dataset_size": 0}, "dataset_size must be finite"),
    ({"step_size": 0}, "step_size must be finite"),
    ({"eta": -0.1}, "eta must be finite"),
    ({"median_window": 0}, "median_window must be a positive int"),
    ({"max_gain": 0}, "max_gain must be finite"),
    ({"seed": 1.5}, "seed must be an int"),
])
def test_bad_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        VIMEReward(LAYOUT, 2, **kw)
    with pytest.raises(ValueError, match="action_dim"):
        VIMEReward(LAYOUT, 0)


def test_bad_inputs():
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    o, o1, a = flat(tr, acts)
    vime = VIMEReward(LAYOUT, 2)
    bad = o.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="obs contains NaN"):
        vime.reward(bad, o1, a)
    with pytest.raises(ValueError, match="needs the actions"):
        vime.reward(o, o1)
    with pytest.raises(ValueError, match=r"actions: expected shape \(N, 2\)"):
        vime.reward(o, o1, a[:, :1])
    with pytest.raises(ValueError, match="different lengths"):
        vime.reward(o, o1[:-1], a)
    badtr = tr.copy()
    badtr[0, 0, 0] = np.inf
    with pytest.raises(ValueError, match="trajectories contains NaN or inf"):
        vime.update(badtr, acts)
    with pytest.raises(ValueError, match="traj_actions"):
        vime.update(tr, acts[:, :-1])
    with pytest.raises(ValueError, match="needs the actions"):
        vime.update(tr)


def test_spec_make_and_context():
    assert spec("vime") is SPEC and SPEC.needs == frozenset({"actions"})
    s = VIMESettings()
    assert SPEC.settings is VIMESettings and (s.hidden, s.prior_sd, s.likelihood_sd) == ((32,), 0.5, 5.0)
    assert (s.n_samples, s.lr, s.step_size, s.median_window, s.max_gain) == (10, 1e-4, 0.01, 10, 1000.0)
    assert 1e-4 <= s.eta <= 1e-1
    ctx = BuildContext(layout=LAYOUT, action_dim=2, seed=5)
    vime = SPEC.make(ctx, {"state": "pos", "hidden": [16]})
    assert isinstance(vime, VIMEReward) and vime.seed == 5 and vime.state_dim == 2
    assert vime.reward(np.zeros((3, 7)), np.ones((3, 7)), np.zeros((3, 2))).shape == (3,)
    with pytest.raises(ValueError, match="needs continuous actions"):
        SPEC.make(BuildContext(layout=LAYOUT, action_dim=None))
    with pytest.raises(ValueError, match="unknown settings"):
        SPEC.make(ctx, {"hiden": 3})
    with pytest.raises(ValueError, match="obs_layout"):
        SPEC.make(BuildContext(layout=None, action_dim=2))


@pytest.mark.parametrize("engine", ["lean", "sb3"])
def test_trains_resumes_and_loads_on_both_engines(tmp_path, engine):
    from misc.run import checkpoint as ck
    from misc.run.runs import load_run
    from misc.run.train import train

    cfg = tiny_config(tmp_path / "run", engine=engine, reward="vime", objective=None,
                      intrinsic={"hidden": [8], "batch_size": 32}, total_steps=100, checkpoint_every=60)
    train(cfg, progress=False)
    loaded = load_run(tmp_path / "run")
    assert isinstance(loaded.intrinsic, VIMEReward) and loaded.intrinsic.frozen
    assert loaded.intrinsic.n_updates > 0 and loaded.intrinsic.hidden == (8,)
    train(cfg.replace(total_steps=160), progress=False)
    assert ck.read_state(ck.latest_checkpoint(tmp_path / "run"))["step"] >= 160
    # the trained model as a frozen bonus beside the task reward (misc-r), loaded back
    r = tiny_config(tmp_path / "r", engine=engine, reward="misc-r", intrinsic={},
                    estimator_from=str(tmp_path / "run"), total_steps=60, checkpoint_every=60)
    train(r, progress=False)
    back = load_run(tmp_path / "r").intrinsic
    assert isinstance(back, VIMEReward) and back.n_updates == load_run(tmp_path / "run").intrinsic.n_updates
