"""The original (baselines HER) training schedule in the SB3 engine: one target update per
train() call, the Bellman target clip, the normaliser's std floor, raw terminal
observations in the replay buffer, frozen estimators that keep their settings, and the
MI reward of ``action`` objectives on static goal states."""
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from bullet_envs.layout import ObsLayout
from misc.rewards import ConstantReward
from misc.sb3.offpolicy import PAPER_DDPG, PAPER_SAC, MISCDDPG, MISCSAC, MISCTD3, make_offpolicy_model
from misc.sb3.onpolicy import RawTerminalObservation
from misc.run.wrappers import FlooredVecNormalize

HORIZON = 5


class FlatEnv(gym.Env):
    """obs = [grip_x, grip_y, obj_x, obj_y], reward -0.1 |grip|^2."""

    obs_layout = ObsLayout((("grip_pos", 2), ("object_pos", 2)))
    obs_key = None

    def __init__(self):
        self.observation_space = spaces.Box(-1000, 1000, (4,), np.float32)
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.s = self.np_random.uniform(-0.3, 0.3, 4).astype(np.float32)
        self.t = 0
        return self.s.copy(), {}

    def step(self, action):
        self.s[:2] += 0.1 * np.clip(action, -1, 1).astype(np.float32)
        self.t += 1
        return self.s.copy(), -0.1 * float(np.sum(self.s[:2] ** 2)), False, False, {}


class JumpEnv(FlatEnv):
    """FlatEnv whose last state of an episode jumps far away (obj = 100 + noise): the
    normalised terminal observation is clipped, so un-normalising it cannot recover it."""

    def step(self, action):
        obs, r, term, trunc, info = super().step(action)
        if self.t == HORIZON:
            self.s[2:] = 100.0 + self.np_random.uniform(0, 1, 2).astype(np.float32)
            obs = self.s.copy()
        return obs, r, term, trunc, info


gym.register("TestScheduleFlat-v0", entry_point=FlatEnv, max_episode_steps=HORIZON)
gym.register("TestScheduleJump-v0", entry_point=JumpEnv, max_episode_steps=HORIZON)

SMALL = dict(buffer_size=2000, batch_size=32, learning_starts=10_000, gradient_steps=1, train_freq=1,
             mi_batch_episodes=4, net_arch=[16, 16], device="cpu")


def venv(env_id="TestScheduleFlat-v0", n=1, seed=0):
    v = DummyVecEnv([lambda: gym.make(env_id)] * n)
    v.seed(seed)
    return v


def params(module):
    return [p.detach().clone() for p in module.parameters()]


def assert_one_polyak_step(old_target, online, target, tau):
    """target == (1 - tau) * old_target + tau * online, parameter by parameter (the same
    float operations as SB3's polyak_update), and the update was not a no-op."""
    moved = 0.0
    for o, n, t in zip(old_target, online, target):
        expect = th.add(o * (1 - tau), n, alpha=tau)
        assert th.allclose(t, expect, rtol=0, atol=1e-7), (t - expect).abs().max()
        moved = max(moved, float((t - o).abs().max()))
    assert moved > 1e-4


# -- 1. target networks: one polyak update per train() call ---------------------------------------

@pytest.mark.parametrize("algo", ["ddpg", "td3"])
def test_targets_move_once_per_train_call(algo):
    model = make_offpolicy_model(algo, venv(), tau=0.05, seed=1, **SMALL)
    model.learn(100)                                       # warm-up only: no training yet
    old_actor_t, old_critic_t = params(model.actor_target), params(model.critic_target)
    old_actor = params(model.actor)
    model.train(gradient_steps=40, batch_size=32)
    # the online networks took 40 steps; the targets moved by tau towards the final ones
    assert max(float((a - b).abs().max()) for a, b in zip(old_actor, params(model.actor))) > 1e-3
    assert_one_polyak_step(old_actor_t, params(model.actor), params(model.actor_target), 0.05)
    assert_one_polyak_step(old_critic_t, params(model.critic), params(model.critic_target), 0.05)


