"""DISCERN (misc.rewards.discern), the SumReward combinator (misc.rewards.sum) and the
modes discern / r+discern / misc+discern: known answers (separable goals: the true goal
is picked among the decoys, log q -> 0 and the reward -> log(K+1); unrelated goals: chance,
log q ~ -log(K+1)), the L2-normalised embedding and the reward formula, where decoys come
from, persistence, freezing, purity of reward(), clear errors, the goal plumbing of both
engines and end-to-end runs on TinyGoal and FetchPush (train, resume, misc eval)."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from bullet_envs.layout import ObsLayout
from misc.configuration.config import TrainConfig
from misc.configuration.modes import get_mode
from misc.rewards import BuildContext, spec
from misc.rewards.base import IntrinsicReward
from misc.rewards.discern import SPEC, DiscernReward, DiscernSettings
from misc.rewards.misc_discern import MiscDiscernSettings
from misc.rewards.registry import get_reward_class, name_of
from misc.rewards.sum import SumReward

sys.path.insert(0, str(Path(__file__).parent))
from tiny_goal_env import TINY_LEAN, TINY_OFFPOLICY, tiny_config  # noqa: E402

LAYOUT = ObsLayout((("grip_pos", 3), ("object_pos", 3)))
OBJ = slice(3, 6)
K = 7
SMALL = dict(n_decoys=K, hidden=(64, 64), embed_dim=16)


def episodes(rng, B=64, T=5, related=True):
    """B episodes of T+1 flat states (grip_pos, object_pos uniform in [-1, 1]^3) with one
    goal each (uniform in [-1, 1]^3, repeated per step). ``related``: the final object
    position is the goal (+ 1 cm noise); else it is independent of it."""
    tr = rng.uniform(-1, 1, size=(B, T + 1, 6)).astype(np.float32)
    g = rng.uniform(-1, 1, size=(B, 3)).astype(np.float32)
    if related:
        tr[:, -1, OBJ] = g + 0.01 * rng.normal(size=(B, 3))
    return tr, np.repeat(g[:, None], T, axis=1)


def train(d, rng, n=200, **kw):
    for _ in range(n):
        tr, g = episodes(rng, **kw)
        stats = d.update(tr, None, goals=g)
    return stats


def score(d, rng, **kw):
    """Frozen figures (accuracy, log q, reward) on fresh episodes, and reward() on them."""
    tr, g = episodes(rng, B=256, **kw)
    stats = DiscernReward.update(_frozen_copy(d), tr, None, goals=g)
    r = d.reward(tr[:, -2], tr[:, -1], None, goals=g[:, -1])
    return stats, r, d.log_q(tr[:, -1], g[:, -1])


def _frozen_copy(d):
    c = DiscernReward(LAYOUT, **{**SMALL, "beta": d.beta, "seed": d.seed})
    c.load_state_dict(d.state_dict())
    return c.freeze()


# --------------------------------------------------------------------- known answers
def test_separable_goals_are_told_from_the_decoys():
    """Final states at their (distinct, continuous) goals: training sharpens q until the
    goal takes all the probability (log q -> 0) and the reward reaches log(K + 1)."""
    rng = np.random.default_rng(0)
    d = DiscernReward(LAYOUT, seed=0, **SMALL)
    train(d, rng, n=1)
    before, r0, _ = score(d, rng)
    train(d, rng, n=120)
    after, r, lq = score(d, rng)
    assert before["discern_log_q"] < -0.3            # measured about -0.5 untrained
    assert after["discern_accuracy"] > 0.98          # measured 1.0
    assert after["discern_log_q"] > -0.1             # log q -> 0 (measured about -0.05)
    # the reward approaches its maximum log(K + 1) (bank decoys, as the policy gets it)
    assert r.mean() > 0.95 * math.log(K + 1) > r0.mean()
    assert r.max() <= math.log(K + 1) + 1e-6
    assert np.all(lq <= 0) and lq.mean() > -0.1


GRID = np.stack(np.meshgrid(np.linspace(-0.75, 0.75, 4), np.linspace(-0.75, 0.75, 4)),
                -1).reshape(-1, 2)


def test_the_embedding_learns_which_part_of_the_goal_is_reached():
    """16 episodes per batch, each with its own of 16 well-separated xy goals; the final
    state reaches the goal's xy but its z is unrelated noise. An untrained embedding is
    misled by z; the trained one ignores it and picks the goal."""
    def grid_episodes(rng):
        tr, g = episodes(rng, B=16, related=False)
        g[:, :, :2] = GRID[rng.permutation(16)][:, None]
        tr[:, -1, 3:5] = g[:, 0, :2] + 0.01 * rng.normal(size=(16, 2))
        return tr, g

    def figures(d, rng):
        c = _frozen_copy(d)
        batches = [grid_episodes(rng) for _ in range(16)]
        return np.mean([c.update(tr, None, goals=g)["discern_accuracy"] for tr, g in batches])

    rng = np.random.default_rng(10)
    d = DiscernReward(LAYOUT, seed=0, **SMALL)
    tr, g = grid_episodes(rng)
    d.update(tr, None, goals=g)
    before = figures(d, rng)
    for _ in range(150):
        tr, g = grid_episodes(rng)
        d.update(tr, None, goals=g)
    after = figures(d, rng)
    assert before < 0.75 and after > 0.9             # measured about 0.46 -> 0.98


def test_unrelated_goals_stay_at_chance():
    rng = np.random.default_rng(1)
    d = DiscernReward(LAYOUT, seed=0, **SMALL)
    train(d, rng, n=250, related=False)
    stats, r, lq = score(d, rng, related=False)
    assert d.chance_log_q == pytest.approx(-math.log(K + 1))
    assert abs(stats["discern_log_q"] - d.chance_log_q) < 0.1   # measured within 0.01
    assert abs(float(lq.mean()) - d.chance_log_q) < 0.15
    assert stats["discern_accuracy"] < 0.25                       # chance: 1/8
    assert r.mean() < 0.15 * math.log(K + 1)                      # about 0: clipped noise


def test_embedding_is_l2_normalised_and_reward_follows_the_formula():
    rng = np.random.default_rng(2)
    d = DiscernReward(LAYOUT, seed=0, beta=3.0, decoy_bank=1, **{**SMALL, "n_decoys": 4})
    train(d, rng, n=3)
    x = rng.normal(scale=5.0, size=(50, 3)).astype(np.float32)
    e = d.embed(x)
    assert e.shape == (50, 16)
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), 1.0, rtol=1e-5)
    # a bank of one decoy: all K decoys are that state, so log q has a closed form
    tr, g = episodes(rng, B=20)
    o1, goal = tr[:, -1], g[:, -1]
    es, eg = d.embed(o1[:, OBJ]), d.embed(goal)
    ed = d.embed(d.bank.cpu().numpy())[0]
    cg, cd = (es * eg).sum(1), es @ ed
    want = 3.0 * cg - np.log(np.exp(3.0 * cg) + 4 * np.exp(3.0 * cd))
    np.testing.assert_allclose(d.log_q(o1, goal), want, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(d.reward(tr[:, -2], o1, None, goals=goal),
                               np.maximum(0.0, want + math.log(5)), rtol=1e-4, atol=1e-5)
    d.scale = 2.5
    np.testing.assert_allclose(d.reward(tr[:, -2], o1, None, goals=goal),
                               2.5 * np.maximum(0.0, want + math.log(5)), rtol=1e-4, atol=1e-5)
    assert d.reward_range == (0.0, 2.5 * math.log(5))


def test_no_decoys_before_the_first_update():
    d = DiscernReward(LAYOUT, **SMALL)
    o = np.zeros((4, 6), np.float32)
    assert np.all(d.reward(o, o, None, goals=np.zeros((4, 3))) == 0)
    assert np.all(np.isnan(d.log_q(o, np.zeros((4, 3)))))


# ------------------------------------------------------------------------- decoys
def test_decoys_are_achieved_states_never_goals_nor_the_own_episode():
    rng = np.random.default_rng(3)
    B, T = 10, 6
    d = DiscernReward(LAYOUT, decoy_bank=500, seed=1, **SMALL)
    tr, g = episodes(rng, B=B, T=T)
    d.update(tr, None, goals=g)
    achieved = tr[:, :, OBJ].reshape(-1, 3)
    bank = d.bank.cpu().numpy()
    assert bank.shape == (500, 3)
    # every bank entry is an achieved object position of the batch, none is a goal
    dist_ach = np.abs(bank[:, None] - achieved[None]).max(-1).min(1)
    dist_goal = np.abs(bank[:, None] - g[:, 0][None]).max(-1).min(1)
    assert np.all(dist_ach == 0) and np.all(dist_goal > 0)
    assert len(np.unique(bank, axis=0)) > 40          # drawn over the whole batch
    # training decoys: other episodes only, every other episode and every time reachable
    gen = torch.Generator().manual_seed(0)
    rows = torch.arange(B)
    draws = [d.decoy_indices(rows, B, T + 1, gen) for _ in range(200)]
    ep = torch.cat([e for e, _ in draws])
    t = torch.cat([t for _, t in draws])
    own = rows.repeat(200).reshape(-1, 1)
    assert ep.shape == (200 * B, K) and not bool((ep == own).any())
    for b in range(B):
        assert set(ep[own[:, 0] == b].flatten().tolist()) == set(range(B)) - {b}
    assert set(t.flatten().tolist()) == set(range(T + 1))


def test_reward_at_final_scores_only_the_last_transition():
    rng = np.random.default_rng(4)
    d = DiscernReward(LAYOUT, reward_at="final", **SMALL)
    train(d, rng, n=30)
    tr, g = episodes(rng, B=16)
    step = DiscernReward(LAYOUT, **SMALL)
    step.load_state_dict(d.state_dict())
    last = np.arange(16) % 2 == 0
    r = d.reward(tr[:, -2], tr[:, -1], None, goals=g[:, -1], last=last)
    full = step.reward(tr[:, -2], tr[:, -1], None, goals=g[:, -1])
    np.testing.assert_allclose(r, np.where(last, full, 0.0))
    assert full[last].sum() > 0
    with pytest.raises(ValueError, match="needs last="):
        d.reward(tr[:, -2], tr[:, -1], None, goals=g[:, -1])


# -------------------------------------------------- persistence, freezing, purity
def test_state_dict_round_trip_through_torch_save(tmp_path):
    rng = np.random.default_rng(5)
    d = DiscernReward(LAYOUT, batch_size=16, seed=3, **SMALL)
    train(d, rng, n=5)
    torch.save(d.state_dict(), tmp_path / "d.pt")
    other = DiscernReward(LAYOUT, batch_size=16, seed=99, **SMALL)
    other.load_state_dict(torch.load(tmp_path / "d.pt", weights_only=True))
    assert torch.equal(other._gen.get_state(), d._gen.get_state())   # the draws go on
    c = DiscernReward(LAYOUT, batch_size=16, seed=3, **SMALL)
    c.load_state_dict(torch.load(tmp_path / "d.pt", weights_only=True))
    tr, g = episodes(rng, B=32)
    np.testing.assert_array_equal(c.reward(tr[:, 0], tr[:, 1], None, goals=g[:, 0]),
                                  d.reward(tr[:, 0], tr[:, 1], None, goals=g[:, 0]))
    # the next update (minibatch and decoy draws) is the same too
    assert c.update(tr, None, goals=g) == d.update(tr, None, goals=g)
    assert torch.equal(c.bank, d.bank) and c.n_updates == d.n_updates == 6
    with pytest.raises(ValueError, match="embed_dim: saved 16, this one 8"):
        DiscernReward(LAYOUT, **{**SMALL, "embed_dim": 8}).load_state_dict(d.state_dict())
    with pytest.raises(ValueError, match="state: saved 'object_pos', this one 'grip_pos'"):
        DiscernReward(LAYOUT, state="grip_pos", **SMALL).load_state_dict(d.state_dict())


def _snapshot(d):
    sd = d.state_dict()
    return {k: v for k, v in sd.items() if k not in ("optimizer",)}, d._gen.get_state().clone()


def _same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    return a == b


def test_reward_is_pure_and_frozen_does_not_learn():
    rng = np.random.default_rng(6)
    d = DiscernReward(LAYOUT, **SMALL)
    train(d, rng, n=5)
    tr, g = episodes(rng, B=40)
    sd, gen = _snapshot(d)
    r1 = d.reward(tr[:, 0], tr[:, 1], None, goals=g[:, 0])
    r2 = d.reward(tr[:, 0], tr[:, 1], None, goals=g[:, 0])
    np.testing.assert_array_equal(r1, r2)
    assert _same(sd, _snapshot(d)[0]) and torch.equal(gen, d._gen.get_state())
    d.freeze()
    s1 = d.update(tr, None, goals=g)
    s2 = d.update(tr, None, goals=g)
    assert s1 == s2 and set(s1) == {"discern_loss", "discern_accuracy", "discern_log_q",
                                    "discern_reward"}
    assert _same(sd, _snapshot(d)[0]) and torch.equal(gen, d._gen.get_state())


# ------------------------------------------------------------------------- errors
@pytest.mark.parametrize("kw, match", [
    ({"state": "object_pos+nope"}, "unknown state name.*'nope'.*valid names: grip_pos, object_pos"),
    ({"n_decoys": 0}, "n_decoys \\(K\\) must be a positive int"),
    ({"n_decoys": 2.5}, "n_decoys \\(K\\) must be a positive int"),
    ({"n_decoys": True}, "n_decoys \\(K\\) must be a positive int"),
    ({"beta": 0.0}, "beta must be finite"),
    ({"beta": float("inf")}, "beta must be finite"),
    ({"beta": -1.0}, "beta must be finite"),
    ({"reward_at": "end"}, "reward_at must be one of step, final"),
    ({"scale": -1.0}, "scale must be finite"),
    ({"decoy_bank": 0}, "decoy_bank must be a positive int"),
    ({"hidden": ()}, "hidden must be a non-empty list"),
])
def test_bad_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        DiscernReward(LAYOUT, **{**SMALL, **kw})
    if "state" not in kw:  # the settings of a config are refused when made
        with pytest.raises(ValueError, match=match):
            DiscernSettings(**kw)


def test_bad_inputs():
    rng = np.random.default_rng(7)
    d = DiscernReward(LAYOUT, **SMALL)
    tr, g = episodes(rng, B=8)
    with pytest.raises(ValueError, match="needs the goals of the trajectories"):
        d.update(tr, None)
    with pytest.raises(ValueError, match="at least 2 episodes"):
        d.update(tr[:1], None, goals=g[:1])
    with pytest.raises(ValueError, match=r"goals: expected shape \(B, T, 3\)"):
        d.update(tr, None, goals=np.zeros((8, 5, 2)))
    with pytest.raises(ValueError, match="goals must be \\(B, T, 3\\)"):
        d.update(tr, None, goals=g[:, :-1])
    d.update(tr, None, goals=g[:, 0])  # (B, G): one goal per episode
    o = tr[:, 0]
    with pytest.raises(ValueError, match="needs the goal of each transition"):
        d.reward(o, o)
    with pytest.raises(ValueError, match=r"goals: expected shape \(N, 3\)"):
        d.reward(o, o, goals=np.zeros((8, 6)))
    with pytest.raises(ValueError, match="goals has 7 rows for 8 transitions"):
        d.reward(o, o, goals=np.zeros((7, 3)))
    bad = o.copy()
    bad[0, 4] = np.nan
    with pytest.raises(ValueError, match="next_obs contains NaN"):
        d.reward(o, bad, goals=g[:, 0])


def test_spec_context_and_config_errors():
    assert spec("discern") is SPEC and SPEC.needs == frozenset({"goal"})
    ctx = BuildContext(layout=LAYOUT, action_dim=3, seed=4, goal_dim=3)
    d = SPEC.make(ctx, {"n_decoys": 3, "hidden": [8]})
    assert isinstance(d, DiscernReward) and d.seed == 4 and d.n_decoys == 3 and d.uses_goals
    with pytest.raises(ValueError, match="needs a goal-conditioned env.*has no goal"):
        SPEC.make(BuildContext(layout=LAYOUT, action_dim=3, goal_dim=0, env_id="X"))
    with pytest.raises(ValueError, match="goals of X have 3 numbers but the DISCERN state "
                                         "'grip_pos\\+object_pos' has 6"):
        SPEC.make(BuildContext(layout=LAYOUT, goal_dim=3, env_id="X"),
                  {"state": "grip_pos+object_pos"})
    with pytest.raises(ValueError, match="obs_layout"):
        SPEC.make(BuildContext(layout=None, goal_dim=3))
    with pytest.raises(ValueError, match="unknown settings \\['k'\\]"):
        SPEC.make(ctx, {"k": 3})
    # configs: an env without a goal, hidden goals, PPO, bad settings
    with pytest.raises(ValueError, match="'discern' needs a goal-conditioned env.*"
                                         "PlayGround-v1 has no goal"):
        TrainConfig(env_id="bullet_envs/PlayGround-v1", reward="discern").validate()
    with pytest.raises(ValueError, match="zero_goals hides it"):
        TrainConfig(env_id="TinyGoal-v0", reward="r+discern", zero_goals=True).validate()
    with pytest.raises(ValueError, match="needs an off-policy algo"):
        TrainConfig(env_id="TinyGoal-v0", reward="discern", algo="ppo").validate()
    with pytest.raises(ValueError, match="beta must be finite"):
        TrainConfig(env_id="TinyGoal-v0", reward="discern", intrinsic={"beta": 0}).validate()
    with pytest.raises(ValueError, match="unknown discern settings \\['K'\\]"):
        TrainConfig(env_id="TinyGoal-v0", reward="misc+discern", objective="grip_pos:object_pos",
                    intrinsic={"discern": {"K": 3}}).validate()


# ---------------------------------------------------------------------- the modes
def test_modes_and_recorded_settings():
    for name, wt in (("discern", 0.0), ("r+discern", 1.0), ("misc+discern", 1.0)):
        m = get_mode(name)
        assert m.trains_intrinsic and (m.w_task, m.w_intrinsic, m.zero_goals) == (wt, 1.0, False)
        cfg = TrainConfig(env_id="TinyGoal-v0", reward=name,
                          objective="grip_pos:object_pos").validate()
        assert (cfg.w_task, cfg.w_intrinsic, cfg.zero_goals) == (wt, 1.0, False)
    assert get_mode("discern").method == get_mode("r+discern").method == "discern"
    cfg = TrainConfig(env_id="TinyGoal-v0", reward="discern", intrinsic={"n_decoys": 5}).validate()
    assert cfg.intrinsic["n_decoys"] == 5 and cfg.intrinsic["state"] == "object_pos" and cfg.intrinsic["beta"] == 10.0
    cfg = TrainConfig(env_id="bullet_envs/FetchPush-v1", reward="misc+discern",
                      intrinsic={"discern": {"n_decoys": 5}}).validate()
    assert cfg.objective == "grip_pos:object_pos"          # the env family's default
    assert cfg.intrinsic["discern"]["n_decoys"] == 5 and cfg.intrinsic["discern"]["beta"] == 10.0
    assert cfg.intrinsic["misc"]["alpha"] == 5000.0 and cfg.intrinsic["w_misc"] == cfg.intrinsic["w_discern"] == 1.0
    assert MiscDiscernSettings(**cfg.intrinsic).discern == cfg.intrinsic["discern"]   # stable on resume


# -------------------------------------------------------------------- SumReward
class _Const(IntrinsicReward):
    """A tiny IntrinsicReward: reward ``value`` (+ the goal's first entry if it uses
    goals), counts its updates."""

    def __init__(self, value=1.0, uses_goals=False):
        self.value, self.uses_goals, self.n, self.got = float(value), uses_goals, 0, None

    def reward(self, obs, next_obs, actions=None, **kw):
        self.got = kw
        extra = np.asarray(kw["goals"])[:, 0] if self.uses_goals else 0.0
        return (np.full(len(obs), self.value) + extra).astype(np.float32)

    def update(self, trajectories, traj_actions=None, **kw):
        self.got = kw
        if not self.frozen:
            self.n += 1
        return {"n": float(self.n)}

    def state_dict(self):
        return {"n": self.n}

    def load_state_dict(self, state):
        self.n = int(state["n"])


def test_sum_reward_adds_weighted_parts_and_routes_goals():
    from misc.rewards import register

    register("test_const", _Const, replace=True)
    a, b = _Const(1.0), _Const(2.0, uses_goals=True)
    s = SumReward([a, b], [0.5, 3.0])
    assert s.uses_goals and name_of(s) == "sum" and get_reward_class("sum") is SumReward
    o = np.zeros((4, 6), np.float32)
    g = np.full((4, 3), 0.25, np.float32)
    np.testing.assert_allclose(s.reward(o, o, None, goals=g, last=np.ones(4, bool)),
                               0.5 * 1.0 + 3.0 * (2.0 + 0.25))
    assert a.got == {} and set(b.got) == {"goals", "last"}
    stats = s.update(np.zeros((2, 3, 6)), None, goals=np.zeros((2, 2, 3)))
    assert stats == {"n": 1.0, "test_const_n": 1.0} and a.got == {} and "goals" in b.got
    assert math.isnan(s.mi_estimate(np.zeros((2, 3, 6))))
    s.freeze()
    assert a.frozen and b.frozen and s.frozen
    s.update(np.zeros((2, 3, 6)), None, goals=np.zeros((2, 2, 3)))
    assert a.n == b.n == 1
    s.frozen = False
    assert not a.frozen and not s.frozen
    c = SumReward([_Const(), _Const(uses_goals=True)])
    c.load_state_dict(s.state_dict())
    assert [p.n for p in c.parts] == [1, 1]
    with pytest.raises(ValueError, match="does not fit"):
        SumReward([_Const()]).load_state_dict(s.state_dict())
    with pytest.raises(ValueError, match="2 weights for 1 parts"):
        SumReward([_Const()], [1.0, 2.0])
    with pytest.raises(ValueError, match="finite and >= 0"):
        SumReward([_Const()], [-1.0])


def test_misc_discern_is_misc_plus_discern():
    from misc.rewards.misc_reward import MISCReward

    ctx = BuildContext(layout=LAYOUT, action_dim=3, objective="grip_pos:object_pos", seed=2,
                       goal_dim=3)
    s = spec("misc+discern").make(ctx, {"misc": {"hidden": [16]},
                                        "discern": {"n_decoys": 3, "hidden": [16]},
                                        "w_discern": 0.5})
    misc, disc = s.parts
    assert isinstance(misc, MISCReward) and isinstance(disc, DiscernReward)
    assert misc.objective.spec == "grip_pos:object_pos" and misc.seed == disc.seed == 2
    rng = np.random.default_rng(8)
    tr, g = episodes(rng, B=8)
    acts = rng.uniform(-1, 1, (8, 5, 3)).astype(np.float32)
    stats = s.update(tr, acts, goals=g)
    assert "mi_estimate" in stats or "mi_loss" in stats
    assert "discern_loss" in stats
    o, o1, a = tr[:, 0], tr[:, 1], acts[:, 0]
    want = misc.reward(o, o1, a) + 0.5 * disc.reward(o, o1, a, goals=g[:, 0])
    np.testing.assert_allclose(s.reward(o, o1, a, goals=g[:, 0]), want, rtol=1e-6)
    assert np.isfinite(s.mi_estimate(tr, acts))
    with pytest.raises(ValueError, match="needs an objective"):
        spec("misc+discern").make(BuildContext(layout=LAYOUT, action_dim=3, goal_dim=3))


# ------------------------------------------------------------- the goal plumbing
def test_lean_and_sb3_pass_the_goals_they_stored():
    """The buffers hand DISCERN the goals the policy saw: the lean episode buffer and the
    SB3 Dict buffer (its reward of sampled transitions and its whole episodes)."""
    from misc.lean.buffer import EpisodeBuffer

    rng = np.random.default_rng(9)
    buf = EpisodeBuffer(1000, 5, 6, 3, 3)
    tr, g = episodes(rng, B=6)
    buf.store(tr, g, np.zeros((6, 5, 3)), np.zeros((6, 5)))
    t2, a2, g2 = buf.sample_episodes(4, np.random.default_rng(0), goals=True)
    t1, a1 = buf.sample_episodes(4, np.random.default_rng(0))
    np.testing.assert_array_equal(t1, t2)          # the same draws with or without goals
    for traj, goal in zip(t2, g2):
        k = int(np.flatnonzero((tr == traj).all(axis=(1, 2)))[0])
        np.testing.assert_array_equal(goal, g[k])
    assert buf.recent(2, goals=True)[2].shape == (2, 5, 3)

    from gymnasium import spaces

    from misc.sb3.buffers import IntrinsicDictReplayBuffer

    space = spaces.Dict({"observation": spaces.Box(-9, 9, (6,)),
                         "achieved_goal": spaces.Box(-9, 9, (3,)),
                         "desired_goal": spaces.Box(-9, 9, (3,))})
    probe = _Const(0.0, uses_goals=True)
    rb = IntrinsicDictReplayBuffer(100, space, spaces.Box(-1, 1, (3,)), device="cpu",
                                   intrinsic=probe, obs_key="observation")
    for e in range(3):
        goal = np.full((1, 3), float(e + 1), np.float32)
        for t in range(4):
            ob = {"observation": np.full((1, 6), t, np.float32), "achieved_goal": np.zeros((1, 3)),
                  "desired_goal": goal}
            rb.add(ob, ob, np.zeros((1, 3)), np.zeros(1), np.array([t == 3]), [{}])
    out = rb.sample(32)
    np.testing.assert_allclose(out.rewards.numpy().ravel(), probe.got["goals"][:, 0])
    assert set(np.unique(probe.got["goals"])) <= {1.0, 2.0, 3.0}
    obs_t = out.observations["observation"].numpy()[:, 0]
    np.testing.assert_array_equal(probe.got["last"], obs_t == 3)
    traj, acts, goals = rb.sample_episodes(5, goals=True)
    assert goals.shape == (5, 4, 3) and np.all(goals == goals[:, :1])


@pytest.mark.parametrize("engine, reward, her", [
    ("lean", "discern", False), ("lean", "misc+discern", False), ("sb3", "r+discern", False),
    ("sb3", "r+discern", True)])
def test_tiny_runs_train_and_resume(tmp_path, engine, reward, her):
    from misc.run import checkpoint as ck
    from misc.run.runs import load_run
    from misc.run.train import train as run_train

    mi = ({"n_decoys": 3, "hidden": [16]} if reward != "misc+discern" else
          {"misc": {"hidden": [16]}, "discern": {"n_decoys": 3, "hidden": [16]}})
    objective = "grip_pos:object_pos" if reward == "misc+discern" else None
    cfg = tiny_config(tmp_path / "run", engine=engine, reward=reward, objective=objective, intrinsic=mi,
                      her=her,
                      total_steps=100, checkpoint_every=60,
                      algo_kwargs=dict(TINY_LEAN if engine == "lean" else TINY_OFFPOLICY,
                                       learning_starts=20))
    run_train(cfg, progress=False)
    loaded = load_run(tmp_path / "run")
    d = loaded.intrinsic if reward != "misc+discern" else loaded.intrinsic.parts[1]
    assert isinstance(d, DiscernReward) and d.n_updates > 0 and d.bank.shape[0] > 0
    run_train(cfg.replace(total_steps=160), progress=False)
    assert ck.read_state(ck.latest_checkpoint(tmp_path / "run"))["step"] >= 160
    again = load_run(tmp_path / "run")
    d2 = again.intrinsic if reward != "misc+discern" else again.intrinsic.parts[1]
    assert d2.n_updates > d.n_updates


# ---------------------------------------------------------- FetchPush, from the CLI
FETCH_YAML = """\
n_envs: 2
eval_every: 0
eval_episodes: 2
checkpoint_every: 0
torch_threads: 1
algo_kwargs: {net_arch: [32, 32], batch_size: 64, gradient_steps: 4, mi_batch_episodes: 4,
              buffer_size: 20000, learning_starts: 100}
"""


@pytest.mark.parametrize("reward", ["discern", "misc+discern"])
def test_fetchpush_cli_train_resume_eval(tmp_path, reward, capsys):
    import csv

    from misc.commands.cli import main
    from misc.run.runs import load_run

    (tmp_path / "c.yaml").write_text(FETCH_YAML)
    run = tmp_path / "run"
    args = ["train", "--env", "bullet_envs/FetchPush-v1", "--reward", reward, "--config",
            str(tmp_path / "c.yaml"), "--run-dir", str(run), "--no-progress", "--no-report"]
    assert main(args + ["--steps", "400"]) in (0, None)
    assert main(args + ["--steps", "600"]) in (0, None)          # resumed
    rows = list(csv.DictReader(open(run / "eval.csv")))
    assert [int(r["step"]) for r in rows] == [400, 600]
    assert all(np.isfinite(float(r["mi_reward_mean"])) for r in rows)  # goals reached it
    est = load_run(run).intrinsic
    d = est if reward == "discern" else est.parts[1]
    assert isinstance(d, DiscernReward) and d.state == "object_pos" and d.n_updates > 0
    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "2"]) in (0, None)
    assert "success" in capsys.readouterr().out
