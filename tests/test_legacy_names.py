"""The old names of the intrinsic-reward fields (``w_mi`` -> ``w_intrinsic``, ``mi`` ->
``intrinsic``, ``--w-mi`` -> ``--w-intrinsic``) keep working: configs and run directories
written with them load, resume, evaluate and serve as ``--estimator-from`` /
``--policy-from`` sources; giving both names with different values is an error."""
from __future__ import annotations

import csv
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from misc.run import checkpoint as ck
from misc.commands.cli import build_parser, main, make_train_config
from misc.configuration.config import TrainConfig, upgrade_legacy_fields
from misc.run.train import train

sys.path.insert(0, str(Path(__file__).parent))
from tiny_goal_env import tiny_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _old_names(path: Path) -> dict:
    """Rewrite the config.yaml at ``path`` with the old field names, in place."""
    data = yaml.safe_load(path.read_text())
    out = {("w_mi" if k == "w_intrinsic" else "mi" if k == "intrinsic" else k): v
           for k, v in data.items()}
    path.write_text(yaml.safe_dump(out, sort_keys=False))
    return out


def test_old_names_resolve_to_the_same_config():
    new = {"env_id": "bullet_envs/FetchPush-v1", "reward": "misc-r", "estimator_from": "x",
           "w_intrinsic": 0.5, "intrinsic": {"chunk_size": 64}}
    old = {"env_id": "bullet_envs/FetchPush-v1", "reward": "misc-r", "estimator_from": "x",
           "w_mi": 0.5, "mi": {"chunk_size": 64}}
    a, b = TrainConfig.from_dict(new).resolve(), TrainConfig.from_dict(old).resolve()
    assert a == b and a.w_intrinsic == 0.5 and a.intrinsic == {"chunk_size": 64}
    assert b.w_mi == 0.5 and b.mi == {"chunk_size": 64}      # the old attribute names read
    written = b.to_dict()
    assert "w_intrinsic" in written and "intrinsic" in written
    assert "w_mi" not in written and "mi" not in written
    # mi: null (an empty mapping) is the default, as for the new name
    assert TrainConfig.from_dict({"mi": None}).intrinsic == {}


def test_written_config_yaml_has_the_new_names(tmp_path):
    cfg = TrainConfig.from_dict({"w_mi": 1.0, "mi": {"alpha": 10.0}}).resolve()
    text = cfg.to_yaml(tmp_path / "config.yaml").read_text()
    data = yaml.safe_load(text)
    assert data["w_intrinsic"] == 1.0 and data["intrinsic"]["alpha"] == 10.0
    assert "w_mi" not in data and "mi" not in data


def test_both_names_with_different_values_are_an_error():
    with pytest.raises(ValueError, match="'w_mi'.*'w_intrinsic'.*disagree"):
        TrainConfig.from_dict({"w_mi": 0.5, "w_intrinsic": 1.0})
    with pytest.raises(ValueError, match="'mi'.*'intrinsic'.*disagree"):
        TrainConfig.from_dict({"mi": {"alpha": 1.0}, "intrinsic": {"alpha": 2.0}})
    # the same value under both names is fine (and None is an empty mapping)
    assert TrainConfig.from_dict({"w_mi": 0.5, "w_intrinsic": 0.5}).w_intrinsic == 0.5
    assert TrainConfig.from_dict({"mi": None, "intrinsic": {}}).intrinsic == {}
    # an old name with a bad value is refused under the name given
    with pytest.raises(ValueError, match="field 'mi' .*mapping"):
        upgrade_legacy_fields({"mi": 3})
    with pytest.raises(ValueError, match="field 'w_mi' .*non-negative"):
        TrainConfig.from_dict({"w_mi": -1.0}, source="config file f.yaml")


def test_old_flag_is_an_alias_hidden_from_help(tmp_path, capsys):
    parser = build_parser()
    args = parser.parse_args(["train", "--w-mi", "0.25", "--reward", "misc-r",
                              "--estimator-from", str(tmp_path), "--run-dir", str(tmp_path / "r")])
    from misc.commands.cli import _train_overrides

    assert _train_overrides(args)["w_intrinsic"] == 0.25
    args = parser.parse_args(["train", "--w-mi", "0.25", "--w-intrinsic", "0.5"])
    with pytest.raises(ValueError, match="--w-mi 0.25 .*--w-intrinsic 0.5 disagree"):
        _train_overrides(args)
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = capsys.readouterr().out
    assert "--w-intrinsic" in text and "--w-mi" not in text
    assert main(["train", "--w-mi", "1", "--w-intrinsic", "2"]) == 2
    assert "disagree" in capsys.readouterr().err