def test_td3_skips_the_target_update_in_a_call_without_actor_step():
    model = make_offpolicy_model("td3", venv(), tau=0.05, seed=1, **SMALL)   # policy_delay 2
    model.learn(100)
    old = params(model.critic_target)
    model.train(gradient_steps=1, batch_size=32)           # update 1: critic only
    assert all(th.equal(a, b) for a, b in zip(old, params(model.critic_target)))
    model.train(gradient_steps=1, batch_size=32)           # update 2: actor step, then targets
    assert_one_polyak_step(old, params(model.critic), params(model.critic_target), 0.05)


def test_sac_critic_target_moves_once_per_train_call():
    model = make_offpolicy_model("sac", venv(), tau=0.05, seed=1, ent_coef="auto", **SMALL)
    model.learn(100)
    old = params(model.critic_target)
    ent0 = float(model.log_ent_coef.detach())
    model.train(gradient_steps=40, batch_size=32)
    assert_one_polyak_step(old, params(model.critic), params(model.critic_target), 0.05)
    assert float(model.log_ent_coef.detach()) != ent0      # the entropy coefficient still learns
    logged = model.logger.name_to_value
    assert {"train/actor_loss", "train/critic_loss", "train/ent_coef", "train/ent_coef_loss"} <= set(logged)
    assert model._n_updates == 40


def test_sac_refuses_target_update_interval():
    with pytest.raises(ValueError, match="target_update_interval"):
        make_offpolicy_model("sac", venv(), target_update_interval=2, **SMALL)


# -- 2. Bellman target clip --------------------------------------------------------------------------

@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
@pytest.mark.parametrize("value, bound", [(100.0, 0.0), (-100.0, -50.0)])
def test_target_clip_clamps_the_bellman_target(algo, value, bound):
    """A constant reward of +-100 puts every target beyond [-50, 0]; clipped targets are
    the unclipped ones clamped (same batch, same next actions)."""
    model = make_offpolicy_model(algo, venv(), intrinsic=ConstantReward(value), w_task=1.0,
                                 target_clip=(-50.0, 0.0), seed=2, **SMALL)
    assert model.target_clip == (-50.0, 0.0)
    model.learn(50)
    batch = model.replay_buffer.sample(64)
    th.manual_seed(0)
    clipped = model.compute_critic_target(batch)
    model.target_clip = None
    th.manual_seed(0)
    raw = model.compute_critic_target(batch)
    assert ((raw > 0.0) | (raw < -50.0)).all()             # beyond the bounds without the clip
    assert th.equal(clipped, raw.clamp(-50.0, 0.0))
    assert th.all(clipped == bound)


def test_target_clip_inside_the_bounds_changes_nothing():
    model = make_offpolicy_model("ddpg", venv(), target_clip=(-50.0, 10.0), seed=2, **SMALL)
    model.learn(50)
    batch = model.replay_buffer.sample(64)
    clipped = model.compute_critic_target(batch)
    model.target_clip = None
    raw = model.compute_critic_target(batch)
    assert ((raw > -50.0) & (raw < 10.0)).all() and th.equal(clipped, raw)


class TwoGoals(ConstantReward):
    n_goals = 2
    clip = (0.0, 1.0)


