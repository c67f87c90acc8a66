"""DIAYN (misc.rewards.diayn), its skill wrapper (bullet_envs.skills) and MISC+DIAYN
(misc.run.skills): the known answer (separable skills: accuracy ~1 and reward -> log K;
indistinguishable ones: reward ~0), the reward's formula and its skill read from
next_obs, the wrapper's one-hot / layout / spaces / seeding / check_env, persistence,
freezing, clear errors, the wiring (``--reward diayn`` wraps every env of a run, on both
engines, training and evaluation), tiny end-to-end runs that resume and evaluate, and
misc+diayn starting from the MISC policy (same actions at step 0, for every skill)."""
import dataclasses
import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

import bullet_envs  # noqa: F401
from bullet_envs.layout import ObsLayout
from bullet_envs.skills import SkillWrapper, obs_layout_of, skill_of
from misc.configuration.config import TrainConfig
from misc.configuration.modes import get_mode, mode_names
from misc.rewards import BuildContext, spec
from misc.rewards.diayn import SPEC, DIAYNReward, DIAYNSettings, default_state

sys.path.insert(0, str(Path(__file__).parent))
from tiny_goal_env import TINY_LEAN, TINY_PPO, tiny_config  # noqa: E402

K = 4
LAYOUT = ObsLayout((("grip_pos", 3), ("object_pos", 3), ("skill", K)))
NO_SKILL = ObsLayout((("grip_pos", 3), ("object_pos", 3)))
#: skill centres of the object position, around Fetch's table position (metres)
CENTRES = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1], [0.1, 0.1, 0]],
                   np.float32) + np.array([1.3, 0.75, 0.42], np.float32)
SMALL = dict(hidden=(64, 64), lr=3e-3, batch_size=256)
FETCH, PLAYGROUND = "bullet_envs/FetchPush-v1", "bullet_envs/PlayGround-v1"


def layout(k):
    return ObsLayout((("grip_pos", 3), ("object_pos", 3), ("skill", k)))


def episodes(rng, B, T, separable, k=K):
    """B episodes of T+1 states with a skill each: object positions near the skill's own
    centre (1 cm noise) when ``separable``, else the same distribution for every skill;
    the gripper is noise either way."""
    z = rng.integers(k, size=B)
    tr = np.zeros((B, T + 1, 6 + k), np.float32)
    tr[:, :, :3] = rng.normal(size=(B, T + 1, 3))
    centre = CENTRES[z][:, None] if separable else CENTRES[0]
    tr[:, :, 3:6] = centre + rng.normal(scale=0.01 if separable else 0.05, size=(B, T + 1, 3))
    tr[np.arange(B), :, 6 + z] = 1
    return tr


def flat(tr):
    d = tr.shape[-1]
    return tr[:, :-1].reshape(-1, d), tr[:, 1:].reshape(-1, d)


# --------------------------------------------------------------------- known answer
@pytest.mark.parametrize("k", [2, 4, 5])
def test_separable_skills_reach_accuracy_one_and_reward_log_k(k):
    """Measured (seeds 0-2, K = 4): accuracy 1.0 and mean reward 1.3857-1.3859 of
    log 4 = 1.3863 on held-out states after 200 updates; a fresh discriminator gives ~0."""
    rng = np.random.default_rng(k)
    d = DIAYNReward(layout(k), k, state="object_pos", scale=1.0, seed=k, **SMALL)
    o, o1 = flat(episodes(rng, 256, 10, True, k))       # held out
    assert abs(float(d.reward(o, o1).mean())) < 0.05    # q ~ uniform before training
    for _ in range(200):
        stats = d.update(episodes(rng, 32, 10, True, k))
    r = d.reward(o, o1)
    assert d.accuracy(o1) > 0.99 and stats["diayn_accuracy"] > 0.98
    assert 0.97 * math.log(k) < r.mean() <= math.log(k) + 1e-6   # log q <= 0: r <= log K
    assert d.discriminability(o1) == pytest.approx(float(r.mean()), rel=1e-5)
    assert d.mi_estimate(episodes(rng, 64, 10, True, k)) > 0.97 * math.log(k)


