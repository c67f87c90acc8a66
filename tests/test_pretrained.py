"""The agents shipped with the package (misc.pretrained): each loads without running code
from its files, scores near its recorded figure, and the CLI spells them
``pretrained:NAME``."""
import math
from pathlib import Path

import numpy as np
import pytest

from misc import pretrained
from misc.commands.cli import main

try:
    import tomllib
except ImportError:  # Python < 3.11
    tomllib = None

ROOT = Path(__file__).resolve().parents[1]


def test_manifest_entries_are_complete_and_their_run_directories_exist():
    assert "playground-nav-misc" in pretrained.names()
    for name in pretrained.names():
        a = pretrained.get(name)
        assert a.command and a.trained_on and a.what and a.env_id.startswith("bullet_envs/")
        assert (a.path / "config.yaml").is_file()
        # the id to make its env with builds the physics its config.yaml records
        from misc.configuration.physics import current_physics_version, same_env
        from misc.run.checkpoint import load_config

        cfg = load_config(a.path)
        assert same_env(a.env_id, cfg.env_id)
        assert a.physics_version == cfg.physics_version == current_physics_version(a.env_id)
        assert len(list((a.path / "checkpoints").glob("step_*/state.json"))) == 1
        rec = a.recorded
        assert rec["episodes"] >= 1 and math.isfinite(rec["value"]) and rec["metric"]
    with pytest.raises(ValueError, match="unknown pretrained agent"):
        pretrained.get("nope")


@pytest.mark.parametrize("name", pretrained.names())
def test_each_agent_scores_near_its_recorded_figure(name):
    from misc.run.evaluate import evaluate

    a = pretrained.get(name)
    run = pretrained.load(name)
    env = run.make_env()
    try:
        res = evaluate(run.predict, env, a.recorded["episodes"], seed=a.recorded["seed"])
    finally:
        env.close()
    got = float(res[a.recorded["metric"]])
    want = float(a.recorded["value"])
    # the same episodes and a deterministic policy: equal on this machine; the margin is for
    # another CPU's floating point taking a trajectory elsewhere
    assert abs(got - want) <= max(5.0, 0.25 * abs(want)), (got, want)


def test_cli_eval_prints_the_recorded_figure_and_video_writes_beside_the_user(
        tmp_path, monkeypatch, capsys):
    name = pretrained.names()[0]
    assert main(["eval", f"pretrained:{name}", "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert f"recorded for pretrained:{name}" in out
    monkeypatch.chdir(tmp_path)
    assert main(["video", f"pretrained:{name}", "--episodes", "1", "--width", "64",
                 "--height", "64"]) == 0
    assert (tmp_path / f"{name}.mp4").stat().st_size > 1000
    assert not (pretrained.get(name).path / "video.mp4").exists()  # not into the package


@pytest.mark.skipif(tomllib is None, reason="tomllib needs Python 3.11")
def test_package_data_ships_every_agent_file():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "misc.pretrained" in cfg["packages"]
    patterns = cfg["package-data"]["misc.pretrained"]
    base = ROOT / "misc" / "pretrained"
    shipped = {p for pat in patterns for p in base.glob(pat) if p.is_file()}
    files = {p for p in base.rglob("*") if p.is_file() and "__pycache__" not in p.parts
             and p.suffix != ".py"}
    assert files - shipped == set()


def test_a_users_own_code_can_load_and_run_the_actor():
    run = pretrained.load(pretrained.names()[0])
    env = run.make_env()
    try:
        obs, _ = env.reset(seed=0)
        action = np.asarray(run.predict(obs))
        assert action.shape == env.action_space.shape and np.all(np.abs(action) <= 1)
    finally:
        env.close()
