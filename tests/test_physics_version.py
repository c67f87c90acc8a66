"""Every run records the physics version it was trained on (``physics_version`` in its
config.yaml, :mod:`misc.configuration.physics`): a fresh run writes it, a resume on other
physics is refused in one line naming both versions, a run from before the versions
resumes and evaluates with one note, ``misc eval`` names both physics when they differ,
no flag or config sets it, and env ids of two runs are compared by the physics they build
(a ``-v0`` run is a source for a ``-v1`` run)."""
import shutil
import warnings
from pathlib import Path

import pytest
import yaml

import bullet_envs
from misc.commands.cli import main
from misc.configuration import physics
from misc.configuration.config import TrainConfig
from misc.configuration.plan import make_plan
from misc.run import checkpoint as ck
from misc.run.train import train

V1 = "bullet_envs/FetchPush-v1"
V0 = "bullet_envs/FetchPush-v0"
REPO = Path(__file__).resolve().parents[1]


def tiny_push(run_dir, env_id=V1, **kw):
    """A lean DDPG MISC run of 100 steps on FetchPush (two episodes, one checkpoint)."""
    from tiny_goal_env import tiny_config

    base = dict(env_id=env_id, engine="lean", n_envs=1, total_steps=100, eval_every=100,
                eval_episodes=1, checkpoint_every=100)
    base.update(kw)
    return tiny_config(run_dir, **base)


def stored(run_dir) -> dict:
    return yaml.safe_load((Path(run_dir) / ck.CONFIG_FILE).read_text())


def rewrite(run_dir, **changes) -> None:
    """Edit the run's config.yaml (a value None: drop the key)."""
    data = stored(run_dir)
    for k, v in changes.items():
        if v is None:
            data.pop(k, None)
        else:
            data[k] = v
    (Path(run_dir) / ck.CONFIG_FILE).write_text(yaml.safe_dump(data, sort_keys=False))


@pytest.fixture(scope="module")
def v1_run(tmp_path_factory):
    return train(tiny_push(tmp_path_factory.mktemp("v1") / "run"), progress=False)


@pytest.fixture(scope="module")
def v0_run(tmp_path_factory):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the -v0 alias warns; tests/test_physics_pins checks it
        return train(tiny_push(tmp_path_factory.mktemp("v0") / "run", env_id=V0),
                     progress=False)


def copy_run(run_dir, tmp_path, name="copy") -> Path:
    out = tmp_path / name
    shutil.copytree(run_dir, out, ignore=shutil.ignore_patterns(".lock"))
    return out


# ------------------------------------------------------------------- recorded at start
def test_a_fresh_run_records_its_physics_version(v1_run, v0_run):
    assert stored(v1_run)["physics_version"] == bullet_envs.physics_version(V1) == 1
    # a -v0 run records its id as given and the physics it builds: version 1
    assert stored(v0_run)["env_id"] == V0 and stored(v0_run)["physics_version"] == 1
    assert list(stored(v1_run))[:2] == ["env_id", "physics_version"]


def test_resolve_fills_it_and_an_env_without_versions_has_none():
    import tiny_goal_env  # noqa: F401

    assert TrainConfig(env_id=V1).resolve().physics_version == 1
    assert TrainConfig(env_id="bullet_envs/PlayGround-v0", algo="ppo").resolve() \
        .physics_version == 1
    assert TrainConfig(env_id="TinyGoal-v0", objective="grip_pos:object_pos").resolve() \
        .physics_version is None


