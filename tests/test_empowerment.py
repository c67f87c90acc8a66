"""Empowerment (misc.rewards.empowerment): the known answer (the capacity of an
additive-Gaussian channel), the goal-state restriction, the tanh source inside its
amplitude bracket, persistence, freezing, purity of reward(), bad settings and inputs,
and the registry spec."""
import math

import numpy as np
import pytest
import torch

from bullet_envs.layout import ObsLayout
from misc.rewards import BuildContext, spec
from misc.rewards.empowerment import SPEC, EmpowermentReward, EmpowermentSettings

LAYOUT = ObsLayout((("pos", 2), ("other", 2)))
NOISE_VAR = np.array([1.0, 1.0 / 3.0])       # per dimension of pos
SMALL = dict(hidden=(32, 32), lr=5e-3)


def channel(rng, n, T, actions=None):
    """Episodes of ``pos' = pos + a + noise`` (noise variance NOISE_VAR per dimension),
    ``other`` fresh noise at every step. Behaviour actions: uniform in [-2, 2]^2 (power
    4/3 per dimension, not the source's)."""
    s = np.zeros((n, T + 1, 4), np.float32)
    s[:, 0] = rng.normal(size=(n, 4))
    a = rng.uniform(-2, 2, (n, T, 2)).astype(np.float32) if actions is None else actions
    for t in range(T):
        s[:, t + 1, :2] = s[:, t, :2] + a[:, t] + rng.normal(size=(n, 2)) * np.sqrt(NOISE_VAR)
        s[:, t + 1, 2:] = rng.normal(size=(n, 2))
    return s, a


def train(est, rng, steps):
    for _ in range(steps):
        tr, a = channel(rng, 256, 4)     # 1024 behaviour transitions per update
        stats = est.update(tr, a)
    return stats


def through_channel(est, rng, n):
    """Transitions whose actions follow the source ``w``, through the true channel."""
    obs = rng.normal(size=(n, 4)).astype(np.float32)
    a = est.sample_actions(obs, seed=1)
    nxt = obs.copy()
    nxt[:, :2] += a + rng.normal(size=(n, 2)) * np.sqrt(NOISE_VAR)
    nxt[:, 2:] = rng.normal(size=(n, 2))
    return obs, nxt.astype(np.float32), a


def test_gaussian_channel_capacity():
    """Power P = 1 per dimension, noise variances 1 and 1/3: capacity
    0.5 log 2 + 0.5 log 4 = 1.040 nats. The power-bounded Gaussian source and a Gaussian
    q contain the optimum, so the bound is tight at the optimum; what was left after 250
    Adam steps on 1024 transitions each was 1.6-1.8% (on the true channel) and 2-5%
    (through the learned model) for seeds 0-2. Tolerance: 10% below (12% through the model). Above: a lower bound on
    the true channel cannot exceed its capacity (the source respects the power bound), so
    only Monte-Carlo error (3 standard errors) is allowed there. The behaviour actions
    (uniform, power 4/3) are not the source's: the bound is the source's."""
    rng = np.random.default_rng(0)
    est = EmpowermentReward(LAYOUT, 2, state="pos", source="gaussian", power=1.0, seed=0,
                            reward_mode="transition", **SMALL)
    train(est, rng, 250)
    capacity = float(np.sum(0.5 * np.log(1.0 + 1.0 / NOISE_VAR)))
    obs, nxt, a = through_channel(est, rng, 20000)
    assert np.all(np.mean(a ** 2, axis=0) < 1.05)               # power bound (sampled)
    values = est.reward(obs, nxt, a)                             # transition integrand
    true_bound, se = values.mean(), values.std() / math.sqrt(len(values))
    model_bound = est.empowerment(obs[:4000], n_samples=16).mean()
    print(f"capacity {capacity:.4f}, bound on the true channel {true_bound:.4f} "
          f"(se {se:.4f}), through the model {model_bound:.4f}")
    assert 0.90 * capacity < true_bound < capacity + 3 * se
    assert abs(model_bound - capacity) < 0.12 * capacity


def test_goal_state_restriction():
    """I(A; pos') is large, I(A; other') is 0 (other is fresh noise): the same training,
    two goal states."""
    results = {}
    for state in ("pos", "other"):
        rng = np.random.default_rng(1)
        est = EmpowermentReward(LAYOUT, 2, state=state, source="gaussian", power=1.0,
                                seed=1, **SMALL)
        stats = train(est, rng, 60)
        obs = rng.normal(size=(2000, 4)).astype(np.float32)
        results[state] = est.empowerment(obs).mean()
        assert math.isfinite(stats["emp_bound"]) and math.isfinite(stats["emp_model_nll"])
    print(results)
    assert results["pos"] > 0.6
    assert results["other"] < 0.05


