"""Replay buffers of misc.sb3.buffers, filled by hand (no env, no learning).

Observations encode (episode id, step within episode, env index) so that the tests can
check which stored transitions and episodes were returned.
"""
import pickle

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from misc.rewards import ConstantReward, IntrinsicReward
from misc.sb3.buffers import (
    EpisodePriorityFlatReplayBuffer,
    EpisodePriorityReplayBuffer,
    IntrinsicDictReplayBuffer,
    IntrinsicReplayBuffer,
    NoCompleteEpisodeError,
)

OBS = spaces.Box(-1e3, 1e3, (3,), np.float32)      # [episode id, t, env index]
ACT = spaces.Box(-1, 1, (2,), np.float32)
DICT_OBS = spaces.Dict(observation=OBS, achieved_goal=spaces.Box(-1e3, 1e3, (1,), np.float32),
                       desired_goal=spaces.Box(-1e3, 1e3, (1,), np.float32))


class SumReward(IntrinsicReward):
    """Reward = sum of next_obs (so it identifies the transition it was computed for)."""

    def reward(self, obs, next_obs, actions=None):
        return next_obs.sum(axis=1).astype(np.float32)


class IdPriority(ConstantReward):
    """episode_priority = a table lookup on the episode id stored in obs[0]."""

    def __init__(self, table):
        super().__init__(0.0)
        self.table = dict(table)
        self.calls = []

    def episode_priority(self, traj, acts):
        assert traj.ndim == 2 and acts.ndim == 2 and traj.shape[0] == acts.shape[0] + 1
        self.calls.append(traj.shape)
        return self.table[int(traj[0, 0])]


def fill(buf, lengths_per_env, n_steps, dict_obs=False):
    """Add ``n_steps`` vector steps; env e runs episodes of lengths cycling through
    ``lengths_per_env[e]``. Returns a list per env of (episode id, first step, length, done)."""
    n_envs = len(lengths_per_env)
    episodes = [[] for _ in range(n_envs)]
    next_id = [1000 * (e + 1) for e in range(n_envs)]
    t = [0] * n_envs
    k = [0] * n_envs
    for step in range(n_steps):
        obs = np.zeros((n_envs, 3), np.float32)
        nxt = np.zeros((n_envs, 3), np.float32)
        done = np.zeros(n_envs, bool)
        for e in range(n_envs):
            if t[e] == 0:
                episodes[e].append([next_id[e], step, lengths_per_env[e][k[e] % len(lengths_per_env[e])], False])
            ep = episodes[e][-1]
            obs[e] = [ep[0], t[e], e]
            nxt[e] = [ep[0], t[e] + 1, e]
            t[e] += 1
            if t[e] == ep[2]:
                done[e] = True
                ep[3] = True
                t[e] = 0
                k[e] += 1
                next_id[e] += 1
        act = np.tile(obs[:, 1:2] / 10.0, (1, 2))
        rew = -np.ones(n_envs, np.float32)
        infos = [{} for _ in range(n_envs)]
        if dict_obs:
            mk = lambda o: dict(observation=o, achieved_goal=o[:, :1], desired_goal=o[:, :1])  # noqa: E731
            buf.add(mk(obs), mk(nxt), act, rew, done, infos)
        else:
            buf.add(obs, nxt, act, rew, done, infos)
    return episodes


def valid_episodes(episodes, n_steps, per_env_size):
    """Complete episodes whose first step is still in the buffer, as {(env, id): length}."""
    out = {}
    for e, eps in enumerate(episodes):
        for ep_id, first, length, done in eps:
            if done and first >= n_steps - per_env_size:
                out[(e, ep_id)] = length
    return out


# -- sampled rewards ------------------------------------------------------------------------

@pytest.mark.parametrize("w_task,w_intrinsic,expected", [(1.0, 1.0, 0.0), (0.0, 1.0, 1.0), (1.0, 0.0, -1.0), (0.5, 2.0, 1.5)])
@pytest.mark.parametrize("dict_obs", [False, True])
def test_sampled_reward_is_weighted_task_plus_intrinsic(w_task, w_intrinsic, expected, dict_obs):
    cls, space = (IntrinsicDictReplayBuffer, DICT_OBS) if dict_obs else (IntrinsicReplayBuffer, OBS)
    kw = dict(obs_key="observation") if dict_obs else {}
    buf = cls(100, space, ACT, device="cpu", n_envs=2, intrinsic=ConstantReward(1.0), w_task=w_task, w_intrinsic=w_intrinsic, **kw)
    fill(buf, [[5], [5]], 20, dict_obs=dict_obs)   # task reward -1 everywhere
    s = buf.sample(64)
    assert s.rewards.shape == (64, 1)
    assert th.allclose(s.rewards, th.full((64, 1), expected))
    if w_intrinsic:
        assert buf.last_intrinsic_stats == {"mean": 1.0, "std": 0.0, "max": 1.0}


def test_no_intrinsic_means_task_reward():
    buf = IntrinsicReplayBuffer(100, OBS, ACT, device="cpu", intrinsic=None, w_intrinsic=1.0)
    fill(buf, [[5]], 10)
    assert th.all(buf.sample(16).rewards == -1)


