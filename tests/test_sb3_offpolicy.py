"""MISC inside SB3's off-policy algorithms: rewards reach the critic, HER, VecNormalize,
estimator training, the paper's DDPG additions (action L2, random-action mix), saving.

A tiny goal-conditioned Dict env (``TinyGoalEnv``: a 2-d gripper that pushes a 2-d object
when it touches it, goal = object position) and a flat-Box variant keep every test fast.
"""
import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from bullet_envs.layout import ObsLayout
from misc.rewards import ConstantReward, IntrinsicReward
from misc.sb3.buffers import (
    EpisodePriorityReplayBuffer,
    IntrinsicDictReplayBuffer,
    IntrinsicHerReplayBuffer,
    IntrinsicReplayBuffer,
)
from misc.sb3.offpolicy import PAPER_DDPG, PAPER_SAC, MISCDDPG, MISCSAC, MISCTD3, make_offpolicy_model
from misc.run.wrappers import ClipObservation, ZeroGoalWrapper

HORIZON = 5


class TinyGoalEnv(gym.Env):
    """observation = [grip_x, grip_y, obj_x, obj_y]; achieved_goal = object; sparse -1/0."""

    obs_layout = ObsLayout((("grip_pos", 2), ("object_pos", 2)))
    obs_key = "observation"

    def __init__(self):
        box = lambda n: spaces.Box(-10, 10, (n,), np.float32)  # noqa: E731
        self.observation_space = spaces.Dict(observation=box(4), achieved_goal=box(2), desired_goal=box(2))
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)

    def _obs(self):
        return dict(observation=self.s.copy(), achieved_goal=self.s[2:].copy(), desired_goal=self.g.copy())

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.s = self.np_random.uniform(-0.3, 0.3, 4).astype(np.float32)
        self.g = self.np_random.uniform(-0.3, 0.3, 2).astype(np.float32)
        return self._obs(), {}

    def compute_reward(self, achieved_goal, desired_goal, info):
        return -(np.linalg.norm(achieved_goal - desired_goal, axis=-1) > 0.05).astype(np.float32)

    def step(self, action):
        a = 0.1 * np.clip(action, -1, 1).astype(np.float32)
        self.s[:2] += a
        if np.linalg.norm(self.s[:2] - self.s[2:]) < 0.2:
            self.s[2:] += a
        r = float(self.compute_reward(self.s[2:], self.g, {}))
        return self._obs(), r, False, False, {"is_success": r == 0.0}


class TinyFlatEnv(gym.Env):
    """Box version: obs = [grip_x, grip_y, obj_x, obj_y], reward = -|grip|^2 (small, dense)."""

    obs_layout = TinyGoalEnv.obs_layout
    obs_key = None

    def __init__(self):
        self.observation_space = spaces.Box(-10, 10, (4,), np.float32)
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.s = self.np_random.uniform(-0.3, 0.3, 4).astype(np.float32)
        return self.s.copy(), {}

    def step(self, action):
        self.s[:2] += 0.1 * np.clip(action, -1, 1).astype(np.float32)
        return self.s.copy(), -0.1 * float(np.sum(self.s[:2] ** 2)), False, False, {"is_success": False}


gym.register("TestTinyGoal-v0", entry_point=TinyGoalEnv, max_episode_steps=HORIZON)
gym.register("TestTinyFlat-v0", entry_point=TinyFlatEnv, max_episode_steps=HORIZON)


def venv(env_id="TestTinyGoal-v0", n=1, seed=0):
    v = DummyVecEnv([lambda: gym.make(env_id)] * n)
    v.seed(seed)
    return v


class RecordingReward(IntrinsicReward):
    """Records what it was given; reward 0.5; update returns fixed statistics."""

    def __init__(self):
        self.seen_obs, self.updates = [], []

    def reward(self, obs, next_obs, actions=None):
        self.seen_obs.append(np.array(obs))
        return np.full(len(obs), 0.5, np.float32)

    def update(self, trajectories, traj_actions=None):
        if self.frozen:
            return {}
        self.updates.append((trajectories.shape, traj_actions.shape))
        return {"mi_estimate": 0.25, "mi_loss": -0.25}