def _I_input(a_values, weights, var):
    """I(A; A + noise) of a discrete-or-gridded input (numerical, nats)."""
    s = math.sqrt(var)
    y = np.linspace(-1 - 10 * s, 1 + 10 * s, 8001)
    p = (weights[:, None] * np.exp(-0.5 * ((y[None] - a_values[:, None]) / s) ** 2)).sum(0)
    p /= s * math.sqrt(2 * math.pi)
    h = -np.sum(p * np.log(np.maximum(p, 1e-300))) * (y[1] - y[0])
    return h - 0.5 * math.log(2 * math.pi * math.e * var)


def test_tanh_source_within_the_amplitude_bracket():
    """The tanh source with action_bound 1 (amplitude constraint |a| <= 1): the bound on
    the true channel lies above the information a uniform input on [-1, 1] gives (0.49
    nats for these noise levels) and below what binary inputs +-1 give (0.92; optimal for
    the first dimension, within 1% of the optimum for the second) -- the Gaussian
    inverse over u cannot represent the near-binary optimum (module docstring). Measured
    0.63-0.66 for seeds 0-2 after 150 steps."""
    rng = np.random.default_rng(0)
    est = EmpowermentReward(LAYOUT, 2, state="pos", seed=0, reward_mode="transition", **SMALL)
    train(est, rng, 150)
    grid = np.linspace(-1, 1, 401)
    uniform = sum(_I_input(grid, np.full(401, 1 / 401), v) for v in NOISE_VAR)
    binary = sum(_I_input(np.array([-1.0, 1.0]), np.array([0.5, 0.5]), v) for v in NOISE_VAR)
    obs, nxt, a = through_channel(est, rng, 20000)
    assert np.all(np.abs(a) <= 1.0)
    bound = est.reward(obs, nxt, a).mean()
    print(f"uniform {uniform:.3f} < bound {bound:.3f} < binary {binary:.3f}")
    assert uniform < bound < binary


def small_run(**kw):
    rng = np.random.default_rng(0)
    est = EmpowermentReward(LAYOUT, 2, state="pos", hidden=(16,), seed=2, **kw)
    tr, a = channel(rng, 8, 4)
    o, o1 = tr[:, :-1].reshape(-1, 4), tr[:, 1:].reshape(-1, 4)
    return est, tr, a, o, o1, a.reshape(-1, 2)


@pytest.mark.parametrize("mode", ["state", "transition"])
def test_state_dict_round_trip_through_torch_save(tmp_path, mode):
    est, tr, a, o, o1, fa = small_run(reward_mode=mode, batch_size=16)
    for _ in range(3):
        est.update(tr, a)
    torch.save(est.state_dict(), tmp_path / "emp.pt")
    state = torch.load(tmp_path / "emp.pt", weights_only=True)
    other = EmpowermentReward(LAYOUT, 2, state="pos", hidden=(16,), seed=2, reward_mode=mode,
                              batch_size=16)
    other.load_state_dict(state)
    np.testing.assert_array_equal(est.reward(o, o1, fa), other.reward(o, o1, fa))
    assert est.update(tr, a) == other.update(tr, a)            # optimiser, generator restored
    np.testing.assert_array_equal(est.reward(o, o1, fa), other.reward(o, o1, fa))
    with pytest.raises(ValueError, match="state: saved 'pos', this one 'other'"):
        EmpowermentReward(LAYOUT, 2, state="other", hidden=(16,)).load_state_dict(state)
    with pytest.raises(ValueError, match="source"):
        EmpowermentReward(LAYOUT, 2, state="pos", hidden=(16,),
                          source="gaussian").load_state_dict(state)


def test_reward_is_pure_and_frozen_does_not_learn():
    est, tr, a, o, o1, fa = small_run(batch_size=16)
    est.update(tr, a)
    r = est.reward(o, o1, fa)
    assert r.dtype == np.float32 and r.shape == (len(o),) and np.all(np.isfinite(r))
    sd = {k: v.clone() for k, v in est.nets.state_dict().items()}
    gen = est._gen.get_state()
    np.testing.assert_array_equal(est.reward(o, o1), r)         # same again, no actions needed
    est.transition_value(o, o1, fa)
    est.sample_actions(o)
    assert all(torch.equal(v, est.nets.state_dict()[k]) for k, v in sd.items())
    assert torch.equal(gen, est._gen.get_state())
    est.freeze()
    s1, s2 = est.update(tr, a), est.update(tr, a)
    assert s1 == s2 and est.n_updates == 1                      # fixed seed, no step
    np.testing.assert_array_equal(est.reward(o, o1, fa), r)
    assert torch.equal(gen, est._gen.get_state())


