"""Prioritised experience replay (reward ``per``, misc.estimators.per): the sum-tree, sampling by
p^alpha, importance weights, priority updates from TD errors, beta annealing, both
engines' buffers and train steps, ``misc train --reward per`` end to end with a resume,
and the errors for bad settings and combinations PER does not support."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from scipy import stats

sys.path.insert(0, str(Path(__file__).parent))
import tiny_goal_env  # noqa: E402,F401  (registers TinyGoal-v0 / TinyBox-v0)
from tiny_goal_env import TINY_LEAN, TINY_OFFPOLICY, tiny_config  # noqa: E402

from misc.run import checkpoint as ck  # noqa: E402
from misc.commands.cli import main  # noqa: E402
from misc.configuration.config import REWARDS, TrainConfig  # noqa: E402
from misc.lean.buffer import EpisodeBuffer  # noqa: E402
from misc.lean.ddpg import DDPG  # noqa: E402
from misc.lean.per_buffer import PEREpisodeBuffer  # noqa: E402
from misc.configuration.modes import get_mode, mode_names  # noqa: E402
from misc.estimators.per import (PERSettings, Priorities, SumTree, beta_at,  # noqa: E402
                      importance_weights)


# ------------------------------------------------------------------------ sum-tree
@pytest.mark.parametrize("capacity", [1, 2, 7, 64, 1000])
def test_sum_tree_total_and_every_node_match_the_leaves_after_random_updates(capacity):
    rng = np.random.default_rng(capacity)
    tree = SumTree(capacity)
    ref = np.zeros(capacity)
    for _ in range(300):
        idx = rng.integers(0, capacity, size=rng.integers(1, 20))  # repeats included
        val = rng.exponential(size=idx.size) * 10.0 ** rng.integers(-3, 4)
        tree.update(idx, val)
        for i, v in zip(idx, val):  # a repeated index takes its last value
            ref[i] = v
    np.testing.assert_array_equal(tree.leaves, ref)
    assert tree.total == pytest.approx(ref.sum(), rel=1e-12)
    P = tree.n_base
    inner = np.arange(1, P)
    np.testing.assert_allclose(tree.tree[inner], tree.tree[2 * inner] + tree.tree[2 * inner + 1],
                               rtol=1e-12)
    # set_all builds the same tree
    other = SumTree(capacity)
    other.set_all(ref)
    np.testing.assert_allclose(other.tree, tree.tree, rtol=1e-12)


def test_sum_tree_prefix_sum_lookups():
    tree = SumTree(5)
    tree.update(np.arange(5), [1.0, 0.0, 3.0, 2.0, 0.0])
    # leaf i covers [sum(leaves[:i]), sum(leaves[:i+1])); zero leaves are never returned
    masses = [0.0, 0.5, 0.999, 1.0, 3.999, 4.0, 5.5, 5.999999]
    np.testing.assert_array_equal(tree.find(masses), [0, 0, 0, 2, 2, 3, 3, 3])
    # a mass past the total (rounding) still lands on a non-empty leaf
    assert tree.find([6.0, 7.0]).tolist() == [3, 3]


def test_stratified_sampling_draws_once_per_equal_segment():
    tree = SumTree(8)
    tree.update(np.arange(8), np.ones(8))
    rng = np.random.default_rng(0)
    for _ in range(20):  # 8 equal leaves, 8 segments: every leaf exactly once, in order
        assert tree.sample_stratified(8, rng).tolist() == list(range(8))
    tree.update([0], [7.0])  # leaf 0 now holds half of the mass: half of the segments
    got = tree.sample_stratified(14, rng)
    assert (got[:7] == 0).all() and sorted(got[7:].tolist()) == list(range(1, 8))


def test_sum_tree_errors():
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="capacity"):
            SumTree(bad)
    tree = SumTree(4)
    with pytest.raises(IndexError, match="out of range for capacity 4"):
        tree.update([4], [1.0])
    with pytest.raises(IndexError, match="index -1"):
        tree.get([-1])
    with pytest.raises(ValueError, match="finite and >= 0"):
        tree.update([0], [-1.0])
    with pytest.raises(ValueError, match="finite and >= 0"):
        tree.update([0], [np.nan])
    with pytest.raises(ValueError, match="integers"):
        tree.update([0.5], [1.0])
    with pytest.raises(ValueError, match="2 values for 1 indices"):
        tree.update([0], [1.0, 2.0])
    with pytest.raises(ValueError, match="empty|nothing"):
        tree.sample_stratified(3, np.random.default_rng(0))
    tree.update([1], [1.0])
    with pytest.raises(ValueError, match="positive integer"):
        tree.sample_stratified(0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="needs 4 values"):
        tree.set_all([1.0, 2.0])


# -------------------------------------------------------------- sampling and weights
def _priorities(td, alpha=0.6, eps=1e-6, capacity=None):
    pr = Priorities(capacity or len(td), alpha=alpha, eps=eps)
    idx = np.arange(len(td))
    pr.add(idx)
    pr.update(idx, td)
    return pr


def test_sampling_frequencies_are_proportional_to_p_to_the_alpha():
    td = np.array([0.05, 0.2, 0.5, 1.0, 2.0, 4.0, 8.0, 0.0])
    alpha, eps = 0.6, 1e-6
    pr = _priorities(td, alpha, eps, capacity=13)  # 5 empty slots are never drawn
    rng = np.random.default_rng(1234)
    draws = np.concatenate([pr.sample(64, rng, beta=0.4)[0] for _ in range(4000)])
    counts = np.bincount(draws, minlength=13)
    assert counts[8:].sum() == 0
    p = (td + eps) ** alpha
    expected = p / p.sum() * draws.size
    assert stats.chisquare(counts[:8], expected).pvalue > 1e-3
    np.testing.assert_allclose(counts[:8] / draws.size, p / p.sum(), atol=0.004)
    # the test can fail: the same counts do not fit p^1 (alpha = 1) nor uniform replay
    p1 = (td + eps) / (td + eps).sum() * draws.size
    assert stats.chisquare(counts[:8], p1).pvalue < 1e-12
    assert stats.chisquare(counts[:8], np.full(8, draws.size / 8)).pvalue < 1e-12


def test_weights_are_one_when_alpha_is_zero():
    pr = _priorities(np.array([0.0, 0.1, 3.0, 50.0, 7.0]), alpha=0.0)
    rng = np.random.default_rng(0)
    for beta in (0.0, 0.4, 1.0):
        idx, w = pr.sample(32, rng, beta)
        np.testing.assert_array_equal(w, np.ones(32))
    draws = np.concatenate([pr.sample(50, rng, 0.4)[0] for _ in range(200)])
    assert np.bincount(draws, minlength=5).tolist() == [2000] * 5  # uniform (stratified)


def test_weights_equal_n_p_to_the_minus_beta_over_their_max():
    td = np.array([0.1, 1.0, 3.0, 0.0, 9.0])
    alpha, eps, beta = 0.7, 1e-3, 0.55
    pr = _priorities(td, alpha, eps)
    idx, w = pr.sample(6, np.random.default_rng(5), beta)
    p = (td + eps) ** alpha
    P = p / p.sum()
    raw = (len(td) * P[idx]) ** (-beta)
    np.testing.assert_allclose(w, raw / raw.max(), rtol=1e-12)
    assert w.max() == 1.0 and (w > 0).all()
    # the rarest item sampled gets the largest weight
    assert w[np.argmin(P[idx])] == 1.0
    # importance_weights on its own, and its guard
    np.testing.assert_allclose(importance_weights([0.5, 0.25, 0.25], 3, 1.0), [0.5, 1.0, 1.0])
    with pytest.raises(ValueError, match="not positive"):
        importance_weights([0.5, 0.0], 2, 1.0)


def test_new_items_get_the_running_max_priority():
    pr = Priorities(6, alpha=0.6, eps=1e-6)
    pr.add([0, 1])
    np.testing.assert_array_equal(pr.priority[:2], [1.0, 1.0])  # the paper's p_1 = 1
    pr.update([0, 1], [5.0, 0.5])
    pr.add([2])
    assert pr.priority[2] == pytest.approx(5.0 + 1e-6)
    pr.update([0], [0.1])  # the max seen so far stays the max for new items
    pr.add([3, 4])
    np.testing.assert_allclose(pr.priority[3:5], 5.0 + 1e-6)
    assert pr.tree.total == pytest.approx(float((pr.priority[:5] ** 0.6).sum()))
    pr.add([1])  # an overwritten slot is new again
    assert pr.priority[1] == pytest.approx(5.0 + 1e-6)
    with pytest.raises(ValueError, match="holds no transition"):
        pr.update([5], [1.0])
    with pytest.raises(ValueError, match="not finite"):
        pr.update([0], [np.inf])


def test_beta_is_annealed_linearly_from_beta0_to_one():
    assert beta_at(0.4, 0, 1000) == pytest.approx(0.4)
    assert beta_at(0.4, 500, 1000) == pytest.approx(0.7)
    assert beta_at(0.4, 1000, 1000) == pytest.approx(1.0)
    assert beta_at(0.4, 5000, 1000) == pytest.approx(1.0)
    assert beta_at(1.0, 0, 10) == 1.0
    with pytest.raises(ValueError, match="total_steps"):
        beta_at(0.4, 0, 0)


def test_settings_are_checked():
    assert PERSettings.from_dict({}).to_dict() == {"alpha": 0.6, "beta0": 0.4, "eps": 1e-6}
    for bad, needle in (({"alpha": -0.1}, "alpha must be >= 0"), ({"beta0": 1.5}, "beta0 must be in"),
                        ({"beta0": -0.1}, "beta0 must be in"), ({"eps": 0}, "eps must be > 0"),
                        ({"eps": -1e-3}, "eps must be > 0"), ({"alpha": "big"}, "finite number"),
                        ({"alpha": float("nan")}, "finite number"), ({"gamma": 0.9}, "unknown")):
        with pytest.raises(ValueError, match=needle):
            PERSettings.from_dict(bad)


# ------------------------------------------------------ updates after gradient steps
def _episodes(rng, n, T=10, D=6, A=3, G=3):
    obs = rng.normal(size=(n, T + 1, D)).astype(np.float32)
    return (obs, rng.normal(size=(n, T, G)).astype(np.float32),
            rng.uniform(-1, 1, size=(n, T, A)).astype(np.float32), np.zeros((n, T), np.float32))


def test_lean_priorities_follow_the_td_errors_of_a_gradient_step():
    """A transition with a large TD error (a reward of 50 where all others are 0) is drawn
    far more often after the priorities are updated from a gradient step."""
    rng = np.random.default_rng(0)
    buf = PEREpisodeBuffer(400, 10, 6, 3, 3, PERSettings())
    O, G, A, R = _episodes(rng, 8)
    R[3, 7] = 50.0
    buf.store(O, G, A, R)
    assert buf.n_transitions == 80
    np.testing.assert_array_equal(buf.per.priority[:80], 1.0)  # new: the max (1)
    ddpg = DDPG(9, 3, hidden=(16,), seed=0)
    r0 = np.random.default_rng(7)
    before = [buf.sample_prioritised(16, r0, 0.4) for _ in range(50)]
    assert all((w == 1).all() for _, _, w in before)  # equal priorities: uniform, weights 1
    before_hits = sum(int(((e == 3) & (t == 7)).sum()) for e, t, _ in before)
    assert before_hits < 25  # about 800 / 80 = 10
    # one gradient step on every transition, priorities from its TD errors
    ep, t = np.repeat(np.arange(8), 10), np.tile(np.arange(10), 8)
    tr = buf.transitions(ep, t)
    x = torch.as_tensor(np.concatenate([tr["obs"], tr["goal"]], -1))
    x2 = torch.as_tensor(np.concatenate([tr["next_obs"], tr["next_goal"]], -1))
    ddpg.update(x, torch.as_tensor(tr["acts"]), torch.as_tensor(tr["rew"]).reshape(-1, 1), x2)
    td = ddpg.last_td_error.numpy().reshape(-1)
    assert abs(td[37]) > 40 and np.abs(np.delete(td, 37)).max() < 5
    buf.update_priorities(ep, t, td)
    np.testing.assert_allclose(buf.priorities(ep, t), np.abs(td) + 1e-6, rtol=1e-6)
    assert buf.per.max_priority[0] == pytest.approx(abs(td[37]) + 1e-6)
    e2, t2, w = buf.sample_prioritised(4000, np.random.default_rng(1), 0.4)
    hits = np.mean((e2 == 3) & (t2 == 7))
    p = (np.abs(td) + 1e-6) ** 0.6
    assert hits == pytest.approx(p[37] / p.sum(), abs=0.02) and hits > 0.1  # was 1/80
    assert w[(e2 == 3) & (t2 == 7)].max() < w.max()  # the frequent item is down-weighted


def test_lean_critic_loss_is_weighted_by_the_importance_weights():
    torch.manual_seed(0)
    x, x2 = torch.randn(8, 5), torch.randn(8, 5)
    a, r = torch.rand(8, 2) * 2 - 1, torch.randn(8, 1)
    w = torch.tensor([1.0, 0.5, 0.0, 0.25, 1.0, 0.1, 0.0, 0.75]).reshape(-1, 1)
    ddpg = DDPG(5, 2, hidden=(8,), seed=3)
    with torch.no_grad():
        y = ddpg.critic_target_value(r, x2)
        q = ddpg.critic(x, a)
    closs, _, _ = ddpg.update(x, a, r, x2, weights=w)
    assert float(closs) == pytest.approx(float((w * (q - y) ** 2).mean()), rel=1e-6)
    np.testing.assert_allclose(ddpg.last_td_error.numpy(), (y - q).numpy(), rtol=1e-6)
    plain = DDPG(5, 2, hidden=(8,), seed=3)
    closs_plain, _, _ = plain.update(x, a, r, x2)
    assert float(closs_plain) == pytest.approx(float(((q - y) ** 2).mean()), rel=1e-6)


def test_lean_buffer_saves_and_loads_its_priorities(tmp_path):
    rng = np.random.default_rng(3)
    buf = PEREpisodeBuffer(200, 10, 6, 3, 3, PERSettings(alpha=0.5))
    buf.store(*_episodes(rng, 12))  # 20 slots: 12 stored
    ep, t, _ = buf.sample_prioritised(32, rng, 0.5)
    buf.update_priorities(ep, t, rng.exponential(size=32) * 3)
    buf.save(tmp_path / "rb.npz")
    back = PEREpisodeBuffer(200, 10, 6, 3, 3, PERSettings(alpha=0.5))
    back.load(tmp_path / "rb.npz")
    np.testing.assert_array_equal(back.per.priority, buf.per.priority)
    assert back.per.max_priority[0] == buf.per.max_priority[0] > 1.0
    np.testing.assert_allclose(back.per.tree.tree, buf.per.tree.tree, rtol=1e-12)
    r1, r2 = np.random.default_rng(9), np.random.default_rng(9)
    assert buf.sample_prioritised(64, r1, 0.7)[0].tolist() == back.sample_prioritised(64, r2, 0.7)[0].tolist()
    # a plain episode buffer's file has no priorities: a clear error
    plain = EpisodeBuffer(200, 10, 6, 3, 3)
    plain.store(*_episodes(rng, 2))
    plain.save(tmp_path / "plain.npz")
    with pytest.raises(ValueError, match="no PER priorities"):
        PEREpisodeBuffer(200, 10, 6, 3, 3, PERSettings()).load(tmp_path / "plain.npz")
    # ... and a plain buffer still loads a PER buffer's file (the extra arrays are ignored)
    EpisodeBuffer(200, 10, 6, 3, 3).load(tmp_path / "rb.npz")


# ----------------------------------------------------------------------- SB3 engine
def _sb3_model(algo, env_id="TinyBox-v0", total_steps=1000, **kw):
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    from misc.sb3.offpolicy import make_offpolicy_model

    venv = DummyVecEnv([lambda: gym.make(env_id)])
    akw = {k: v for k, v in TINY_OFFPOLICY.items() if k != "mi_batch_episodes"}
    akw["train_freq"] = tuple(akw["train_freq"])
    if algo == "sac":
        akw["ent_coef"] = 0.1
    akw.update(kw)
    return make_offpolicy_model(algo, venv, w_intrinsic=0.0, per={"alpha": 0.6, "beta0": 0.4, "eps": 1e-6,
                                                           "total_steps": total_steps}, **akw)


@pytest.mark.parametrize("algo", ["sac", "ddpg", "td3"])
def test_sb3_priorities_follow_the_td_errors_of_the_train_step(algo):
    from misc.sb3.per_buffers import PERReplayBuffer

    model = _sb3_model(algo)
    rb = model.replay_buffer
    assert isinstance(rb, PERReplayBuffer)
    rng = np.random.default_rng(0)
    for i in range(60):
        obs = rng.normal(size=(1, 6)).astype(np.float32) * 0.1
        rew = np.array([50.0 if i == 17 else 0.0], np.float32)
        rb.add(obs, obs + 0.01, rng.uniform(-1, 1, (1, 3)).astype(np.float32), rew,
               np.array([i % 10 == 9]), [{}])
    np.testing.assert_array_equal(rb.per_priority[:60, 0], 1.0)
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))
    model.num_timesteps = 500
    model.train(gradient_steps=30, batch_size=32)
    assert rb.per_beta == pytest.approx(0.7)  # 500 of 1000 steps
    pr = rb.per_priority[:60, 0]
    assert (pr != 1.0).sum() > 40  # the sampled ones were updated
    assert np.argmax(pr) == 17 and pr[17] > 10 * np.median(pr)
    assert rb.last_per_sample is None  # used up by the update
    np.random.seed(0)
    rb.sample(5000)
    drawn = rb.last_per_sample.batch_inds
    assert np.mean(drawn == 17) > 5 / 60
    w = rb.last_per_sample.weights.numpy().reshape(-1)
    assert w.max() == pytest.approx(1.0) and w[drawn == 17].max() < 0.9


def test_sb3_weighted_critic_loss_matches_by_hand():
    model = _sb3_model("ddpg")
    rb = model.replay_buffer
    rng = np.random.default_rng(1)
    for i in range(20):
        obs = rng.normal(size=(1, 6)).astype(np.float32)
        rb.add(obs, obs, rng.uniform(-1, 1, (1, 3)).astype(np.float32), np.array([float(i)], np.float32),
               np.array([False]), [{}])
    rb.per_priority[:20, 0] = np.arange(1, 21)
    rb.per_max_priority[0] = 20.0
    rb.after_load()
    data = rb.sample(16)
    w = rb.last_per_sample.weights
    q = [torch.randn(16, 1)]
    y = torch.randn(16, 1)
    loss = model._critic_loss(q, y)
    assert float(loss) == pytest.approx(float((w * (q[0] - y) ** 2).mean()), rel=1e-6)
    np.testing.assert_allclose(model._per_td.numpy(), (y - q[0]).abs().numpy(), rtol=1e-6)
    assert data.observations.shape == (16, 6)


def test_sb3_buffer_priorities_survive_save_and_load(tmp_path):
    model = _sb3_model("sac")
    rb = model.replay_buffer
    rng = np.random.default_rng(2)
    for i in range(30):
        obs = rng.normal(size=(1, 6)).astype(np.float32)
        rb.add(obs, obs, rng.uniform(-1, 1, (1, 3)).astype(np.float32), np.zeros(1, np.float32),
               np.array([i % 10 == 9]), [{}])
    rb.sample(20)
    rb.update_priorities(rng.exponential(size=20) * 4)
    model.save_replay_buffer(tmp_path / "rb.npz")
    other = _sb3_model("sac")
    other.load_replay_buffer(tmp_path / "rb.npz")
    rb2 = other.replay_buffer
    np.testing.assert_array_equal(rb2.per_priority, rb.per_priority)
    assert rb2.per_max_priority[0] == rb.per_max_priority[0] > 1.0
    np.testing.assert_allclose(rb2._per.tree.tree, rb._per.tree.tree, rtol=1e-12)
    # a plain buffer's file lacks the priorities: refused, naming them
    from misc.sb3.offpolicy import make_offpolicy_model
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    plain = make_offpolicy_model("sac", DummyVecEnv([lambda: gym.make("TinyBox-v0")]), w_intrinsic=0.0,
                                 buffer_size=2000, ent_coef=0.1)
    plain.save_replay_buffer(tmp_path / "plain.npz")
    with pytest.raises(ValueError, match="per_max_priority"):
        _sb3_model("sac").load_replay_buffer(tmp_path / "plain.npz")


def test_sb3_refuses_what_per_cannot_do():
    from misc.sb3.per_buffers import PERReplayBuffer
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    from misc.sb3.offpolicy import make_offpolicy_model

    venv = DummyVecEnv([lambda: gym.make("TinyGoal-v0")])
    with pytest.raises(ValueError, match="cannot be combined with HER"):
        make_offpolicy_model("ddpg", venv, her=True, w_intrinsic=0.0, buffer_size=2000,
                             per={"total_steps": 100})
    env = gym.make("TinyBox-v0")
    with pytest.raises(ValueError, match="total_steps"):
        PERReplayBuffer(100, env.observation_space, env.action_space)
    with pytest.raises(ValueError, match="alpha must be >= 0"):
        PERReplayBuffer(100, env.observation_space, env.action_space, alpha=-1, total_steps=10)


# --------------------------------------------------------------- config and modes
def test_per_is_a_reward_mode():
    mode = get_mode("per")
    assert mode.prioritised and mode.offpolicy_only and mode.intrinsic == "none"
    assert "per" in mode_names() and "per" in REWARDS
    assert not any(get_mode(m).prioritised for m in ("task", "misc", "misc-p"))


def test_config_records_and_checks_the_per_settings(tmp_path):
    cfg = tiny_config(tmp_path / "r", reward="per", objective=None, intrinsic={}).resolve()
    assert cfg.per == {"alpha": 0.6, "beta0": 0.4, "eps": 1e-6} and cfg.w_intrinsic == 0.0
    cfg = tiny_config(tmp_path / "r", reward="per", objective=None, intrinsic={},
                      per={"alpha": 0.5}).resolve()
    assert cfg.per == {"alpha": 0.5, "beta0": 0.4, "eps": 1e-6}
    for per, needle in (({"alpha": -1}, "alpha must be >= 0"), ({"beta0": 2}, "beta0 must be in"),
                        ({"eps": 0.0}, "eps must be > 0"), ({"beta": 0.5}, "unknown")):
        with pytest.raises(ValueError, match=needle):
            tiny_config(tmp_path / "r", reward="per", objective=None, intrinsic={}, per=per).resolve()
    with pytest.raises(ValueError, match="does not replay by priority"):
        tiny_config(tmp_path / "r", reward="task", objective=None, intrinsic={}, per={"alpha": 1}).resolve()
    with pytest.raises(ValueError, match="cannot be combined with HER"):
        tiny_config(tmp_path / "r", reward="per", objective=None, intrinsic={}, her=True).resolve()
    with pytest.raises(ValueError, match="needs an off-policy algo"):
        tiny_config(tmp_path / "r", reward="per", objective=None, intrinsic={}, algo="ppo").resolve()
    # an older config without the field still loads (per: {})
    assert TrainConfig.from_dict({"reward": "task"}).per == {}


def _write_config(path: Path, engine: str, algo: str, **extra) -> Path:
    akw = dict(TINY_LEAN if engine == "lean" else TINY_OFFPOLICY)
    akw.pop("mi_batch_episodes")
    if algo == "sac":
        akw["ent_coef"] = 0.1
    data = {"env_id": "TinyGoal-v0", "n_envs": 2, "eval_episodes": 2, "algo_kwargs": akw,
            "per": {"alpha": 0.5, "beta0": 0.3}, **extra}
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("algo, engine", [("ddpg", "lean"), ("sac", "sb3")])
def test_misc_train_reward_per_runs_resumes_and_evaluates(tmp_path, capsys, algo, engine):
    run = tmp_path / "run"
    conf = _write_config(tmp_path / "c.yaml", engine, algo)
    argv = ["train", "--config", str(conf), "--reward", "per", "--algo", algo, "--engine", engine,
            "--run-dir", str(run), "--eval-every", "100", "--checkpoint-every", "100",
            "--no-progress", "--no-report"]
    assert main(argv + ["--steps", "200"]) == 0
    stored = yaml.safe_load((run / "config.yaml").read_text())
    assert stored["reward"] == "per" and stored["per"] == {"alpha": 0.5, "beta0": 0.3, "eps": 1e-6}
    ckpt = ck.latest_checkpoint(run)
    state = ck.read_state(ckpt)
    assert state["step"] == 200 and "replay_buffer" in state["files"]
    with np.load(ckpt / state["files"]["replay_buffer"], allow_pickle=False) as z:
        saved_p, saved_max = z["per_priority"].reshape(-1), float(z["per_max_priority"][0])
    assert saved_p.size == 200 and (saved_p > 0).all()
    assert len(np.unique(saved_p)) > 20  # updated from TD errors, not all the max

    # the resume path restores the priorities and rebuilds the tree from them
    cfg = TrainConfig.from_yaml(run / "config.yaml").validate()
    if engine == "lean":
        from misc.lean.trainer import LeanRun

        lr = LeanRun(cfg, progress=False)
        try:
            lr.restore(ckpt, state)
            pr = lr.buffer.per
        finally:
            lr.close()
    else:
        from misc.run.envs import make_vec_env
        from misc.sb3.trainer import _restore

        model, venv = _restore(cfg, ckpt, state, make_vec_env(cfg), None)
        venv.close()
        pr = model.replay_buffer._per
    np.testing.assert_array_equal(pr.priority[:200], saved_p)
    assert pr.max_priority[0] == saved_max
    assert pr.tree.total == pytest.approx(float((saved_p ** 0.5).sum()), rel=1e-10)

    assert main(argv + ["--steps", "300"]) == 0  # resumed: 100 more steps
    assert ck.read_state(ck.latest_checkpoint(run))["step"] == 300
    rows = (run / "eval.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == [100, 200, 300]
    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "2"]) == 0
    assert "success rate" in capsys.readouterr().out


def test_cli_reports_bad_per_settings_and_combinations_in_one_line(tmp_path, capsys):
    conf = _write_config(tmp_path / "c.yaml", "sb3", "ddpg", per={"beta0": 3})
    assert main(["train", "--config", str(conf), "--reward", "per", "--engine", "sb3",
                 "--run-dir", str(tmp_path / "x"), "--no-progress", "--no-report"]) == 2
    err = capsys.readouterr().err
    assert "beta0 must be in [0, 1]" in err and len(err.strip().splitlines()) == 1
    assert main(["train", "--env", "TinyGoal-v0", "--reward", "per", "--algo", "ppo",
                 "--run-dir", str(tmp_path / "y"), "--no-progress", "--no-report"]) == 2
    assert "off-policy" in capsys.readouterr().err
    assert main(["train", "--env", "TinyGoal-v0", "--reward", "per", "--her",
                 "--run-dir", str(tmp_path / "z"), "--no-progress", "--no-report"]) == 2
    assert "HER" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
