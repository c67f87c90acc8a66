"""train(): run directories, evaluation rows, variants, resume after a kill or Ctrl-C."""
import csv
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import tiny_goal_env
from misc.run import checkpoint as ck
from misc.run.runs import load_run
from misc.configuration.config import TrainConfig
from misc.run.metrics import EVAL_COLUMNS
from misc.run.train import train
from misc.sb3.trainer import RunCallback
from tiny_goal_env import tiny_config

TESTS = Path(__file__).resolve().parent


def rows(run_dir):
    with open(Path(run_dir) / "eval.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_misc_ddpg_run_writes_its_run_directory(tmp_path):
    cfg = tiny_config(tmp_path / "run")
    out = train(cfg, progress=False)
    assert out == tmp_path / "run"
    r = rows(out)
    assert list(r[0]) == list(EVAL_COLUMNS)
    assert [int(x["step"]) for x in r] == [100, 200]
    assert [int(x["episodes"]) for x in r] == [10, 20]  # 2 envs x 10-step episodes
    for x in r:
        assert 0.0 <= float(x["success_rate"]) <= 1.0
        assert np.isfinite(float(x["mi_estimate"]))
        assert 0.0 <= float(x["mi_reward_mean"]) <= float(x["mi_reward_max"]) <= 1.0
        assert float(x["mean_task_reward"]) <= 0.0
    assert TrainConfig.from_yaml(out / "config.yaml") == cfg.validate()
    state = ck.read_state(ck.latest_checkpoint(out))
    assert state["step"] == 200 and state["episodes"] == 20
    assert set(state["files"]) == {"model", "estimator", "normalizer", "replay_buffer"}
    assert any(p.name.startswith("events.out.tfevents") for p in (out / "tb").rglob("*"))
    loaded = load_run(out)
    assert type(loaded.model).__name__ == "MISCDDPG" and loaded.intrinsic is not None


@pytest.mark.parametrize("env_id", ["TinyBox-v0", "TinyGoal-v0"])
def test_ppo_misc_run(tmp_path, env_id):
    cfg = tiny_config(tmp_path / "ppo", env_id=env_id, algo="ppo")
    out = train(cfg, progress=False)
    r = rows(out)
    assert [int(x["step"]) for x in r] == [100, 200]  # evaluated inside a rollout too
    assert all(x["mi_estimate"] != "" for x in r)
    loaded = load_run(out)
    env = loaded.make_env()
    obs, _ = env.reset(seed=0)
    assert env.action_space.contains(loaded.predict(obs).astype(np.float32))


def test_constant_reward_class_from_the_config(tmp_path):
    cfg = tiny_config(tmp_path / "c", env_id="TinyBox-v0", algo="ppo", objective=None,
                      intrinsic={"cls": "constant", "value": 0.25})
    out = train(cfg, progress=False)
    assert {float(x["mi_reward_mean"]) for x in rows(out)} == {0.25}
    assert load_run(out).intrinsic.value == 0.25


@pytest.mark.parametrize("algo, her", [("sac", False), ("td3", False), ("ddpg", True)])
def test_task_baselines(tmp_path, algo, her):
    cfg = tiny_config(tmp_path / algo, algo=algo, reward="task", her=her, objective=None)
    out = train(cfg, progress=False)
    r = rows(out)
    assert len(r) == 2 and all(x["mi_estimate"] == "" for x in r)
    state = ck.read_state(ck.latest_checkpoint(out))
    assert "estimator" not in state["files"]
    if her:
        assert "Her" in type(load_run(out).model.replay_buffer).__name__


def test_resume_refuses_another_run_or_overwrite(tmp_path):
    cfg = tiny_config(tmp_path / "run", total_steps=100)
    train(cfg, progress=False)
    with pytest.raises(ValueError, match="resume"):
        train(cfg, resume=False, progress=False)
    with pytest.raises(ValueError, match="seed"):
        train(cfg.replace(seed=5), progress=False)


def test_keyboard_interrupt_checkpoints_and_resumes(tmp_path, monkeypatch):
    cfg = tiny_config(tmp_path / "run", total_steps=300, checkpoint_every=1000)
    original = RunCallback._on_step

    def interrupt(self):
        out = original(self)
        if self.model.num_timesteps >= 160:  # an episode boundary of both envs
            raise KeyboardInterrupt
        return out

    monkeypatch.setattr(RunCallback, "_on_step", interrupt)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, progress=False)
    assert ck.read_state(ck.latest_checkpoint(cfg.run_dir))["step"] == 160
    monkeypatch.setattr(RunCallback, "_on_step", original)
    train(cfg, progress=False)
    r = rows(cfg.run_dir)
    assert [int(x["step"]) for x in r] == [100, 200, 300]
    assert [int(x["episodes"]) for x in r] == [10, 20, 30]
    assert ck.read_state(ck.latest_checkpoint(cfg.run_dir))["step"] == 300
    assert load_run(cfg.run_dir).model.num_timesteps == 300


