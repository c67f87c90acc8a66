"""MISCReward: shapes, dtypes, the reward against a naive per-sample reference, static vs
moving objects, errors, determinism, freezing, MISC-p priorities and persistence."""
import math

import numpy as np
import pytest
import torch

from bullet_envs.layout import ObsLayout
from misc.estimators.objective import Objective
from misc.rewards import IntrinsicReward, MISCReward
from misc.rewards.misc_reward import PRIORITY_CLIP

FETCH = ObsLayout((("grip_pos", 3), ("object_pos", 3), ("object_rel_pos", 3),
                   ("gripper_state", 2), ("object_rot", 3), ("object_velp", 3),
                   ("object_velr", 3), ("grip_velp", 3), ("gripper_vel", 2)))
TWO_BALLS = ObsLayout((("ball_pos", 3), ("blue_ball_pos", 3), ("robot_pos", 3),
                       ("robot_rpy", 3), ("robot_vel", 3), ("robot_angvel", 3),
                       ("left_wheel", 3), ("right_wheel", 3)))
GRIP, OBJ, ROT = slice(0, 3), slice(3, 6), slice(11, 14)


def fetch_episodes(rng, B=32, T=50, attached=True, static_object=False):
    """B synthetic Fetch episodes (B, T+1, 25): the gripper does a random walk; the object
    follows it (attached), sits still (static_object) or does its own walk."""
    x = rng.normal(scale=0.02, size=(B, T + 1, 25)).astype(np.float32)
    grip = np.cumsum(rng.normal(scale=0.02, size=(B, T + 1, 3)), axis=1) + [1.3, 0.75, 0.45]
    x[..., GRIP] = grip
    if static_object:
        x[..., OBJ] = rng.uniform(-0.1, 0.1, size=(B, 1, 3)) + [1.3, 0.75, 0.42]
    elif attached:
        x[..., OBJ] = grip + [0.0, 0.0, -0.03]
    else:
        x[..., OBJ] = np.cumsum(rng.normal(scale=0.02, size=(B, T + 1, 3)), axis=1) + [1.3, 0.75, 0.42]
    x[..., ROT] = 0.0
    return x.astype(np.float32)


def transitions(traj):
    d = traj.shape[-1]
    return traj[:, :-1].reshape(-1, d), traj[:, 1:].reshape(-1, d)


def make(spec="grip_pos:object_pos", layout=FETCH, action_dim=None, **kw):
    return MISCReward(Objective.parse(spec, layout, action_dim), **kw)


def naive_reward(est, obs, nxt):
    """Per-sample reference: the original formula, one transition at a time, with
    logsumexp of the two swapped pairs (no batching, no log-cosh rewrite)."""
    obj = est.objective
    out = np.zeros(len(obs), np.float32)
    with torch.no_grad():
        for n in range(len(obs)):
            o, o1 = torch.as_tensor(obs[n]), torch.as_tensor(nxt[n])
            c0, g0s = obj.split(o)
            c1, g1s = obj.split(o1)
            total = 0.0
            for net, g0, g1 in zip(est.nets, g0s, g1s):
                T = lambda c, g: float(torch.tanh(net.rest(net.first(torch.cat([c, g])))))  # noqa: E731
                joint = 0.5 * (T(c0, g0) + T(c1, g1))
                den = math.log(0.5 * (math.exp(T(c0, g1)) + math.exp(T(c1, g0))))
                total += min(max(est.alpha * (joint - den), est.clip[0]), est.clip[1])
            out[n] = total
    return out


def test_is_an_intrinsic_reward_with_shapes_and_dtypes():
    est = make(alpha=50.0)
    assert isinstance(est, IntrinsicReward)
    traj = fetch_episodes(np.random.default_rng(0), B=4, T=10)
    obs, nxt = transitions(traj)
    r = est.reward(obs, nxt)
    assert r.shape == (40,) and r.dtype == np.float32
    assert r.min() >= 0.0 and r.max() <= 1.0
    mi = est.transition_mi(obs, nxt)
    assert mi.shape == (40, 1) and mi.dtype == np.float32
    stats = est.update(traj)
    assert set(stats) == {"mi_loss", "mi_estimate"}
    assert all(isinstance(v, float) and math.isfinite(v) for v in stats.values())
    assert isinstance(est.mi_estimate(traj), float)
    # float64 and torch inputs are accepted
    np.testing.assert_array_equal(est.reward(obs.astype(np.float64), nxt),
                                  est.reward(torch.as_tensor(obs), torch.as_tensor(nxt)))