SMALL = dict(buffer_size=2000, batch_size=32, learning_starts=10_000, gradient_steps=1, train_freq=1,
             mi_batch_episodes=4, device="cpu")


def collect(model, steps):
    """Fill the buffer with warm-up (uniform random) actions only: no training happens."""
    model.learn(steps)
    return model


# -- the intrinsic reward reaches the critic ---------------------------------------------

def test_constant_intrinsic_shifts_critic_target_exactly():
    """Same networks, same sampled batch: the Bellman target moves by w_intrinsic * 1."""
    model = collect(make_offpolicy_model("ddpg", venv("TestTinyFlat-v0"), intrinsic=ConstantReward(1.0),
                                         w_intrinsic=1.0, **SMALL), 100)
    buf = model.replay_buffer
    targets = {}
    for w_intrinsic in (0.0, 1.0, 3.0):
        buf.w_intrinsic = w_intrinsic
        np.random.seed(123)
        targets[w_intrinsic] = model.compute_critic_target(buf.sample(64))
    assert th.allclose(targets[1.0] - targets[0.0], th.ones(64, 1), atol=1e-5)
    assert th.allclose(targets[3.0] - targets[0.0], th.full((64, 1), 3.0), atol=1e-5)


@pytest.mark.parametrize("algo", ["ddpg", "sac"])
def test_constant_intrinsic_raises_learned_q_by_one_over_one_minus_gamma(algo):
    """Train the critic on identical data with w_intrinsic = 1 and w_intrinsic = 0: with gamma = 0.5 and
    time-limit bootstrapping, Q must be larger by 1 / (1 - gamma) = 2. The targets move
    once per train() call (the original's schedule), so the 200 gradient steps are spread
    over 50 calls: 50 target updates let the bootstrapped values converge."""
    q = {}
    for w_intrinsic in (0.0, 1.0):
        model = make_offpolicy_model(algo, venv("TestTinyFlat-v0"), intrinsic=ConstantReward(1.0), w_intrinsic=w_intrinsic,
                                     gamma=0.5, tau=0.2, learning_rate=3e-3,
                                     **{**SMALL, "batch_size": 64}, seed=3)
        collect(model, 200)
        for _ in range(50):
            model.train(gradient_steps=4, batch_size=64)
        obs = th.as_tensor(model.replay_buffer.observations[:200, 0])
        act = th.as_tensor(model.replay_buffer.actions[:200, 0])
        with th.no_grad():
            q[w_intrinsic] = model.critic(obs, act)[0].mean().item()
    diff = q[1.0] - q[0.0]
    assert 1.8 < diff < 2.2, q


# -- HER and VecNormalize ----------------------------------------------------------------------

def test_her_relabelled_rewards_get_the_intrinsic_term():
    v = venv()
    model = collect(make_offpolicy_model("ddpg", v, intrinsic=ConstantReward(1.0), her=True,
                                         her_kwargs=dict(n_sampled_goal=4), **SMALL), 60)
    buf = model.replay_buffer
    assert isinstance(buf, IntrinsicHerReplayBuffer)
    s = buf.sample(400)
    task = TinyGoalEnv().compute_reward(s.next_observations["achieved_goal"].numpy(),
                                        s.observations["desired_goal"].numpy(), {})
    assert np.allclose(s.rewards.numpy()[:, 0], task + 1.0)
    assert (task == 0).mean() > 0.3            # relabelled goals were actually reached
    assert buf.last_intrinsic_stats["mean"] == 1.0
    buf.w_intrinsic = 0.0
    np.random.seed(0)
    assert set(np.unique(buf.sample(100).rewards.numpy())) <= {-1.0, 0.0}