def test_indistinguishable_skills_earn_nothing():
    """With the state independent of the skill, E[log q(z|s)] <= log p(z) for any q
    (Gibbs): the mean reward on held-out states is <= 0 up to sampling error, and a trained
    q stays near uniform (measured -0.0015 .. 0.001 for seeds 0-2, accuracy ~1/K)."""
    rng = np.random.default_rng(0)
    d = DIAYNReward(LAYOUT, K, state="object_pos", scale=1.0, seed=0, **SMALL)
    o, o1 = flat(episodes(rng, 256, 10, False))
    for _ in range(200):
        d.update(episodes(rng, 32, 10, False))
    r = d.reward(o, o1)
    assert -0.05 < r.mean() < 0.01
    assert d.accuracy(o1) < 0.4


def test_reward_is_scaled_log_q_of_the_next_states_skill_minus_log_p():
    rng = np.random.default_rng(0)
    d = DIAYNReward(LAYOUT, K, state="object_pos", scale=0.75, seed=1, **SMALL)
    for _ in range(5):
        d.update(episodes(rng, 16, 5, True))
    o, o1 = flat(episodes(rng, 8, 5, True))
    logq = d.log_q(o1)
    z = skill_of(o1, LAYOUT)
    want = 0.75 * (logq[np.arange(len(z)), z] + math.log(K))
    np.testing.assert_allclose(d.reward(o, o1), want, rtol=1e-5, atol=1e-6)
    # the skill comes from next_obs (obs's is ignored); another skill, another log q
    o_other = o.copy()
    o_other[:, 6:] = np.roll(o_other[:, 6:], 1, axis=1)
    np.testing.assert_array_equal(d.reward(o_other, o1), d.reward(o, o1))
    o1_other = o1.copy()
    o1_other[:, 6:] = np.roll(o1[:, 6:], 1, axis=1)
    z2 = (z + 1) % K
    np.testing.assert_allclose(d.reward(o, o1_other),
                               0.75 * (logq[np.arange(len(z)), z2] + math.log(K)), rtol=1e-5,
                               atol=1e-6)
    # only the named state slice matters
    o1_grip = o1.copy()
    o1_grip[:, :3] += 10.0
    np.testing.assert_array_equal(d.reward(o, o1_grip), d.reward(o, o1))
    assert d.reward(None, o1).shape == (len(o1),) and d.reward(o, o1).dtype == np.float32


def test_update_trains_on_next_states_and_reports_before_the_step():
    rng = np.random.default_rng(0)
    tr = episodes(rng, 8, 5, True)
    d = DIAYNReward(LAYOUT, K, state="object_pos", batch_size=None, seed=0, **{
        k: v for k, v in SMALL.items() if k != "batch_size"})
    frozen = DIAYNReward(LAYOUT, K, state="object_pos", batch_size=None, seed=0, **{
        k: v for k, v in SMALL.items() if k != "batch_size"})
    stats = d.update(tr)
    # before the step: what a frozen twin with the same weights (and statistics) reports
    frozen.norm.update(tr[:, 1:, 3:6].reshape(-1, 3))
    frozen.freeze()
    assert frozen.update(tr) == pytest.approx(stats, rel=1e-6)
    assert stats["diayn_reward"] == pytest.approx(0.5 * (math.log(K) - stats["diayn_loss"]))
    # the initial states are not trained on: changing them changes nothing
    tr2 = tr.copy()
    tr2[:, 0, 3:6] += 5.0
    a, b = (DIAYNReward(LAYOUT, K, state="object_pos", seed=3, **SMALL) for _ in range(2))
    assert a.update(tr) == b.update(tr2)


# ------------------------------------------------------------- persistence, freezing
def test_state_dict_round_trip_through_torch_save(tmp_path):
    rng = np.random.default_rng(0)
    d = DIAYNReward(LAYOUT, K, state="object_pos", seed=1, hidden=(16,), batch_size=16)
    for _ in range(3):
        d.update(episodes(rng, 8, 5, True))
    path = tmp_path / "diayn.pt"
    torch.save(d.state_dict(), path)
    state = torch.load(path, weights_only=True)
    other = DIAYNReward(LAYOUT, K, state="object_pos", seed=1, hidden=(16,), batch_size=16)
    other.load_state_dict(state)
    o, o1 = flat(episodes(rng, 8, 5, True))
    np.testing.assert_array_equal(d.reward(o, o1), other.reward(o, o1))
    assert other.n_updates == 3
    tr = episodes(rng, 8, 5, True)
    assert d.update(tr) == other.update(tr)        # optimiser, statistics and draws restored
    np.testing.assert_array_equal(d.reward(o, o1), other.reward(o, o1))
    with pytest.raises(ValueError, match="hidden"):
        DIAYNReward(LAYOUT, K, state="object_pos", hidden=(8,)).load_state_dict(state)
    with pytest.raises(ValueError, match="n_skills"):
        DIAYNReward(layout(3), 3, state="object_pos", hidden=(16,)).load_state_dict(state)
    with pytest.raises(ValueError, match="format"):
        other.load_state_dict({"format": "icm-reward-v1"})


