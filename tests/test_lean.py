"""The lean DDPG engine: the original schedule (env steps, gradient steps and target
updates per cycle), the normaliser floor, the target clip, raw terminal states, its update
against SB3's on the same batch, the fused estimator gradient, run directories, resume."""
import csv
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import tiny_goal_env  # noqa: F401  (registers TinyGoal-v0)
from misc.run import checkpoint as ck
from misc.configuration.config import TrainConfig
from misc.run.runs import load_run
from misc.lean.buffer import EpisodeBuffer
from misc.lean.ddpg import DDPG, explore
from misc.lean.normalizer import Normalizer
from misc.lean.settings import LeanDDPGSettings
from misc.lean.trainer import LeanRun
from misc.estimators.mine import StatisticsNetwork, dv_backward, dv_terms, within_permutations
from misc.estimators.returns import target_clip
from tiny_goal_env import STEPS, tiny_config


def rows(run_dir):
    with open(Path(run_dir) / "eval.csv", newline="") as f:
        return list(csv.DictReader(f))


def lean_run(tmp_path, **kw):
    cfg = tiny_config(tmp_path / "run", engine="lean", **kw).validate()
    return LeanRun(cfg, progress=False)


# ------------------------------------------------------------------ normaliser
def test_normaliser_has_the_original_std_floor_and_clip():
    n = Normalizer(3)
    x = np.stack([np.full(100, 7.0), np.linspace(0, 1e-3, 100), np.linspace(-1, 1, 100)], 1)
    n.update(x)
    assert n.std[0] == pytest.approx(0.01)           # constant feature: the floor
    assert n.std[1] == pytest.approx(0.01)           # std 3e-4 < floor
    assert n.std[2] == pytest.approx(x[:, 2].std(), rel=1e-9)
    out = n.normalize(np.array([[7.0, 1e-3, 100.0]]))
    assert out[0, 0] == 0.0                          # not blown up to the clip
    assert out[0, 1] == pytest.approx((1e-3 - x[:, 1].mean()) / 0.01, rel=1e-5)
    assert out[0, 2] == 5.0                          # clipped
    t = n.normalize_t(torch.tensor([[7.0, 1e-3, 100.0]]))
    np.testing.assert_allclose(t.numpy(), out, rtol=1e-6)
    m = Normalizer(3)
    m.load_state_dict(n.state_dict())
    np.testing.assert_array_equal(m.std, n.std)


# ------------------------------------------------------------------ buffer
def test_episode_buffer_wraps_and_samples_whole_episodes(tmp_path):
    rng = np.random.default_rng(0)
    b = EpisodeBuffer(buffer_size=5 * 4, horizon=4, obs_dim=2, goal_dim=1, act_dim=1)
    assert b.capacity == 5
    for k in range(3):  # 9 episodes into 5 slots
        obs = np.full((3, 5, 2), k, np.float32) + np.arange(5)[None, :, None]
        b.store(obs, np.zeros((3, 4, 1)), np.zeros((3, 4, 1)), np.full((3, 4), -k))
    assert len(b) == 5 and b.n_stored == 9 and b.pos == 4
    traj, acts = b.sample_episodes(50, rng)
    assert traj.shape == (50, 5, 2) and acts.shape == (50, 4, 1)
    assert set(np.unique(traj[:, 0, 0])) <= {1.0, 2.0}  # episode 0's slots were overwritten
    ep, t = b.sample_indices(200, rng)
    tr = b.transitions(ep, t)
    np.testing.assert_array_equal(tr["next_obs"][:, 0], tr["obs"][:, 0] + 1)
    b.save(tmp_path / "b.npz")
    c = EpisodeBuffer(20, 4, 2, 1, 1)
    c.load(tmp_path / "b.npz")
    np.testing.assert_array_equal(c.obs, b.obs)
    assert (c.size, c.pos, c.n_stored) == (5, 4, 9)
    with pytest.raises(ValueError, match="do not fit"):
        EpisodeBuffer(20, 4, 3, 1, 1).load(tmp_path / "b.npz")
    (tmp_path / "bad.npz").write_bytes(b"junk")
    with pytest.raises(ValueError, match="corrupt"):
        c.load(tmp_path / "bad.npz")