@pytest.mark.parametrize("her", [False, True])
def test_intrinsic_sees_raw_observations_under_vecnormalize(her):
    v = VecNormalize(venv(n=2), norm_obs=True, norm_reward=False, clip_obs=5.0)
    rec = RecordingReward()
    model = collect(make_offpolicy_model("td3", v, intrinsic=rec, her=her, **SMALL), 60)
    assert model._vec_normalize_env is v and v.obs_rms["observation"].count > 10
    rec.seen_obs.clear()
    s = model.replay_buffer.sample(64, env=v)
    raw = np.concatenate(rec.seen_obs)                    # what the estimator was given
    stored = model.replay_buffer.observations["observation"][:30].reshape(-1, 4)
    # every row is a stored raw observation ...
    assert all(np.any(np.all(np.isclose(stored, r), axis=1)) for r in raw)
    # ... and the policy batch holds exactly its normalised version
    assert np.allclose(s.observations["observation"].numpy(), v.normalize_obs({"observation": raw,
                       "achieved_goal": np.zeros((64, 2)), "desired_goal": np.zeros((64, 2))})["observation"],
                       atol=1e-5)
    assert np.abs(raw).max() <= 2.0 and not np.allclose(raw, s.observations["observation"].numpy())


# -- estimator training and logging ------------------------------------------------------------

def test_train_updates_the_estimator_on_whole_episodes_and_logs():
    rec = RecordingReward()
    model = collect(make_offpolicy_model("ddpg", venv(), intrinsic=rec, mi_updates_per_step=2,
                                         **{**SMALL, "mi_batch_episodes": 3}), 20)
    model.train(gradient_steps=5, batch_size=16)
    assert rec.updates == [((3, HORIZON + 1, 4), (3, HORIZON, 2))] * 10
    logged = model.logger.name_to_value
    assert logged["misc/mi_estimate"] == 0.25 and logged["misc/mi_loss"] == -0.25
    assert logged["misc/mi_reward_mean"] == 0.5 and logged["misc/mi_reward_std"] == 0.0

    rec.freeze()
    model.train(gradient_steps=5, batch_size=16)
    assert len(rec.updates) == 10                         # a frozen estimator is not trained


def test_fractional_mi_updates_per_step():
    rec = RecordingReward()
    model = collect(make_offpolicy_model("sac", venv(), intrinsic=rec, mi_updates_per_step=0.25, **SMALL), 20)
    for _ in range(8):
        model.train(gradient_steps=1, batch_size=16)
    assert len(rec.updates) == 2


def test_learn_end_to_end_trains_estimator_during_learning():
    rec = RecordingReward()
    kw = {**PAPER_DDPG, **SMALL, "learning_starts": 10, "train_freq": (1, "episode"), "gradient_steps": 2,
          "net_arch": [16, 16]}
    model = make_offpolicy_model("ddpg", venv(), intrinsic=rec, **kw)
    model.learn(40)
    assert len(rec.updates) >= 10 and model._n_updates == len(rec.updates)


# -- the paper's DDPG additions ----------------------------------------------------------------

def test_action_l2_penalty_in_actor_loss():
    model = collect(make_offpolicy_model("ddpg", venv("TestTinyFlat-v0"), action_l2=0.7, **SMALL), 20)
    obs = model.replay_buffer.sample(32).observations
    loss, pen = model.compute_actor_loss(obs)
    model.action_l2 = 0.0
    loss0, pen0 = model.compute_actor_loss(obs)
    a = model.actor(obs)
    assert th.allclose(pen, (a ** 2).mean()) and th.allclose(loss - loss0, 0.7 * pen)


def test_action_l2_penalty_shrinks_actions_in_training():
    pens = {}
    for l2 in (0.0, 50.0):
        model = collect(make_offpolicy_model("ddpg", venv("TestTinyFlat-v0"), action_l2=l2, seed=1,
                                             learning_rate=3e-3, **SMALL), 50)
        model.train(gradient_steps=150, batch_size=32)
        with th.no_grad():
            pens[l2] = model.compute_actor_loss(model.replay_buffer.sample(256).observations)[1].item()
    assert pens[50.0] < 0.1 * pens[0.0], pens