def test_frozen_reward_does_not_learn_and_reward_is_pure():
    rng = np.random.default_rng(0)
    d = DIAYNReward(LAYOUT, K, state="object_pos", seed=0, hidden=(16,), batch_size=16)
    d.update(episodes(rng, 8, 5, True))
    o, o1 = flat(episodes(rng, 8, 5, True))
    before = d.reward(o, o1)
    weights = {k: v.clone() for k, v in d.discriminator.state_dict().items()}
    norm = d.norm.state_dict()
    gen = d._gen.get_state()
    assert np.array_equal(d.reward(o, o1), before)           # reward() changes nothing
    assert all(torch.equal(v, d.discriminator.state_dict()[k]) for k, v in weights.items())
    d.freeze()
    stats = d.update(episodes(rng, 8, 5, True))
    assert math.isfinite(stats["diayn_loss"]) and d.n_updates == 1
    np.testing.assert_array_equal(d.reward(o, o1), before)
    assert torch.equal(gen, d._gen.get_state()) and d.norm.count == norm["count"]


# ---------------------------------------------------------------------------- errors
def test_no_skill_slot_is_a_clear_error():
    with pytest.raises(ValueError, match="needs a 'skill' slice.*SkillWrapper"):
        DIAYNReward(NO_SKILL, K, state="object_pos")
    with pytest.raises(ValueError, match="needs a skill slot.*SkillWrapper.*--reward diayn"):
        SPEC.make(BuildContext(layout=NO_SKILL, action_dim=3, env_id="TinyGoal-v0"))
    with pytest.raises(ValueError, match="obs_layout"):
        SPEC.make(BuildContext(layout=None, action_dim=3))


@pytest.mark.parametrize("n", [1, 0, -2, 2.5, True, "3"])
def test_bad_n_skills(n):
    with pytest.raises(ValueError, match="n_skills must be an int >= 2"):
        DIAYNReward(LAYOUT, n, state="object_pos")
    with pytest.raises(ValueError, match="DIAYN n_skills must be an int >= 2"):
        DIAYNSettings(n_skills=n)
    with pytest.raises(ValueError, match="n_skills must be an int >= 2"):
        SkillWrapper(gym.make("TinyGoal-v0"), n)
    with pytest.raises(ValueError, match="DIAYN n_skills must be an int >= 2"):
        TrainConfig(env_id="TinyGoal-v0", reward="diayn", intrinsic={"n_skills": n}).validate()


@pytest.mark.parametrize("kw, match", [
    ({"state": "ball_pos"}, "unknown state name.*'ball_pos'.*valid names: grip_pos, object_pos"),
    ({"state": "object_pos+skill"}, "must not include the skill"),
    ({"state": "object_pos++grip_pos"}, "empty state name"),
    ({"n_skills": 3}, "n_skills = 3 but the observation's skill slice has 4"),
    ({"hidden": ()}, "hidden must be a non-empty list"),
    ({"lr": 0.0}, "lr must be finite"),
    ({"scale": float("inf")}, "scale must be finite"),
    ({"batch_size": 0}, "batch_size must be a positive int"),
    ({"normalize": "yes"}, "normalize must be true or false"),
])
def test_bad_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        DIAYNReward(LAYOUT, **{"n_skills": K, "state": "object_pos", **kw})


