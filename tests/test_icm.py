"""ICM (misc.rewards.icm): the known answer (repeated transitions' reward decays, novel
ones score higher), the stop-gradient of the forward loss, state slices, persistence,
freezing, purity of reward(), bad settings and inputs, and the registry spec."""
import math

import numpy as np
import pytest
import torch

from bullet_envs.layout import ObsLayout
from misc.rewards import BuildContext, spec
from misc.rewards.icm import SPEC, ICMReward, ICMSettings

LAYOUT = ObsLayout((("pos", 2), ("vel", 2), ("other", 3)))
SMALL = dict(feature_dim=16, encoder_hidden=(32,), inverse_hidden=(32,), forward_hidden=(32,))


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


def test_repeated_transitions_decay_and_novel_ones_score_higher():
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    o, o1, a = flat(tr, acts)
    icm = ICMReward(LAYOUT, 2, lr=3e-3, seed=0, **SMALL)
    first = icm.reward(o, o1, a).mean()
    for _ in range(200):
        icm.update(tr, acts)
    repeated = icm.reward(o, o1, a)
    # novel: states far from the training set, new actions
    ntr, nacts = toy_episodes(np.random.default_rng(1), scale=3.0)
    novel = icm.reward(*flat(ntr, nacts))
    assert repeated.mean() < 0.05 * first          # measured about 0.01x after 200 steps
    assert novel.mean() > 10 * repeated.mean()     # measured about 40x
    assert np.median(novel) > np.max(repeated)


