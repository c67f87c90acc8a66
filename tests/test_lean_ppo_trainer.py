"""misc.lean.ppo_trainer on PlayGround-v1 (tiny settings): the run directory (config,
eval.csv with the SB3 engine's columns, checkpoints loaded weights-only, TensorBoard tags
with SB3's names), a bit-identical resume, the SIGTERM checkpoint and its resume, the
misc / icm / empowerment rewards, misc-f, the refusals, and the engine registered as
``lean-ppo`` (misc train / misc eval through the command line; never the default)."""
import csv
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from misc.run import checkpoint as ck
from misc.configuration.config import TrainConfig
from misc.lean import ppo_trainer
from misc.lean.ppo_trainer import (LeanPPOPolicy, LeanPPORun, LeanUnsupported, check_supported,
                                   load_policy, train)
from misc.run.metrics import EVAL_COLUMNS

ENV = "bullet_envs/PlayGround-v1"
#: n_steps = the 200-step episode: every rollout ends with all envs just reset
KW = {"n_steps": 200, "batch_size": 100, "n_epochs": 2, "net_arch": [32, 32], "ent_coef": 0.01}


def cfg_for(run_dir, reward="misc", total=800, **over):
    kw = dict(env_id=ENV, algo="ppo", reward=reward, n_envs=2, total_steps=total,
              eval_every=400, eval_episodes=1, checkpoint_every=400, run_dir=str(run_dir),
              device="cpu", algo_kwargs=dict(KW))
    kw.update(over)
    return TrainConfig(**kw)


def rows(run_dir):
    with open(Path(run_dir) / "eval.csv", newline="") as f:
        return list(csv.DictReader(f))


def same(a, b, path=""):
    """Equal nested checkpoint contents (tensors bit for bit)."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            same(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            same(x, y, f"{path}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), path
    else:
        assert a == b, (path, a, b)


def load(run_dir, step, name="agent.pt"):
    return torch.load(Path(run_dir) / ck.CKPT_DIR / ck.checkpoint_name(step) / name,
                      map_location="cpu", weights_only=True)


@pytest.fixture(scope="module")
def misc_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("lean_ppo") / "run"
    train(cfg_for(run_dir), progress=False)
    return run_dir


def test_run_directory(misc_run):
    """config.yaml, eval.csv rows at 400 and 800 with SB3's columns (the MI figures of the
    recent episodes filled), two checkpoints with agent.pt (weights-only) and estimator.pt,
    state.json of engine lean-ppo, TensorBoard scalars under SB3's tag names."""
    assert ck.load_config(misc_run).algo == "ppo"
    with open(misc_run / "eval.csv") as f:
        assert f.readline().strip().split(",") == list(EVAL_COLUMNS)
    r = rows(misc_run)
    assert [int(x["step"]) for x in r] == [400, 800]
    assert [int(x["episodes"]) for x in r] == [2, 4]
    for x in r:
        assert np.isfinite(float(x["mi_estimate"])) and np.isfinite(float(x["mi_reward_mean"]))
        assert x["object_motion"] == ""  # a lean DDPG column: empty, as in SB3 runs
    for step in (400, 800):
        st = ck.read_state(ck.find_checkpoint(misc_run, step))
        assert st["engine"] == "lean-ppo" and st["files"] == {"model": "agent.pt",
                                                              "estimator": "estimator.pt"}
        assert st["continuation"] == "exact" and st["n_updates"] == step // 400 * 2
        agent = load(misc_run, step)
        assert agent["format"] == "misc-lean-ppo-v1"
        assert set(agent["engine"]["policy"]) >= {"log_std", "action_net.weight", "value_net.bias",
                                                  "mlp_extractor.policy_net.0.weight"}
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(misc_run / "tb" / "lean"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"train/policy_gradient_loss", "train/value_loss", "train/entropy_loss",
            "train/approx_kl", "train/clip_fraction", "train/explained_variance", "train/std",
            "rollout/ep_rew_mean", "time/fps", "misc/mi_reward_mean", "misc/mi_estimate",
            "eval/success_rate"} <= tags
    # the policy of a checkpoint acts on raw observations of make_env's env
    policy = load_policy(ck.load_config(misc_run), ck.find_checkpoint(misc_run, 800) / "agent.pt")
    from misc.run.envs import make_env

    env = make_env(ck.load_config(misc_run), monitor=False)
    obs, _ = env.reset(seed=0)
    a = policy(obs)
    env.close()
    assert a.shape == (2,) and np.all(np.abs(a) <= 1)