def test_target_clip_auto():
    import bullet_envs  # noqa: F401

    fetch = lambda: venv("bullet_envs/FetchReach-v1")  # noqa: E731  (task reward -1/0)
    m = make_offpolicy_model("ddpg", fetch(), gamma=0.98, target_clip="auto", **SMALL)
    assert m.target_clip == pytest.approx((-50.0, 0.0))   # task reward only
    m = make_offpolicy_model("ddpg", venv(), intrinsic=ConstantReward(1.0), w_task=0.0, gamma=0.98,
                             target_clip="auto", **SMALL)
    assert m.target_clip == pytest.approx((0.0, 50.0))    # MISC, one goal state (any env)
    m = make_offpolicy_model("sac", fetch(), intrinsic=TwoGoals(), gamma=0.98, target_clip="auto", **SMALL)
    assert m.target_clip == pytest.approx((-50.0, 100.0))  # task + two goal states
    m = make_offpolicy_model("td3", fetch(), target_clip="auto", **SMALL)
    assert m.target_clip == pytest.approx((-100.0, 0.0))  # SB3's default gamma 0.99
    # a task reward of unknown range (this test env): no clip rather than a wrong one
    assert make_offpolicy_model("ddpg", venv(), target_clip="auto", **SMALL).target_clip is None
    # the paper presets clip (gamma 0.98, task reward: the original's [-50, 0])
    assert make_offpolicy_model("ddpg", fetch(), **{**PAPER_DDPG, "buffer_size": 1000}).target_clip == \
        pytest.approx((-50.0, 0.0))
    assert make_offpolicy_model("sac", fetch(), **{**PAPER_SAC, "buffer_size": 1000}).target_clip == \
        pytest.approx((-50.0, 0.0))
    assert make_offpolicy_model("ddpg", venv(), **SMALL).target_clip is None   # off by default


def test_target_clip_bad_input():
    unclipped = TwoGoals()
    unclipped.clip = None
    with pytest.raises(ValueError, match=r"assumes intrinsic terms in \[0, 1\]"):
        make_offpolicy_model("ddpg", venv(), intrinsic=unclipped, w_task=0.0, target_clip="auto",
                             **SMALL)
    with pytest.raises(ValueError, match="'auto'"):
        make_offpolicy_model("ddpg", venv(), target_clip="paper", **SMALL)
    with pytest.raises(ValueError, match="lo <= hi"):
        make_offpolicy_model("ddpg", venv(), target_clip=(0.0, -50.0), **SMALL)
    with pytest.raises(ValueError, match=r"\(lo, hi\)"):
        MISCDDPG("MlpPolicy", venv(), target_clip=(1.0, 2.0, 3.0), device="cpu")
    with pytest.raises(ValueError, match="make_offpolicy_model"):
        MISCSAC("MlpPolicy", venv(), target_clip="auto", device="cpu")


def test_target_clip_survives_save_and_load(tmp_path):
    m = make_offpolicy_model("ddpg", venv(), target_clip=(-50.0, 0.0), **SMALL)
    m.save(tmp_path / "m.zip")
    loaded = MISCDDPG.load(tmp_path / "m.zip", env=venv(), device="cpu")
    assert tuple(loaded.target_clip) == (-50.0, 0.0)                # SB3 stores tuples as lists
    loaded.learn(20)
    assert loaded.compute_critic_target(loaded.replay_buffer.sample(16)).max() <= 0.0
    t = MISCTD3("MlpPolicy", venv(), device="cpu")
    t.save(tmp_path / "t.zip")
    assert MISCTD3.load(tmp_path / "t.zip", env=venv(), device="cpu").target_clip is None


# -- 3. the normaliser's std floor --------------------------------------------------------------------

def _stats_venv(var, mean=0.0, **kw):
    v = FlooredVecNormalize(venv(), norm_reward=False, clip_obs=5.0, **kw)
    v.obs_rms.mean = np.full(4, mean)
    v.obs_rms.var = np.asarray(var, dtype=np.float64)
    return v


def test_std_floor_normalisation():
    # features: constant, std 0.001, std 0.5 (above the floor), std 0.001 far from the mean
    v = _stats_venv([0.0, 1e-6, 0.25, 1e-6], mean=1.0)
    obs = np.array([[1.0, 1.002, 2.0, 1.2]])
    out = v.normalize_obs(obs)
    np.testing.assert_allclose(out, [[0.0, 0.2, 2.0, 5.0]], rtol=1e-6, atol=1e-12)   # float32
    # SB3's VecNormalize divides by 0.001 (and by ~1e-4 for the constant feature)
    plain = VecNormalize(venv(), norm_reward=False, clip_obs=5.0)
    plain.obs_rms.mean, plain.obs_rms.var = v.obs_rms.mean, v.obs_rms.var
    np.testing.assert_allclose(plain.normalize_obs(obs)[0, 1], 2.0, rtol=1e-2)   # sqrt(1e-6 + 1e-8)
    np.testing.assert_allclose(plain.normalize_obs(obs + 1e-5)[0, 0], 1e-5 / 1e-4, rtol=1e-6)
    assert v.normalize_obs(obs + 1e-5)[0, 0] == pytest.approx(1e-3)
    # un-normalising uses the same std
    np.testing.assert_allclose(v.unnormalize_obs(np.array([[0.0, 0.2, 2.0, 1.0]])),
                               [[1.0, 1.002, 2.0, 1.01]], rtol=1e-6)
    assert _stats_venv([0.0] * 4, std_floor=0.1).normalize_obs(np.full((1, 4), 0.05))[0, 0] == pytest.approx(0.5)