def test_batched_reward_equals_naive_reference():
    est = make("grip_pos:object_pos+object_rot", alpha=20.0)
    rng = np.random.default_rng(1)
    traj = fetch_episodes(rng, B=8, T=20, attached=False)
    traj[..., ROT] = rng.normal(size=traj[..., ROT].shape)
    for _ in range(5):
        est.update(traj)
    obs, nxt = transitions(traj[:3])
    np.testing.assert_allclose(est.reward(obs, nxt), naive_reward(est, obs, nxt), atol=2e-5)
    # the sum over goal states of the clipped per-goal terms
    mi = est.transition_mi(obs, nxt)
    np.testing.assert_allclose(est.reward(obs, nxt), np.clip(20.0 * mi, 0, 1).sum(1), atol=1e-6)


def test_chunked_reward_equals_unchunked():
    rng = np.random.default_rng(2)
    obs, nxt = transitions(fetch_episodes(rng, B=10, T=50, attached=False))
    a, b = make(alpha=30.0), make(alpha=30.0, chunk_size=7)
    # equal up to float32 rounding of differently shaped matrix products
    np.testing.assert_allclose(a.reward(obs, nxt), b.reward(obs, nxt), rtol=1e-4, atol=1e-5)


def test_static_object_reward_exactly_zero():
    rng = np.random.default_rng(3)
    est = make()
    moving = fetch_episodes(rng, attached=True)
    for _ in range(30):                    # a trained estimator, not only a random one
        est.update(moving)
    static = fetch_episodes(rng, static_object=True)
    obs, nxt = transitions(static)
    assert np.all(est.reward(obs, nxt) == 0.0)
    assert float(est.transition_mi(obs, nxt).max()) <= 0.0
    assert est.mi_estimate(static) <= 1e-6
    assert est.episode_priority(static[0]) == 0.0


def test_object_moving_with_gripper_gets_positive_reward():
    rng = np.random.default_rng(4)
    est = make(seed=0)
    before = est.mi_estimate(fetch_episodes(np.random.default_rng(40)))
    for _ in range(150):
        est.update(fetch_episodes(rng, attached=True))
    held_out = fetch_episodes(np.random.default_rng(41), attached=True)
    after = est.mi_estimate(held_out)
    obs, nxt = transitions(held_out)
    r = est.reward(obs, nxt)
    # Raw positions vary by ~0.1 within an episode, so the bound grows slowly at the
    # original lr (0.017 nats after 150 steps here, 0.06 after 300); the reward (alpha =
    # 5000) saturates much earlier.
    assert after > before + 0.01 and after > 0.01
    assert r.mean() > 0.5, r.mean()
    # an object that moves on its own (independent walk) earns much less
    own = fetch_episodes(np.random.default_rng(42), attached=False)
    assert est.reward(*transitions(own)).mean() < 0.5 * r.mean()
    assert est.episode_priority(held_out[0]) > 0.0


def test_reward_and_estimate_change_no_state():
    rng = np.random.default_rng(5)
    traj = fetch_episodes(rng, B=8, T=20)
    a, b = make(seed=1), make(seed=1)
    a.reward(*transitions(traj))
    a.transition_mi(*transitions(traj))
    a.mi_estimate(traj)
    a.episode_priority(traj[0])
    assert a.update(traj) == b.update(traj)            # same weights, same generator
    assert a.mi_estimate(traj) == a.mi_estimate(traj)  # fixed evaluation permutations


