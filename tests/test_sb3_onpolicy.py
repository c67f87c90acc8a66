"""MISCPPO: the intrinsic reward enters PPO's returns and advantages (added before GAE),
raw states are captured correctly (also under VecNormalize and at episode ends), and the
estimator trains on whole episodes of the rollouts."""
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import tiny_goal_env  # noqa: F401  (registers TinyGoal-v0 / TinyBox-v0)
from misc.rewards.base import ConstantReward, IntrinsicReward
from misc.sb3.onpolicy import (PAPER_PPO, IntrinsicRolloutBuffer, MISCPPO,
                               RawTerminalObservation, make_ppo_model)

import gymnasium as gym

STEPS = tiny_goal_env.STEPS


def _venv(env_id="TinyBox-v0", n=2, norm=True, seed=0):
    venv = RawTerminalObservation(DummyVecEnv([lambda: gym.make(env_id)] * n))
    venv.seed(seed)
    if norm:
        venv = VecNormalize(venv, norm_reward=False)
    return venv


def _filled_buffer(intrinsic, w_task=1.0, w_intrinsic=1.0, gamma=0.9, lam=0.8, n_steps=6, n_envs=2):
    """A buffer with fixed random data; episode boundary at step 3 of env 0."""
    rng = np.random.default_rng(0)
    obs_space = spaces.Box(-1, 1, (4,), np.float32)
    act_space = spaces.Box(-1, 1, (2,), np.float32)
    buf = IntrinsicRolloutBuffer(n_steps, obs_space, act_space, gamma=gamma, gae_lambda=lam,
                                 n_envs=n_envs, intrinsic=intrinsic, w_task=w_task, w_intrinsic=w_intrinsic)
    starts = np.zeros((n_steps, n_envs), dtype=np.float32)
    starts[0] = 1
    starts[3, 0] = 1
    task = rng.normal(size=(n_steps, n_envs)).astype(np.float32)
    boot = np.zeros_like(task)
    boot[2, 0] = 0.5  # SB3's gamma * V(terminal) on a timeout, added to the stored reward
    for t in range(n_steps):
        obs = rng.normal(size=(n_envs, 4)).astype(np.float32)
        buf.add(obs, rng.normal(size=(n_envs, 2)), task[t] + boot[t], starts[t],
                th.as_tensor(rng.normal(size=n_envs)), th.as_tensor(rng.normal(size=n_envs)))
        done = starts[t + 1] if t + 1 < n_steps else np.zeros(n_envs)
        buf.capture(obs, obs + 0.1, rng.uniform(-1, 1, (n_envs, 2)), task[t], done.astype(bool))
    last_values = th.as_tensor(rng.normal(size=n_envs))
    buf.compute_returns_and_advantage(last_values, np.zeros(n_envs, dtype=bool))
    return buf, starts, task, boot


def _discounted_tail(starts, gamma, lam, c):
    """Expected shift of advantages/returns for a constant reward c: sum over the rest of
    the episode inside the rollout of (gamma * lam)^k * c."""
    n_steps, n_envs = starts.shape
    out = np.zeros((n_steps, n_envs))
    for e in range(n_envs):
        acc = 0.0
        for t in reversed(range(n_steps)):
            nonterminal = 1.0 if t == n_steps - 1 else 1.0 - starts[t + 1, e]
            acc = c + gamma * lam * nonterminal * acc
            out[t, e] = acc
    return out


@pytest.mark.parametrize("lam", [1.0, 0.8])
def test_constant_intrinsic_shifts_returns_and_advantages(lam):
    c, gamma = 0.7, 0.9
    plain, starts, _, _ = _filled_buffer(None, gamma=gamma, lam=lam)
    bonus, _, _, _ = _filled_buffer(ConstantReward(c), gamma=gamma, lam=lam)
    expected = _discounted_tail(starts, gamma, lam, c)
    np.testing.assert_allclose(bonus.advantages - plain.advantages, expected, rtol=1e-5)
    np.testing.assert_allclose(bonus.returns - plain.returns, expected, rtol=1e-5)
    assert np.all(bonus.advantages != plain.advantages)
    np.testing.assert_allclose(bonus.intrinsic_rewards, c)
    assert bonus.last_intrinsic_stats["mean"] == pytest.approx(c)