def test_std_floor_on_dict_observations_and_bad_floor():
    v = FlooredVecNormalize(DummyVecEnv([lambda: _DictEnv()]), norm_reward=False, clip_obs=5.0)
    v.obs_rms["observation"].mean[:] = 0.0
    v.obs_rms["observation"].var[:] = 1e-10
    out = v.normalize_obs({"observation": np.full((1, 3), 0.02), "goal": np.zeros((1, 2))})
    np.testing.assert_allclose(out["observation"], 2.0)
    for bad in (0.0, -1.0, float("nan"), "x"):
        with pytest.raises(ValueError, match="std_floor"):
            FlooredVecNormalize(venv(), std_floor=bad)


class _DictEnv(gym.Env):
    def __init__(self):
        self.observation_space = spaces.Dict(observation=spaces.Box(-10, 10, (3,)), goal=spaces.Box(-10, 10, (2,)))
        self.action_space = spaces.Box(-1, 1, (2,))

    def reset(self, seed=None, options=None):
        return {k: np.zeros(s.shape, np.float32) for k, s in self.observation_space.spaces.items()}, {}

    def step(self, action):
        return self.reset()[0], 0.0, False, False, {}


def test_floored_normalizer_saves_and_loads(tmp_path):
    from misc.run import checkpoint as ck

    v = FlooredVecNormalize(venv(), norm_reward=False, clip_obs=5.0, std_floor=0.02)
    v.reset()
    for _ in range(7):
        v.step(np.zeros((1, 2), np.float32))
    obs = np.array([[0.1, -0.2, 0.3, 0.0]])
    # the JSON format of checkpoints (no pickle)
    path = ck.save_normalizer(v, tmp_path / "normalizer.json")
    for loaded in (ck.load_normalizer(path, venv()), ck.load_normalizer(path)):
        assert type(loaded) is FlooredVecNormalize and loaded.std_floor == 0.02
        np.testing.assert_array_equal(loaded.normalize_obs(obs), v.normalize_obs(obs))
        np.testing.assert_array_equal(loaded.obs_rms.var, v.obs_rms.var)
    # SB3's pickle (older checkpoints): read only when trusted
    pkl = tmp_path / "norm.pkl"
    v.save(str(pkl))
    with pytest.raises(ck.UnsafeFileError, match="trust-pickles"):
        ck.load_normalizer(pkl)
    for loaded in (VecNormalize.load(str(pkl), venv()), ck.load_normalizer(pkl, venv(), trust_pickles=True),
                   ck.load_normalizer(pkl, trust_pickles=True), pickle.loads(pickle.dumps(v))):
        assert type(loaded) is FlooredVecNormalize and loaded.std_floor == 0.02
        np.testing.assert_array_equal(loaded.normalize_obs(obs), v.normalize_obs(obs))


def test_train_normalize_uses_the_floor():
    from misc.configuration.config import TrainConfig
    from misc.run.envs import make_vec_env, normalize

    cfg = TrainConfig(env_id="TestScheduleFlat-v0", algo="ddpg", reward="task", n_envs=1).resolve()
    v = normalize(make_vec_env(cfg), cfg)
    try:
        assert isinstance(v, FlooredVecNormalize) and v.std_floor == 0.01 and v.clip_obs == cfg.clip_obs
    finally:
        v.close()


# -- 4. raw terminal observations in the replay buffer ------------------------------------------------