def test_intrinsic_is_computed_on_the_sampled_transition():
    """Rows of the batch get the intrinsic reward of their own (obs, next_obs)."""
    buf = IntrinsicDictReplayBuffer(60, DICT_OBS, ACT, device="cpu", n_envs=3, intrinsic=SumReward(), w_task=0.0,
                                    obs_key="observation")
    fill(buf, [[4], [3], [5]], 20, dict_obs=True)
    s = buf.sample(128)
    nxt = s.next_observations["observation"]
    assert th.allclose(s.rewards[:, 0], nxt.sum(dim=1))


def test_stale_reward_trap_reward_follows_estimator():
    """The same stored transition gets a different reward after the estimator changed."""
    est = ConstantReward(0.25)
    buf = IntrinsicReplayBuffer(10, OBS, ACT, device="cpu", intrinsic=est, w_task=1.0, w_intrinsic=1.0)
    fill(buf, [[1]], 1)                      # exactly one transition stored
    r1 = buf.sample(4).rewards
    est.value = 0.75
    r2 = buf.sample(4).rewards
    assert th.allclose(r1, th.full((4, 1), -0.75)) and th.allclose(r2, th.full((4, 1), -0.25))


def test_bad_arguments_fail_early():
    with pytest.raises(ValueError, match="obs_key"):
        IntrinsicDictReplayBuffer(10, DICT_OBS, ACT, obs_key=None)
    with pytest.raises(ValueError, match="not a key"):
        IntrinsicDictReplayBuffer(10, DICT_OBS, ACT, obs_key="states")
    with pytest.raises(ValueError, match="not a Dict"):
        IntrinsicReplayBuffer(10, OBS, ACT, obs_key="observation")
    with pytest.raises(TypeError, match="IntrinsicReward"):
        IntrinsicReplayBuffer(10, OBS, ACT, intrinsic=object())
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        IntrinsicReplayBuffer(10, OBS, ACT, optimize_memory_usage=True, handle_timeout_termination=False)
    with pytest.raises(TypeError, match="episode_priority"):
        EpisodePriorityReplayBuffer(10, DICT_OBS, ACT, priority_reward=ConstantReward())


# -- whole episodes ---------------------------------------------------------------------------

@pytest.mark.parametrize("dict_obs", [False, True])
def test_sample_episodes_whole_contiguous_with_wraparound_and_several_envs(dict_obs):
    per_env, n_envs, n_steps = 13, 2, 47     # 13 slots per env: episodes wrap around the end
    cls, space = (IntrinsicDictReplayBuffer, DICT_OBS) if dict_obs else (IntrinsicReplayBuffer, OBS)
    kw = dict(obs_key="observation") if dict_obs else {}
    buf = cls(per_env * n_envs, space, ACT, device="cpu", n_envs=n_envs, **kw)
    episodes = fill(buf, [[5], [2, 5]], n_steps, dict_obs=dict_obs)   # env 1 is out of phase
    expected = valid_episodes(episodes, n_steps, per_env)
    expected5 = {k for k, v in expected.items() if v == 5}
    assert buf.n_complete_episodes() == len(expected)

    traj, acts = buf.sample_episodes(400)    # default: the most common length (5)
    assert traj.shape == (400, 6, 3) and acts.shape == (400, 5, 2)
    assert traj.dtype == np.float32
    # one episode per row: same id and env, t = 0..5 (the last state is the final next obs)
    assert np.all(traj[:, :, 0] == traj[:, :1, 0])
    assert np.all(traj[:, :, 2] == traj[:, :1, 2])
    assert np.all(traj[:, :, 1] == np.arange(6))
    assert np.allclose(acts[:, :, 0], np.arange(5) / 10.0)
    seen = {(int(r[0, 2]), int(r[0, 0])) for r in traj}
    assert seen == expected5                 # every valid episode, nothing overwritten or running

    traj2, _ = buf.sample_episodes(50, length=2)
    assert traj2.shape == (50, 3, 3)
    assert {(int(r[0, 2]), int(r[0, 0])) for r in traj2} == {k for k, v in expected.items() if v == 2}


def test_sample_episodes_excludes_episode_in_progress():
    buf = IntrinsicReplayBuffer(100, OBS, ACT, device="cpu")
    with pytest.raises(NoCompleteEpisodeError):
        buf.sample_episodes(4)
    fill(buf, [[5]], 4)                      # first episode not finished
    with pytest.raises(NoCompleteEpisodeError):
        buf.sample_episodes(4)
    fill(buf, [[5]], 8)                      # new ids restart at 1000: 5 + 3 steps
    traj, _ = buf.sample_episodes(20)
    assert np.all(traj[:, 0, 0] == 1000) and np.all(traj[:, -1, 1] == 5)