def test_w_task_scales_task_reward_but_keeps_timeout_bootstrap():
    buf, _, task, boot = _filled_buffer(ConstantReward(0.25), w_task=0.0, w_intrinsic=2.0)
    np.testing.assert_allclose(buf.rewards, boot + 2.0 * 0.25, rtol=1e-6)
    buf, _, task, boot = _filled_buffer(None, w_task=3.0)
    np.testing.assert_allclose(buf.rewards, 3.0 * task + boot, rtol=1e-5)


def test_uncaptured_rollout_is_an_error():
    obs_space = spaces.Box(-1, 1, (4,), np.float32)
    buf = IntrinsicRolloutBuffer(2, obs_space, spaces.Box(-1, 1, (2,), np.float32),
                                 intrinsic=ConstantReward(1.0))
    for _ in range(2):
        buf.add(np.zeros((1, 4)), np.zeros((1, 2)), np.zeros(1), np.zeros(1),
                th.zeros(1), th.zeros(1))
    with pytest.raises(RuntimeError, match="captured"):
        buf.compute_returns_and_advantage(th.zeros(1), np.zeros(1, dtype=bool))


class RecordingReward(IntrinsicReward):
    """Reward = constant; records what update() receives."""

    def __init__(self, value=1.0):
        self.value, self.calls = value, []

    def reward(self, obs, next_obs, actions=None):
        self.seen = (np.array(obs), np.array(next_obs), np.array(actions))
        return np.full(len(obs), self.value, dtype=np.float32)

    def update(self, traj, acts=None):
        if self.frozen:
            return {}
        self.calls.append((np.array(traj), np.array(acts)))
        return {"mi_estimate": 0.5}


@pytest.mark.parametrize("norm", [False, True])
def test_ppo_rollout_rewards_and_raw_capture(norm):
    intr = RecordingReward(1.0)
    venv = _venv(norm=norm)
    model = make_ppo_model(venv, intrinsic=intr, w_task=0.0, w_intrinsic=1.0, seed=0, n_steps=25,
                           batch_size=50, n_epochs=1, net_arch=[8])
    model.learn(50)
    buf = model.rollout_buffer
    # raw states: every episode starts with the gripper at the origin (not normalised)
    starts = buf.episode_starts.astype(bool)
    np.testing.assert_allclose(buf.raw_obs[starts][:, :3], 0.0, atol=0)
    # next state = the env's deterministic move, also across episode ends (terminal obs)
    moved = np.clip(buf.raw_obs[..., :3] + 0.1 * np.clip(buf.env_actions, -1, 1), -1, 1)
    np.testing.assert_allclose(buf.raw_next_obs[..., :3], moved, atol=1e-5)
    assert buf.step_dones.sum() > 0
    # the intrinsic reward saw exactly these raw arrays
    np.testing.assert_array_equal(intr.seen[0], buf.raw_obs.reshape(-1, 6))
    # rewards = w_task * task (0) + w_intrinsic * 1, plus SB3's bootstrap on timeouts only
    notdone = ~buf.step_dones
    np.testing.assert_allclose(buf.rewards[notdone], 1.0, rtol=1e-6)


def test_estimator_trains_on_whole_episodes_across_rollouts():
    intr = RecordingReward(0.0)
    venv = _venv(norm=True)
    model = make_ppo_model(venv, intrinsic=intr, seed=1, n_steps=25, batch_size=50,
                           n_epochs=1, net_arch=[8])
    model.learn(100)  # 2 rollouts of 25 steps x 2 envs = 10 episodes of 10 steps
    trajs = np.concatenate([c[0] for c in intr.calls])
    acts = np.concatenate([c[1] for c in intr.calls])
    assert trajs.shape == (10, STEPS + 1, 6) and acts.shape == (10, STEPS, 3)
    np.testing.assert_allclose(trajs[:, 0, :3], 0.0)  # each starts at a reset
    moved = np.clip(trajs[:, :-1, :3] + 0.1 * acts, -1, 1)
    np.testing.assert_allclose(trajs[:, 1:, :3], moved, atol=1e-5)  # contiguous, whole
    assert model.rollout_buffer.recent_episodes is not None