def test_bad_inputs():
    rng = np.random.default_rng(0)
    d = DIAYNReward(LAYOUT, K, state="object_pos", hidden=(16,))
    o, o1 = flat(episodes(rng, 4, 3, True))
    no_skill = o1.copy()
    no_skill[:, 6:] = 0
    with pytest.raises(ValueError, match="skill slice of next_obs is not a one-hot"):
        d.reward(o, no_skill)
    normalised = o1.copy()
    normalised[:, 6:] = (normalised[:, 6:] - 0.25) / 0.43
    with pytest.raises(ValueError, match="not a one-hot"):
        d.reward(o, normalised)
    with pytest.raises(ValueError, match="not a one-hot"):
        d.update(np.concatenate([o1[None], no_skill[None]], axis=0)[:, :5])
    bad = o1.copy()
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="next_obs contains NaN"):
        d.reward(o, bad)
    with pytest.raises(ValueError, match=r"next_obs: expected shape \(N, 10\)"):
        d.reward(o, o1[:, :6])
    with pytest.raises(ValueError, match="different lengths"):
        d.reward(o[:-1], o1)
    with pytest.raises(ValueError, match="T >= 1"):
        d.update(episodes(rng, 4, 0, True))


def test_spec_settings_and_default_state():
    assert spec("diayn") is SPEC and SPEC.needs == frozenset({"skill"})
    s = DIAYNSettings()
    assert (s.n_skills, s.scale, s.hidden, s.lr, s.state, s.w_misc) == (5, 0.5, (300, 300),
                                                                        3e-4, None, 0.0)
    assert "diayn" in mode_names() and "misc+diayn" in mode_names()
    m = get_mode("misc+diayn")
    assert m.method == "diayn" and m.copy_policy and m.source == "policy_from"
    assert (m.w_task, m.w_intrinsic, m.zero_goals) == (0.0, 1.0, True)
    fetch = ObsLayout((("grip_pos", 3), ("object_pos", 3), ("skill", 5)))
    assert default_state(BuildContext(layout=fetch, env_id=FETCH)) == "object_pos"
    assert default_state(BuildContext(layout=fetch, env_id=PLAYGROUND)) == "ball_pos"
    assert default_state(BuildContext(layout=fetch, env_id="X",
                                      objective="grip_pos:object_pos")) == "object_pos"
    with pytest.raises(ValueError, match="no default state.*intrinsic.state.*grip_pos, object_pos"):
        default_state(BuildContext(layout=fetch, env_id="bullet_envs/FetchReach-v1"))
    d = SPEC.make(BuildContext(layout=fetch, action_dim=4, env_id=FETCH, seed=7),
                  {"hidden": [8]})
    assert d.state == "object_pos" and d.seed == 7 and d.n_skills == 5
    with pytest.raises(ValueError, match="w_misc > 0.*misc\\+diayn --policy-from"):
        SPEC.make(BuildContext(layout=fetch, action_dim=4, env_id=FETCH), {"w_misc": 0.5})


# --------------------------------------------------------------------------- wrapper
@pytest.mark.parametrize("env_id", [FETCH, PLAYGROUND])
def test_wrapper_one_hot_layout_spaces_and_check_env(env_id):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    raw = gym.make(env_id)
    env = SkillWrapper(gym.make(env_id), 3)
    try:
        key = raw.unwrapped.obs_key
        inner = raw.unwrapped.obs_layout
        lay = obs_layout_of(env)
        assert lay.names == inner.names + ("skill",) and lay.slice("skill") == slice(
            inner.size, inner.size + 3)
        assert obs_layout_of(raw) == inner and env.unwrapped.obs_layout == inner
        seen = set()
        for seed in range(12):
            obs, info = env.reset(seed=seed)
            want, _ = raw.reset(seed=seed)
            state = obs if key is None else obs[key]
            code = state[-3:]
            assert state.shape == (inner.size + 3,) and env.observation_space.contains(obs)
            assert code.sum() == 1 and code[info["skill"]] == 1 and env.skill == info["skill"]
            np.testing.assert_array_equal(state[:-3], want if key is None else want[key])
            seen.add(info["skill"])
        assert seen == {0, 1, 2}
        obs, *_ = env.step(env.action_space.sample())
        assert (obs if key is None else obs[key])[-3:][env.skill] == 1
    finally:
        raw.close()
        env.close()
    with pytest.warns(UserWarning):  # gymnasium: infinite bounds of the state entries
        check_env(SkillWrapper(gym.make(env_id).unwrapped, 3), skip_render_check=True)
    sb3_check_env(SkillWrapper(gym.make(env_id).unwrapped, 3), warn=True)