def test_episode_priority_sampling_is_dense_rank_minus_one():
    rng = np.random.default_rng(0)
    b = EpisodeBuffer(40, 4, 1, 0, 1, prioritised=True)
    b.store(np.zeros((4, 5, 1)), np.zeros((4, 4, 0)), np.zeros((4, 4, 1)), np.zeros((4, 4)),
            priority=[0.0, 0.0, 1.0, 3.0])            # dense ranks 0, 0, 1, 2
    ep, _ = b.sample_indices(30_000, rng)
    freq = np.bincount(ep, minlength=4) / ep.size
    np.testing.assert_allclose(freq, [0, 0, 1 / 3, 2 / 3], atol=0.015)
    u = EpisodeBuffer(40, 4, 1, 0, 1, prioritised=True)
    u.store(np.zeros((4, 5, 1)), np.zeros((4, 4, 0)), np.zeros((4, 4, 1)), np.zeros((4, 4)),
            priority=[2.0] * 4)                        # all equal: uniform
    ep, _ = u.sample_indices(20_000, rng)
    np.testing.assert_allclose(np.bincount(ep, minlength=4) / ep.size, 0.25, atol=0.015)


# ------------------------------------------------------------------ DDPG pieces
def test_target_clip_is_the_shifted_original():
    assert target_clip(0.98, 1.0, 0.0, 0) == pytest.approx((-50.0, 0.0))    # task only
    assert target_clip(0.98, 0.0, 1.0, 1) == pytest.approx((0.0, 50.0))     # MISC
    assert target_clip(0.98, 1.0, 1.0, 1) == pytest.approx((-50.0, 50.0))   # MISC-r
    assert target_clip(0.98, 1.0, 1.0, 2) == pytest.approx((-50.0, 100.0))  # two goal states


def test_bellman_target_is_clipped():
    agent = DDPG(3, 2, hidden=(8,), target_clip=(-1.0, 0.5), gamma=0.9)
    x2 = torch.zeros(4, 3)
    y = agent.critic_target_value(torch.tensor([[-10.0], [0.0], [0.2], [10.0]]), x2)
    assert float(y.min()) == -1.0 and float(y.max()) == 0.5
    free = DDPG(3, 2, hidden=(8,), target_clip=None, gamma=0.9)
    assert float(free.critic_target_value(torch.tensor([[10.0]]), torch.zeros(1, 3))) > 9.0


def test_one_target_update_per_cycle_with_polyak(tmp_path):
    run = lean_run(tmp_path)
    run.cycle()  # first cycle: data, 4 gradient steps, one target update
    d = run.agent.ddpg
    assert d.n_updates == 4 and d.n_target_updates == 1
    before = [p.detach().clone() for p in d.actor_target.parameters()]
    run.cycle()
    after_online = list(d.actor.parameters())
    for b, t, o in zip(before, d.actor_target.parameters(), after_online):
        torch.testing.assert_close(t, 0.95 * b + 0.05 * o.detach())
    assert d.n_updates == 8 and d.n_target_updates == 2


def test_cycle_is_one_episode_per_env_and_the_paper_counts(tmp_path):
    run = lean_run(tmp_path, n_envs=3, intrinsic={"hidden": [16]})
    calls = {"est": 0}
    real = run.intrinsic.update

    def counting(traj, acts):
        calls["est"] += 1
        assert traj.shape == (8, STEPS + 1, 6)       # mi_batch_episodes whole episodes
        return real(traj, acts)

    run.intrinsic.update = counting
    run.cycle()
    assert run.step == 3 * STEPS and run.episodes == 3 and len(run.buffer) == 3
    assert run.agent.ddpg.n_updates == 4 and calls["est"] == 4   # one estimator step per gradient step
    s = LeanDDPGSettings()
    assert (s.gradient_steps, s.batch_size, s.mi_batch_episodes, s.tau) == (40, 256, 256, 0.05)
    paper = TrainConfig(preset="paper").resolve()
    assert paper.engine == "lean" and paper.n_envs == 32
    assert paper.n_envs * 50 == 1600 and paper.total_steps == 4_000_000


def test_buffer_holds_the_raw_terminal_state(tmp_path):
    run = lean_run(tmp_path, n_envs=2)
    O, G, A, R, succ = run.collect()
    envs = run.envs.envs
    for i in range(2):
        np.testing.assert_array_equal(O[i, -1], envs[i]._state().astype(np.float32))
    # goals hidden for MISC (zero_goals), task reward from the true goal
    assert not G.any()
    assert set(np.unique(R)) <= {-1.0, 0.0}