def test_config_file_with_old_names_and_new_flags(tmp_path):
    """A config file saying w_mi is overridden by --w-intrinsic (a flag beats the file)."""
    path = tmp_path / "old.yaml"
    path.write_text("env_id: bullet_envs/FetchPush-v0\nreward: misc\nw_mi: 0.5\n"
                    "mi: {alpha: 10.0}\n")
    args = build_parser().parse_args(["train", "--config", str(path), "--w-intrinsic", "2",
                                      "--run-dir", str(tmp_path / "r")])
    cfg = make_train_config(args)
    assert cfg.w_intrinsic == 2.0 and cfg.intrinsic["alpha"] == 10.0
    args = build_parser().parse_args(["train", "--config", str(path),
                                      "--run-dir", str(tmp_path / "r")])
    assert make_train_config(args).w_intrinsic == 0.5


def test_the_published_run_configs_load():
    """The config.yaml files of the published FetchPush runs (written with w_mi / mi)."""
    paths = sorted((REPO / "docs" / "results" / "push_runs").glob("*/*/config.yaml"))
    if not paths:
        pytest.skip("no published run configs in this checkout")
    for path in paths:
        raw = yaml.safe_load(path.read_text())
        cfg = TrainConfig.from_yaml(path)
        old_w = raw.get("w_mi", raw.get("w_intrinsic"))
        old_mi = raw.get("mi", raw.get("intrinsic")) or {}
        assert cfg.w_intrinsic == old_w and cfg.intrinsic == old_mi, path
        assert cfg.resolve().w_intrinsic == old_w


def test_sweep_axes_and_common_fields_with_old_names():
    from misc.paper.sweep import grid

    trials = grid({"mi": {"alpha": 1.0}, "reward": "misc"},
                  {"w_mi": [0.5, 1.0], "mi.hidden": [[8]], "seed": [0]})
    assert [t.config["w_intrinsic"] for t in trials] == [0.5, 1.0]
    assert all(t.config["intrinsic.hidden"] == [8] and t.config["intrinsic"] == {"alpha": 1.0}
               for t in trials)
    assert not any("w_mi" in t.config or "mi" in t.config for t in trials)
    with pytest.raises(ValueError, match="'w_mi' and 'w_intrinsic' name the same field"):
        grid({}, {"w_mi": [0.5], "w_intrinsic": [1.0]})


def test_a_buffer_pickled_with_w_mi_unpickles():
    from gymnasium import spaces

    from misc.sb3.buffers import IntrinsicReplayBuffer

    obs = spaces.Box(-1, 1, (3,), np.float32)
    act = spaces.Box(-1, 1, (2,), np.float32)
    buf = IntrinsicReplayBuffer(10, obs, act, device="cpu", w_task=1.0, w_intrinsic=0.75)
    state = buf.__getstate__()
    state["w_mi"] = state.pop("w_intrinsic")       # as a version before the rename wrote it
    old = IntrinsicReplayBuffer.__new__(IntrinsicReplayBuffer)
    old.__setstate__(state)
    clone = pickle.loads(pickle.dumps(old))
    assert clone.w_intrinsic == 0.75 and not hasattr(clone, "w_mi")
    clone.set_intrinsic(None)
    assert clone.w_intrinsic == 0.75


@pytest.mark.parametrize("engine", ["lean", "sb3"])
def test_a_run_written_with_old_names_resumes_evaluates_and_serves(tmp_path, engine, capsys):
    src = tmp_path / "src"
    cfg = tiny_config(src, engine=engine, total_steps=100, eval_every=100, checkpoint_every=100)
    train(cfg, progress=False)
    old = _old_names(src / ck.CONFIG_FILE)
    assert "w_mi" in old and "mi" in old and "intrinsic" not in old
    # resume with the old-name config (what a run directory of an older version holds)
    train(TrainConfig.from_yaml(src / ck.CONFIG_FILE).replace(total_steps=200), progress=False)
    with open(src / ck.EVAL_FILE, newline="") as f:
        assert [int(r["step"]) for r in csv.DictReader(f)] == [100, 200]
    _old_names(src / ck.CONFIG_FILE)      # the resume may have rewritten it: old names again
    assert main(["eval", str(src), "--episodes", "1"]) == 0
    assert "success rate" in capsys.readouterr().out
    # as the frozen estimator of misc-r and as the policy source of misc-f
    for reward, field in (("misc-r", "estimator_from"), ("misc-f", "policy_from")):
        run = tmp_path / reward
        train(tiny_config(run, engine=engine, reward=reward, intrinsic={}, total_steps=100,
                          **{field: str(src)}), progress=False)
        assert (run / ck.EVAL_FILE).is_file()
        assert main(["eval", str(run), "--episodes", "1"]) == 0
    capsys.readouterr()