def test_resume_is_bit_identical(misc_run, tmp_path):
    """Resuming from the step-400 checkpoint (every env had just reset: the resets are
    redone) gives the step-800 checkpoint of the uninterrupted run bit for bit: policy,
    Adam, normaliser, generators, estimator; and the same eval.csv rows."""
    b = tmp_path / "resumed"
    shutil.copytree(misc_run, b)
    shutil.rmtree(b / ck.CKPT_DIR / ck.checkpoint_name(800))
    train(cfg_for(b), progress=False)
    same(load(misc_run, 800), load(b, 800))
    same(load(misc_run, 800, "estimator.pt"), load(b, 800, "estimator.pt"))
    drop = ("wall_time",)
    assert ([{k: v for k, v in x.items() if k not in drop} for x in rows(misc_run)]
            == [{k: v for k, v in x.items() if k not in drop} for x in rows(b)])
    # and the parameters did move between the two checkpoints
    p4, p8 = load(misc_run, 400)["engine"]["policy"], load(misc_run, 800)["engine"]["policy"]
    assert not torch.equal(p4["action_net.weight"], p8["action_net.weight"])


def test_sigterm_checkpoint_and_resume(tmp_path, monkeypatch):
    """A SIGTERM mid-rollout stops the run with exit 143 and a checkpoint at that step
    (envs mid-episode: continuation 'fresh episodes'); the same command then finishes it,
    and two resumes from that checkpoint are identical."""
    run_dir = tmp_path / "run"
    cfg = cfg_for(run_dir, reward="task", total=600, eval_every=0, checkpoint_every=0,
                  algo_kwargs={**KW, "n_steps": 150})
    orig = LeanPPORun._on_step

    def on_step(self):
        if self.step == 360:
            os.kill(os.getpid(), signal.SIGTERM)
        return orig(self)

    monkeypatch.setattr(LeanPPORun, "_on_step", on_step)
    with pytest.raises(SystemExit) as e:
        train(cfg, progress=False)
    assert e.value.code == 143
    monkeypatch.setattr(LeanPPORun, "_on_step", orig)
    st = ck.read_state(ck.find_checkpoint(run_dir, "latest"))
    assert st["step"] == 360 and st["continuation"] == "fresh episodes"
    twin = tmp_path / "twin"
    shutil.copytree(run_dir, twin)
    train(cfg, progress=False)
    train(cfg_for(twin, reward="task", total=600, eval_every=0, checkpoint_every=0,
                  algo_kwargs={**KW, "n_steps": 150}), progress=False)
    assert ck.read_state(ck.find_checkpoint(run_dir, "latest"))["step"] == 660
    same(load(run_dir, 660), load(twin, 660))
    assert [int(x["step"]) for x in rows(run_dir)] == [660]


@pytest.mark.parametrize("reward", ["icm", "empowerment"])
def test_other_reward_methods(tmp_path, reward):
    """The registered methods train through misc.run.intrinsic: their estimator is updated on
    the completed episodes and its reward reaches the rollout."""
    run_dir = tmp_path / reward
    cfg = cfg_for(run_dir, reward=reward, total=400, n_envs=1, eval_every=0,
                  checkpoint_every=0, algo_kwargs={**KW, "mi_batch_episodes": 1})
    cfg = cfg.validate()
    run = LeanPPORun(cfg, progress=False)
    try:
        before = {k: v.clone() for k, v in _flat_state(run.intrinsic).items()}
        run.iteration()
        run.iteration()
        after = _flat_state(run.intrinsic)
        assert any(not torch.equal(before[k], after[k]) for k in before)  # trained
        ro = run.engine.rollout
        # rewards = w_task * task + w_intrinsic * intrinsic (+ the timeout bootstrap at the
        # episodes' last steps)
        rest = ro.rewards - ro.task_rewards * cfg.w_task - cfg.w_intrinsic * ro.intrinsic_rewards
        np.testing.assert_allclose(rest[~ro.dones], 0, atol=1e-5)
        assert np.all(np.abs(rest[ro.dones]) > 1e-4)
        assert np.abs(ro.intrinsic_rewards).max() > 0
        assert run.engine.episodes.last_mi_stats
    finally:
        run.close()