def test_exploration_mix():
    rng = np.random.default_rng(0)
    u = explore(np.zeros((20_000, 2)), noise=0.2, random_eps=0.3, rng=rng)
    assert u.min() >= -1 and u.max() <= 1
    wide = np.abs(u[:, 0]) > 0.8          # practically only uniform draws reach this far
    assert wide.mean() == pytest.approx(0.3 * 0.2, abs=0.01)
    assert np.std(u[~(np.abs(u) > 0.8).any(1)][:, 0]) < 0.4


def test_update_matches_sb3_ddpg_on_the_same_batch():
    """One critic + actor step of the lean DDPG equals SB3's (our MISCDDPG, one gradient
    step, on the same normalised batch and the same initial weights)."""
    import gymnasium as gym
    from gymnasium import spaces
    from stable_baselines3.common.type_aliases import ReplayBufferSamples

    from misc.sb3.offpolicy import MISCDDPG

    class Flat(gym.Env):
        observation_space = spaces.Box(-5, 5, (6,), np.float32)
        action_space = spaces.Box(-1, 1, (2,), np.float32)

        def reset(self, seed=None, options=None):
            return np.zeros(6, np.float32), {}

        def step(self, a):
            return np.zeros(6, np.float32), 0.0, False, False, {}

    sb3 = MISCDDPG("MlpPolicy", Flat(), learning_rate=1e-3, gamma=0.98, tau=0.05, batch_size=16,
                   action_l2=1.0, policy_kwargs={"net_arch": [32, 32]}, learning_starts=0, seed=0)
    lean = DDPG(6, 2, hidden=(32, 32), gamma=0.98, polyak=0.95, action_l2=1.0, target_clip=None)
    # copy SB3's initial weights into the lean networks (same layer order)
    pairs = [(sb3.actor.mu, lean.actor.net), (sb3.actor_target.mu, lean.actor_target.net),
             (sb3.critic.qf0, lean.critic.net), (sb3.critic_target.qf0, lean.critic_target.net)]
    for src, dst in pairs:
        dst.load_state_dict({k: v.clone() for k, v in src.state_dict().items()})
    g = torch.Generator().manual_seed(1)
    batch = ReplayBufferSamples(observations=torch.randn(16, 6, generator=g),
                                actions=torch.rand(16, 2, generator=g) * 2 - 1,
                                next_observations=torch.randn(16, 6, generator=g),
                                dones=torch.zeros(16, 1), rewards=-torch.rand(16, 1, generator=g),
                                discounts=None)

    class OneBatch:
        def sample(self, n, env=None):
            return batch
    sb3.replay_buffer = OneBatch()
    sb3.set_logger(__import__("stable_baselines3.common.logger", fromlist=["configure"]).configure(None, [""]))
    sb3.train(gradient_steps=1, batch_size=16)
    lean.update(batch.observations, batch.actions, batch.rewards, batch.next_observations)
    lean.update_targets()
    for src, dst in pairs:
        for (k, a), b in zip(src.state_dict().items(), dst.state_dict().values()):
            torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6, msg=f"{k} differs")


# ------------------------------------------------------------------ estimator gradient
def test_fused_dv_gradient_equals_autograd():
    torch.manual_seed(0)
    net = StatisticsNetwork(3, 2, hidden=(16,))
    c, g = torch.randn(37, 9, 3), torch.randn(37, 9, 2) * 3
    perm = within_permutations(37, 9, torch.Generator().manual_seed(0))
    joint, log_den = dv_terms(net, c, g, perm)
    loss = -(joint - log_den).mean()
    loss.backward()
    ref = [p.grad.clone() for p in net.parameters()]
    net.zero_grad(set_to_none=True)
    est, ld = dv_backward(net, c, g, perm, chunk=5)
    assert est == pytest.approx(float(-loss.detach()), abs=1e-6)
    assert ld == pytest.approx(float(log_den.exp().mean()), abs=1e-6)
    for r, p in zip(ref, net.parameters()):
        torch.testing.assert_close(p.grad, r, rtol=1e-4, atol=1e-7)