def test_resume_after_kill(tmp_path):
    run_dir = tmp_path / "killed"
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(TESTS)!r})
        import tiny_goal_env
        from misc.run.train import train
        cfg = tiny_goal_env.tiny_config({str(run_dir)!r}, total_steps=1_000_000)
        train(cfg, progress=False)
    """)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-c", script], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 240
        while time.time() < deadline:
            latest = ck.latest_checkpoint(run_dir)
            if latest is not None and ck.read_state(latest)["step"] >= 300:
                break
            if proc.poll() is not None:
                pytest.fail(f"training process died: {proc.stderr.read().decode()[-2000:]}")
            time.sleep(0.05)
        else:
            pytest.fail("no checkpoint at step >= 300 within 240 s")
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()
    # no half-written checkpoint counts; resume from the latest complete one
    ckpt = ck.latest_checkpoint(run_dir)
    step = ck.read_state(ckpt)["step"]
    before = [int(x["step"]) for x in rows(run_dir)]
    assert all(s <= step + 100 for s in before)
    total = step + 200
    cfg = TrainConfig.from_yaml(run_dir / "config.yaml").replace(total_steps=total)
    train(cfg, progress=False)
    steps = [int(x["step"]) for x in rows(run_dir)]
    assert steps == list(range(100, total + 1, 100))  # kept, continued, no duplicates
    final = ck.read_state(ck.latest_checkpoint(run_dir))
    assert final["step"] == total and final["episodes"] == total // 10
    assert load_run(run_dir).model.num_timesteps == total


def test_big_replay_buffer_is_skipped_and_resume_still_works(tmp_path):
    cfg = tiny_config(tmp_path / "rb", total_steps=100, replay_buffer_max_mb=0.01)
    train(cfg, progress=False)
    state = ck.read_state(ck.latest_checkpoint(cfg.run_dir))
    assert "replay_buffer" not in state["files"]
    assert state["replay_buffer_skipped_bytes"] > 0.01 * 2**20
    train(cfg.replace(total_steps=200), progress=False)
    assert [int(x["step"]) for x in rows(cfg.run_dir)] == [100, 200]


@pytest.fixture(scope="module")
def misc_source(tmp_path_factory):
    """A finished tiny MISC run whose estimator and policy the variants load."""
    cfg = tiny_config(tmp_path_factory.mktemp("src") / "misc", total_steps=200)
    return train(cfg, progress=False)


def _net_params(est):
    return [p.detach().clone() for p in est.nets.parameters()]


def test_misc_r_trains_with_a_frozen_estimator(tmp_path, misc_source):
    cfg = tiny_config(tmp_path / "r", reward="misc-r", estimator_from=str(misc_source))
    out = train(cfg, progress=False)
    src = load_run(misc_source).intrinsic
    got = load_run(out).intrinsic
    for a, b in zip(_net_params(src), _net_params(got)):
        assert th.equal(a, b)
    resolved = TrainConfig.from_yaml(out / "config.yaml")
    assert resolved.w_task == 1.0 and resolved.w_intrinsic == 1.0 and resolved.zero_goals is False
    assert all(x["mi_estimate"] != "" for x in rows(out))


def test_misc_p_replays_by_priority(tmp_path, misc_source):
    cfg = tiny_config(tmp_path / "p", reward="misc-p", estimator_from=str(misc_source),
                      save_replay_buffer=False)
    out = train(cfg, progress=False)
    loaded = load_run(out)
    assert loaded.intrinsic is not None
    assert "Priority" in type(loaded.model.replay_buffer).__name__
    assert loaded.model.replay_buffer.priority_reward is loaded.intrinsic
    assert "replay_buffer" not in ck.read_state(loaded.checkpoint)["files"]


def test_misc_f_starts_from_the_source_policy(tmp_path, misc_source):
    kw = dict(tiny_goal_env.TINY_OFFPOLICY, learning_starts=10_000)  # no gradient step
    cfg = tiny_config(tmp_path / "f", reward="misc-f", policy_from=str(misc_source),
                      total_steps=100, algo_kwargs=kw)
    out = train(cfg, progress=False)
    src, got = load_run(misc_source), load_run(out)
    for (k, a), b in zip(src.model.policy.state_dict().items(),
                         got.model.policy.state_dict().values()):
        assert th.equal(a, b), k
    # the observation statistics come along, except the zero goals the source saw
    np.testing.assert_allclose(got.normalizer.obs_rms["observation"].mean,
                               src.normalizer.obs_rms["observation"].mean, atol=0.2)
    assert np.abs(got.normalizer.obs_rms["desired_goal"].mean).max() > 0
    assert TrainConfig.from_yaml(out / "config.yaml").w_intrinsic == 0.0


def test_misc_t_checks_the_estimator_fits(tmp_path, misc_source):
    cfg = tiny_config(tmp_path / "t", env_id="TinyBall-v0", algo="ppo", reward="misc-t",
                      objective="robot_pos:ball_pos", estimator_from=str(misc_source))
    with pytest.raises(ValueError, match="does not fit TinyBall-v0"):
        train(cfg, progress=False)
    ok = tiny_config(tmp_path / "t2", env_id="TinyBox-v0", algo="ppo", reward="misc-t",
                     estimator_from=str(misc_source), total_steps=40, eval_every=40)
    train(ok, progress=False)  # same state names and sizes: the estimator transfers


def _can_make(env_id):
    try:
        import bullet_envs  # noqa: F401
        env = gym.make(env_id)
        env.reset(seed=0)
        env.close()
        return True
    except Exception:
        return False


@pytest.mark.skipif(not _can_make("bullet_envs/FetchPush-v1"), reason="FetchPush not available yet")
def test_fetch_push_misc_smoke(tmp_path):
    cfg = TrainConfig(env_id="bullet_envs/FetchPush-v1", preset="demo", total_steps=300,
                      eval_every=300, eval_episodes=1, checkpoint_every=300,
                      run_dir=str(tmp_path / "push"),
                      algo_kwargs={"learning_starts": 200, "gradient_steps": 2,
                                   "mi_batch_episodes": 4})
    out = train(cfg, progress=False)
    r = rows(out)
    # SB3 collects whole train_freq chunks, so the run may end past total_steps
    assert int(r[-1]["step"]) >= 300 and r[-1]["mi_estimate"] != ""
    loaded = load_run(out)
    env = loaded.make_env()
    obs, _ = env.reset(seed=0)
    assert np.all(obs["desired_goal"] == 0)  # zero goals, as in training
    assert loaded.predict(obs).shape == (4,)


@pytest.mark.skipif(not _can_make("bullet_envs/PlayGround-v1"), reason="PlayGround not available yet")
def test_playground_ppo_misc_smoke(tmp_path):
    cfg = TrainConfig(env_id="bullet_envs/PlayGround-v1", algo="ppo", reward="misc",
                      total_steps=400, n_envs=2, eval_every=400, eval_episodes=1,
                      checkpoint_every=400, run_dir=str(tmp_path / "pg"),
                      algo_kwargs={"n_steps": 200, "batch_size": 200, "n_epochs": 1,
                                   "net_arch": [16]})
    out = train(cfg, progress=False)
    r = rows(out)
    assert int(r[-1]["step"]) == 400 and r[-1]["mi_estimate"] != ""


@pytest.mark.slow
def test_misc_ppo_learns_to_move_the_object(tmp_path):
    """MISC alone (no task reward) on TinyBox: dragging the object is the only way to get
    MI reward, so the MI reward of the training episodes must grow well above what the
    first episodes (near-random policy) got."""
    cfg = tiny_config(tmp_path / "learn", env_id="TinyBox-v0", algo="ppo", n_envs=4,
                      total_steps=40_000, eval_every=4_000, eval_episodes=5,
                      checkpoint_every=0, intrinsic={"hidden": [32]},
                      algo_kwargs={"net_arch": [32, 32], "n_steps": 100, "batch_size": 200,
                                   "n_epochs": 5, "learning_rate": 1e-3, "ent_coef": 0.0})
    out = train(cfg, progress=False)
    r = rows(out)
    first, last = float(r[0]["mi_reward_mean"]), float(r[-1]["mi_reward_mean"])
    print("mi_reward_mean per eval:", [round(float(x["mi_reward_mean"]), 4) for x in r])
    assert last > 2 * first and last > 0.05


@pytest.mark.slow
@pytest.mark.skipif(not _can_make("bullet_envs/FetchPush-v1"), reason="FetchPush not available yet")
def test_demo_preset_finishes(tmp_path):
    cfg = TrainConfig(preset="demo", run_dir=str(tmp_path / "demo"))
    out = train(cfg, progress=False)
    r = rows(out)
    assert int(r[-1]["step"]) >= cfg.resolve().total_steps
    assert all(x["mi_estimate"] != "" for x in r)
    assert load_run(out).predict(load_run(out).make_env().reset(seed=0)[0]).shape == (4,)
    # what the demo is there to show: the MI reward alone taught the policy to move the cube
    last = r[-1]
    assert float(last["object_motion"]) > 10 * float(last["random_object_motion"])
    assert float(last["mi_reward_mean"]) > 5 * float(last["random_mi_reward_mean"])


def test_recorded_episodes_are_whole(tmp_path):
    from misc.sb3.build import build_model
    from misc.run.envs import make_vec_env, normalize
    from misc.sb3.trainer import _Run

    cfg = tiny_config(tmp_path / "rec", total_steps=60, eval_every=0,
                      checkpoint_every=0).validate()
    venv = normalize(make_vec_env(cfg), cfg)
    model = build_model(cfg, venv, None)
    run = _Run(cfg, tmp_path, model, venv, None, "observation")
    model.learn(60, callback=RunCallback(run))
    traj, acts = run.recorder.batch()
    assert traj.shape == (6, 11, 6) and acts.shape == (6, 10, 3)  # 60 steps / 10 per episode
    np.testing.assert_allclose(traj[:, 0, :3], 0.0)
    moved = np.clip(traj[:, :-1, :3] + 0.1 * np.clip(acts, -1, 1), -1, 1)
    np.testing.assert_allclose(traj[:, 1:, :3], moved, atol=1e-6)
    run.close()
