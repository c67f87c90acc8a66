"""What a newcomer met on a fresh clone, one test per finding: ``misc sweep`` without
``--seeds``, progress of ``misc discover``, error prefixes, ``--set`` typos in a dry run,
the plot title of one seed, where ``misc reproduce`` writes, the figures of a goal-blind
run (progress bar and ``misc eval``) and the message of a resume with other settings."""
import io

import pytest

import tiny_goal_env  # noqa: F401  (registers TinyGoal-v0)
from misc.commands.cli import build_parser, main

TINY = {"env_id": "bullet_envs/FetchReach-v1", "algo": "ddpg", "reward": "task",
        "total_steps": 200, "n_envs": 2, "eval_every": 100, "eval_episodes": 2}


def _one_error_line(err):
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    return lines[0]


# ------------------------------------------------------------------ 1. sweep --seeds
def test_sweep_without_seeds_runs_seed_0(tmp_path, capsys):
    assert main(["sweep", "--env", "bullet_envs/FetchReach-v1", "--runs", str(tmp_path),
                 "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "1 trials" in out and "reach-task-s0" in out
    # the help tells the default that is used
    sweep = build_parser()._subparsers._group_actions[0].choices["sweep"]
    seeds = next(a for a in sweep._actions if a.dest == "seeds")
    assert "seed 0" in (seeds.help or "") and "(default: 0)" not in sweep.format_help()


def test_sweep_seed_given_with_set_is_refused(tmp_path, capsys):
    assert main(["sweep", "--set", "seed=3", "--runs", str(tmp_path), "--dry-run"]) == 2
    assert "--seeds" in _one_error_line(capsys.readouterr().err)


# ------------------------------------------------------------------ 2. discover progress
def test_discover_reports_progress_on_stderr_and_no_progress_silences_it(capsys):
    argv = ["discover", "TinyGoal-v0", "--episodes", "4", "--steps", "3"]
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "suggested objective:" in cap.out
    # not a terminal: a last line per phase (episodes, then estimator updates)
    assert "random episodes" in cap.err and "episodes/s" in cap.err
    assert "estimator" in cap.err and "done in" in cap.err
    assert main(argv + ["--no-progress"]) == 0
    assert capsys.readouterr().err == ""
    with pytest.raises(SystemExit):
        main(["discover", "--help"])
    assert "--no-progress" in capsys.readouterr().out


def test_progress_unit_and_abort_after_an_error():
    from misc.run.progress import Progress

    class TTY(io.StringIO):
        def isatty(self):
            return True

    out = io.StringIO()
    p = Progress(10, stream=out, unit="episodes", interval_s=0)
    p.update(5)
    assert "episodes/s" in out.getvalue() and "steps/s" not in out.getvalue()
    tty = TTY()
    with pytest.raises(RuntimeError):
        with Progress(10, stream=tty, unit="updates") as p:
            p.update(3)
            raise RuntimeError("boom")
    assert tty.getvalue().endswith("\n") and "done in" not in tty.getvalue()


# ------------------------------------------------------------------ 3. one prefix
def test_trial_error_names_the_trial_once(tmp_path):
    from misc.paper.sweep import Trial, trial_config

    with pytest.raises(ValueError) as e:
        trial_config(Trial("mi-s0", dict(TINY, n_env=3)), tmp_path)
    assert str(e.value).count("sweep trial mi-s0") == 1
    assert "n_env" in str(e.value) and "n_envs" in str(e.value)


# ------------------------------------------------------------------ 4. --set typos
def test_set_typo_in_nested_settings_fails_the_dry_run(tmp_path, capsys):
    from misc.paper.sweep import Trial, trial_config

    with pytest.raises(ValueError, match="batchsize.*valid.*batch_size"):
        trial_config(Trial("a", dict(TINY, **{"algo_kwargs.batchsize": 256})), tmp_path)
    for setting, names in (("algo_kwargs.batchsize=256", ("batchsize", "batch_size")),
                           ("n_env=3", ("n_env", "n_envs"))):
        assert main(["sweep", "--env", "bullet_envs/FetchReach-v1", "--set", setting,
                     "--runs", str(tmp_path), "--dry-run"]) == 2
        line = _one_error_line(capsys.readouterr().err)
        assert all(n in line for n in names), line


# ------------------------------------------------------------------ 5. plot title
def _run(path, seed, env_id="bullet_envs/FetchPush-v1"):
    import csv

    import yaml

    path.mkdir(parents=True)
    (path / "config.yaml").write_text(yaml.safe_dump(
        {"env_id": env_id, "algo": "ddpg", "reward": "misc", "seed": seed}))
    with open(path / "eval.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "success_rate"])
        for s, v in ((0, 0.0), (100, 0.1 * (seed + 1))):
            w.writerow([s, v])
    return path


def _titles(monkeypatch):
    import matplotlib.axes

    seen = []
    real = matplotlib.axes.Axes.set_title
    monkeypatch.setattr(matplotlib.axes.Axes, "set_title",
                        lambda self, text, *a, **k: seen.append(text) or real(self, text, *a, **k))
    return seen


@pytest.mark.parametrize("band", ["t95", "range", "none"])
def test_plot_title_of_one_seed_claims_no_band(tmp_path, monkeypatch, band):
    from misc.paper.plot import plot_runs

    seen = _titles(monkeypatch)
    plot_runs([str(_run(tmp_path / "r0", 0))], tmp_path / "p.png", band=band)
    title = seen[-1]
    assert "95%" not in title and "lowest to highest" not in title, title
    assert "one seed" in title and "mean over seeds" not in title, title


def test_plot_title_names_the_band_with_seeds_and_groups_of_one(tmp_path, monkeypatch):
    from misc.paper.plot import plot_runs

    seen = _titles(monkeypatch)
    runs = [str(_run(tmp_path / f"r{s}", s)) for s in range(2)]
    plot_runs(runs, tmp_path / "p.png")
    assert "95% t-interval" in seen[-1] and "n=1" not in seen[-1]
    plot_runs(runs, tmp_path / "p.png", band="range")
    assert "lowest to highest seed" in seen[-1]
    # one group of 2 seeds, one of 1: the band is named, and said missing for n=1
    other = str(_run(tmp_path / "other", 0))
    plot_runs([runs[0], runs[1], other], tmp_path / "p.png", labels=["a", "a", "b"])
    assert "95% t-interval" in seen[-1] and "none for n=1" in seen[-1], seen[-1]


# ------------------------------------------------------------------ 6. reproduce output
def _fake_states(**kw):
    from misc.paper import analyses as an

    return [an.SliceMI("grip_pos", 3, 0.3, 0.01, 0.005, 0.202, 12, "delta"),
            an.SliceMI("object_pos", 3, 0.0, 0.0, 0.0, 0.0, 12, "delta")]


def test_reproduce_writes_under_the_runs_folder_not_the_working_directory(
        tmp_path, monkeypatch):
    from misc.paper import analyses as an
    from misc.paper import reproduce as rp

    monkeypatch.setattr(an, "controllable_states", _fake_states)
    monkeypatch.chdir(tmp_path)
    out = rp.reproduce("controllable-states", quick=True, print_fn=lambda *a: None)
    assert out.resolve() == (tmp_path / "runs" / "reproduce"
                             / "controllable-states-quick.md")
    assert not (tmp_path / "docs").exists()
    out = rp.reproduce("controllable-states", quick=True, runs=str(tmp_path / "mine"),
                       print_fn=lambda *a: None)
    assert out == tmp_path / "mine" / "report" / "controllable-states-quick.md"
    # an explicit --results / --out still writes where it says
    for flag in ("--results", "--out"):
        assert main(["reproduce", "controllable-states", "--quick", flag,
                     str(tmp_path / flag.strip("-"))]) == 0
        assert (tmp_path / flag.strip("-") / "controllable-states-quick.md").is_file()


def test_reproduce_table_report_goes_beside_its_runs(tmp_path, monkeypatch):
    import json

    import misc.configuration.modes
    from misc.run import checkpoint as ck
    from misc.paper import reproduce as rp

    monkeypatch.setattr(misc.configuration.modes, "mode_names", lambda: ("task", "misc", "misc-r"))
    monkeypatch.chdir(tmp_path)
    runs = tmp_path / "myruns"
    for name in ("task-s0", "misc-s0", "miscr-s0"):
        rd = runs / name
        rd.mkdir(parents=True)
        (rd / "config.yaml").write_text("total_steps: 200\n")
        (rd / "eval.csv").write_text("step,success_rate,wall_time\n100,0.0,1.0\n200,0.5,2.0\n")
        c = rd / ck.CKPT_DIR / ck.checkpoint_name(200)
        c.mkdir(parents=True)
        (c / ck.STATE_FILE).write_text(json.dumps({"format": ck.FORMAT, "step": 200,
                                                   "files": {}}))
    out = rp.reproduce("push-table", seeds=1, runs=str(runs), print_fn=lambda *a: None)
    assert out == runs / "report" / "push-table.md" and out.is_file()
    assert not (tmp_path / "docs").exists()
    help_text = build_parser()._subparsers._group_actions[0].choices["reproduce"].format_help()
    assert "docs/results" not in help_text and "report" in help_text


# ------------------------------------------------------------------ 7. goal-blind figures
def test_progress_shows_mi_and_object_path_of_a_goal_blind_run():
    from misc.run.progress import Progress

    out = io.StringIO()
    p = Progress(1000, stream=out, interval_s=0)
    row = {"step": 100, "success_rate": 0.0, "mean_task_reward": -50.0,
           "mi_reward_mean": 0.1234, "random_mi_reward_mean": 0.0456,
           "object_motion": 0.21, "random_object_motion": 0.05}
    p.show_eval(100, row, goal_blind=True)
    p.show_eval(200, dict(row, step=200), goal_blind=True)
    text = out.getvalue()
    assert text.count("never sees the goal") == 1          # the note, once
    last = text.splitlines()[-1]
    assert "MI reward 0.123 (random 0.046)" in last and "object path 0.210 m (random 0.050 m)" in last
    assert "success" not in last
    # a run that sees the goal: its success, as before
    out2 = io.StringIO()
    p2 = Progress(1000, stream=out2, interval_s=0)
    p2.show_eval(100, row, goal_blind=False)
    assert "success 0.000" in out2.getvalue() and "never sees" not in out2.getvalue()
    # sb3 runs record no random baseline or object path: only what is there
    out3 = io.StringIO()
    p3 = Progress(1000, stream=out3, interval_s=0)
    p3.show_eval(100, {"success_rate": 0.0, "mi_reward_mean": 0.5,
                       "random_mi_reward_mean": float("nan"), "object_motion": ""},
                 goal_blind=True)
    assert "MI reward 0.500" in out3.getvalue() and "random" not in out3.getvalue().splitlines()[-1]


@pytest.mark.parametrize("engine", ["lean", "sb3"])
def test_training_progress_of_a_goal_blind_run_shows_its_figures(tmp_path, capsys, engine):
    from misc.run.train import train
    from tiny_goal_env import tiny_config

    train(tiny_config(tmp_path / "run", engine=engine, total_steps=100, eval_every=100),
          progress=True)
    err = capsys.readouterr().err
    assert err.count("never sees the goal") == 1, err
    last = err.strip().splitlines()[-1]
    assert "MI reward" in last and "success" not in last, last
    if engine == "lean":   # the lean engine records the random policy's and the object's
        assert "(random " in last and "object path" in last, last


@pytest.fixture(scope="module")
def goal_blind_run(tmp_path_factory):
    from misc.run.train import train
    from tiny_goal_env import tiny_config

    run_dir = tmp_path_factory.mktemp("blind") / "run"
    train(tiny_config(run_dir, engine="lean"), progress=False)
    return run_dir


def test_eval_of_a_goal_blind_run_shows_mi_reward_and_object_path(goal_blind_run, capsys):
    assert main(["eval", str(goal_blind_run), "--episodes", "3"]) == 0
    out = capsys.readouterr().out
    assert "success rate" in out
    assert "MI reward per step" in out and "object path per episode" in out
    assert out.count("random policy") >= 2 and "never sees the goal" in out


def test_eval_of_a_run_that_sees_the_goal_is_unchanged(tmp_path, capsys):
    from misc.run.train import train
    from tiny_goal_env import tiny_config

    run_dir = tmp_path / "task"
    train(tiny_config(run_dir, engine="lean", reward="task", zero_goals=False,
                      total_steps=100, eval_every=100, checkpoint_every=100), progress=False)
    assert main(["eval", str(run_dir), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "success rate" in out and "MI reward" not in out and "never sees" not in out


# ------------------------------------------------------------------ 8. resume message
def test_resume_with_other_settings_is_one_short_line(tmp_path):
    from misc.configuration.config import TrainConfig
    from misc.run.rundir import _check_resumable

    base = dict(env_id="bullet_envs/FetchPush-v1", reward="misc", run_dir=str(tmp_path))
    stored = TrainConfig.from_dict(dict(base, preset="demo")).resolve()
    given = TrainConfig.from_dict(dict(base, preset="paper", seed=3)).resolve()
    with pytest.raises(ValueError) as e:
        _check_resumable(stored, given, tmp_path)
    msg = str(e.value)
    assert len(msg) < 400, (len(msg), msg)
    assert "holds a different run" in msg and "seed 0 -> 3" in msg
    assert "preset 'demo' -> 'paper'" in msg
    assert "algo_kwargs.buffer_size 300000 -> 1000000" in msg    # the leaf, not the dict
    assert "{" not in msg
    assert "--restart" in msg and "--run-dir" in msg
    # many differences: the first few and a count
    given2 = TrainConfig.from_dict(dict(base, preset="paper", seed=3, n_envs=7, w_task=0.5,
                                        norm_obs=False, clip_obs=9.0)).resolve()
    with pytest.raises(ValueError) as e:
        _check_resumable(stored, given2, tmp_path)
    assert len(str(e.value)) < 450 and "more" in str(e.value), str(e.value)


def test_eval_of_a_playground_misc_run_makes_no_goal_claim(capsys):
    """PlayGround's observation holds no goal, so a MISC run there hides none: no
    'never sees the goal' note (the exported two-ball run of docs/results)."""
    from pathlib import Path

    run = Path(__file__).resolve().parents[1] / "docs/results/analyses_runs/pg2-one-s0"
    assert main(["eval", str(run), "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "mean task reward" in out and "never sees the goal" not in out


def test_training_progress_of_a_playground_misc_run_makes_no_goal_claim(tmp_path, capsys):
    """PlayGround's observation holds no goal: its MISC runs (zero_goals by default) show
    their evaluations as other runs do, without the goal-blind note."""
    from misc.configuration.config import TrainConfig
    from misc.run.train import train

    cfg = TrainConfig(env_id="bullet_envs/PlayGround-v1", algo="ppo", reward="misc",
                      total_steps=200, n_envs=1, eval_every=200, eval_episodes=1,
                      checkpoint_every=200, run_dir=str(tmp_path / "run"),
                      algo_kwargs={"n_steps": 100, "batch_size": 50, "n_epochs": 1})
    train(cfg, progress=True)
    err = capsys.readouterr().err
    assert "eval step 200" in err or "200" in err
    assert "never sees the goal" not in err, err


# ------------------------------------------------------------------ 12. the default preset
# A flag dropped the demo's schedule: ``misc train --env ...`` ran 1 env with the bare
# settings (20 env steps/s against 500 for the demo). ``misc train`` now defaults to the
# preset ``schedule``: the paper's envs and algorithm settings, the base budget.
PUSH = "bullet_envs/FetchPush-v1"


def _train_cfg(tmp_path, *argv):
    from misc.commands.cli import make_train_plan

    return make_train_plan(build_parser().parse_args(
        ["train", *argv, "--run-dir", str(tmp_path)])).config


def _paper_kwargs(algo, engine):
    from misc.configuration.config import _to_plain
    from misc.configuration.engines import get_engine

    return _to_plain(get_engine(engine).paper_algo_kwargs(algo))


@pytest.mark.parametrize("argv", [["--env", PUSH, "--steps", "3200"], ["--seed", "3"]])
def test_train_flags_get_the_paper_schedule_not_the_bare_defaults(tmp_path, argv):
    from misc.core.presets import BASE_DEFAULTS, PAPER_LEAN_DDPG

    cfg = _train_cfg(tmp_path, *argv)
    assert cfg.preset == "schedule"
    assert cfg.n_envs == 32
    assert cfg.engine == "lean" and cfg.algo_kwargs == _paper_kwargs("ddpg", "lean")
    assert cfg.algo_kwargs == PAPER_LEAN_DDPG
    # the budget is the base one, not the paper's 4 M steps
    assert cfg.total_steps == (3200 if "--steps" in argv else BASE_DEFAULTS["total_steps"])
    for k in ("eval_every", "eval_episodes", "checkpoint_every"):
        assert getattr(cfg, k) == BASE_DEFAULTS[k]


def test_train_flags_on_sb3_get_the_paper_algo_settings(tmp_path):
    from misc.configuration.config import _to_plain
    from misc.core.presets import paper_algo_kwargs

    cfg = _train_cfg(tmp_path, "--env", PUSH, "--steps", "3200", "--engine", "sb3")
    assert (cfg.preset, cfg.n_envs) == ("schedule", 32)
    assert cfg.algo_kwargs == _to_plain(paper_algo_kwargs("ddpg"))


def test_train_ppo_gets_the_paper_ppo_schedule(tmp_path):
    from misc.core.presets import BASE_DEFAULTS

    cfg = _train_cfg(tmp_path, "--env", "bullet_envs/PlayGround-v1", "--algo", "ppo")
    assert (cfg.preset, cfg.n_envs) == ("schedule", 3)
    assert cfg.algo_kwargs["n_steps"] == 1024 and cfg.algo_kwargs["n_epochs"] == 20
    assert cfg.algo_kwargs == _paper_kwargs("ppo", cfg.engine)
    assert cfg.total_steps == BASE_DEFAULTS["total_steps"]


def test_preset_none_keeps_the_bare_defaults(tmp_path):
    from misc.configuration.config import TrainConfig

    cfg = _train_cfg(tmp_path, "--env", PUSH, "--steps", "3200", "--preset", "none")
    assert cfg.preset is None and cfg.n_envs == 1
    bare = TrainConfig(env_id=PUSH, total_steps=3200, run_dir=str(tmp_path)).resolve()
    assert cfg.to_dict() == bare.to_dict()


def test_preset_paper_and_the_demo_are_unchanged(tmp_path):
    from misc.commands.cli import is_demo

    cfg = _train_cfg(tmp_path, "--env", PUSH, "--preset", "paper")
    assert (cfg.preset, cfg.n_envs, cfg.total_steps, cfg.eval_every) == ("paper", 32,
                                                                        4_000_000, 80_000)
    assert is_demo(build_parser().parse_args(["train"]))


def test_preset_help_names_the_default():
    train = build_parser()._subparsers._group_actions[0].choices["train"]
    preset = next(a for a in train._actions if a.dest == "preset")
    assert "schedule" in preset.help and "none" in preset.help and "default" in preset.help


def test_config_file_preset_is_kept(tmp_path):
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text(f"env_id: {PUSH}\npreset: null\n")
    cfg = _train_cfg(tmp_path / "run", "--config", str(cfg_file))
    assert cfg.preset is None and cfg.n_envs == 1
    cfg_file.write_text(f"env_id: {PUSH}\n")
    assert _train_cfg(tmp_path / "run", "--config", str(cfg_file)).preset == "schedule"


def test_run_without_preset_resumes_with_its_old_command_line(tmp_path):
    from misc.run import checkpoint as ck
    from misc.configuration.config import TrainConfig
    from misc.run.rundir import _check_resumable

    run = tmp_path / "old"
    run.mkdir()
    TrainConfig(env_id=PUSH, total_steps=3200, run_dir=str(run)).resolve().to_yaml(
        run / ck.CONFIG_FILE)
    argv = ["--env", PUSH, "--steps", "3200"]
    cfg = _train_cfg(run, *argv)
    assert cfg.preset is None and cfg.n_envs == 1  # the stored run's defaults
    _check_resumable(ck.load_config(run), cfg, run)  # not refused
    # the default would have been refused: the stored preset is what saves the resume
    fresh = _train_cfg(tmp_path / "new", *argv)
    assert fresh.preset == "schedule"
    with pytest.raises(ValueError, match="holds a different run"):
        _check_resumable(ck.load_config(run), TrainConfig.from_dict(
            dict(fresh.to_dict(), run_dir=str(run))), run)
    # --restart drops the stored run: the default applies
    assert _train_cfg(run, *argv, "--restart").preset == "schedule"