def test_reward_is_eta_times_half_squared_forward_error():
    rng = np.random.default_rng(0)
    o, o1, a = flat(*toy_episodes(rng))
    icm = ICMReward(LAYOUT, 2, eta=0.5, **SMALL)
    with torch.no_grad():
        phi = icm.encoder(torch.as_tensor(o))
        phi1 = icm.encoder(torch.as_tensor(o1))
        f = icm.forward_model(torch.cat([phi, torch.as_tensor(a)], dim=1))
        want = 0.5 * 0.5 * ((f - phi1) ** 2).sum(dim=1)
    got = icm.reward(o, o1, a)
    assert got.dtype == np.float32 and got.shape == (len(o),)
    np.testing.assert_allclose(got, want.numpy(), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(icm.forward_error(o, o1, a) * 0.5, got, rtol=1e-6)


def test_update_figures_match_the_rewards():
    """The full-batch update encodes each state once; its forward loss is the mean of
    the per-transition forward errors that reward() computes pair by pair."""
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    icm = ICMReward(LAYOUT, 2, eta=0.3, **SMALL)
    icm.update(tr, acts)
    err = icm.forward_error(*flat(tr, acts))
    stats = icm.freeze().update(tr, acts)
    assert stats["icm_forward_loss"] == pytest.approx(float(err.mean()), rel=1e-5)
    assert stats["icm_reward"] == pytest.approx(0.3 * float(err.mean()), rel=1e-5)


def test_forward_loss_does_not_shape_the_encoder():
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    icm = ICMReward(LAYOUT, 2, beta=1.0, **SMALL)       # forward loss only
    enc = [p.detach().clone() for p in icm.encoder.parameters()]
    fwd = [p.detach().clone() for p in icm.forward_model.parameters()]
    icm.update(tr, acts)
    assert all(torch.equal(p, q) for p, q in zip(enc, icm.encoder.parameters()))
    assert not all(torch.equal(p, q) for p, q in zip(fwd, icm.forward_model.parameters()))
    icm = ICMReward(LAYOUT, 2, beta=0.0, **SMALL)       # inverse loss only: encoder moves
    enc = [p.detach().clone() for p in icm.encoder.parameters()]
    icm.update(tr, acts)
    assert not all(torch.equal(p, q) for p, q in zip(enc, icm.encoder.parameters()))


def test_state_slices_restrict_what_the_encoder_sees():
    rng = np.random.default_rng(0)
    o, o1, a = flat(*toy_episodes(rng))
    icm = ICMReward(LAYOUT, 2, state="pos+vel", **SMALL)
    assert icm.state_dim == 4
    o2, o12 = o.copy(), o1.copy()
    o2[:, 4:] += 5.0
    o12[:, 4:] -= 5.0
    np.testing.assert_array_equal(icm.reward(o, o1, a), icm.reward(o2, o12, a))
    assert ICMReward(LAYOUT, 2, state="other+pos", **SMALL).state_dim == 5   # non-contiguous


def test_minibatch_updates_are_seeded():
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    o, o1, a = flat(tr, acts)
    runs = []
    for _ in range(2):
        icm = ICMReward(LAYOUT, 2, batch_size=16, seed=3, **SMALL)
        stats = [icm.update(tr, acts) for _ in range(3)]
        runs.append((stats, icm.reward(o, o1, a)))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert set(runs[0][0][0]) == {"icm_loss", "icm_inverse_loss", "icm_forward_loss", "icm_reward"}
    assert all(math.isfinite(v) for v in runs[0][0][0].values())


def test_state_dict_round_trip_through_torch_save(tmp_path):
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    o, o1, a = flat(tr, acts)
    icm = ICMReward(LAYOUT, 2, state="pos+vel", batch_size=16, seed=1, **SMALL)
    for _ in range(3):
        icm.update(tr, acts)
    path = tmp_path / "icm.pt"
    torch.save(icm.state_dict(), path)
    state = torch.load(path, weights_only=True)
    other = ICMReward(LAYOUT, 2, state="pos+vel", batch_size=16, seed=1, **SMALL)
    other.load_state_dict(state)
    np.testing.assert_array_equal(icm.reward(o, o1, a), other.reward(o, o1, a))
    assert other.n_updates == 3
    assert icm.update(tr, acts) == other.update(tr, acts)      # optimiser and draws restored
    np.testing.assert_array_equal(icm.reward(o, o1, a), other.reward(o, o1, a))
    with pytest.raises(ValueError, match="feature_dim"):
        ICMReward(LAYOUT, 2, state="pos+vel", **{**SMALL, "feature_dim": 8}).load_state_dict(state)
    with pytest.raises(ValueError, match="format"):
        other.load_state_dict({"format": "misc-reward-v1"})


def test_frozen_reward_does_not_learn_and_reward_is_pure():
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    o, o1, a = flat(tr, acts)
    icm = ICMReward(LAYOUT, 2, batch_size=16, **SMALL)
    icm.update(tr, acts)
    before = icm.reward(o, o1, a)
    sd = {k: v.clone() for k, v in icm.nets.state_dict().items()}
    gen = icm._gen.get_state()
    assert np.array_equal(icm.reward(o, o1, a), before)        # reward() changes nothing
    assert all(torch.equal(v, icm.nets.state_dict()[k]) for k, v in sd.items())
    icm.freeze()
    stats = icm.update(tr, acts)
    assert math.isfinite(stats["icm_loss"]) and icm.n_updates == 1
    np.testing.assert_array_equal(icm.reward(o, o1, a), before)
    assert torch.equal(gen, icm._gen.get_state())


@pytest.mark.parametrize("kw, match", [
    ({"state": "pos+nope"}, "unknown state name.*'nope'.*valid names: pos, vel, other"),
    ({"state": "pos++vel"}, "empty state name"),
    ({"state": "pos+pos"}, "repeated"),
    ({"feature_dim": 0}, "feature_dim must be a positive int"),
    ({"encoder_hidden": (32, -1)}, "encoder_hidden entry must be a positive int"),
    ({"inverse_hidden": ()}, "inverse_hidden must be a non-empty list"),
    ({"lr": 0.0}, "lr must be finite"),
    ({"beta": 1.5}, "beta must be finite and in"),
    ({"eta": float("nan")}, "eta must be finite"),
    ({"batch_size": 0}, "batch_size must be a positive int"),
])
def test_bad_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        ICMReward(LAYOUT, 2, **{**SMALL, **kw})
    with pytest.raises(ValueError, match="action_dim"):
        ICMReward(LAYOUT, 0, **SMALL)


def test_bad_inputs():
    rng = np.random.default_rng(0)
    tr, acts = toy_episodes(rng)
    o, o1, a = flat(tr, acts)
    icm = ICMReward(LAYOUT, 2, **SMALL)
    bad = o.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="obs contains NaN"):
        icm.reward(bad, o1, a)
    with pytest.raises(ValueError, match="needs the actions"):
        icm.reward(o, o1)
    with pytest.raises(ValueError, match=r"actions: expected shape \(N, 2\)"):
        icm.reward(o, o1, a[:, :1])
    with pytest.raises(ValueError, match="different lengths"):
        icm.reward(o, o1[:-1], a)
    badtr = tr.copy()
    badtr[0, 0, 0] = np.inf
    with pytest.raises(ValueError, match="trajectories contains NaN or inf"):
        icm.update(badtr, acts)
    with pytest.raises(ValueError, match="traj_actions"):
        icm.update(tr, acts[:, :-1])
    with pytest.raises(ValueError, match="needs the actions"):
        icm.update(tr)


def test_spec_make_and_context():
    assert spec("icm") is SPEC and SPEC.needs == frozenset({"actions"})
    assert SPEC.settings is ICMSettings and ICMSettings().eta == 0.01 and ICMSettings().beta == 0.2
    ctx = BuildContext(layout=LAYOUT, action_dim=2, seed=5)
    icm = SPEC.make(ctx, {"state": "pos", "feature_dim": 8, "encoder_hidden": [16]})
    assert isinstance(icm, ICMReward) and icm.seed == 5 and icm.state_dim == 2
    assert icm.reward(np.zeros((3, 7)), np.ones((3, 7)), np.zeros((3, 2))).shape == (3,)
    with pytest.raises(ValueError, match="needs continuous actions"):
        SPEC.make(BuildContext(layout=LAYOUT, action_dim=None))
    with pytest.raises(ValueError, match="unknown settings"):
        SPEC.make(ctx, {"hidden": 3})
    with pytest.raises(ValueError, match="obs_layout"):
        SPEC.make(BuildContext(layout=None, action_dim=2))