@pytest.mark.parametrize("eps", [0.0, 0.3, 1.0])
def test_random_action_mix(eps):
    v = venv("TestTinyFlat-v0", n=4)
    model = make_offpolicy_model("ddpg", v, random_eps=eps, **{**SMALL, "learning_starts": 0})
    model._last_obs = v.reset()
    greedy, _ = model.predict(model._last_obs, deterministic=True)
    np.random.seed(0)
    acts = np.stack([model._sample_action(0, None, 4)[1] for _ in range(500)])    # (500, 4, 2)
    differs = np.any(np.abs(acts - greedy[None]) > 1e-6, axis=-1)
    assert abs(differs.mean() - eps) < 0.05
    if eps == 1.0:
        assert np.allclose(acts.std(), 1 / np.sqrt(3), atol=0.03)     # uniform on [-1, 1]


def test_random_eps_with_gaussian_noise_before_the_mix():
    model = make_offpolicy_model("ddpg", venv("TestTinyFlat-v0"), random_eps=0.3, noise=0.2,
                                 **{**SMALL, "learning_starts": 0})
    model._last_obs = model.env.reset()
    greedy, _ = model.predict(model._last_obs, deterministic=True)
    np.random.seed(0)
    acts = np.concatenate([model._sample_action(0, model.action_noise, 1)[1] for _ in range(2000)])
    assert np.abs(greedy).max() < 0.5                   # so that clipping at +-1 hardly matters
    # mixture: 70 % greedy + N(0, 0.2^2), 30 % uniform on [-1, 1]
    msd = ((acts - greedy) ** 2).mean(axis=0)
    expected = 0.7 * 0.2 ** 2 + 0.3 * (1 / 3 + greedy[0] ** 2)
    assert np.allclose(msd, expected, rtol=0.1), (msd, expected)
    assert (np.abs(acts - greedy) > 0).all()


# -- construction --------------------------------------------------------------------------------

def test_make_offpolicy_model_paper_presets():
    m = make_offpolicy_model("ddpg", venv(), **{**PAPER_DDPG, "buffer_size": 1000})
    assert isinstance(m, MISCDDPG) and isinstance(m.replay_buffer, IntrinsicDictReplayBuffer)
    assert m.policy_kwargs["net_arch"] == [256, 256, 256] and m.policy_kwargs["n_critics"] == 1
    assert [l.out_features for l in m.actor.mu if isinstance(l, th.nn.Linear)] == [256, 256, 256, 2]
    assert (m.tau, m.gamma, m.batch_size, m.gradient_steps) == (0.05, 0.98, 256, 40)
    assert (m.action_l2, m.random_eps, m.policy_delay, m.target_policy_noise) == (1.0, 0.3, 1, 0.0)
    assert np.allclose(m.action_noise._sigma, 0.2)
    assert m.train_freq.frequency == 2 and m.train_freq.unit.value == "episode"

    m = make_offpolicy_model("ddpg", venv(n=2), **{**PAPER_DDPG, "buffer_size": 1000})
    assert m.train_freq.frequency == HORIZON and m.train_freq.unit.value == "step"   # 2 episodes in all
    m = make_offpolicy_model("ddpg", venv(n=4), **{**PAPER_DDPG, "buffer_size": 1000, "train_freq": [3, "episode"]})
    assert m.train_freq.frequency == HORIZON and m.train_freq.unit.value == "step"   # lists (YAML) work too

    s = make_offpolicy_model("sac", venv("TestTinyFlat-v0"), **{**PAPER_SAC, "buffer_size": 1000})
    assert isinstance(s, MISCSAC) and isinstance(s.replay_buffer, IntrinsicReplayBuffer)
    t = make_offpolicy_model("td3", venv(), her=True, **SMALL)
    assert isinstance(t, MISCTD3) and isinstance(t.replay_buffer, IntrinsicHerReplayBuffer)


def test_make_offpolicy_model_rejects_bad_input():
    with pytest.raises(ValueError, match="choices"):
        make_offpolicy_model("ppo", venv())
    with pytest.raises(ValueError, match="goal-conditioned"):
        make_offpolicy_model("ddpg", venv("TestTinyFlat-v0"), her=True)
    with pytest.raises(ValueError, match="HER"):
        make_offpolicy_model("ddpg", venv(), her=True, priority_reward=ConstantReward())
    with pytest.raises(ValueError, match="not supported for SAC"):
        make_offpolicy_model("sac", venv(), action_l2=1.0)
    with pytest.raises(ValueError, match="random_eps"):
        make_offpolicy_model("ddpg", venv(), random_eps=1.5)


