"""misc.lean.ppo against stable-baselines3's PPO on the same weights and the same data:
initial weights, the rollout forward pass, GAE, the losses and the parameters after full
updates (same minibatch order: numpy's global generator seeded alike in both), the
timeout bootstrap, the observation normaliser, the intrinsic reward added before GAE,
a whole two-iteration run on a toy env, and determinism of rollouts."""
import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from misc.lean.ppo import (ActorCritic, FlatVecEnv, LeanPPO, ObsNormalizer, PPOSettings, Rollout,
                           UnsupportedSetting, compute_gae, ppo_update)
from misc.core.presets import PAPER_PPO
from misc.rewards.base import ConstantReward, IntrinsicReward
from misc.sb3.onpolicy import RawTerminalObservation, make_ppo_model, resolve_policy_kwargs
from misc.run.wrappers import ClipObservation, FlooredVecNormalize

OBS, ACT = 4, 2
ARCH = {"pi": [16, 8], "vf": [12, 8]}


class ToyEnv(gym.Env):
    """Smooth deterministic dynamics (small action differences stay small); episode ends
    by termination at step ``term_at`` (if given), else by the time limit around it."""

    observation_space = spaces.Box(-np.inf, np.inf, (OBS,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (ACT,), np.float32)

    def __init__(self, term_at=None):
        self.term_at = term_at

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.normal(size=OBS).astype(np.float32)
        self.x[3] = 7.0  # a constant feature: the normaliser's std floor
        self.k = 0
        return self.x.copy(), {}

    def step(self, a):
        a = np.asarray(a, np.float32)
        self.x[:3] += np.float32(0.3) * np.array([a[0], a[1], a[0] * a[1]], np.float32)
        self.k += 1
        r = float(-np.sum(self.x[:3] ** 2) + a[0])
        done = self.term_at is not None and self.k == self.term_at
        return self.x.copy(), r, done, False, {"is_success": bool(self.x[0] > 0)}


class Recorder(IntrinsicReward):
    """A state- and action-dependent reward; ``update`` records the episodes it gets."""

    def __init__(self):
        self.calls = []

    def reward(self, obs, next_obs, actions=None):
        return (next_obs[:, 0] - obs[:, 0] + 0.5 * actions[:, 1]).astype(np.float32)

    def update(self, trajectories, traj_actions=None):
        self.calls.append((trajectories.copy(), traj_actions.copy()))
        return {"mi_estimate": float(trajectories.mean())}


def _term(term_at, i):
    return term_at[i] if i < len(term_at) else None


def sb3_model(n_envs=2, n_steps=8, horizon=5, term_at=(3, None), seed=0, intrinsic=None,
              w_task=1.0, w_intrinsic=1.0, plain=False, **kw):
    """MISCPPO (``plain``: SB3's own PPO) on ToyEnvs wrapped as misc.run.envs does (TimeLimit,
    Monitor, ClipObservation; DummyVecEnv, RawTerminalObservation, FlooredVecNormalize)."""
    fns = [lambda i=i: ClipObservation(Monitor(TimeLimit(ToyEnv(_term(term_at, i)), horizon)))
           for i in range(n_envs)]
    venv = DummyVecEnv(fns)
    venv.seed(seed)
    venv = FlooredVecNormalize(RawTerminalObservation(venv), norm_obs=True, norm_reward=False,
                               clip_obs=5.0)
    kw = {"n_steps": n_steps, "batch_size": 64, "n_epochs": 2, "learning_rate": 1e-3,
          "ent_coef": 0.01, "policy_kwargs": {"net_arch": ARCH, "activation_fn": "tanh"},
          "device": "cpu", **kw}
    if plain:
        kw["policy_kwargs"] = resolve_policy_kwargs(kw["policy_kwargs"])
        model = PPO("MlpPolicy", venv, seed=seed, **kw)
    else:
        model = make_ppo_model(venv, intrinsic=intrinsic, w_task=w_task, w_intrinsic=w_intrinsic,
                               seed=seed, **kw)
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def lean_engine(n_envs=2, n_steps=8, horizon=5, term_at=(3, None), seed=0, intrinsic=None,
                w_task=1.0, w_intrinsic=1.0, **kw):
    """LeanPPO on the same envs, seeded as SB3 seeds (torch and numpy, then the envs)."""
    kw = {"n_steps": n_steps, "batch_size": 64, "n_epochs": 2, "learning_rate": 1e-3,
          "ent_coef": 0.01, "policy_kwargs": {"net_arch": ARCH, "activation_fn": "tanh"}, **kw}
    s = PPOSettings.from_kwargs(kw, n_envs)
    torch.manual_seed(seed)
    np.random.seed(seed)
    envs = FlatVecEnv([ToyEnv(_term(term_at, i)) for i in range(n_envs)], horizon, obs_clip=200.0)
    eng = LeanPPO(envs, OBS, ACT, s, intrinsic=intrinsic, w_task=w_task, w_intrinsic=w_intrinsic)
    eng.reset([seed + i for i in range(n_envs)])
    return eng


def sb3_collect(model):
    """One SB3 rollout (collect_rollouts, GAE included) without training."""
    if model._last_obs is None:
        _, cb = model._setup_learn(10 ** 6, None, True, "t", False)
        cb.on_training_start(locals(), globals())
        model._cb = cb
    assert model.collect_rollouts(model.env, model._cb, model.rollout_buffer, model.n_steps)
    return model.rollout_buffer


def fill_rollout(seed=0, n_steps=16, n_envs=3):
    """A Rollout with random data, and the same data in an SB3 RolloutBuffer."""
    rng = np.random.default_rng(seed)
    obs_space = spaces.Box(-np.inf, np.inf, (OBS,), np.float32)
    act_space = spaces.Box(-1, 1, (ACT,), np.float32)
    buf = RolloutBuffer(n_steps, obs_space, act_space, gamma=0.9, gae_lambda=0.8, n_envs=n_envs)
    ro = Rollout(n_steps, n_envs, OBS, ACT)
    starts = (rng.uniform(size=(n_steps, n_envs)) < 0.2).astype(np.float32)
    starts[0] = 1
    for t in range(n_steps):
        o = rng.normal(size=(n_envs, OBS)).astype(np.float32)
        a = rng.normal(size=(n_envs, ACT)).astype(np.float32)
        r = rng.normal(size=n_envs).astype(np.float32)
        v = rng.normal(size=n_envs).astype(np.float32)
        lp = (rng.normal(size=n_envs) - 2).astype(np.float32)
        buf.add(o, a, r, starts[t], torch.as_tensor(v), torch.as_tensor(lp))
        ro.observations[t], ro.actions[t], ro.rewards[t] = o, a, r
        ro.episode_starts[t], ro.values[t], ro.log_probs[t] = starts[t], v, lp
    last_values = rng.normal(size=n_envs).astype(np.float32)
    dones = np.array([True] + [False] * (n_envs - 1))
    buf.compute_returns_and_advantage(torch.as_tensor(last_values), dones)
    ro.advantages[:], ro.returns[:] = compute_gae(ro.rewards, ro.values, ro.episode_starts,
                                                  last_values, dones, 0.9, 0.8)
    return ro, buf


def assert_params_close(ac, policy, atol=1e-6):
    mine, theirs = ac.state_dict(), policy.state_dict()
    assert list(mine) == list(theirs)
    for k in mine:
        np.testing.assert_allclose(mine[k].numpy(), theirs[k].numpy(), atol=atol, rtol=0, err_msg=k)


def rng_states():
    return torch.get_rng_state(), np.random.get_state()


def set_rng_states(states):
    torch.set_rng_state(states[0])
    np.random.set_state(states[1])


def both(a, b):
    """Run ``a()`` then ``b()`` from the same torch and numpy generator states; they must
    leave the generators in the same state (the same draws were made)."""
    start = rng_states()
    out_a = a()
    after_a = rng_states()
    set_rng_states(start)
    out_b = b()
    assert torch.equal(after_a[0], torch.get_rng_state())
    assert np.array_equal(after_a[1][1], np.random.get_state()[1])
    return out_a, out_b


def logged(model):
    return {k[len("train/"):]: v for k, v in model.logger.name_to_value.items()
            if k.startswith("train/")}


# ------------------------------------------------------------------------------ tests
def test_initial_weights_and_optimizer_match_sb3():
    """Same seed, same initial weights (bit for bit: SB3's construction order and
    orthogonal init), same parameter order, Adam with eps 1e-5."""
    model = sb3_model(seed=3)
    torch.manual_seed(3)
    ac = ActorCritic(OBS, ACT, ARCH, "tanh", learning_rate=1e-3)
    mine, theirs = ac.state_dict(), model.policy.state_dict()
    assert list(mine) == list(theirs)
    for k in mine:
        assert torch.equal(mine[k], theirs[k]), k
    assert [p.shape for p in ac.parameters()] == [p.shape for p in model.policy.parameters()]
    g, sg = ac.optimizer.param_groups[0], model.policy.optimizer.param_groups[0]
    assert (g["eps"], g["lr"], g["betas"]) == (sg["eps"], sg["lr"], sg["betas"]) == (1e-5, 1e-3, (0.9, 0.999))
    # the gains: biases 0, action head tiny, log_std 0
    with torch.no_grad():
        assert float(ac.action_net.weight.abs().max()) < 0.05
        assert float(ac.log_std.abs().max()) == 0.0


def test_rollout_forward_matches_sb3_policy():
    """The numpy forward pass (actions for the same torch noise, values, log-probs) is
    SB3's ``policy(obs)``; the deterministic action is SB3's ``predict``."""
    model = sb3_model(seed=1)
    ac = ActorCritic(OBS, ACT, ARCH, "tanh")
    ac.load_state_dict(model.policy.state_dict())
    with torch.no_grad():
        ac.log_std.fill_(-0.4)
        model.policy.log_std.fill_(-0.4)
    obs = np.random.default_rng(0).normal(size=(5, OBS)).astype(np.float32) * 3
    torch.manual_seed(11)
    a, v, lp = ac.act_np(obs)
    torch.manual_seed(11)
    with torch.no_grad():
        ta, tv, tlp = model.policy(torch.as_tensor(obs))
    np.testing.assert_allclose(a, ta.numpy(), atol=1e-6, rtol=0)
    np.testing.assert_allclose(v, tv.numpy()[:, 0], atol=1e-6, rtol=0)
    np.testing.assert_allclose(lp, tlp.numpy(), atol=1e-6, rtol=0)
    det = np.clip(ac.forward_np(obs)[0], -1, 1)
    np.testing.assert_allclose(det, model.predict(obs, deterministic=True)[0], atol=1e-6, rtol=0)
    # and the torch evaluation used by the update is SB3's evaluate_actions
    act_t = torch.as_tensor(a)
    mine = ac.evaluate_actions(torch.as_tensor(obs), act_t)
    theirs = model.policy.evaluate_actions(torch.as_tensor(obs), act_t)
    for m, t in zip(mine, theirs):
        assert torch.equal(m.flatten(), t.flatten())


def test_gae_matches_sb3():
    """Advantages and returns are SB3's compute_returns_and_advantage, bit for bit
    (episode starts inside the rollout, a done last step in env 0)."""
    ro, buf = fill_rollout()
    np.testing.assert_array_equal(ro.advantages, buf.advantages)
    np.testing.assert_array_equal(ro.returns, buf.returns)
    assert np.abs(ro.advantages).max() > 0.1


def _old_log_probs(ro, buf, ac, scale=0.2, seed=1):
    """Old log-probs: the policy's own, moved by noise of ``scale`` (so that the ratio is
    clipped for some samples and the KL starts small)."""
    with torch.no_grad():
        _, lp, _ = ac.evaluate_actions(torch.as_tensor(ro.observations.reshape(-1, OBS)),
                                       torch.as_tensor(ro.actions.reshape(-1, ACT)))
    rng = np.random.default_rng(seed)
    ro.log_probs[:] = (lp.numpy().reshape(ro.log_probs.shape)
                       + rng.normal(size=ro.log_probs.shape) * scale).astype(np.float32)
    buf.log_probs[:] = ro.log_probs
    return ro, buf


@pytest.mark.parametrize("n_epochs,batch_size,target_kl", [(1, 48, None), (4, 17, None),
                                                          (5, 10, 0.02)])
def test_update_matches_sb3(n_epochs, batch_size, target_kl):
    """One whole PPO.train on the same weights and rollout: the logged losses and
    statistics and every parameter afterwards (same minibatch order: numpy's global
    generator seeded alike). (1, 48): a single minibatch of the whole rollout; (4, 17):
    several epochs of shuffled minibatches with a short last one; target_kl: the early
    stop."""
    ro, buf = fill_rollout(n_steps=16, n_envs=3)
    model = sb3_model(n_envs=3, n_steps=16, seed=2, n_epochs=n_epochs, batch_size=batch_size,
                      target_kl=target_kl, ent_coef=0.05, max_grad_norm=0.3, plain=True)
    model.rollout_buffer = buf
    s = PPOSettings.from_kwargs({"n_steps": 16, "n_epochs": n_epochs, "batch_size": batch_size,
                                 "target_kl": target_kl, "ent_coef": 0.05, "max_grad_norm": 0.3,
                                 "learning_rate": 1e-3, "policy_kwargs": {"net_arch": ARCH}}, 3)
    ac = ActorCritic(OBS, ACT, ARCH, "tanh", learning_rate=1e-3)
    ac.load_state_dict(model.policy.state_dict())
    _old_log_probs(ro, buf, ac)
    before = copy.deepcopy(ac.state_dict())
    np.random.seed(5)
    model.train()
    np.random.seed(5)
    stats = ppo_update(ac, ro, s)
    theirs = logged(model)
    for k in ("policy_gradient_loss", "value_loss", "entropy_loss", "approx_kl", "clip_fraction",
              "loss", "explained_variance", "std"):
        assert stats[k] == pytest.approx(theirs[k], abs=1e-6), k
    assert 0.0 < stats["clip_fraction"] < 1.0  # the clipped branch of the surrogate is exercised
    assert stats["n_updates"] == model._n_updates
    if target_kl is not None:
        assert stats["n_updates"] < n_epochs  # stopped early
    assert_params_close(ac, model.policy)
    moved = max(float((ac.state_dict()[k] - before[k]).abs().max()) for k in before)
    assert moved > 5e-4
    # Adam's moments too
    for (pa, pb) in zip(ac.parameters(), model.policy.parameters()):
        sa, sb = ac.optimizer.state[pa], model.policy.optimizer.state[pb]
        np.testing.assert_allclose(sa["exp_avg"].numpy(), sb["exp_avg"].numpy(), atol=1e-6, rtol=0)


def test_update_order_matters():
    """The comparison above is sensitive to the minibatch order: another permutation gives
    other parameters (so equal orders are what makes them equal)."""
    ro, buf = fill_rollout(n_steps=16, n_envs=3)
    s = PPOSettings.from_kwargs({"n_steps": 16, "n_epochs": 3, "batch_size": 10,
                                 "learning_rate": 1e-3, "policy_kwargs": {"net_arch": ARCH}}, 3)
    torch.manual_seed(0)
    a = ActorCritic(OBS, ACT, ARCH, learning_rate=1e-3)
    _old_log_probs(ro, buf, a)
    b = copy.deepcopy(a)
    np.random.seed(5)
    ppo_update(a, ro, s)
    np.random.seed(6)
    ppo_update(b, ro, s)
    diff = max(float((a.state_dict()[k] - b.state_dict()[k]).abs().max()) for k in a.state_dict())
    assert diff > 1e-5


def test_normalizer_matches_floored_vecnormalize():
    """The same stream into ObsNormalizer and FlooredVecNormalize's statistics: the same
    mean, var and count, the same normalised (clipped, floored) float32 observations."""
    venv = FlooredVecNormalize(DummyVecEnv([lambda: ToyEnv()]), norm_obs=True, norm_reward=False,
                               clip_obs=5.0)
    norm = ObsNormalizer(OBS, clip_obs=5.0, std_floor=0.01)
    rng = np.random.default_rng(0)
    clipped = floored = False
    for t in range(50):
        x = (rng.normal(size=(3, OBS)) * [1, 10, 0.1, 0] + [0, 3, 0, 7]).astype(np.float32)
        if t == 7:
            x[0, 0] = 1e3  # an outlier: clipped at +-5
        venv.obs_rms.update(x)
        norm.update(x)
        np.testing.assert_array_equal(norm.mean, venv.obs_rms.mean)
        np.testing.assert_array_equal(norm.var, venv.obs_rms.var)
        assert norm.count == venv.obs_rms.count
        probe = np.concatenate([x, x * 3 - 1]).astype(np.float32)
        out = norm.normalize(probe)
        ref = venv.normalize_obs(probe)
        assert out.dtype == ref.dtype == np.float32
        np.testing.assert_array_equal(out, ref)
        clipped |= bool((np.abs(out) == 5.0).any())
        floored |= bool((norm._std == 0.01).any())
    assert clipped and floored


def test_timeout_bootstrap_and_terminal_observations():
    """On a truncation the stored reward is task + gamma * V(normalised terminal obs); on a
    termination and elsewhere it is the task reward; the raw next state of an ended
    transition is the terminal observation, not the reset one."""
    eng = lean_engine(n_envs=2, n_steps=12, horizon=5, term_at=(3, None))
    norms = []  # the normaliser after each step (it normalised that step's terminal obs)
    assert eng.collect_rollout(lambda: norms.append(copy.deepcopy(eng.norm)) or True)
    ro = eng.rollout
    # env 0 terminates at its 3rd step (never truncated), env 1 is truncated every 5th step
    assert ro.dones[:, 0].sum() == 4 and ro.dones[:, 1].sum() == 2
    extra = ro.rewards - ro.task_rewards
    assert np.all(extra[:, 0] == 0)
    for t in range(12):
        if ro.dones[t, 1]:
            _, v = eng.ac.forward_np(norms[t].normalize(ro.raw_next_obs[t, 1][None]), mean=False)
            assert abs(extra[t, 1]) > 1e-4
            assert extra[t, 1] == pytest.approx(0.99 * v[0], abs=1e-5)
            assert not np.allclose(ro.raw_next_obs[t, 1], ro.raw_obs[t + 1, 1])
        else:
            assert extra[t, 1] == 0
            if t + 1 < 12:
                np.testing.assert_array_equal(ro.raw_next_obs[t, 1], ro.raw_obs[t + 1, 1])
    # episode starts follow the dones (shifted by one step), the first step starts one
    np.testing.assert_array_equal(ro.episode_starts[1:], ro.dones[:-1].astype(np.float32))
    assert np.all(ro.episode_starts[0] == 1)


def test_constant_intrinsic_reward_is_added_before_gae():
    """A constant intrinsic reward c with w_task 0.5 changes the stored rewards to
    0.5 * task + bootstrap + c, and returns and advantages are GAE of those."""
    base = lean_engine(n_steps=10)
    assert base.collect_rollout()
    eng = lean_engine(n_steps=10, intrinsic=ConstantReward(2.0), w_task=0.5, w_intrinsic=1.0)
    assert eng.collect_rollout()
    a, b = base.rollout, eng.rollout
    np.testing.assert_array_equal(a.task_rewards, b.task_rewards)  # same rollout (seeded)
    np.testing.assert_allclose(b.rewards, a.rewards - 0.5 * a.task_rewards + 2.0, atol=1e-5)
    _, last_v = eng.ac.forward_np(eng._last_obs, mean=False)
    adv, ret = compute_gae(b.rewards, b.values, b.episode_starts, last_v, eng._last_starts,
                           0.99, 0.95)
    np.testing.assert_array_equal(b.advantages, adv)
    np.testing.assert_array_equal(b.returns, ret)
    assert (b.returns - a.returns).min() > 0.5  # the bonus raised every return


@pytest.mark.parametrize("reward", ["recorder", "constant"])
def test_two_iterations_match_sb3(reward):
    """Two whole iterations (rollout with truncations and terminations, intrinsic reward
    trained on the episodes completed so far, GAE, update) of LeanPPO and of misc's
    MISCPPO from the same seed: the same rollout data, the same episodes handed to the
    estimator, the same parameters after each update."""
    make = (lambda: Recorder()) if reward == "recorder" else (lambda: ConstantReward(0.7))
    kw = dict(n_envs=2, n_steps=9, horizon=5, term_at=(4, None), seed=4, w_task=0.5,
              n_epochs=3, batch_size=6)
    ri_s, ri_l = make(), make()
    model = sb3_model(intrinsic=ri_s, **kw)
    eng = lean_engine(intrinsic=ri_l, **kw)
    assert_params_close(eng.ac, model.policy, atol=0)
    for it in range(2):
        buf, ok = both(lambda: sb3_collect(model), eng.collect_rollout)
        assert ok
        ro = eng.rollout
        for name in ("observations", "actions", "values", "log_probs", "rewards", "advantages",
                     "returns"):
            np.testing.assert_allclose(getattr(ro, name), getattr(buf, name), atol=2e-5, rtol=0,
                                       err_msg=f"iteration {it}: {name}")
        np.testing.assert_array_equal(ro.episode_starts, buf.episode_starts)
        np.testing.assert_allclose(ro.raw_next_obs, buf.raw_next_obs, atol=2e-5, rtol=0)
        np.testing.assert_allclose(ro.env_actions, buf.env_actions, atol=2e-5, rtol=0)
        np.testing.assert_array_equal(ro.dones, buf.step_dones)
        both(model.train, eng.train)
        assert_params_close(eng.ac, model.policy, atol=2e-5)
    if reward == "recorder":
        assert len(ri_l.calls) == len(ri_s.calls) >= 2
        for (tl, al), (ts, as_) in zip(ri_l.calls, ri_s.calls):
            np.testing.assert_allclose(tl, ts, atol=2e-5, rtol=0)
            np.testing.assert_allclose(al, as_, atol=2e-5, rtol=0)
        assert {c[0].shape[1] for c in ri_l.calls} == {5, 6}  # lengths 4 and 5 (+1 states)


def test_rollouts_are_deterministic_for_a_seed():
    """The same seed gives the same rollout bit for bit; another seed another one."""
    def run(seed):
        eng = lean_engine(n_steps=12, seed=seed, intrinsic=Recorder(), w_task=0.5)
        assert eng.collect_rollout()
        eng.train()
        assert eng.collect_rollout()
        return eng.rollout, eng.ac.state_dict()

    (a, pa), (b, pb), (c, _) = run(0), run(0), run(1)
    for name in ("observations", "actions", "rewards", "values", "log_probs", "advantages"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert not np.array_equal(getattr(a, name), getattr(c, name)), name
    for k in pa:
        assert torch.equal(pa[k], pb[k])


def test_settings():
    """The paper's settings are read as SB3's; the batch is clamped to the rollout;
    what the engine does not implement is refused."""
    s = PPOSettings.from_kwargs(PAPER_PPO, n_envs=3)
    assert (s.batch_size, s.n_steps, s.n_epochs, s.ent_coef, s.gae_lambda) == (3072, 1024, 20, 5e-3, 0.95)
    assert s.net_arch == {"pi": [128, 64], "vf": [128, 64]} and s.activation_fn == "tanh"
    assert s.vf_coef == 0.5 and s.normalize_advantage and s.target_kl is None
    assert PPOSettings.from_kwargs({"net_arch": [32]}).net_arch == {"pi": [32], "vf": [32]}
    assert PPOSettings.from_kwargs({}).net_arch == {"pi": [64, 64], "vf": [64, 64]}
    for bad in ({"clip_range_vf": 0.2}, {"use_sde": True}, {"policy": "CnnPolicy"},
                {"learning_rate": "lin_3e-4"}, {"policy_kwargs": {"squash_output": True}},
                {"foo": 1}):
        with pytest.raises(UnsupportedSetting):
            PPOSettings.from_kwargs(bad)
    with pytest.raises(ValueError):
        PPOSettings.from_kwargs({"n_epochs": 0})