def test_determinism_with_seed():
    rng = np.random.default_rng(6)
    batches = [fetch_episodes(rng, B=8, T=20) for _ in range(4)]
    runs = []
    for seed in (0, 0, 1):
        est = make(seed=seed)
        stats = [est.update(b) for b in batches]
        runs.append((stats, est.reward(*transitions(batches[0]))))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert runs[0][0] != runs[2][0]


def test_global_rng_untouched():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    make(seed=5).update(fetch_episodes(np.random.default_rng(0), B=4, T=10))
    assert torch.equal(torch.rand(3), expected)


@pytest.mark.parametrize("where", ["obs", "next_obs"])
def test_nan_inputs_raise(where):
    est = make()
    obs, nxt = transitions(fetch_episodes(np.random.default_rng(7), B=2, T=5))
    (obs if where == "obs" else nxt)[3, 4] = np.nan
    with pytest.raises(ValueError, match=f"{where} contains NaN"):
        est.reward(obs, nxt)


def test_nan_and_shape_errors_in_update():
    est = make()
    traj = fetch_episodes(np.random.default_rng(8), B=2, T=5)
    bad = traj.copy()
    bad[1, 2, 0] = np.inf
    with pytest.raises(ValueError, match="trajectories contains NaN or inf"):
        est.update(bad)
    with pytest.raises(ValueError, match=r"expected shape \(B, T, 25\)"):
        est.update(traj[..., :20])
    with pytest.raises(ValueError, match="at least one trajectory with 2"):
        est.update(traj[:, :1])
    with pytest.raises(ValueError, match=r"expected shape \(N, 25\)"):
        est.reward(traj[0], traj[0, :, :10])
    with pytest.raises(ValueError, match="different lengths"):
        est.reward(traj[0], traj[0, :-1])


def test_constructor_errors():
    obj = Objective.parse("grip_pos:object_pos", FETCH)
    with pytest.raises(TypeError, match="Objective"):
        MISCReward("grip_pos:object_pos")
    with pytest.raises(ValueError, match="clip"):
        MISCReward(obj, clip=(1.0, 0.0))
    with pytest.raises(ValueError, match="ema_rate"):
        MISCReward(obj, ema_rate=0.0)


def test_frozen_does_not_learn():
    traj = fetch_episodes(np.random.default_rng(9), B=8, T=20)
    est = make().freeze()
    before = [p.detach().clone() for p in est.nets.parameters()]
    stats = est.update(traj)
    assert set(stats) == {"mi_estimate"} and stats["mi_estimate"] == est.mi_estimate(traj)
    assert all(torch.equal(p, q) for p, q in zip(before, est.nets.parameters()))
    assert est.n_updates == 0


def test_multiple_goal_states_sum():
    """robot_pos:ball_pos+blue_ball_pos: two MI terms; the blue ball follows the robot, the
    red ball stands still, so its term is 0 and the reward is the blue term alone."""
    rng = np.random.default_rng(10)
    B, T = 32, 50
    x = rng.normal(scale=0.01, size=(B, T + 1, 24)).astype(np.float32)
    robot = np.cumsum(rng.normal(scale=0.05, size=(B, T + 1, 3)), axis=1)
    x[..., 6:9] = robot
    x[..., 0:3] = rng.uniform(-1, 1, size=(B, 1, 3))       # red ball static
    x[..., 3:6] = robot + 0.2                              # blue ball pushed along
    est = make("robot_pos:ball_pos+blue_ball_pos", TWO_BALLS)
    for _ in range(100):
        est.update(x)
    obs, nxt = transitions(x)
    mi = est.transition_mi(obs, nxt)
    assert mi.shape == (B * T, 2)
    assert mi[:, 0].max() <= 0.0 and np.clip(5000 * mi[:, 1], 0, 1).mean() > 0.5
    np.testing.assert_allclose(est.reward(obs, nxt), np.clip(5000 * mi[:, 1], 0, 1), atol=1e-6)
    per_goal = est.goal_mi_estimates(x)
    assert per_goal.shape == (2,) and per_goal[0] <= 1e-6 < 0.1 < per_goal[1]
    assert est.mi_estimate(x) == pytest.approx(per_goal.sum())