class _RecordTerminals(BaseCallback):
    """The raw terminal observation and its buffer position, for every finished episode."""

    def __init__(self):
        super().__init__()
        self.terminals = []                                # (buffer row, env, raw obs)

    def _on_step(self):
        rb = self.model.replay_buffer
        for i in np.flatnonzero(self.locals["dones"]):
            # _store_transition runs after the callback: this step goes to row rb.pos
            self.terminals.append((rb.pos, i, self.locals["infos"][i]["raw_terminal_observation"]))
        return True


def _stored_next(rb, row, env, key):
    nxt = rb.next_observations
    return (nxt[key] if key is not None else nxt)[row, env]


def test_terminal_observation_is_stored_raw():
    """JumpEnv's last state (obj ~100) is clipped by VecNormalize (clip 5); the replay buffer
    still holds it exactly (train's env stack: make_vec_env + normalize)."""
    from misc.configuration.config import TrainConfig
    from misc.run.envs import make_vec_env, normalize

    cfg = TrainConfig(env_id="TestScheduleJump-v0", algo="ddpg", reward="task", n_envs=2).resolve()
    v = normalize(make_vec_env(cfg), cfg)
    assert isinstance(v.venv, RawTerminalObservation)
    model = make_offpolicy_model("ddpg", v, seed=0, **SMALL)
    rec = _RecordTerminals()
    model.learn(40, callback=rec)
    assert len(rec.terminals) == 8
    for row, env, raw in rec.terminals:
        assert raw[2] >= 100.0
        np.testing.assert_array_equal(_stored_next(model.replay_buffer, row, env, None),
                                      raw.astype(np.float32))
        # what SB3 would have stored: the un-normalised clipped copy, far off
        assert abs(v.unnormalize_obs(v.normalize_obs(raw))[2] - raw[2]) > 1.0
    v.close()


def test_terminal_observation_stored_raw_on_fetch_pick_and_place():
    """The case that motivated it: FetchPickAndPlace's near-constant object position, with
    the trainer's env stack and HER."""
    from misc.configuration.config import TrainConfig
    from misc.run.envs import make_vec_env, normalize

    try:
        import bullet_envs  # noqa: F401
        gym.make("bullet_envs/FetchPickAndPlace-v1").close()
    except Exception as exc:
        pytest.fail(f"bullet_envs/FetchPickAndPlace-v1 cannot be made: {exc!r}")
    cfg = TrainConfig(env_id="bullet_envs/FetchPickAndPlace-v1", algo="ddpg", reward="task",
                      n_envs=1).resolve()
    v = normalize(make_vec_env(cfg), cfg)
    model = make_offpolicy_model("ddpg", v, her=True, seed=0, **{**SMALL, "buffer_size": 500})
    rec = _RecordTerminals()
    model.learn(100, callback=rec)
    assert len(rec.terminals) == 2
    for row, env, raw in rec.terminals:
        for key in ("observation", "achieved_goal", "desired_goal"):
            stored = _stored_next(model.replay_buffer, row, env, key)
            np.testing.assert_array_equal(stored, raw[key].astype(stored.dtype), err_msg=key)
        # SB3's un-normalised copy is not the raw observation
        back = v.unnormalize_obs(v.normalize_obs(raw))
        assert not np.array_equal(back["observation"], raw["observation"])
    v.close()


def test_vecnormalize_without_raw_terminals_warns_and_falls_back():
    v = VecNormalize(venv("TestScheduleJump-v0"), norm_reward=False, clip_obs=5.0)
    model = make_offpolicy_model("ddpg", v, seed=0, **SMALL)
    with pytest.warns(UserWarning, match="RawTerminalObservation"):
        model.learn(10)
    # SB3's lossy reconstruction: the jump is clipped
    assert model.replay_buffer.next_observations[HORIZON - 1, 0, 2] < 50.0


# -- 5. frozen estimators keep the source run's settings ---------------------------------------------

class _NoModel:
    """Stands in for the policy of a source run: load_run_estimator reads the estimator only."""

    def save(self, path):
        open(path, "wb").close()


