"""MISC(v) (misc.rewards.misc_v): the InfoNCE bound against known MI (correlated Gaussians:
close to the truth below log K, saturated at log K above it, ~0 for independent variables),
the two-state transition value (exactly 0 for a goal state that does not move, the K = 2
bound, MISC's post-processing), action objectives, MISC-p priorities, persistence and
loading by registry name, freezing, purity, bad settings and inputs, and tiny runs: misc-v
pre-training and misc-r / misc-p with its frozen estimator, on both engines."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from bullet_envs.layout import ObsLayout
from misc.estimators.objective import Objective
from misc.rewards import BuildContext, spec
from misc.rewards.misc_v import (PRIORITY_CLIP, SPEC, InfoNCECritic, MISCVReward, MISCVSettings,
                                 infonce_bound, pair_nce)
from misc.rewards.registry import get_reward_class, name_of

sys.path.insert(0, str(Path(__file__).parent))
from tiny_goal_env import tiny_config  # noqa: E402

FETCH = ObsLayout((("grip_pos", 3), ("object_pos", 3), ("object_rel_pos", 3),
                   ("gripper_state", 2), ("object_rot", 3), ("object_velp", 3),
                   ("object_velr", 3), ("grip_velp", 3), ("gripper_vel", 2)))
GRIP, OBJ, ROT = slice(0, 3), slice(3, 6), slice(11, 14)


def gaussian_batch(rng, d, rho, B=32, K=51):
    """B "trajectories" of K independent draws of (c, g): c ~ N(0, I_d), g = rho c +
    sqrt(1 - rho^2) noise, so I(c; g) = -0.5 d log(1 - rho^2)."""
    c = rng.normal(size=(B, K, d))
    g = rho * c + math.sqrt(1.0 - rho * rho) * rng.normal(size=(B, K, d))
    return np.concatenate([c, g], -1).astype(np.float32)


def fetch_episodes(rng, B=16, T=50, mode="attached"):
    """Synthetic Fetch episodes (B, T+1, 25): the gripper walks; the object follows it
    (attached), sits still (static) or walks on its own (own)."""
    x = rng.normal(scale=0.02, size=(B, T + 1, 25)).astype(np.float32)
    grip = np.cumsum(rng.normal(scale=0.02, size=(B, T + 1, 3)), axis=1) + [1.3, 0.75, 0.45]
    x[..., GRIP] = grip
    if mode == "static":
        x[..., OBJ] = rng.uniform(-0.1, 0.1, size=(B, 1, 3)) + [1.3, 0.75, 0.42]
    elif mode == "attached":
        x[..., OBJ] = grip + [0.0, 0.0, -0.03]
    else:
        x[..., OBJ] = np.cumsum(rng.normal(scale=0.02, size=(B, T + 1, 3)), axis=1) + [1.3, 0.75, 0.42]
    x[..., ROT] = 0.0
    return x.astype(np.float32)


def transitions(traj):
    d = traj.shape[-1]
    return traj[:, :-1].reshape(-1, d), traj[:, 1:].reshape(-1, d)


def make(spec_="grip_pos:object_pos", layout=FETCH, action_dim=None, **kw):
    return MISCVReward(Objective.parse(spec_, layout, action_dim), **kw)


def trained_gaussian(d, rho, steps, negatives="time", seed=0):
    layout = ObsLayout((("c", d), ("g", d)))
    est = MISCVReward(Objective.parse("c:g", layout), negatives=negatives, lr=3e-3, seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        est.update(gaussian_batch(rng, d, rho))
    held_out = np.mean([est.mi_estimate(gaussian_batch(np.random.default_rng(100 + j), d, rho))
                        for j in range(3)])
    return est, float(held_out)


# ------------------------------------------------------------------ the known answers
@pytest.mark.parametrize("d, rho, negatives", [(1, 0.8, "time"), (2, 0.8, "time"),
                                               (1, 0.8, "batch")])
def test_infonce_approaches_the_true_mi_below_log_k(d, rho, negatives):
    true = -0.5 * d * math.log(1.0 - rho * rho)            # 0.51 / 1.02 nats, log K 3.9 / 3.5
    _, est = trained_gaussian(d, rho, 300, negatives)
    k = 51 if negatives == "time" else 32
    assert true < math.log(k) - 2.0
    # a lower bound: measured 0.504 / 0.981 / 0.499 (true 0.511 / 1.022 / 0.511)
    assert true - 0.12 < est < true + 0.03, (est, true)


def test_infonce_saturates_at_log_k_above_it():
    true = -0.5 * 4 * math.log(1.0 - 0.995 ** 2)           # 9.2 nats >> log 51 = 3.93
    _, est = trained_gaussian(4, 0.995, 300)
    assert math.log(51) - 0.15 < est <= math.log(51) + 1e-5, est   # measured 3.895
    assert est < true - 5.0


def test_infonce_is_about_zero_for_independent_variables():
    _, est = trained_gaussian(2, 0.0, 150)
    assert abs(est) < 0.03, est                   # measured -0.001


def test_bound_matches_a_naive_loop():
    torch.manual_seed(0)
    critic = InfoNCECritic(3, 2, (8,), 4)
    c, g = torch.randn(3, 5, 3), torch.randn(3, 5, 2)
    with torch.no_grad():
        got = infonce_bound(critic, c, g, "time")
        got_b = infonce_bound(critic, c, g, "batch")
        want, want_b = torch.zeros(3), torch.zeros(3)
        for b in range(3):
            for t in range(5):
                s = torch.stack([critic(c[b, t], g[b, j]) for j in range(5)])
                want[b] += (math.log(5) + s[t] - torch.logsumexp(s, 0)) / 5
                s = torch.stack([critic(c[b, t], g[j, t]) for j in range(3)])
                want_b[b] += (math.log(3) + s[b] - torch.logsumexp(s, 0)) / 5
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(got_b, want_b, rtol=1e-5, atol=1e-6)


def test_transition_value_is_the_two_state_bound():
    torch.manual_seed(1)
    critic = InfoNCECritic(3, 3, (8,), 4)
    c0, g0, c1, g1 = (torch.randn(6, 3) for _ in range(4))
    with torch.no_grad():
        pair = pair_nce(critic, c0, g0, c1, g1)
        two = infonce_bound(critic, torch.stack([c0, c1], 1), torch.stack([g0, g1], 1), "time")
    torch.testing.assert_close(pair, two, rtol=1e-5, atol=1e-6)
    assert float(pair.max()) < math.log(2)


def test_goal_the_controllable_state_does_not_move_gets_exactly_zero():
    rng = np.random.default_rng(3)
    est = make(seed=0)
    for _ in range(30):                      # a trained estimator, not only a random one
        est.update(fetch_episodes(rng, mode="attached"))
    static = fetch_episodes(rng, mode="static")
    obs, nxt = transitions(static)
    assert np.all(est.transition_mi(obs, nxt) == 0.0)
    assert np.all(est.reward(obs, nxt) == 0.0)
    assert abs(est.mi_estimate(static)) < 1e-5
    assert est.episode_priority(static[0]) == 0.0


def test_object_moved_by_the_gripper_earns_more_than_one_moving_on_its_own():
    rng = np.random.default_rng(4)
    est = make(seed=0)
    before = est.mi_estimate(fetch_episodes(np.random.default_rng(40)))
    for _ in range(150):
        est.update(fetch_episodes(rng, mode="attached"))
    held_out = fetch_episodes(np.random.default_rng(41))
    after = est.mi_estimate(held_out)
    r = est.reward(*transitions(held_out))
    assert after > before + 0.05, (before, after)
    assert r.mean() > 0.5, r.mean()            # alpha 5000: the clip at 1 is reached early
    own = fetch_episodes(np.random.default_rng(42), mode="own")
    assert est.reward(*transitions(own)).mean() < 0.5 * r.mean()
    # trained on an object that walks on its own, the transitions' values are ~0
    indep = make(seed=0, alpha=1.0, clip=None)
    for _ in range(100):
        indep.update(fetch_episodes(rng, mode="own"))
    assert abs(float(indep.transition_mi(*transitions(own)).mean())) < 5e-3


def test_reward_is_misc_post_processing_summed_over_goal_states():
    rng = np.random.default_rng(5)
    traj = fetch_episodes(rng, mode="own")
    traj[..., ROT] = rng.normal(size=traj[..., ROT].shape)
    est = make("grip_pos:object_pos+object_rot", alpha=20.0, clip=(0.0, 1.0), seed=2)
    for _ in range(5):
        est.update(traj)
    obs, nxt = transitions(traj[:3])
    mi = est.transition_mi(obs, nxt)
    assert mi.shape == (150, 2) and mi.dtype == np.float32
    np.testing.assert_allclose(est.reward(obs, nxt), np.clip(20.0 * mi, 0, 1).sum(1), atol=1e-6)
    np.testing.assert_allclose(make(alpha=3.0, clip=None).reward(obs, nxt),
                               3.0 * make(alpha=3.0, clip=None).transition_mi(obs, nxt)[:, 0],
                               rtol=1e-5)
    chunked = make(alpha=3.0, clip=None, chunk_size=7)
    np.testing.assert_allclose(chunked.reward(obs, nxt), make(alpha=3.0, clip=None).reward(obs, nxt),
                               rtol=1e-4, atol=1e-6)
    assert est.mi_estimate(traj) == pytest.approx(float(est.goal_mi_estimates(traj).sum()))
    from misc.estimators.returns import unit_terms

    assert unit_terms(est)        # clipped to [0, 1] like MISC: the same Bellman target clip


def test_action_objective():
    layout = ObsLayout((("ball_pos", 2), ("robot_pos", 2)))
    rng = np.random.default_rng(6)
    B, T = 16, 20
    acts = rng.uniform(-1, 1, (B, T, 2)).astype(np.float32)
    tr = np.zeros((B, T + 1, 4), np.float32)
    tr[:, 0] = rng.normal(size=(B, 4))
    for t in range(T):
        tr[:, t + 1, :2] = tr[:, t, :2] + 0.3 * acts[:, t]      # the action moves the ball
        tr[:, t + 1, 2:] = tr[:, t, 2:]
    est = make("action:ball_pos", layout, action_dim=2, seed=0, lr=3e-3)
    for _ in range(100):
        est.update(tr, acts)
    assert est.mi_estimate(tr, acts) > 0.2            # measured 0.35
    obs, nxt = transitions(tr)
    a = acts.reshape(-1, 2)
    assert est.transition_mi(obs, nxt, a).mean() > 0.1
    static = np.repeat(tr[:, :1], T + 1, axis=1)                # the ball never moves
    assert np.all(est.transition_mi(*transitions(static), a) == 0.0)
    with pytest.raises(ValueError, match="actions is required"):
        est.reward(obs, nxt)


def test_episode_priority_matches_definition():
    rng = np.random.default_rng(7)
    est = make(seed=0)
    traj = fetch_episodes(rng)
    for _ in range(20):
        est.update(traj)
    obs, nxt = transitions(traj[:1])
    want = np.clip(est.transition_mi(obs, nxt), 0.0, PRIORITY_CLIP).sum()
    assert est.episode_priority(traj[0]) == pytest.approx(float(want), rel=1e-5)
    np.testing.assert_allclose(est.episode_priorities(traj[:2])[0], want, rtol=1e-5)


# ------------------------------------------------------------------------ persistence
def test_save_load_round_trip_and_registry_name(tmp_path):
    rng = np.random.default_rng(8)
    traj = fetch_episodes(rng)
    est = make(seed=3, alpha=100.0, hidden=(16,), embed_dim=8, negatives="batch")
    for _ in range(3):
        est.update(traj)
    path = est.save(tmp_path / "est.pt")
    assert name_of(est) == "misc-v" and get_reward_class("misc-v") is MISCVReward
    back = MISCVReward.load(path, FETCH)
    assert back.settings() == est.settings() and back.n_updates == 3 and not back.frozen
    obs, nxt = transitions(traj)
    np.testing.assert_array_equal(back.reward(obs, nxt), est.reward(obs, nxt))
    assert back.update(traj) == est.update(traj)            # optimiser restored
    from misc.run.checkpoint import load_intrinsic

    loaded = load_intrinsic(path, "misc-v", FETCH, None)     # no template: named by registry
    assert isinstance(loaded, MISCVReward)
    with pytest.raises(ValueError, match="embed_dim"):
        make(hidden=(16,), embed_dim=4).load_state_dict(torch.load(path, weights_only=True))
    with pytest.raises(ValueError, match="does not fit this layout"):
        MISCVReward.load(path, ObsLayout((("robot_pos", 3), ("ball_pos", 3))))
    (tmp_path / "bad.pt").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="corrupt or not an estimator"):
        MISCVReward.load(tmp_path / "bad.pt", FETCH)
    with pytest.raises(FileNotFoundError):
        MISCVReward.load(tmp_path / "nope.pt", FETCH)
    with pytest.raises(ValueError, match="format"):
        est.load_state_dict({"format": "misc-reward-v1"})


def test_frozen_does_not_learn_and_reward_is_pure():
    rng = np.random.default_rng(9)
    traj = fetch_episodes(rng)
    obs, nxt = transitions(traj)
    est = make(seed=0)
    est.update(traj)
    before = est.reward(obs, nxt)
    sd = {k: v.clone() for k, v in est.nets.state_dict().items()}
    state = torch.random.get_rng_state()
    est.mi_estimate(traj)
    assert np.array_equal(est.reward(obs, nxt), before)
    assert all(torch.equal(v, est.nets.state_dict()[k]) for k, v in sd.items())
    assert torch.equal(state, torch.random.get_rng_state())
    est.freeze()
    assert set(est.update(traj)) == {"mi_estimate"} and est.n_updates == 1
    assert all(torch.equal(v, est.nets.state_dict()[k]) for k, v in sd.items())


@pytest.mark.parametrize("kw, match", [
    ({"alpha": float("nan")}, "alpha must be finite"),
    ({"clip": (1.0, 0.0)}, "low <= high"),
    ({"clip": (0.0,)}, "clip must be"),
    ({"hidden": ()}, "hidden must be a non-empty list"),
    ({"embed_dim": 0}, "embed_dim must be a positive int"),
    ({"lr": 0.0}, "lr must be finite"),
    ({"negatives": "shuffle"}, "negatives must be one of time, batch"),
    ({"activation": "gelu"}, "activation must be one of"),
    ({"seed": "x"}, "seed must be an int"),
    ({"chunk_size": 0}, "chunk_size must be a positive int"),
])
def test_bad_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        make(**kw)
    with pytest.raises(TypeError, match="Objective"):
        MISCVReward("grip_pos:object_pos")


def test_bad_inputs():
    rng = np.random.default_rng(10)
    traj = fetch_episodes(rng, B=2, T=5)
    obs, nxt = transitions(traj)
    est = make()
    bad = obs.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="obs contains NaN"):
        est.reward(bad, nxt)
    with pytest.raises(ValueError, match=r"next_obs: expected shape \(N, 25\)"):
        est.reward(obs, nxt[:, :3])
    with pytest.raises(ValueError, match="different lengths"):
        est.reward(obs, nxt[:-1])
    with pytest.raises(ValueError, match="at least 2 states"):
        est.update(traj[:, :1])
    with pytest.raises(ValueError, match="at least 2 trajectories"):
        make(negatives="batch").update(traj[:1])


def test_spec_builds_from_the_run_objective_or_the_family_default():
    assert spec("misc-v") is SPEC and SPEC.needs == frozenset({"objective"})
    s = MISCVSettings()
    assert (s.alpha, tuple(s.clip), s.lr, s.negatives) == (5000.0, (0.0, 1.0), 1e-3, "time")
    # the run's config fills in (and records) the env family's default objective
    from misc.configuration.config import TrainConfig

    cfg = TrainConfig(env_id="bullet_envs/FetchPush-v1", reward="misc-v").resolve()
    assert cfg.objective == "grip_pos:object_pos"
    est = SPEC.make(BuildContext(layout=FETCH, action_dim=4, seed=4, objective=cfg.objective,
                                 env_id="bullet_envs/FetchPush-v1"))
    assert est.objective.spec == "grip_pos:object_pos" and est.seed == 4
    with pytest.raises(ValueError, match="needs an objective"):
        SPEC.make(BuildContext(layout=FETCH, action_dim=4, env_id="bullet_envs/FetchPush-v1"))
    est = SPEC.make(BuildContext(layout=FETCH, action_dim=4, objective="grip_pos:object_rot"),
                    {"hidden": [8], "clip": [0.0, 2.0]})
    assert est.objective.spec == "grip_pos:object_rot" and est.clip == (0.0, 2.0)
    with pytest.raises(ValueError, match="unknown state name 'nope'"):
        SPEC.make(BuildContext(layout=FETCH, action_dim=4, objective="grip_pos:nope"))
    with pytest.raises(ValueError, match="obs_layout"):
        SPEC.make(BuildContext(layout=None, action_dim=4, objective="a:b"))
    from misc.configuration.modes import get_mode

    m = get_mode("misc-v")
    assert m.trains_intrinsic and m.zero_goals and (m.w_task, m.w_intrinsic) == (0.0, 1.0)


# ----------------------------------------------------------------------------- runs
@pytest.mark.parametrize("engine", ["lean", "sb3"])
def test_pretraining_then_frozen_estimator_runs_on_both_engines(tmp_path, engine):
    from misc.run import checkpoint as ck
    from misc.run.runs import load_run
    from misc.run.train import train

    src = tiny_config(tmp_path / "misc-v", engine=engine, reward="misc-v",
                      intrinsic={"hidden": [8], "embed_dim": 4}, total_steps=100, checkpoint_every=60)
    train(src, progress=False)
    loaded = load_run(tmp_path / "misc-v")
    assert isinstance(loaded.intrinsic, MISCVReward) and loaded.intrinsic.n_updates > 0
    assert loaded.config.zero_goals and loaded.config.w_task == 0.0
    train(src.replace(total_steps=160), progress=False)                # resumes
    assert ck.read_state(ck.latest_checkpoint(tmp_path / "misc-v"))["step"] >= 160
    trained = load_run(tmp_path / "misc-v").intrinsic

    for reward in (("misc-r", "misc-p") if engine == "lean" else ("misc-r",)):
        run = tmp_path / reward
        cfg = tiny_config(run, engine=engine, reward=reward, intrinsic={},
                          estimator_from=str(tmp_path / "misc-v"), total_steps=100,
                          checkpoint_every=60)
        train(cfg, progress=False)
        train(cfg.replace(total_steps=160), progress=False)
        back = load_run(run).intrinsic
        assert isinstance(back, MISCVReward) and back.frozen
        assert back.n_updates == trained.n_updates                      # frozen: never trained
        traj = np.random.default_rng(0).normal(size=(2, 11, 6)).astype(np.float32)
        np.testing.assert_array_equal(back.transition_mi(*transitions(traj)),
                                      trained.transition_mi(*transitions(traj)))