class TablePriority(ConstantReward):
    def episode_priority(self, traj, acts):
        return float(np.abs(traj[-1, 2:] - traj[0, 2:]).sum())     # how far the object moved


def test_misc_p_model_trains_on_task_reward_with_priority_buffer():
    model = make_offpolicy_model("ddpg", venv(), priority_reward=TablePriority(), **{**SMALL, "learning_starts": 10})
    assert isinstance(model.replay_buffer, EpisodePriorityReplayBuffer)
    model.learn(60)
    s = model.replay_buffer.sample(64)
    assert set(np.unique(s.rewards.numpy())) <= {-1.0, 0.0}
    assert model.replay_buffer.n_complete_episodes() == 60 // HORIZON


# -- saving and loading --------------------------------------------------------------------------

def test_save_load_requires_the_estimator_back(tmp_path):
    model = collect(make_offpolicy_model("ddpg", venv(), intrinsic=ConstantReward(1.0), **SMALL), 20)
    model.save(tmp_path / "m.zip")
    model.save_replay_buffer(tmp_path / "rb.pkl")

    bare = MISCDDPG.load(tmp_path / "m.zip", env=venv())
    bare.load_replay_buffer(tmp_path / "rb.pkl")
    with pytest.raises(RuntimeError, match="intrinsic"):
        bare.train(gradient_steps=1, batch_size=8)

    est = ConstantReward(2.0)
    loaded = MISCDDPG.load(tmp_path / "m.zip", env=venv(), intrinsic=est)
    loaded.load_replay_buffer(tmp_path / "rb.pkl")       # the pickle holds no estimator ...
    assert loaded.replay_buffer.intrinsic is est           # ... the loader re-attaches it
    loaded.replay_buffer.intrinsic = None                  # and train() does it too
    loaded.set_logger(model.logger)
    loaded.train(gradient_steps=1, batch_size=8)
    assert loaded.replay_buffer.intrinsic is est
    r = loaded.replay_buffer.sample(16).rewards
    task = r - 2.0
    assert set(np.unique(task.numpy())) <= {-1.0, 0.0}
    assert (loaded.policy_delay, loaded.action_l2, loaded.policy_kwargs["n_critics"]) == (1, 0.0, 1)


# -- wrappers ------------------------------------------------------------------------------------------

def test_zero_goal_wrapper_hides_goal_keeps_true_task_reward():
    env = ZeroGoalWrapper(gym.make("TestTinyGoal-v0"))
    obs, info = env.reset(seed=0)
    true_goal = env.unwrapped.g.copy()
    assert np.all(obs["desired_goal"] == 0) and np.allclose(info["true_desired_goal"], true_goal)
    assert env.observation_space.contains(obs)
    # put the object on the goal: the reward is computed with the true goal
    env.unwrapped.s[2:] = true_goal
    env.unwrapped.s[:2] = true_goal + 1.0
    obs, r, *_, info = env.step(np.zeros(2, np.float32))
    assert r == 0.0 and info["is_success"] and np.all(obs["desired_goal"] == 0)
    assert env.compute_reward(true_goal, true_goal, {}) == 0.0
    assert env.compute_reward(np.zeros(2), true_goal + 1, {}) == -1.0
    v = DummyVecEnv([lambda: ZeroGoalWrapper(gym.make("TestTinyGoal-v0"))])
    assert v.env_method("compute_reward", true_goal[None], true_goal[None], [{}], indices=[0])[0] == 0.0
    with pytest.raises(ValueError, match="Dict"):
        ZeroGoalWrapper(gym.make("TestTinyFlat-v0"))