def test_bias_correction_learns_too():
    rng = np.random.default_rng(11)
    est = make(bias_correction=True, ema_rate=0.1)
    for _ in range(150):
        stats = est.update(fetch_episodes(rng, attached=True))
    assert stats["mi_loss"] != -stats["mi_estimate"]     # a different surrogate loss
    held_out = fetch_episodes(np.random.default_rng(12))
    assert est.mi_estimate(held_out) > 0.01
    assert est.reward(*transitions(held_out)).mean() > 0.5


def test_action_objective():
    """action:object_pos -- the object is placed by the action: s^g_{t+1} = 0.1 a_t."""
    rng = np.random.default_rng(13)
    B, T = 32, 50
    acts = rng.uniform(-1, 1, size=(B, T, 4)).astype(np.float32)
    x = fetch_episodes(rng, B=B, T=T, attached=False)
    x[:, 1:, OBJ] = 0.1 * acts[..., :3]
    est = make("action:object_pos", action_dim=4)
    obs, nxt = transitions(x)
    a = acts.reshape(-1, 4)
    # The value is a pair form on the transition's two goal states (no statistics of the
    # latest update, which the old pointwise form needed and so gave 0 before the first
    # update): an untrained network already gives values, exactly 0 where the goal state
    # stays put and below log 2 everywhere.
    untrained = est.transition_mi(obs, nxt, a)
    assert np.all(untrained < math.log(2)) and np.any(untrained != 0.0)
    assert np.all(est.transition_mi(obs, obs, a) == 0.0)
    with pytest.raises(ValueError, match="actions is required"):
        est.reward(obs, nxt)
    with pytest.raises(ValueError, match="traj_actions"):
        est.update(x, acts[:, :-1])
    for _ in range(100):
        est.update(x, acts)
    assert est.mi_estimate(x, acts) > 0.05
    r = est.reward(obs, nxt, a)
    assert r.shape == (B * T,) and r.mean() > 0.5
    # Per-transition values: on average positive for the actions that placed the object,
    # negative for actions that did not (alpha = 5000 saturates both in the reward).
    causal = est.transition_mi(obs, nxt, a)
    other = est.transition_mi(obs, nxt, rng.permutation(a))
    assert causal.mean() > 0.05 and other.mean() < 0.0
    p = est.episode_priority(x[0], acts[0])
    assert 0.0 < p <= T * PRIORITY_CLIP


def _pushed_episodes(rng, B=32, T=50):
    """The action moves the object: s^g_{t+1} = s^g_t + 0.5 (home - s^g_t) + 0.05 a_t
    (a damped push, so the object stays near home)."""
    acts = rng.uniform(-1, 1, size=(B, T, 4)).astype(np.float32)
    x = fetch_episodes(rng, B=B, T=T, attached=False)
    home = np.array([1.3, 0.75, 0.42])
    g = np.tile(home, (B, 1))
    x[:, 0, OBJ] = g
    for t in range(T):
        g = g + 0.5 * (home - g) + 0.05 * acts[:, t, :3]
        x[:, t + 1, OBJ] = g
    return x.astype(np.float32), acts


def _static_episodes(rng, B=32, T=50):
    acts = rng.uniform(-1, 1, size=(B, T, 4)).astype(np.float32)
    return fetch_episodes(rng, B=B, T=T, static_object=True), acts


def test_action_objective_gives_static_goal_states_no_reward():
    """Trained on episodes where the action pushes the object (and, as on Fetch, episodes
    where the object never moves), the reward of ``action:object_pos`` is ~0 for
    transitions whose object stays put and clearly positive for pushes. (The old pointwise
    form ``T(a, s^g') - log Z`` gave the static transitions a mean reward of 0.44 here.)"""
    rng = np.random.default_rng(21)
    est = make("action:object_pos", action_dim=4)     # alpha 5000, clip (0, 1)
    for i in range(300):
        x, a = _pushed_episodes(rng)
        if i % 2:
            xs, as_ = _static_episodes(rng)
            x, a = np.concatenate([x, xs]), np.concatenate([a, as_])
        est.update(x, a)
    pushed, pushed_a = _pushed_episodes(np.random.default_rng(22))
    still, still_a = _static_episodes(np.random.default_rng(23))
    assert est.mi_estimate(pushed, pushed_a) > 0.1
    r_still = est.reward(*transitions(still), still_a.reshape(-1, 4))
    r_pushed = est.reward(*transitions(pushed), pushed_a.reshape(-1, 4))
    assert r_still.mean() < 0.02
    assert r_pushed.mean() > 0.5
    # the same holds goal state by goal state of a two-goal objective, and for a state
    # objective on the same static data (the reference: 0 there too)
    assert make().reward(*transitions(still)).mean() < 0.02
    assert est.episode_priorities(still, still_a).max() == 0.0
    assert est.episode_priorities(pushed, pushed_a).mean() > 0.0