def test_wrapper_skills_follow_the_reset_seed_and_stay_for_the_episode():
    def skills(env, seeds):
        out = []
        for s in seeds:
            _, info = env.reset(seed=s)
            out.append(info["skill"])
        return out

    a, b = SkillWrapper(gym.make("TinyGoal-v0"), 5), SkillWrapper(gym.make("TinyGoal-v0"), 5)
    assert skills(a, range(40)) == skills(b, range(40))
    counts = np.bincount(skills(a, range(1000, 1500)), minlength=5)
    assert counts.min() > 70                                 # ~uniform: 100 expected each
    # unseeded resets continue the stream of the last seed
    a.reset(seed=3)
    b.reset(seed=3)
    assert skills(a, [None] * 20) == skills(b, [None] * 20)
    obs, info = a.reset(seed=9)
    for _ in range(10):
        obs, *_ = a.step(a.action_space.sample())
        assert obs["observation"][6 + info["skill"]] == 1
    # the env's own randomness is untouched: same initial state with and without the wrapper
    raw = gym.make("TinyGoal-v0")
    np.testing.assert_array_equal(a.reset(seed=4)[0]["observation"][:6],
                                  raw.reset(seed=4)[0]["observation"])


def test_wrapper_fixed_skills_and_errors():
    env = SkillWrapper(gym.make("TinyBox-v0"), 3, skill=2)
    assert obs_layout_of(env).names == ("grip_pos", "object_pos", "skill")
    assert {env.reset(seed=s)[1]["skill"] for s in range(10)} == {2}
    obs, info = env.reset(seed=0, options={"skill": 1})
    assert info["skill"] == 1 and obs[6 + 1] == 1 and obs.shape == (9,)
    env.set_skill(None)
    assert len({env.reset(seed=s)[1]["skill"] for s in range(20)}) == 3
    with pytest.raises(ValueError, match=r"skill must be an int in \[0, 2\]"):
        SkillWrapper(gym.make("TinyBox-v0"), 3, skill=3)
    with pytest.raises(ValueError, match=r"options\['skill'\]"):
        env.reset(options={"skill": -1})
    with pytest.raises(ValueError, match="already has a 'skill' slice"):
        SkillWrapper(env, 3)
    with pytest.raises(gym.error.ResetNeeded):
        SkillWrapper(gym.make("TinyBox-v0"), 3).step(np.zeros(3))

    class Image(gym.Env):
        observation_space = gym.spaces.Box(0, 255, (4, 4, 3), np.uint8)
        action_space = gym.spaces.Box(-1, 1, (1,))

    with pytest.raises(ValueError, match="must be a flat \\(1-D\\) Box"):
        SkillWrapper(Image(), 3)


# ---------------------------------------------------------------------------- wiring
def test_reward_diayn_wraps_the_envs_of_a_run():
    from misc.run.envs import make_env, probe_env
    from misc.lean.trainer import EnvSpec
    from misc.run.skills import method_wrapper

    cfg = TrainConfig(env_id="TinyGoal-v0", reward="diayn",
                      intrinsic={"n_skills": 3, "state": "object_pos"}).validate()
    assert cfg.intrinsic == {**dataclasses.asdict(DIAYNSettings(n_skills=3, state="object_pos")),
                      "hidden": [300, 300]}                  # every setting recorded
    lay, key, act = probe_env(cfg)
    assert lay.names[-1] == "skill" and lay.size == 9 and key == "observation" and act == 3
    obs, info = make_env(cfg).reset(seed=0)
    assert obs["observation"].shape == (9,) and obs["observation"][6 + info["skill"]] == 1
    spec_ = EnvSpec(cfg.env_id, method_wrapper(cfg))
    assert spec_.obs_dim == 9 and spec_.layout == lay
    plain = TrainConfig(env_id="TinyGoal-v0", reward="misc",
                        objective="grip_pos:object_pos").validate()
    assert method_wrapper(plain) is None and probe_env(plain)[0].size == 6
    with pytest.raises(ValueError, match="needs policy_from"):
        TrainConfig(env_id="TinyGoal-v0", reward="misc+diayn").validate()


def _tiny_diayn(run_dir, **kw):
    kw.setdefault("intrinsic", {"n_skills": 3, "state": "object_pos", "hidden": [16]})
    return tiny_config(run_dir, reward="diayn", objective=None, **kw)


@pytest.mark.parametrize("engine, algo", [("lean", "ddpg"), ("sb3", "ddpg"), ("sb3", "sac"),
                                          ("sb3", "ppo")])
