"""DIAYN-init (reward ``diayn-f``): a DIAYN run's networks with the skill input fixed to one
skill, folded into the first layers' biases (misc.run.skills), then the task reward. Known
answers: the narrowed policy on ``obs`` acts as the source policy on ``[obs, onehot(K)]``
(lean and SB3, normalisers included); the skill choice; a tiny end-to-end run on
FetchPush-v1 from the command line."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from misc.run import checkpoint as ck
from misc.configuration.config import TrainConfig
from misc.run.skills import (DIAYN_INIT_FILE, diayn_init_settings, narrow_columns,
                         narrow_lean_agent, narrow_sb3_normalizer, narrow_sb3_policy,
                         one_hot, sb3_skill_values)

sys.path.insert(0, str(Path(__file__).parent))
from tiny_goal_env import TINY_LEAN, tiny_config  # noqa: E402

FETCH = "bullet_envs/FetchPush-v1"
DIAYN = {"n_skills": 3, "state": "object_pos", "hidden": [16]}


def test_narrow_columns_folds_the_fixed_inputs_into_the_bias():
    torch.manual_seed(0)
    src = torch.nn.Linear(7, 5)              # inputs: 3 state, 2 skill (from column 3), 2 more
    dst = torch.nn.Linear(5, 5)
    z = np.array([0.25, -2.0])
    out = narrow_columns(src.state_dict(), dst.state_dict(), at=3, z=z)
    dst.load_state_dict(out)
    x = torch.randn(11, 3, dtype=torch.float32)
    rest = torch.randn(11, 2)
    full = torch.cat([x, torch.as_tensor(z, dtype=torch.float32).expand(11, 2), rest], dim=1)
    np.testing.assert_allclose(dst(torch.cat([x, rest], 1)).detach(), src(full).detach(),
                               rtol=1e-5, atol=1e-6)
    # the weight lost columns 3 and 4, nothing else
    np.testing.assert_array_equal(out["weight"].numpy(),
                                  np.delete(src.weight.detach().numpy(), [3, 4], axis=1))
    with pytest.raises(ValueError, match="does not fit"):
        narrow_columns(src.state_dict(), torch.nn.Linear(4, 5).state_dict(), at=3, z=z)
    nobias_src, nobias_dst = torch.nn.Linear(7, 5, bias=False), torch.nn.Linear(5, 5, bias=False)
    with pytest.raises(ValueError, match="no bias"):
        narrow_columns(nobias_src.state_dict(), nobias_dst.state_dict(), at=3, z=z)


def test_settings_are_checked_and_recorded():
    assert diayn_init_settings({}) == {"skill": "best", "select_episodes": 10}
    assert diayn_init_settings({"skill": 2})["skill"] == 2
    for bad, match in (({"skill": -1}, "skill"), ({"skill": "worst"}, "skill"),
                       ({"select_episodes": 0}, "select_episodes"), ({"n_skills": 3}, "unknown")):
        with pytest.raises(ValueError, match=match):
            diayn_init_settings(bad)
    cfg = TrainConfig(env_id=FETCH, reward="diayn-f", policy_from="somewhere").resolve()
    assert cfg.intrinsic == {"skill": "best", "select_episodes": 10}
    assert cfg.w_task == 1.0 and cfg.w_intrinsic == 0.0 and cfg.zero_goals is False
    assert not cfg.needs_intrinsic()
    with pytest.raises(ValueError, match="policy_from"):
        TrainConfig(env_id=FETCH, reward="diayn-f").resolve()
    with pytest.raises(ValueError, match="one of the source run's 3 skills"):
        one_hot(3, 3)


def _diayn_run(tmp_path, engine):
    from misc.run.train import train

    src = tmp_path / f"diayn-{engine}"
    train(tiny_config(src, engine=engine, reward="diayn", objective=None, intrinsic=DIAYN,
                      total_steps=100, eval_every=100, checkpoint_every=100), progress=False)
    return src


def test_lean_narrowed_policy_acts_as_the_source_with_that_skill(tmp_path):
    from misc.lean.settings import LeanDDPGSettings
    from misc.lean.trainer import EnvSpec, LeanAgent, load_agent_state
    from misc.run.skills import method_wrapper

    src = _diayn_run(tmp_path, "lean")
    src_cfg = ck.load_config(src)
    c = ck.latest_checkpoint(src)
    state = load_agent_state(ck.checkpoint_file(c, ck.read_state(c), "model"))
    s = LeanDDPGSettings.from_kwargs(src_cfg.algo_kwargs)
    spec_src = EnvSpec(src_cfg.env_id, method_wrapper(src_cfg))
    spec = EnvSpec(src_cfg.env_id, None)
    assert spec_src.obs_dim == spec.obs_dim + 3
    source = LeanAgent(spec_src, s, None, "cpu", 0)
    source.load_state_dict(state, optimizers=False, rng=False)
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(9, spec.obs_dim)).astype(np.float32)
    goal = rng.normal(size=(9, spec.goal_dim)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(9, spec.act_dim)).astype(np.float32)
    for skill in range(3):
        narrowed = LeanAgent(spec, s, None, "cpu", 0)
        narrowed.load_state_dict(narrow_lean_agent(state, spec.obs_dim, skill),
                                 optimizers=False, rng=False)
        full = np.concatenate([obs, np.tile(one_hot(skill, 3), (9, 1)).astype(np.float32)], 1)
        np.testing.assert_allclose(narrowed.act(obs, goal), source.act(full, goal),
                                   rtol=1e-5, atol=1e-6)
        with torch.no_grad():  # the critic (and its target) too
            q_n = narrowed.ddpg.critic(narrowed.inputs_t(torch.as_tensor(obs),
                                                         torch.as_tensor(goal)),
                                       torch.as_tensor(act))
            q_s = source.ddpg.critic(source.inputs_t(torch.as_tensor(full),
                                                     torch.as_tensor(goal)),
                                     torch.as_tensor(act))
        np.testing.assert_allclose(q_n.numpy(), q_s.numpy(), rtol=1e-5, atol=1e-5)
    # the skills differ: the fold is not a no-op
    a0 = LeanAgent(spec, s, None, "cpu", 0)
    a0.load_state_dict(narrow_lean_agent(state, spec.obs_dim, 0), optimizers=False, rng=False)
    a2 = LeanAgent(spec, s, None, "cpu", 0)
    a2.load_state_dict(narrow_lean_agent(state, spec.obs_dim, 2), optimizers=False, rng=False)
    assert not np.allclose(a0.act(obs, goal), a2.act(obs, goal))


def test_sb3_narrowed_policy_acts_as_the_source_with_that_skill(tmp_path):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from misc.run.envs import make_env
    from misc.run.runs import load_run
    from misc.sb3.build import build_model

    src = _diayn_run(tmp_path, "sb3")
    loaded = load_run(src)
    assert loaded.normalizer is not None
    cfg = tiny_config(tmp_path / "f", reward="diayn-f", objective=None, intrinsic={"skill": 1},
                      policy_from=str(src)).validate()
    venv = VecNormalize(DummyVecEnv([lambda: make_env(cfg, monitor=False)]), norm_reward=False)
    model = build_model(cfg, venv, None)
    z = sb3_skill_values(loaded.normalizer, "observation", 1, 3)
    state = narrow_sb3_policy(loaded.model.policy.state_dict(), loaded.model.observation_space,
                              model, "observation", z)
    model.policy.load_state_dict(state)
    import copy

    venv.obs_rms = copy.deepcopy(loaded.normalizer.obs_rms)
    narrow_sb3_normalizer(venv, "observation", 3)
    assert venv.obs_rms["observation"].mean.shape == (6,)
    env = make_env(cfg, monitor=False)
    src_env = loaded.make_env()
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        full = {**obs, "observation": np.concatenate([obs["observation"], one_hot(1, 3)])}
        full["desired_goal"] = np.zeros_like(obs["desired_goal"])  # the source hid goals
        mine = {**obs, "desired_goal": np.zeros_like(obs["desired_goal"])}
        a_n = model.predict(venv.normalize_obs(mine), deterministic=True)[0]
        a_s = loaded.predict(full)
        np.testing.assert_allclose(a_n, a_s, rtol=1e-5, atol=1e-5)
        obs = env.step(a_n)[0]
    env.close()
    src_env.close()
    venv.close()


def test_best_skill_is_the_one_with_the_highest_task_reward(tmp_path, monkeypatch):
    import misc.run.evaluate
    from misc.run.runs import load_run
    from misc.run.skills import choose_skill

    src = _diayn_run(tmp_path, "lean")
    loaded = load_run(src)
    seen = []

    def fake_evaluate(policy, env, episodes, seed=0):
        from bullet_envs.skills import SkillWrapper

        w = env
        while not isinstance(w, SkillWrapper):
            w = w.env
        seen.append((w.fixed_skill, episodes, seed))
        return {"mean_task_reward": {0: -5.0, 1: -2.0, 2: -3.0}[w.fixed_skill]}

    monkeypatch.setattr(misc.run.evaluate, "evaluate", fake_evaluate)
    def choose(settings, run_dir=None):
        return choose_skill(loaded.config, loaded.run_dir, loaded.predict, loaded.make_env,
                            settings, 77, run_dir=run_dir)

    assert choose({"skill": "best", "select_episodes": 4}, tmp_path / "r") == 1
    assert seen == [(0, 4, 77), (1, 4, 77), (2, 4, 77)]
    record = json.loads((tmp_path / "r" / DIAYN_INIT_FILE).read_text())
    assert record["skill"] == 1 and record["scores"] == [-5.0, -2.0, -3.0]
    assert choose({"skill": 2, "select_episodes": 4}) == 2
    with pytest.raises(ValueError, match="3 skills"):
        choose({"skill": 5, "select_episodes": 4})


def test_cli_diayn_f_on_fetchpush_trains_resumes_and_evaluates(tmp_path, capsys):
    """A tiny DIAYN run on FetchPush-v1 (lean engine), then DIAYN-init from it."""
    from misc.commands.cli import main
    from misc.run.runs import load_run

    conf = tmp_path / "tiny.yaml"
    conf.write_text(yaml.safe_dump({"algo_kwargs": {**TINY_LEAN, "learning_starts": 0},
                                    "eval_episodes": 1, "n_envs": 2,
                                    "intrinsic": {"n_skills": 2, "hidden": [16]}}))
    common = ["--env", FETCH, "--no-progress", "--no-report"]
    src = tmp_path / "diayn"
    assert main(["train", "--reward", "diayn", "--config", str(conf), "--run-dir", str(src),
                 "--steps", "100"] + common) == 0
    conf_f = tmp_path / "tiny_f.yaml"
    conf_f.write_text(yaml.safe_dump({"algo_kwargs": {**TINY_LEAN, "learning_starts": 0},
                                      "eval_episodes": 1, "n_envs": 2,
                                      "intrinsic": {"select_episodes": 1}}))
    run = tmp_path / "diaynf"
    argv = ["train", "--reward", "diayn-f", "--policy-from", str(src), "--config", str(conf_f),
            "--run-dir", str(run)] + common
    assert main(argv + ["--steps", "100"]) == 0
    record = json.loads((run / DIAYN_INIT_FILE).read_text())
    assert record["skill"] in (0, 1) and len(record["scores"]) == 2
    assert record["skill"] == int(np.argmax(record["scores"]))
    cfg = ck.load_config(run)
    assert cfg.intrinsic == {"skill": "best", "select_episodes": 1} and cfg.w_intrinsic == 0.0
    loaded = load_run(run)
    assert loaded.intrinsic is None
    import gymnasium as gym

    env = gym.make(FETCH)
    assert loaded.make_env().observation_space["observation"].shape == \
        env.observation_space["observation"].shape          # the plain observation
    env.close()
    assert main(argv + ["--steps", "200"]) == 0               # resumes
    assert ck.read_state(ck.latest_checkpoint(run))["step"] >= 200
    assert main(["eval", str(run), "--episodes", "1"]) == 0
    assert "success rate" in capsys.readouterr().out


def test_reproduce_variants_pairs_misc_f_with_diayn_init(tmp_path):
    import misc.paper.reproduce as rp

    exp = rp.EXPERIMENTS["variants"]
    trials, missing = rp.trials(exp, tmp_path, [0], quick=True)
    assert "diaynf" not in {r.key for r in missing}
    by = {t.name: t for t in trials}
    assert by["diaynf-s0"].config["reward"] == "diayn-f"
    assert by["diaynf-s0"].config["policy_from"] == str(tmp_path / "diayn-s0")
    assert by["diaynf-s0"].after == ("diayn-s0",)
    assert by["miscf-s0"].config["policy_from"] == str(tmp_path / "misc-s0")