def test_action_objective_with_state_fields_and_two_goals():
    """``action,grip_pos:object_pos+object_rot``: the controllable state holds the action
    and s_t+1's gripper; each goal state gets 0 while it stays put."""
    rng = np.random.default_rng(24)
    x, acts = _pushed_episodes(rng, B=8, T=20)
    x[:, :, ROT] = 0.3                                   # object_rot never changes
    est = make("action,grip_pos:object_pos+object_rot", action_dim=4)
    for _ in range(5):
        est.update(x, acts)
    obs, nxt = transitions(x)
    mi = est.transition_mi(obs, nxt, acts.reshape(-1, 4))
    assert mi.shape == (8 * 20, 2)
    assert np.all(mi[:, 1] == 0.0) and np.any(mi[:, 0] != 0.0)
    assert np.all(mi < math.log(2))


def test_episode_priority_matches_definition():
    rng = np.random.default_rng(14)
    est = make()
    traj = fetch_episodes(rng, B=6, T=50)
    for _ in range(20):
        est.update(traj)
    pri = est.episode_priorities(traj)
    assert pri.shape == (6,)
    for b in range(6):
        mi = est.transition_mi(traj[b, :-1], traj[b, 1:])
        expect = np.clip(mi, 0.0, 2e-4).sum()
        # per-transition values are differences of O(1) network outputs: ~1e-8 rounding
        assert est.episode_priority(traj[b]) == pytest.approx(expect, rel=1e-5, abs=1e-7)
        assert pri[b] == pytest.approx(expect, rel=1e-5, abs=1e-7)


# ---------------------------------------------------------------- persistence
def test_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(15)
    batches = [fetch_episodes(rng, B=8, T=20) for _ in range(6)]
    est = make(alpha=100.0, hidden=(32, 16), seed=3, bias_correction=True)
    for b in batches[:3]:
        est.update(b)
    path = est.save(tmp_path / "sub" / "estimator.pt")
    assert path.is_file() and sorted(p.name for p in path.parent.iterdir()) == ["estimator.pt"]
    loaded = MISCReward.load(path, FETCH)
    assert loaded.objective.spec == est.objective.spec and loaded.hidden == (32, 16)
    assert loaded.alpha == 100.0 and loaded.bias_correction and loaded.n_updates == 3
    obs, nxt = transitions(batches[0])
    np.testing.assert_array_equal(loaded.reward(obs, nxt), est.reward(obs, nxt))
    # continuing training gives the same numbers (optimiser, EMA and generator restored)
    for b in batches[3:]:
        assert loaded.update(b) == est.update(b)
    assert MISCReward.load(path, FETCH, alpha=1.0).alpha == 1.0   # overrides