def test_tiny_diayn_run_trains_resumes_and_evaluates(tmp_path, engine, algo):
    from misc.run import checkpoint as ck
    from misc.commands.cli import main
    from misc.run.runs import load_run
    from misc.run.train import train

    run = tmp_path / "run"
    cfg = _tiny_diayn(run, engine=engine, algo=algo, total_steps=100, checkpoint_every=60)
    train(cfg, progress=False)
    loaded = load_run(run)
    assert isinstance(loaded.intrinsic, DIAYNReward) and loaded.intrinsic.n_updates > 0
    assert loaded.intrinsic.frozen and loaded.intrinsic.n_skills == 3
    n = loaded.intrinsic.n_updates
    train(cfg.replace(total_steps=160), progress=False)
    assert ck.read_state(ck.latest_checkpoint(run))["step"] >= 160
    assert load_run(run).intrinsic.n_updates > n            # resumed and trained on
    rows = (run / ck.EVAL_FILE).read_text().splitlines()
    header = rows[0].split(",")
    last = dict(zip(header, rows[-1].split(",")))
    assert math.isfinite(float(last["mi_reward_mean"]))      # DIAYN reward of the episodes
    assert math.isfinite(float(last["mi_estimate"]))         # its lower bound on I(Z; S)
    assert main(["eval", str(run), "--episodes", "2"]) == 0


# ---------------------------------------------------------------------- misc+diayn
def _source(tmp_path, engine, algo="ddpg"):
    from misc.run.train import train

    src = tmp_path / f"misc-{engine}-{algo}"
    train(tiny_config(src, engine=engine, algo=algo, total_steps=100), progress=False)
    return src


def _strip(obs, k):
    out = dict(obs)
    out["observation"] = obs["observation"][:-k]
    return out


def _start_policy(cfg):
    """The policy of a misc+diayn run right after its start from the MISC run (the steps
    train() takes before collecting anything), as raw obs -> action."""
    if cfg.engine == "lean":
        from misc.lean.trainer import LeanPolicy, LeanRun

        run = LeanRun(cfg, progress=False)
        run.copy_policy_from(cfg.policy_from)
        pol = LeanPolicy(run.spec, run.s, run.agent.state_dict(), cfg.zero_goals)
        run.close()
        return pol
    from misc.run.envs import make_vec_env, normalize, probe_env
    from misc.run.intrinsic import make_intrinsic
    from misc.sb3.build import build_model
    from misc.sb3.trainer import _copy_policy

    lay, _, act = probe_env(cfg)
    venv = normalize(make_vec_env(cfg), cfg)
    model = build_model(cfg, venv, make_intrinsic(cfg, lay, act))
    _copy_policy(model, cfg, venv)
    return lambda obs: model.predict(venv.normalize_obs(obs), deterministic=True)[0]


@pytest.mark.parametrize("engine, algo", [("lean", "ddpg"), ("sb3", "ddpg"), ("sb3", "sac"),
                                          ("sb3", "ppo")])
def test_misc_diayn_starts_from_the_misc_policy_for_every_skill(tmp_path, engine, algo):
    from misc.run.envs import make_env
    from misc.run.runs import load_run

    src = _source(tmp_path, engine, algo)
    cfg = tiny_config(tmp_path / "md", engine=engine, algo=algo, reward="misc+diayn",
                      policy_from=str(src), objective=None,
                      intrinsic={"n_skills": 3, "state": "object_pos", "hidden": [16]}).validate()
    start = _start_policy(cfg)
    misc_policy = load_run(src).predict
    env = make_env(cfg, monitor=False)
    rng = np.random.default_rng(0)
    diffs = []
    for z in range(3):
        obs, _ = env.reset(seed=5, options={"skill": z})
        for _ in range(4):
            a = start(obs)
            want = misc_policy(_strip(obs, 3))
            np.testing.assert_allclose(a, want, atol=1e-5)
            diffs.append(np.abs(want).max())
            obs, *_ = env.step(rng.uniform(-1, 1, 3))
    assert max(diffs) > 1e-3            # the MISC policy does something: not a trivial pass