def test_bound_trains_source_and_inverse_only_and_nll_the_model_only():
    est, tr, a, o, o1, fa = small_run(context="other+pos")         # non-contiguous, residual
    assert est._residual is not None and est._residual.tolist() == [2, 3]
    tr_t, a_t = torch.as_tensor(tr), torch.as_tensor(a)
    o_t, o1_t = tr_t[:, :-1].reshape(-1, 4), tr_t[:, 1:].reshape(-1, 4)
    _, nll, bound = est._losses(o_t, o1_t, a_t.reshape(-1, 2), est._eval_gen())
    (-bound).backward()
    assert all(p.grad is None for p in est.model.parameters())
    assert all(p.grad is not None for p in est.source_net.parameters())
    assert all(p.grad is not None for p in est.inverse.parameters())
    est.nets.zero_grad(set_to_none=True)
    nll.backward()
    assert all(p.grad is not None for p in est.model.parameters())
    assert all(p.grad is None for p in est.source_net.parameters())


def test_tanh_transition_value_is_finite_on_the_box_edge():
    est, tr, a, o, o1, fa = small_run(reward_mode="transition")
    edge = np.sign(fa).astype(np.float32)                       # saturated actions +-1
    assert np.all(np.isfinite(est.reward(o, o1, edge)))
    assert np.all(np.abs(est.sample_actions(o)) <= 1.0)
    est2 = EmpowermentReward(LAYOUT, 2, source="tanh", action_bound=0.5, hidden=(16,))
    assert np.all(np.abs(est2.sample_actions(o)) <= 0.5)


@pytest.mark.parametrize("kw, match", [
    ({"state": "ball_pos"}, "unknown state name.*'ball_pos'.*valid names: pos, other"),
    ({"context": "pos+"}, "empowerment context 'pos\\+': empty state name"),
    ({"hidden": (16, 0)}, "hidden entry must be a positive int"),
    ({"n_samples": 0}, "n_samples must be a positive int"),
    ({"batch_size": -3}, "batch_size must be a positive int"),
    ({"lr": -1e-3}, "lr must be finite"),
    ({"source": "beta"}, "source must be one of tanh, gaussian"),
    ({"power": 1.0}, "power applies to source='gaussian'"),
    ({"source": "gaussian", "power": 0.0}, "power must be finite"),
    ({"action_bound": float("inf")}, "action_bound must be finite"),
    ({"reward_mode": "pointwise"}, "reward_mode must be one of state, transition"),
    ({"min_std": 2.0}, "min_std must be below 1"),
    ({"scale": float("nan")}, "scale must be finite"),
])
def test_bad_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        EmpowermentReward(LAYOUT, 2, **kw)


def test_bad_inputs():
    est, tr, a, o, o1, fa = small_run(reward_mode="transition")
    bad = o1.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="next_obs contains NaN"):
        est.reward(o, bad, fa)
    with pytest.raises(ValueError, match="needs the actions"):
        est.reward(o, o1)
    with pytest.raises(ValueError, match=r"obs: expected shape \(N, 4\)"):
        est.reward(o[:, :3], o1, fa)
    with pytest.raises(ValueError, match="different lengths"):
        est.reward(o, o1[:-1], fa)
    bada = a.copy()
    bada[0, 0, 0] = np.inf
    with pytest.raises(ValueError, match="traj_actions contains NaN or inf"):
        est.update(tr, bada)
    with pytest.raises(ValueError, match="needs the actions"):
        est.update(tr)
    with pytest.raises(ValueError, match=r"traj_actions \(B, T, 2\)"):
        est.update(tr[:, :2], a)


def test_spec_make_and_context():
    assert spec("empowerment") is SPEC and SPEC.needs == frozenset({"actions"})
    assert SPEC.settings is EmpowermentSettings
    ctx = BuildContext(layout=LAYOUT, action_dim=2, seed=4)
    est = SPEC.make(ctx, {"state": "pos", "context": "pos", "hidden": [8]})
    assert isinstance(est, EmpowermentReward) and est.seed == 4 and est.context_dim == 2
    assert est.reward(np.zeros((3, 4)), np.ones((3, 4))).shape == (3,)
    with pytest.raises(ValueError, match="needs continuous actions"):
        SPEC.make(BuildContext(layout=LAYOUT, action_dim=0))
    with pytest.raises(ValueError, match="unknown settings.*valid: state, context"):
        SPEC.make(ctx, {"goal": "pos"})
    with pytest.raises(ValueError, match="obs_layout"):
        SPEC.make(BuildContext(layout=None, action_dim=2))