# ------------------------------------------------------------------ whole runs
def test_lean_run_directory_resume_and_loading(tmp_path):
    cfg = tiny_config(tmp_path / "run", engine="lean", total_steps=100, eval_every=40,
                      checkpoint_every=40)
    from misc.run.train import train

    out = train(cfg, progress=False)
    r = rows(out)
    assert [int(x["step"]) for x in r] == [40, 80, 100]
    for x in r:
        assert 0.0 <= float(x["success_rate"]) <= 1.0
        assert math.isfinite(float(x["mi_estimate"]))
        assert math.isfinite(float(x["object_motion"])) and float(x["random_object_motion"]) >= 0
    state = ck.read_state(ck.latest_checkpoint(out))
    assert state["engine"] == "lean" and state["step"] == 100
    assert set(state["files"]) == {"model", "estimator", "replay_buffer"}
    stored = TrainConfig.from_yaml(out / "config.yaml")
    assert stored.engine == "lean" and stored.algo_kwargs["gradient_steps"] == 4
    assert stored.algo_kwargs["target_clip"] == "auto" and stored.torch_threads == 1
    loaded = load_run(out)
    env = loaded.make_env()
    obs, _ = env.reset(seed=0)
    a = loaded.predict(obs)
    assert a.shape == (3,) and np.all(np.abs(a) <= 1)
    env.close()
    # resume to a longer budget: rows up to the checkpoint are kept, training continues
    more = cfg.replace(total_steps=160)
    train(more, progress=False)
    assert [int(x["step"]) for x in rows(out)] == [40, 80, 100, 140, 160]


def test_lean_runs_are_deterministic(tmp_path):
    from misc.run.train import train

    outs = []
    for name in ("a", "b"):
        cfg = tiny_config(tmp_path / name, engine="lean", total_steps=60, eval_every=60,
                          checkpoint_every=60, reward="task", objective=None)
        outs.append(train(cfg, progress=False))
    sa = torch.load(ck.latest_checkpoint(outs[0]) / "agent.pt", weights_only=True)
    sb = torch.load(ck.latest_checkpoint(outs[1]) / "agent.pt", weights_only=True)
    for k in sa["ddpg"]["actor"]:
        torch.testing.assert_close(sa["ddpg"]["actor"][k], sb["ddpg"]["actor"][k], rtol=0, atol=0)


def test_lean_refuses_what_it_cannot_do(tmp_path):
    with pytest.raises(ValueError, match="lean"):
        tiny_config(tmp_path / "x", engine="lean", algo="sac").validate()
    with pytest.raises(ValueError, match="not settings of the lean"):
        tiny_config(tmp_path / "x", engine="lean", algo_kwargs={"train_freq": [1, "episode"]}).validate()
    with pytest.raises(ValueError, match="batch_size"):
        tiny_config(tmp_path / "x", engine="lean", algo_kwargs={"batch_size": 0}).validate()
    with pytest.raises(ValueError, match="engine"):
        TrainConfig(engine="jax").resolve()