def test_misc_diayn_trains_resumes_and_evaluates(tmp_path):
    from misc.run import checkpoint as ck
    from misc.commands.cli import main
    from misc.run.train import train

    src = _source(tmp_path, "lean")
    cfg = tiny_config(tmp_path / "md", engine="lean", reward="misc+diayn", policy_from=str(src),
                      objective=None, total_steps=100,
                      intrinsic={"n_skills": 3, "state": "object_pos", "hidden": [16]})
    train(cfg, progress=False)
    train(cfg.replace(total_steps=160), progress=False)
    assert ck.read_state(ck.latest_checkpoint(tmp_path / "md"))["step"] >= 160
    assert main(["eval", str(tmp_path / "md"), "--episodes", "2"]) == 0


def test_misc_diayn_adds_the_weighted_frozen_misc_reward(tmp_path):
    from misc.run.envs import probe_env
    from misc.run.intrinsic import make_intrinsic
    from misc.run.runs import load_run

    src = _source(tmp_path, "lean")
    cfg = tiny_config(tmp_path / "md", engine="lean", reward="misc+diayn", policy_from=str(src),
                      objective=None, intrinsic={"n_skills": 3, "state": "object_pos",
                                          "hidden": [16], "w_misc": 0.5}).validate()
    lay, _, act = probe_env(cfg)
    est = make_intrinsic(cfg, lay, act)
    assert est.extra is not None and est.extra.frozen and est.w_extra == 0.5
    misc_est = load_run(src).intrinsic
    rng = np.random.default_rng(0)
    tr = episodes(rng, 6, 5, True, 3)
    o, o1 = flat(tr)
    a = rng.uniform(-1, 1, (len(o), 3)).astype(np.float32)
    diayn_only = est.reward(o, o1, a) - 0.5 * misc_est.reward(o[:, :6], o1[:, :6], a)
    est.w_extra = 0.0
    np.testing.assert_allclose(diayn_only, est.reward(o, o1, a), atol=1e-5)


def test_misc_diayn_refuses_a_source_that_does_not_fit(tmp_path):
    from misc.run.train import train

    src = _source(tmp_path, "sb3")
    cfg = tiny_config(tmp_path / "md", engine="lean", reward="misc+diayn", policy_from=str(src),
                      objective=None, total_steps=100,
                      intrinsic={"n_skills": 3, "state": "object_pos", "hidden": [16]})
    with pytest.raises(ValueError, match="is a sb3 ddpg run; this run is a lean ddpg run"):
        train(cfg, progress=False)
    other = tiny_config(tmp_path / "md2", engine="lean", reward="misc+diayn",
                        policy_from=str(_source(tmp_path, "lean")), objective=None,
                        total_steps=100, intrinsic={"n_skills": 3, "state": "object_pos"},
                        algo_kwargs={**TINY_LEAN, "net_arch": [8, 8]})
    with pytest.raises(ValueError, match="does not fit"):
        train(other, progress=False)


# ------------------------------------------------------------- the real envs, CLI
def _write(path, data):
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.parametrize("env_id, algo, steps", [(FETCH, "ddpg", 100), (PLAYGROUND, "ppo", 400)])
def test_cli_diayn_on_the_bullet_envs_resumes_and_evaluates(tmp_path, env_id, algo, steps):
    """Fetch with the lean DDPG engine (the default), PlayGround with PPO; the
    discriminator's default state is the family's goal state (object_pos, ball_pos)."""
    from misc.run import checkpoint as ck
    from misc.commands.cli import main
    from misc.run.runs import load_run

    tiny = ({**TINY_LEAN, "learning_starts": 0} if algo == "ddpg"
            else {**TINY_PPO, "n_steps": 100, "batch_size": 100})
    conf = _write(tmp_path / "tiny.yaml", {"algo_kwargs": tiny, "eval_episodes": 1,
                                           "intrinsic": {"n_skills": 2, "hidden": [16]}})
    run = tmp_path / "run"
    argv = ["train", "--env", env_id, "--algo", algo, "--reward", "diayn", "--config", conf,
            "--run-dir", str(run), "--no-progress", "--no-report"]
    assert main(argv + ["--steps", str(steps)]) == 0
    loaded = load_run(run)
    assert loaded.intrinsic.state == ("object_pos" if env_id == FETCH else "ball_pos")
    assert loaded.intrinsic.n_updates > 0
    assert main(argv + ["--steps", str(2 * steps)]) == 0
    assert ck.read_state(ck.latest_checkpoint(run))["step"] >= 2 * steps
    assert main(["eval", str(run), "--episodes", "1"]) == 0