def test_frozen_estimator_is_not_updated():
    intr = RecordingReward(0.0).freeze()
    model = make_ppo_model(_venv(norm=False), intrinsic=intr, seed=0, n_steps=25,
                           batch_size=50, n_epochs=1, net_arch=[8])
    model.learn(50)
    assert intr.calls == []


def test_constant_bonus_changes_what_ppo_learns():
    """With only a constant bonus of 1 (w_task=0), returns are ~ sum_k gamma^k > 0; the
    value function must move towards them (a bonus added after GAE would leave the
    returns at the task reward 0 and the value near 0)."""
    def value_after(intrinsic):
        venv = _venv(norm=False, seed=3)
        model = make_ppo_model(venv, intrinsic=intrinsic, w_task=0.0, seed=3, n_steps=50,
                               batch_size=50, n_epochs=10, net_arch=[16], learning_rate=3e-3,
                               gamma=0.9)
        model.learn(400)
        obs = th.as_tensor(venv.reset(), dtype=th.float32)
        with th.no_grad():
            return float(model.policy.predict_values(obs).mean()), model
    v_bonus, model = value_after(ConstantReward(1.0))
    v_none, _ = value_after(None)
    assert model.rollout_buffer.returns.mean() > 1.0
    assert v_bonus > 1.0 and abs(v_none) < 0.5


def test_dict_observations_use_obs_key():
    intr = RecordingReward(0.5)
    venv = _venv("TinyGoal-v0", norm=True)
    model = make_ppo_model(venv, intrinsic=intr, seed=0, n_steps=20, batch_size=40,
                           n_epochs=1, net_arch=[8])
    assert model.obs_key == "observation"
    model.learn(40)
    assert intr.seen[0].shape == (40, 6)
    np.testing.assert_allclose(model.rollout_buffer.raw_obs[0, :, :3], 0.0)


def test_save_load_keeps_estimator_out_of_the_zip(tmp_path):
    intr = ConstantReward(2.0)
    venv = _venv(norm=False)
    model = make_ppo_model(venv, intrinsic=intr, w_task=0.5, seed=0, n_steps=10,
                           batch_size=20, net_arch=[8])
    model.save(tmp_path / "m.zip")
    loaded = MISCPPO.load(tmp_path / "m.zip", env=venv)
    assert loaded.intrinsic is None and loaded.rollout_buffer.intrinsic is None
    assert loaded.w_task == 0.5
    other = ConstantReward(3.0)
    loaded = MISCPPO.load(tmp_path / "m.zip", env=venv, intrinsic=other)
    assert loaded.rollout_buffer.intrinsic is other
    loaded.learn(20)
    np.testing.assert_allclose(loaded.rollout_buffer.intrinsic_rewards, 3.0)


def test_make_ppo_model_paper_setup():
    venv = _venv(n=3, norm=False)
    model = make_ppo_model(venv, seed=0, **PAPER_PPO)
    assert model.n_steps == 1024 and model.n_epochs == 20
    assert model.batch_size == 3 * 1024  # clamped to the rollout size
    assert model.ent_coef == pytest.approx(5e-3) and model.gae_lambda == 0.95
    assert model.gamma == 0.99 and model.max_grad_norm == 0.5
    assert model.policy_kwargs["activation_fn"] is th.nn.Tanh
    assert model.policy_kwargs["net_arch"] == {"pi": [128, 64], "vf": [128, 64]}
    with pytest.raises(ValueError, match="activation_fn"):
        make_ppo_model(venv, policy_kwargs={"activation_fn": "swish!"})