def test_misc_reward_update_fused_equals_autograd(monkeypatch):
    import misc.rewards.misc_reward as mr
    from misc.estimators.objective import Objective

    layout = tiny_goal_env.LAYOUT
    obj = Objective.parse("grip_pos:object_pos", layout)
    rng = np.random.default_rng(0)
    traj = rng.normal(size=(16, 11, 6)).astype(np.float32)
    traj[:, :, 3:] = traj[:, :, :3] * 0.5 + 0.1 * traj[:, :, 3:]     # dependent goal state
    fused, plain = mr.MISCReward(obj, seed=3), mr.MISCReward(obj, seed=3)
    outs_f = [fused.update(traj) for _ in range(3)]
    monkeypatch.setattr(mr, "fused_supported", lambda net: False)
    outs_p = [plain.update(traj) for _ in range(3)]
    for a, b in zip(outs_f, outs_p):
        assert a["mi_estimate"] == pytest.approx(b["mi_estimate"], abs=1e-5)
        assert a["mi_loss"] == pytest.approx(b["mi_loss"], abs=1e-5)
    for p, q in zip(fused.nets.parameters(), plain.nets.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(fused._last_den, plain._last_den)


def test_auto_target_clip_only_where_the_reward_range_is_known(tmp_path):
    assert target_clip(0.98, 1.0, 0.0, 0, task_high=1.0) == pytest.approx((0.0, 50.0))
    task = lean_run(tmp_path / "t", reward="task", objective=None)   # TinyGoal: range unknown
    assert task.target_clip is None
    misc = lean_run(tmp_path / "m")                                   # MI reward only: [0, 1]
    assert misc.target_clip == pytest.approx((0.0, 50.0))
    paper = TrainConfig(env_id="bullet_envs/FetchPush-v1", reward="task", preset="paper",
                        run_dir=str(tmp_path / "p")).validate()
    assert LeanRun(paper, progress=False).target_clip == pytest.approx((-50.0, 0.0))


@pytest.mark.parametrize("engine", ["lean", "sb3"])
def test_training_prints_evaluations_and_a_final_line_when_not_a_terminal(tmp_path, capsys, engine):
    from misc.run.train import train

    cfg = tiny_config(tmp_path / engine, engine=engine, total_steps=60, eval_every=40,
                      checkpoint_every=0, reward="task", objective=None)
    train(cfg, progress=True)
    err = capsys.readouterr().err
    assert "eval step 40: success" in err
    assert "step 60/60 (100.0%)" in err and "done in" in err
    assert "\r" not in err            # plain log lines, no terminal redraws


def test_a_lean_run_loads_in_a_fresh_process(tmp_path):
    """misc eval / misc video load a lean run without anything imported beforehand."""
    import subprocess
    import sys

    from misc.run.train import train

    cfg = tiny_config(tmp_path / "run", engine="lean", env_id="bullet_envs/FetchReach-v1",
                      reward="task", objective=None, total_steps=100, n_envs=2, eval_every=0,
                      checkpoint_every=0, intrinsic={})
    out = train(cfg, progress=False)
    res = subprocess.run([sys.executable, "-m", "misc.commands.cli", "eval", str(out), "--episodes", "1"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "success rate" in res.stdout


def test_lean_variants_from_a_misc_run(tmp_path):
    """misc-r / misc-p / misc-t use the MISC run's estimator frozen; misc-f starts from its
    networks and normalisers; each trains and evaluates."""
    from misc.run.train import train

    src = train(tiny_config(tmp_path / "misc", engine="lean", total_steps=60, eval_every=0,
                            checkpoint_every=0), progress=False)
    src_agent = torch.load(ck.latest_checkpoint(src) / "agent.pt", weights_only=True)
    for reward, extra in (("misc-r", {"estimator_from": str(src)}),
                          ("misc-p", {"estimator_from": str(src)}),
                          ("misc-f", {"policy_from": str(src)})):
        cfg = tiny_config(tmp_path / reward, engine="lean", reward=reward, total_steps=40,
                          eval_every=0, checkpoint_every=0, **extra).validate()
        run = LeanRun(cfg, progress=False)
        if reward == "misc-f":
            run.copy_policy_from(src)
            for k, v in src_agent["ddpg"]["actor"].items():
                torch.testing.assert_close(run.agent.ddpg.actor.state_dict()[k], v)
            assert run.agent.o_norm.count == src_agent["o_norm"]["count"]
            assert run.agent.g_norm.count == 0      # the source saw zero goals only
            assert run.reward_intr is None          # w_intrinsic = 0: task reward only
        else:
            assert run.intrinsic.frozen and not run.train_estimator
            before = [p.detach().clone() for p in run.intrinsic.nets.parameters()]
        if reward == "misc-p":
            assert run.priority is run.intrinsic and run.reward_intr is None and run.buffer.prioritised
        if reward == "misc-r":
            assert run.reward_intr is run.intrinsic
        run.cycle()
        run.cycle()
        if reward != "misc-f":
            for b, p in zip(before, run.intrinsic.nets.parameters()):
                torch.testing.assert_close(p, b, rtol=0, atol=0)   # frozen: not trained
        if reward == "misc-p":
            assert (run.buffer.priority[:len(run.buffer)] >= 0).all()
        run.close()
        out = train(cfg, progress=False)
        assert [int(x["step"]) for x in rows(out)] == [40]


def test_tensorboard_gets_points_every_cycle_not_only_at_evaluations(tmp_path):
    """Dense TensorBoard on the lean engine: every cycle writes the collected episodes'
    return, env steps/s, and once training the losses, Q values (SB3's tag names), the
    estimator's bound and the MI reward's batch mean and clip rate."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from misc.run.train import train
    from tiny_goal_env import tiny_config

    cfg = tiny_config(tmp_path / "run", engine="lean")
    train(cfg, progress=False)
    acc = EventAccumulator(str(tmp_path / "run" / "tb" / "lean"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"rollout/ep_rew_mean", "time/fps", "train/critic_loss", "train/actor_loss",
            "train/q_mean", "misc/mi_estimate", "misc/mi_reward_batch_mean",
            "misc/mi_reward_clip_rate"} <= tags, tags
    evals = len(acc.Scalars("eval/success_rate"))
    cycles = len(acc.Scalars("rollout/ep_rew_mean"))
    assert cycles > evals and len(acc.Scalars("train/critic_loss")) > evals
