"""Checkpoints: atomic writes, finding them, load_run, clear errors on bad files;
evaluate(): seeded, success at the last step."""
import json
import shutil

import gymnasium as gym
import numpy as np
import pytest

import tiny_goal_env  # noqa: F401
from misc.run import checkpoint as ck
from misc.run.runs import load_run
from misc.run.evaluate import evaluate
from misc.run.intrinsic import load_run_estimator
from misc.run.train import train
from tiny_goal_env import tiny_config


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    cfg = tiny_config(tmp_path_factory.mktemp("ck") / "run", total_steps=200,
                      keep_checkpoints=0)
    return train(cfg, progress=False)


@pytest.fixture
def copy(run, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(run, dst)
    return dst


def test_checkpoints_are_listed_and_found(run):
    names = [p.name for p in ck.list_checkpoints(run)]
    assert names == ["step_0000000100", "step_0000000200"]
    assert ck.find_checkpoint(run).name == "step_0000000200"
    assert ck.find_checkpoint(run, 100).name == "step_0000000100"
    assert ck.find_checkpoint(run, "100").name == "step_0000000100"
    assert ck.find_checkpoint(run, "step_0000000100").name == "step_0000000100"
    with pytest.raises(FileNotFoundError, match="available: .*step_0000000100"):
        ck.find_checkpoint(run, 150)


def test_load_run_predicts_like_the_model(run):
    loaded = load_run(run)
    assert loaded.step == 200 and loaded.config.env_id == "TinyGoal-v0"
    assert loaded.intrinsic.frozen
    env = loaded.make_env()
    obs, _ = env.reset(seed=3)
    assert np.all(obs["desired_goal"] == 0)  # zero goals as in training (reward misc)
    action = loaded.predict(obs)
    expected, _ = loaded.model.predict(loaded.normalizer.normalize_obs(obs), deterministic=True)
    np.testing.assert_array_equal(action, expected)
    assert env.action_space.contains(action.astype(np.float32))
    older = load_run(run, which=100)
    assert older.step == 100


def test_half_written_checkpoints_do_not_count(copy):
    root = copy / ck.CKPT_DIR
    shutil.copytree(root / "step_0000000200", root / ".tmp-step_0000000300-1")
    (root / "step_0000000400").mkdir()  # no state.json: interrupted before the end
    assert ck.latest_checkpoint(copy).name == "step_0000000200"


def test_pruning_keeps_the_newest(copy):
    loaded = load_run(copy)
    for step in (300, 400, 500):
        ck.save_checkpoint(copy, step, loaded.model, intrinsic=loaded.intrinsic,
                           normalizer=loaded.normalizer, keep=2)
    assert [p.name for p in ck.list_checkpoints(copy)] == ["step_0000000400",
                                                           "step_0000000500"]
    assert not [p for p in (copy / ck.CKPT_DIR).iterdir() if p.name.startswith(".")]


def test_missing_things_are_file_not_found(copy, tmp_path):
    with pytest.raises(FileNotFoundError, match="run directory not found"):
        load_run(tmp_path / "nope")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match="config.yaml"):
        load_run(empty)
    shutil.copy(copy / "config.yaml", empty / "config.yaml")
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        load_run(empty)
    (ck.find_checkpoint(copy) / ck.ESTIMATOR_FILE).unlink()
    with pytest.raises(FileNotFoundError, match="estimator.pt"):
        load_run(copy)


@pytest.mark.parametrize("name, needle", [
    (ck.MODEL_FILE, "corrupt model file .*model.zip"),
    (ck.ESTIMATOR_FILE, "estimator.pt"),
    (ck.NORMALIZER_FILE, "corrupt normaliser file .*normalizer.json"),
    (ck.STATE_FILE, "corrupt checkpoint state file .*state.json"),
])
def test_corrupt_files_are_value_errors_naming_the_file(copy, name, needle):
    path = ck.find_checkpoint(copy) / name
    path.write_bytes(path.read_bytes()[:40])
    with pytest.raises(ValueError, match=needle):
        load_run(copy)


def test_corrupt_config_is_a_value_error(copy):
    (copy / "config.yaml").write_text("algo: [\n")
    with pytest.raises(ValueError, match="config.yaml"):
        load_run(copy)


def test_state_file_of_another_format(copy):
    path = ck.find_checkpoint(copy) / ck.STATE_FILE
    path.write_text(json.dumps({"step": 1}))
    with pytest.raises(ValueError, match="not a checkpoint state file"):
        load_run(copy)


def test_estimator_must_fit_the_objective(run):
    cfg = tiny_config("unused", env_id="TinyBall-v0", algo="ppo", reward="misc-t",
                      objective="robot_pos:ball_pos", estimator_from=str(run)).validate()
    env = gym.make("TinyBall-v0")
    with pytest.raises(ValueError, match="does not fit TinyBall-v0.*object_pos"):
        load_run_estimator(run, cfg, env.unwrapped.obs_layout, 3)


class _Flip(gym.Env):
    """Succeeds at step 1 only; 3-step episodes; reward = step index."""

    observation_space = gym.spaces.Box(-1, 1, (1,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.start = float(self.np_random.uniform(-1, 1))
        return np.array([self.start], np.float32), {}

    def step(self, action):
        self.t += 1
        info = {"is_success": float(self.t == 1)}
        return np.array([self.start], np.float32), float(self.t), False, self.t == 3, info


def test_evaluate_success_is_taken_at_the_last_step():
    res = evaluate(lambda o: np.zeros(1), _Flip(), episodes=4, seed=0)
    assert res["success_rate"] == 0.0 and res["episodes"] == 4
    assert res["mean_task_reward"] == 6.0 and res["lengths"] == [3] * 4


def test_evaluate_is_seeded():
    seen = []
    policy = lambda o: (seen.append(float(o[0])), np.zeros(1))[1]  # noqa: E731
    evaluate(policy, _Flip(), episodes=3, seed=7)
    first, seen[:] = list(seen), []
    evaluate(policy, _Flip(), episodes=3, seed=7)
    assert seen == first and len(set(first)) == 3
    with pytest.raises(ValueError):
        evaluate(policy, _Flip(), episodes=0)
    with pytest.raises(TypeError):
        evaluate("not callable", _Flip(), episodes=1)