def _flat_state(obj, prefix=""):
    out = {}
    sd = obj.state_dict() if hasattr(obj, "state_dict") and prefix == "" else obj
    if isinstance(sd, dict):
        for k, v in sd.items():
            out.update(_flat_state(v, f"{prefix}/{k}"))
    elif isinstance(sd, (list, tuple)):
        for i, v in enumerate(sd):
            out.update(_flat_state(v, f"{prefix}[{i}]"))
    elif isinstance(sd, torch.Tensor) and sd.is_floating_point():
        out[prefix] = sd.detach().clone()
    return out


def test_policy_from_lean_run(misc_run, tmp_path):
    """misc-f copies the source run's policy and normaliser (a fresh optimiser)."""
    cfg = cfg_for(tmp_path / "f", reward="misc-f", policy_from=str(misc_run)).validate()
    run = LeanPPORun(cfg, progress=False)
    try:
        run.copy_policy_from(misc_run)
        src = load(misc_run, 800)["engine"]
        same(run.engine.ac.state_dict(), src["policy"])
        np.testing.assert_array_equal(run.engine.norm.mean, src["normalizer"]["mean"].numpy())
        assert not run.engine.ac.optimizer.state
    finally:
        run.close()


def test_refusals():
    """What the engine does not do is a LeanUnsupported naming it."""
    with pytest.raises(LeanUnsupported, match="PPO"):
        check_supported(cfg_for("/tmp/x", algo="ddpg", algo_kwargs={}).resolve())
    with pytest.raises(LeanUnsupported, match="flat Box observation"):
        check_supported(cfg_for("/tmp/x", env_id="bullet_envs/FetchPush-v1", reward="task").resolve())
    with pytest.raises(LeanUnsupported, match="clip_range_vf"):
        check_supported(cfg_for("/tmp/x", algo_kwargs={**KW, "clip_range_vf": 0.2}).resolve())
    with pytest.raises(LeanUnsupported, match="CPU"):
        check_supported(cfg_for("/tmp/x", device="cuda").resolve())
    assert ppo_trainer.ENGINE == "lean-ppo"


# ------------------------------------------------------------------ the engine registry
def test_the_engine_trains_and_evaluates_through_the_cli(tmp_path, capsys):
    """``misc train --engine lean-ppo --algo ppo`` trains with this engine (registered in
    misc.configuration.engines), and ``misc eval`` / misc.run.runs.load_run load its runs."""
    from misc.commands.cli import main
    from misc.run.runs import load_run

    conf = tmp_path / "settings.yaml"
    conf.write_text(yaml.safe_dump({"algo_kwargs": dict(KW)}))
    run = tmp_path / "run"
    assert main(["train", "--engine", "lean-ppo", "--algo", "ppo", "--env", ENV, "--reward",
                 "misc", "--config", str(conf), "--steps", "200", "--n-envs", "1",
                 "--eval-episodes", "1", "--run-dir", str(run), "--no-progress"]) == 0
    assert "run directory" in capsys.readouterr().out
    assert ck.load_config(run).engine == "lean-ppo"
    assert rows(run) and int(rows(run)[-1]["step"]) == 200
    assert ck.read_state(ck.find_checkpoint(run, "latest"))["engine"] == "lean-ppo"
    loaded = load_run(run)
    assert isinstance(loaded.model, LeanPPOPolicy) and loaded.normalizer is None
    env = loaded.make_env()
    try:
        assert env.action_space.contains(loaded.predict(env.reset(seed=0)[0]))
    finally:
        env.close()
    assert main(["eval", str(run), "--episodes", "1"]) == 0
    assert "success rate" in capsys.readouterr().out


def test_a_config_trained_here_records_the_engine(misc_run):
    """train(cfg) of a config naming no engine plans it with engine lean-ppo."""
    assert ck.load_config(misc_run).engine == "lean-ppo"


def test_the_engine_refuses_other_algos_in_one_line(tmp_path, capsys):
    from misc.commands.cli import main

    run = tmp_path / "run"
    assert main(["train", "--engine", "lean-ppo", "--algo", "ddpg", "--env", ENV, "--reward",
                 "misc", "--steps", "200", "--run-dir", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "engine 'lean-ppo' trains PPO only" in err, err
    assert not run.exists()


def test_ppo_still_defaults_to_the_sb3_engine(tmp_path):
    from misc.configuration.engines import BUILTIN, get_engine

    assert "lean-ppo" in BUILTIN and get_engine("lean-ppo").name == "lean-ppo"
    cfg = cfg_for(tmp_path / "x")
    assert cfg.resolve().engine == "sb3"
    assert TrainConfig(algo="ppo", env_id=ENV).resolve().engine == "sb3"
    assert not get_engine("lean-ppo").default_for(cfg.resolve())