def test_load_state_dict_mismatch_names_the_sizes():
    a = make()
    with pytest.raises(ValueError, match="hidden"):
        make(hidden=(64,)).load_state_dict(a.state_dict())
    with pytest.raises(ValueError) as e:
        make("grip_pos,grip_velp:object_pos").load_state_dict(a.state_dict())
    assert "controllable_dim: saved 3, this estimator 6" in str(e.value)
    assert "spec" in str(e.value)
    with pytest.raises(ValueError, match="not a MISCReward state"):
        a.load_state_dict({"value": 1.0})


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        MISCReward.load(tmp_path / "missing.pt", FETCH)
    corrupt = tmp_path / "corrupt.pt"
    make().save(corrupt)
    corrupt.write_bytes(corrupt.read_bytes()[:100])
    with pytest.raises(ValueError, match="corrupt"):
        MISCReward.load(corrupt, FETCH)
    garbage = tmp_path / "garbage.pt"
    garbage.write_text("hello")
    with pytest.raises(ValueError, match="garbage.pt"):
        MISCReward.load(garbage, FETCH)
    ok = make().save(tmp_path / "ok.pt")
    with pytest.raises(ValueError, match="does not fit this layout"):
        MISCReward.load(ok, TWO_BALLS)
    other = ObsLayout((("grip_pos", 2), ("object_pos", 3)))
    with pytest.raises(ValueError, match="controllable_dim"):
        MISCReward.load(ok, other)


def test_reward_on_real_fetch_env():
    """Optional integration: rewards on a real Fetch rollout (skipped until the env exists)."""
    gym = pytest.importorskip("gymnasium")
    try:
        import bullet_envs  # noqa: F401
        env = gym.make("bullet_envs/FetchPush-v1")
    except Exception as e:
        pytest.skip(f"FetchPush-v1 cannot be made yet: {type(e).__name__}: {e}")
    try:
        u = env.unwrapped
        est = MISCReward(Objective.parse("grip_pos:object_pos", u.obs_layout))
        obs, _ = env.reset(seed=0)
        states = [obs[u.obs_key]]
        for _ in range(10):
            obs, *_ = env.step(env.action_space.sample())
            states.append(obs[u.obs_key])
        traj = np.asarray(states, np.float32)
        r = est.reward(traj[:-1], traj[1:])
        assert r.shape == (10,) and np.all((r >= 0) & (r <= 1))
        assert math.isfinite(est.update(traj[None])["mi_estimate"])
    finally:
        env.close()


@pytest.mark.slow
def test_action_mi_from_random_fetch_rollouts():
    """The paper's check on random PickAndPlace rollouts: the action carries information
    about the gripper, none about the object, which random actions almost never move
    (paper: grip_pos 0.202, grip_velp 0.048, object_pos 0.000, object_velr 0.006 nats).
    Here a_t is paired with s_{t+1}; one run (seed 0) gave grip_pos 0.016,
    grip_velp 0.186, object_pos 0.000, object_velr 0.000 on held-out episodes."""
    gym = pytest.importorskip("gymnasium")
    try:
        import bullet_envs  # noqa: F401
        env = gym.make("bullet_envs/FetchPickAndPlace-v1")
    except Exception as e:
        pytest.skip(f"FetchPickAndPlace-v1 cannot be made yet: {type(e).__name__}: {e}")

    def rollouts(n, seed):
        env.action_space.seed(seed)
        trajs, acts = [], []
        for ep in range(n):
            obs, _ = env.reset(seed=seed + ep)
            states, actions = [obs["observation"]], []
            for _ in range(50):
                a = env.action_space.sample()
                obs, *_ = env.step(a)
                states.append(obs["observation"])
                actions.append(a)
            trajs.append(states)
            acts.append(actions)
        return np.asarray(trajs, np.float32), np.asarray(acts, np.float32)

    try:
        layout = env.unwrapped.obs_layout
        train, train_a = rollouts(200, 0)
        held, held_a = rollouts(50, 10_000)
    finally:
        env.close()
    rng = np.random.default_rng(0)
    mi = {}
    for name in ("grip_pos", "grip_velp", "object_pos", "object_velr"):
        est = MISCReward(Objective.parse(f"action:{name}", layout, action_dim=4), seed=0)
        for _ in range(300):
            idx = rng.integers(0, len(train), 64)
            est.update(train[idx], train_a[idx])
        mi[name] = est.mi_estimate(held, held_a)
    assert mi["grip_velp"] > 0.1, mi
    assert mi["grip_pos"] > mi["object_pos"] + 0.005, mi
    assert abs(mi["object_pos"]) < 0.005 and abs(mi["object_velr"]) < 0.01, mi