def test_clip_observation():
    env = ClipObservation(gym.make("TestTinyGoal-v0"), -0.1, 0.1)
    obs, _ = env.reset(seed=0)
    assert all(np.abs(v).max() <= 0.1 for v in obs.values())
    assert env.observation_space["observation"].high.max() == np.float32(0.1)
    with pytest.raises(ValueError):
        ClipObservation(gym.make("TestTinyGoal-v0"), 1.0, -1.0)


# -- the real envs (skipped until they can be made) -------------------------------------------------------

@pytest.mark.parametrize("her", [False, True])
def test_fetch_push_integration(her):
    try:
        import bullet_envs  # noqa: F401
        env = gym.make("bullet_envs/FetchPush-v1")
        env.reset(seed=0)
    except Exception as exc:  # the env is being built by another helper
        pytest.skip(f"bullet_envs/FetchPush-v1 cannot be made yet: {exc!r}")
    v = VecNormalize(DummyVecEnv([lambda: ZeroGoalWrapper(ClipObservation(env))]), norm_reward=False, clip_obs=5.0)
    kw = {**PAPER_DDPG, "buffer_size": 2000, "batch_size": 32, "gradient_steps": 2, "mi_batch_episodes": 4,
          "net_arch": [32, 32], "device": "cpu"}
    model = make_offpolicy_model("ddpg", v, intrinsic=ConstantReward(1.0), w_task=0.0, her=her, **kw)
    model.learn(150)
    traj, acts = model.replay_buffer.sample_episodes(4)
    assert traj.shape == (4, 51, 25) and acts.shape == (4, 50, 4)
    assert th.allclose(model.replay_buffer.sample(32, env=v).rewards, th.ones(32, 1))


def test_priority_estimator_reattached_after_loading_buffer(tmp_path):
    model = make_offpolicy_model("ddpg", venv(), priority_reward=TablePriority(), **{**SMALL, "learning_starts": 10})
    model.learn(23)                                    # ends mid-episode
    model.save(tmp_path / "m.zip")
    model.save_replay_buffer(tmp_path / "rb.pkl")
    with pytest.raises(ValueError, match="priority_reward"):
        MISCDDPG.load(tmp_path / "m.zip", env=venv())
    prio = TablePriority()
    loaded = MISCDDPG.load(tmp_path / "m.zip", env=venv(), priority_reward=prio)
    loaded.load_replay_buffer(tmp_path / "rb.pkl")
    assert loaded.replay_buffer.priority_reward is prio
    loaded.learn(20, reset_num_timesteps=False)        # collection resumes after an env reset
    rb = loaded.replay_buffer
    starts, envs = rb._episode_starts()
    assert np.all(rb.ep_length[starts, envs] == HORIZON) and rb.n_complete_episodes() == 8


def test_with_the_real_misc_reward():
    """MISCReward on the tiny env: trained by train(), its reward is what the buffer adds,
    and it gives MISC-p priorities of stored episodes."""
    from misc.estimators.objective import Objective
    from misc.rewards.misc_reward import MISCReward

    est = MISCReward(Objective.parse("grip_pos:object_pos", TinyGoalEnv.obs_layout), alpha=50.0)
    model = collect(make_offpolicy_model("ddpg", venv(), intrinsic=est, w_task=0.0, **SMALL), 40)
    model.train(gradient_steps=3, batch_size=16)
    assert est.n_updates == 3
    buf = model.replay_buffer
    np.random.seed(5)
    s = buf.sample(32)
    np.random.seed(5)
    inds = np.random.randint(0, buf.size(), size=32)
    env_inds = np.random.randint(0, 1, size=32)
    want = est.reward(buf.observations["observation"][inds, env_inds],
                      buf.next_observations["observation"][inds, env_inds])
    assert np.allclose(s.rewards.numpy()[:, 0], want, atol=1e-6)
    assert "misc/mi_estimate" in model.logger.name_to_value

    pmodel = make_offpolicy_model("ddpg", venv(), priority_reward=est.freeze(), **SMALL)
    collect(pmodel, 20)
    assert pmodel.replay_buffer.n_complete_episodes() == 4
    assert np.all(pmodel.replay_buffer.ep_priority >= 0)