def test_buffer_pickles_without_the_estimator():
    buf = IntrinsicReplayBuffer(50, OBS, ACT, device="cpu", intrinsic=ConstantReward(1.0), w_intrinsic=0.5)
    fill(buf, [[5]], 12)
    clone = pickle.loads(pickle.dumps(buf))
    assert clone.intrinsic is None and clone.w_intrinsic == 0.5 and buf.intrinsic is not None
    clone.set_intrinsic(ConstantReward(2.0))
    assert th.allclose(clone.sample(8).rewards, th.full((8, 1), 0.0))  # -1 + 0.5 * 2
    assert clone.sample_episodes(3)[0].shape == (3, 6, 3)


# -- MISC-p -------------------------------------------------------------------------------------

def _priority_buffer(table, n_episodes, rank_mode="dense_minus_one", dict_obs=False, length=5):
    prio = IdPriority({1000 + i: p for i, p in enumerate(table)})
    cls, space = (EpisodePriorityReplayBuffer, DICT_OBS) if dict_obs else (EpisodePriorityFlatReplayBuffer, OBS)
    kw = dict(obs_key="observation") if dict_obs else {}
    buf = cls(1000, space, ACT, device="cpu", priority_reward=prio, rank_mode=rank_mode, **kw)
    fill(buf, [[length]], n_episodes * length, dict_obs=dict_obs)
    return buf, prio


@pytest.mark.parametrize("dict_obs", [False, True])
def test_misc_p_samples_episodes_by_dense_rank_minus_one(dict_obs):
    table = [0.0, 0.0, 1e-4, 3e-4, 3e-4, 9e-4]     # dense ranks - 1: 0 0 1 2 2 3  (sum 8)
    buf, prio = _priority_buffer(table, len(table), dict_obs=dict_obs)
    assert prio.calls == [(6, 3)] * len(table)       # once per episode, at store time
    np.random.seed(0)
    n = 40000
    s = buf.sample(n)
    obs = s.observations["observation"] if dict_obs else s.observations
    ids = obs[:, 0].numpy().astype(int) - 1000
    freq = np.bincount(ids, minlength=6) / n
    expected = np.array([0, 0, 1, 2, 2, 3]) / 8.0
    assert freq[0] == 0 and freq[1] == 0             # the lowest group is never replayed
    assert np.allclose(freq, expected, atol=4 * np.sqrt(0.25 / n))
    # uniform over the transitions inside an episode
    t_freq = np.bincount(obs[:, 1].numpy().astype(int), minlength=5) / n
    assert np.allclose(t_freq, 0.2, atol=0.02)
    # task reward only (no intrinsic given)
    assert th.all(s.rewards == -1)


def test_misc_p_dense_mode_and_uniform_fallback():
    buf, _ = _priority_buffer([0.0, 5.0, 0.0, 7.0], 4, rank_mode="dense")   # ranks 1 2 1 3
    np.random.seed(1)
    ids = buf.sample(20000).observations[:, 0].numpy().astype(int) - 1000
    assert np.allclose(np.bincount(ids, minlength=4) / 20000, np.array([1, 2, 1, 3]) / 7, atol=0.015)

    buf, _ = _priority_buffer([0.3] * 4, 4)                                   # all equal
    ids = buf.sample(20000).observations[:, 0].numpy().astype(int) - 1000
    assert np.allclose(np.bincount(ids, minlength=4) / 20000, 0.25, atol=0.015)


def test_misc_p_probabilities_follow_buffer_contents():
    """Overwritten episodes leave the ranking; the new ones enter it."""
    prio = IdPriority({1000 + i: float(i) for i in range(20)})
    buf = EpisodePriorityFlatReplayBuffer(12, OBS, ACT, device="cpu", priority_reward=prio)
    fill(buf, [[4]], 4 * 6)                          # 6 episodes in 12 slots: the last 3 remain
    starts, envs, probs = buf.episode_probabilities()
    ids = sorted(int(buf.observations[s, e, 0]) for s, e in zip(starts, envs))
    assert ids == [1003, 1004, 1005]
    assert np.allclose(np.sort(probs), [0, 1 / 3, 2 / 3])


def test_discard_unfinished_episodes_after_a_reset_mid_episode():
    buf = IntrinsicReplayBuffer(100, OBS, ACT, device="cpu")
    fill(buf, [[5]], 8)                      # one episode + 3 steps of the next
    buf.discard_unfinished_episodes()        # e.g. resumed from a saved buffer: env reset
    fill(buf, [[5]], 5)                      # a fresh full episode (ids restart at 1000)
    traj, _ = buf.sample_episodes(50)
    assert buf.n_complete_episodes() == 2 and traj.shape == (50, 6, 3)
    assert np.all(traj[:, :, 1] == np.arange(6))   # no episode glued from two pieces


def test_priority_buffer_pickle_and_reattach():
    buf, _ = _priority_buffer([0.0, 1.0, 2.0], 3)
    clone = pickle.loads(pickle.dumps(buf))
    assert clone.priority_reward is None and np.allclose(clone.episode_probabilities()[2], [0, 1 / 3, 2 / 3])
    with pytest.raises(TypeError):
        clone.set_priority_reward(ConstantReward())
    clone.set_priority_reward(IdPriority({1000 + i: 5.0 for i in range(10)}))
    fill(clone, [[5]], 5)                    # a new episode gets a priority at store time
    assert clone.n_complete_episodes() == 4