def _source_run(run_dir, est, mi):
    from misc.run import checkpoint as ck
    from tiny_goal_env import tiny_config

    run_dir.mkdir(parents=True)
    tiny_config(run_dir, intrinsic=mi).validate().to_yaml(run_dir / ck.CONFIG_FILE)
    ck.save_checkpoint(run_dir, 10, _NoModel(), intrinsic=est)
    return run_dir


@pytest.fixture
def misc_source(tmp_path):
    from misc.estimators.objective import Objective
    from misc.rewards.misc_reward import MISCReward
    from tiny_goal_env import LAYOUT

    est = MISCReward(Objective.parse("grip_pos:object_pos", LAYOUT, action_dim=3), alpha=100.0, clip=(0.0, 2.0),
                     hidden=(16,), seed=3)
    return _source_run(tmp_path / "src", est, {"hidden": [16], "alpha": 100.0, "clip": [0.0, 2.0], "seed": 3})


def _load(tmp_path, source, reward="misc-r", **mi):
    from misc.run.envs import probe_env
    from misc.run.intrinsic import make_intrinsic
    from tiny_goal_env import tiny_config

    cfg = tiny_config(tmp_path / "new", reward=reward, estimator_from=str(source), intrinsic=mi).validate()
    layout, _, action_dim = probe_env(cfg)
    return make_intrinsic(cfg, layout, action_dim)


@pytest.mark.filterwarnings("ignore:misc-t with an estimator from the same task")
@pytest.mark.parametrize("reward", ["misc-r", "misc-p", "misc-t"])
def test_frozen_estimator_takes_the_source_settings(tmp_path, misc_source, reward):
    est = _load(tmp_path, misc_source, reward=reward, hidden=[16])
    assert est.frozen and est.alpha == 100.0 and est.clip == (0.0, 2.0) and est.hidden == (16,)
    # the same values, spelled as YAML gives them, and runtime keys are fine
    est = _load(tmp_path, misc_source, alpha=100, clip=[0, 2], hidden=[16], seed=3, lr=1e-3,
                device="cpu", chunk_size=7)
    assert est.frozen and est.chunk_size == 7


@pytest.mark.parametrize("key, value, theirs", [("alpha", 5000.0, "100.0"), ("clip", [0.0, 1.0], "(0.0, 2.0)"),
                                                ("hidden", [32], "(16,)"), ("lr", 3e-4, "0.001"),
                                                ("bias_correction", True, "False"), ("seed", 0, "3")])
def test_frozen_estimator_refuses_other_settings(tmp_path, misc_source, key, value, theirs):
    with pytest.raises(ValueError) as e:
        _load(tmp_path, misc_source, **{key: value})
    msg = str(e.value)
    assert f"intrinsic.{key} = {value!r}" in msg and f"{key} = {theirs}" in msg and str(misc_source) in msg


def test_frozen_estimator_refuses_unknown_keys_and_another_class(tmp_path, misc_source):
    with pytest.raises(ValueError, match=r"intrinsic.colour of this run is not a setting .* \(MISCReward: alpha, clip"):
        _load(tmp_path, misc_source, colour="red")
    with pytest.raises(ValueError, match="intrinsic.cls of this run is 'misc.rewards.base:ConstantReward'"):
        _load(tmp_path, misc_source, cls="misc.rewards.base:ConstantReward")
    with pytest.raises(ValueError, match="chunk_size"):
        _load(tmp_path, misc_source, chunk_size=0)


def test_frozen_custom_estimator_settings(tmp_path):
    cls = "misc.rewards.base:ConstantReward"
    src = _source_run(tmp_path / "c", ConstantReward(0.25), {"cls": cls, "value": 0.25})
    assert _load(tmp_path, src, cls=cls, value=0.25).value == 0.25
    assert _load(tmp_path, src).value == 0.25
    with pytest.raises(ValueError, match=r"intrinsic.value = 0.5 of this run differs .*\(value = 0.25\)"):
        _load(tmp_path, src, cls=cls, value=0.5)