# ------------------------------------------------------------------- not a setting
def test_physics_version_is_no_flag_and_a_given_value_must_be_the_envs(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:   # argparse: no such flag
        main(["train", "--physics-version", "0"])
    assert e.value.code == 2 and "--physics-version" in capsys.readouterr().err
    # the value the env builds is accepted (a stored config.yaml repeated)
    assert make_plan(TrainConfig(env_id=V1, reward="task", physics_version=1)) \
        .config.physics_version == 1
    path = tmp_path / "c.yaml"
    path.write_text(f"env_id: {V1}\nreward: task\nphysics_version: 0\n")
    assert main(["train", "--config", str(path), "--run-dir", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "physics_version 0 was given" in err[0], err
    assert "builds physics version 1" in err[0] and "not a setting" in err[0]
    assert not (tmp_path / "r").exists()
    import tiny_goal_env  # noqa: F401

    with pytest.raises(ValueError, match="has no physics versions"):
        make_plan(TrainConfig(env_id="TinyGoal-v0", reward="task", physics_version=1))
    path.write_text("physics_version: -1\n")
    assert main(["train", "--config", str(path)]) == 2
    assert "physics_version" in capsys.readouterr().err


# ------------------------------------------------------------------- resume
def test_a_resume_on_other_physics_is_refused_in_one_line(v1_run, tmp_path, capsys):
    run = copy_run(v1_run, tmp_path)
    rewrite(run, physics_version=0)
    with pytest.raises(ValueError) as e:
        train(tiny_push(run, total_steps=200), progress=False)
    msg = str(e.value)
    assert "\n" not in msg
    assert "trained on physics version 0" in msg and "builds physics version 1" in msg, msg
    assert "--restart" in msg
    # the command line: one line on stderr, exit 2, the run left as it was
    cfg_file = tmp_path / "given.yaml"
    cfg_file.write_text(yaml.safe_dump(
        {k: v for k, v in tiny_push(run, total_steps=200).to_dict().items()
         if k != "physics_version"}))
    before = sorted(p.name for p in (run / ck.CKPT_DIR).iterdir())
    assert main(["train", "--config", str(cfg_file), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "physics version 0" in err[0] and "physics version 1" in err[0]
    assert sorted(p.name for p in (run / ck.CKPT_DIR).iterdir()) == before
    assert stored(run)["physics_version"] == 0


def test_a_run_from_before_the_versions_resumes_with_one_note(v1_run, tmp_path, capsys):
    run = copy_run(v1_run, tmp_path)
    rewrite(run, physics_version=None)           # as config.yaml was written before
    capsys.readouterr()
    train(tiny_push(run, total_steps=200), progress=False)
    err = capsys.readouterr().err
    assert err.count("records no physics_version") == 1, err
    assert "unknown" in err
    assert ck.read_state(ck.latest_checkpoint(run))["step"] >= 200
    # the physics of its first part stays unknown: not recorded as version 1
    assert stored(run)["physics_version"] is None
    # misc eval works and says so
    assert main(["eval", str(run), "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "success rate" in out
    assert out.count("physics:") == 1 and "trained on unknown physics" in out, out
    assert "evaluated on physics version 1" in out


def test_a_v0_run_resumes_as_v1(v0_run, tmp_path, capsys):
    run = copy_run(v0_run, tmp_path)
    train(tiny_push(run, total_steps=200), progress=False)   # given as -v1
    err = capsys.readouterr().err
    assert f"a run of {V0}, as {V1} (the same physics)" in err
    assert stored(run)["env_id"] == V1 and stored(run)["physics_version"] == 1


# ------------------------------------------------------------------- eval
def test_eval_names_both_physics_when_they_differ(v1_run, tmp_path, capsys):
    assert main(["eval", str(v1_run), "--episodes", "1"]) == 0
    assert "physics:" not in capsys.readouterr().out      # the same physics: nothing
    run = copy_run(v1_run, tmp_path)
    rewrite(run, physics_version=0)
    assert main(["eval", str(run), "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "trained on physics version 0 (pre-v1" in out
    assert "evaluated on physics version 1" in out


# ------------------------------------------------------------------- -v0 and -v1 runs
def test_a_v0_run_is_a_source_for_a_v1_run(v0_run, tmp_path):
    cfg = tiny_push(tmp_path / "r", reward="misc-r", estimator_from=str(v0_run))
    out = train(cfg, progress=False)   # the -v0 run's estimator loads, frozen
    assert stored(out)["env_id"] == V1 and stored(out)["physics_version"] == 1
    assert ck.read_state(ck.latest_checkpoint(out))["step"] >= 100


def test_misc_t_from_a_v0_run_of_the_same_task_is_misc_r(v0_run, tmp_path):
    from misc.run.intrinsic import build_estimators

    plan = make_plan(tiny_push(tmp_path / "t", reward="misc-t", estimator_from=str(v0_run)))
    with pytest.warns(UserWarning, match=r"same task .*FetchPush-v1; source "
                                         r"bullet_envs/FetchPush-v0\) is misc-r$"):
        build_estimators(plan)
    run = copy_run(v0_run, tmp_path)
    rewrite(run, physics_version=0)     # a source on pre-v1 physics: named
    plan = make_plan(tiny_push(tmp_path / "t2", reward="misc-t", estimator_from=str(run)))
    with pytest.warns(UserWarning, match="was trained on physics version 0 .*this run on "
                                         "physics version 1"):
        build_estimators(plan)


def test_an_analysis_takes_a_v0_run_as_a_run_of_its_v1_env(v0_run):
    from misc.paper.analyses import _load_for

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert _load_for(v0_run, V1, "MISC").config.env_id == V0
    with pytest.raises(ValueError, match="are other envs"):
        _load_for(v0_run, "bullet_envs/FetchSlide-v1", "MISC")


def test_other_physics_of_one_task_is_named(monkeypatch):
    """A -v2 of FetchPush (made up here): the same task, other physics."""
    from bullet_envs.versions import PHYSICS_VERSIONS, PhysicsVersion

    v2 = "bullet_envs/FetchPush-v2"
    monkeypatch.setitem(PHYSICS_VERSIONS, v2, PhysicsVersion(v2, 2, "HEAD", "made up"))
    assert physics.same_env(V0, V1) and physics.mismatch(V0, V1) is None
    assert not physics.same_env(V1, v2) and physics.same_task(V0, v2)
    why = physics.mismatch(V0, v2)
    assert "physics version 1" in why and "physics version 2" in why and "same task" in why
    assert physics.mismatch(V1, "bullet_envs/FetchSlide-v1").endswith("are other envs")
    assert physics.env_key("CartPole-v1") == "CartPole-v1"
    assert physics.current_physics_version("CartPole-v1") is None


# ------------------------------------------------------------------- recorded runs
#: the physics of the runs kept in the repository (docs/envs.md): FetchPush and
#: FetchPickAndPlace runs of 2026-12-16 to 2026-12-18 (commit 0caa0dd and before) ran on
#: pre-v1 physics; the FetchSlide runs of 2ae666d, the PlayGround runs and the pretrained
#: agent on version 1; the first navigation MISC seed-0 run (2026-12-17, started before
#: its config recorded the estimator settings) may predate the PlayGround physics of v1
RECORDED = {"docs/results/push_runs": 0, "docs/results/pnp_runs": 0,
            "docs/results/slide_runs": 1, "docs/results/analyses_runs": 1,
            "docs/results/navigation_runs": 1, "misc/pretrained": 1}
UNKNOWN = {"docs/results/navigation_runs/nav-misc-s0"}


def _export_physics(run_dir: Path):
    """The physics version an export's record (state.json, misc export) gives, or None."""
    import json

    for state in sorted(run_dir.glob("checkpoints/*/state.json")):
        record = json.loads(state.read_text()).get("export") or {}
        physics = record.get("physics") or {}
        if isinstance(physics, dict) and "physics_version" in physics:
            return physics["physics_version"]
    return None


def test_the_recorded_runs_say_their_physics():
    """Every kept run's config.yaml loads and records the physics of its folder, except the
    one of unknown physics, and exports of runs trained before the field (misc export
    records the physics in state.json then)."""
    labelled = 0
    for root, version in RECORDED.items():
        for path in sorted((REPO / root).rglob(ck.CONFIG_FILE)):
            run = str(path.parent.relative_to(REPO))
            cfg = TrainConfig.from_yaml(path)   # still loads
            if run in UNKNOWN:
                assert cfg.physics_version is None, run
            elif cfg.physics_version is None:   # a later export of a run from before it
                assert _export_physics(path.parent) == version, run
            else:
                assert cfg.physics_version == version, run
                labelled += 1
    assert labelled >= 40
