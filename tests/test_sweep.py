"""misc.paper.sweep (grids, trial status, dependencies, a real 2-trial sweep on a local Ray
instance with a failing trial and a resume), misc.paper.stats (IQM and bootstrap intervals from
rliable, performance profiles) and misc.paper.reproduce (the trials of an experiment, the
report of finished runs)."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from misc.paper import reproduce as rp
from misc.paper import stats
from misc.paper.sweep import (DONE, NEW, Trial, _nest, _ordered, grid, parse_set, run_status,
                        run_sweep, trial_config)

TINY = {"env_id": "bullet_envs/FetchReach-v1", "algo": "ddpg", "reward": "task",
        "total_steps": 200, "n_envs": 2, "eval_every": 100, "eval_episodes": 2}


# ------------------------------------------------------------------ grids
def test_grid_names_every_combination_and_only_varying_axes():
    trials = grid({"preset": "paper"}, {"env_id": ["bullet_envs/FetchPush-v1"],
                                        "reward": ["task", "misc"], "seed": [0, 1],
                                        "algo_kwargs.batch_size": [256, 4096],
                                        "n_envs": [32]})
    names = sorted(t.name for t in trials)
    assert len(names) == 8 and len(set(names)) == 8
    assert "push-misc-batch_size=4096-s1" in names
    assert not any("n_envs" in n for n in names)       # one value: not in the name
    t = next(t for t in trials if t.name == "push-task-batch_size=256-s0")
    assert t.config["preset"] == "paper" and t.config["algo_kwargs.batch_size"] == 256


def test_grid_rejects_empty_axes_and_clashing_names():
    with pytest.raises(ValueError, match="non-empty list"):
        grid({}, {"seed": []})
    with pytest.raises(ValueError, match="non-empty list"):
        grid({}, {"reward": "task"})


def test_parse_set_reads_yaml_scalars_and_nest_builds_dicts():
    axes = parse_set(["algo_kwargs.batch_size=256,4096", "zero-goals=true,false", "w_intrinsic=0.5"])
    assert axes == {"algo_kwargs.batch_size": [256, 4096], "zero_goals": [True, False],
                    "w_intrinsic": [0.5]}
    assert _nest({"algo_kwargs.batch_size": 4096, "seed": 1}) == {
        "algo_kwargs": {"batch_size": 4096}, "seed": 1}
    for bad in ["batch_size", "=1", "x="]:
        with pytest.raises(ValueError, match="FIELD=VALUE"):
            parse_set([bad])


def test_trial_config_names_the_trial_on_a_bad_field(tmp_path):
    cfg = trial_config(Trial("a", dict(TINY)), tmp_path)
    assert cfg["run_dir"] == str(tmp_path / "a")
    with pytest.raises(ValueError, match="sweep trial b.*no_such_field"):
        trial_config(Trial("b", dict(TINY, no_such_field=1)), tmp_path)
    with pytest.raises(ValueError, match="sweep trial c"):
        trial_config(Trial("c", dict(TINY, seed=-1)), tmp_path)


def test_dependencies_are_ordered_and_cycles_refused():
    a, b, c = Trial("a", {}), Trial("b", {}, ("a",)), Trial("c", {}, ("b",))
    assert [t.name for t in _ordered([c, b, a])] == ["a", "b", "c"]
    with pytest.raises(ValueError, match="cycle"):
        _ordered([Trial("x", {}, ("y",)), Trial("y", {}, ("x",))])


def test_unknown_dependency_and_duplicate_names_are_refused(tmp_path):
    with pytest.raises(ValueError, match="waits for 'nope'"):
        run_sweep([Trial("a", dict(TINY), ("nope",))], tmp_path, dry_run=True, print_fn=None)
    with pytest.raises(ValueError, match="same name"):
        run_sweep([Trial("a", dict(TINY)), Trial("a", dict(TINY))], tmp_path, dry_run=True)


def test_run_status_of_missing_directory_is_new(tmp_path):
    assert run_status(tmp_path / "nothing") == (NEW, 0, None)


# ------------------------------------------------------------------ a real sweep on Ray
def test_sweep_on_local_ray_runs_resumes_and_reports_failures(tmp_path):
    pytest.importorskip("ray")
    runs = tmp_path / "runs"
    lines = []
    trials = [Trial("ok-s0", dict(TINY, seed=0)), Trial("ok-s1", dict(TINY, seed=1)),
              # misc-r from a run directory with no checkpoint: misc train exits 2
              Trial("bad", dict(TINY, reward="misc-r", estimator_from=str(tmp_path))),
              Trial("after-bad", dict(TINY, seed=2), ("bad",))]
    res = run_sweep(trials, runs, cpus=2, interval=2.0, print_fn=lines.append)
    assert res.trials["ok-s0"]["status"] == DONE and res.trials["ok-s1"]["status"] == DONE
    assert res.trials["bad"]["status"] == "failed" and res.trials["bad"]["rc"] == 2
    assert res.trials["after-bad"]["status"] == "skipped"
    assert sorted(res.failed) == ["after-bad", "bad"]
    text = "\n".join(lines)
    assert "bad FAILED (exit 2)" in text and "misc train: error" in text  # the log's tail
    assert "after-bad skipped: needs trial bad, which failed" in text
    assert "done," in text and "running," in text and "failed" in text and "ETA" in text
    for name in ("ok-s0", "ok-s1"):   # ordinary run directories
        rd = runs / name
        assert run_status(rd)[0] == DONE
        assert (rd / "config.yaml").is_file() and (rd / "eval.csv").is_file()
        assert (runs / "_sweep" / f"{name}.log").is_file()
    collected = json.loads((runs / "_sweep" / "results.json").read_text())
    assert collected["ok-s1"]["last_step"] == 200 and 0 <= collected["ok-s1"]["final_success"] <= 1
    # the same sweep again: the finished trials are kept, not rerun
    before = (runs / "ok-s0" / "eval.csv").read_text()
    lines.clear()
    res2 = run_sweep(trials[:2], runs, cpus=2, interval=2.0, print_fn=lines.append)
    assert all(v["status"] == "existing" for v in res2.trials.values())
    assert "2 done already" in lines[0]
    assert (runs / "ok-s0" / "eval.csv").read_text() == before


def test_sweep_command_line_dry_run_and_bad_input(tmp_path):
    out = subprocess.run([sys.executable, "-m", "misc.commands.cli", "sweep", "--env",
                          "bullet_envs/FetchReach-v1", "--reward", "task,misc", "--seeds", "2",
                          "--steps", "100", "--runs", str(tmp_path), "--dry-run"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "4 trials" in out.stdout and "reach-misc-s1" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "misc.commands.cli", "sweep", "--seeds", "x",
                          "--runs", str(tmp_path), "--dry-run"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--seeds" in bad.stderr and "Traceback" not in bad.stderr


# ------------------------------------------------------------------ statistics
def test_iqm_trims_the_outer_quartiles_and_intervals_are_seeded():
    scores = {"a": [0.0, 0.5, 0.5, 1.0], "b": [0.2, 0.2, 0.2]}
    r = stats.aggregate(scores, reps=300, seed=3)
    assert r["a"].iqm == pytest.approx(0.5) and r["a"].mean == pytest.approx(0.5)
    assert r["a"].std == pytest.approx(np.std([0, 0.5, 0.5, 1], ddof=1))
    assert r["b"].iqm_ci == (pytest.approx(0.2), pytest.approx(0.2))  # no spread: no width
    lo, hi = r["a"].iqm_ci
    assert 0.0 <= lo < 0.5 < hi <= 1.0
    assert stats.aggregate(scores, reps=300, seed=3)["a"].iqm_ci == r["a"].iqm_ci
    assert stats.fmt_aggregate(r["b"]) == ("20.0% [20.0%, 20.0%]", "20.0% +- 0.0%")


def test_aggregate_rejects_empty_and_non_finite_scores():
    with pytest.raises(ValueError, match="at least one run"):
        stats.aggregate({"a": []})
    with pytest.raises(ValueError, match="finite"):
        stats.aggregate({"a": [0.1, float("nan")]})


def test_performance_profile_counts_runs_above_each_threshold():
    prof = stats.performance_profiles({"a": [0.1, 0.6, 0.9, 0.95]}, [0.0, 0.5, 0.92, 1.0],
                                      reps=200)
    p, band = prof["a"]
    assert list(p) == [1.0, 0.75, 0.25, 0.0]
    assert band.shape == (2, 4) and (band[0] <= p + 1e-12).all() and (p <= band[1] + 1e-12).all()


# ------------------------------------------------------------------ reproduce
def test_reproduce_trials_wire_sources_and_leave_out_missing_methods(tmp_path, monkeypatch):
    import misc.configuration.modes

    monkeypatch.setattr(misc.configuration.modes, "mode_names",
                        lambda: ("task", "misc", "misc-r", "misc-p", "misc-t", "misc-f"))
    exp = rp.get("push-table")
    trials, missing = rp.trials(exp, tmp_path, [0, 1], quick=True)
    names = {t.name: t for t in trials}
    assert set(names) == {"task-s0", "task-s1", "misc-s0", "misc-s1", "miscr-s0", "miscr-s1"}
    assert names["miscr-s1"].after == ("misc-s1",)
    assert names["miscr-s1"].config["estimator_from"] == str(tmp_path / "misc-s1")
    assert names["task-s0"].config["total_steps"] == exp.quick_steps
    assert {r.reward for r in missing} == {"discern", "r+discern", "misc+discern"}
    t2, _ = rp.trials(rp.get("transfer"), tmp_path, [0])
    misct = next(t for t in t2 if t.name == "misct-s0")
    assert misct.after == ("pnpmisc-s0",) and "total_steps" not in misct.config
    assert next(t for t in t2 if t.name == "pnpmisc-s0").config["env_id"] == rp.FETCH_PNP
    with pytest.raises(ValueError, match="unknown experiment"):
        rp.get("nope")


def _fake_run(run_dir: Path, successes, total=200):
    """A finished run directory as misc train leaves it (config, eval rows, checkpoint)."""
    from misc.run import checkpoint as ck

    run_dir.mkdir(parents=True)
    (run_dir / "config.yaml").write_text(f"total_steps: {total}\n")
    steps = np.linspace(total / len(successes), total, len(successes)).astype(int)
    rows = ["step,success_rate,wall_time"] + [f"{s},{v},1.0" for s, v in zip(steps, successes)]
    (run_dir / "eval.csv").write_text("\n".join(rows) + "\n")
    c = run_dir / ck.CKPT_DIR / ck.checkpoint_name(total)
    c.mkdir(parents=True)
    (c / ck.STATE_FILE).write_text(json.dumps({"format": ck.FORMAT, "step": total,
                                               "files": {}}))


def test_reproduce_report_holds_the_seeds_summary_and_the_paper(tmp_path, monkeypatch):
    import misc.configuration.modes

    monkeypatch.setattr(misc.configuration.modes, "mode_names", lambda: ("task", "misc", "misc-r"))
    exp = rp.get("push-table")
    runs = tmp_path / "runs"
    for s, (task, miscr) in enumerate([(0.1, 0.9), (0.05, 0.95), (0.08, 0.97)]):
        _fake_run(runs / f"task-s{s}", [0.0, task])
        _fake_run(runs / f"misc-s{s}", [0.0, 0.02])
        _fake_run(runs / f"miscr-s{s}", [0.5, miscr])
    _, missing = rp.trials(exp, runs, [0, 1, 2])
    out = rp.write_report(exp, runs, [0, 1, 2], tmp_path / "res" / "push-table.md", False,
                          missing, "misc reproduce push-table --seeds 3", reps=200)
    text = out.read_text()
    row = next(line for line in text.splitlines() if line.startswith("| Task-r + MISC"))
    assert "| 3 |" in row and "94.9%" in row and "94.0% +- 3.6%" in row  # final mean +- std
    # 3 seeds: each seed, a t-interval and the range, no bootstrap "95% CI" (stats.summarise)
    assert "seeds 90.0%, 95.0%, 97.0%" in row and "t-interval, n=3" in row and "range" in row
    assert "IQM" not in row and "95% CI" not in row
    # 5 seeds: the IQM with its stratified-bootstrap interval
    for s, miscr in ((3, 0.92), (4, 0.99)):
        _fake_run(runs / f"miscr-s{s}", [0.5, miscr])
    out = rp.write_report(exp, runs, None, tmp_path / "res" / "push-table.md", False,
                          missing, "misc reproduce push-table --seeds 5", reps=200)
    row = next(line for line in out.read_text().splitlines()
               if line.startswith("| Task-r + MISC"))
    assert "| 5 |" in row and "IQM, 95% stratified-bootstrap CI, n=5" in row
    assert "not available in this install" in text and "`discern`" in text
    assert (tmp_path / "res" / "push-table.png").is_file()
    assert (tmp_path / "res" / "push-table_profile.png").is_file()


def test_reproduce_analyses_write_their_report(tmp_path, monkeypatch):
    from misc.paper import analyses as an

    calls = {}

    def fake_states(**kw):
        calls.update(kw)
        return [an.SliceMI("grip_pos", 3, 0.3, 0.01, 0.005, 0.202, 12, "delta"),
                an.SliceMI("object_pos", 3, 0.0, 0.0, 0.0, 0.0, 12, "delta")]

    monkeypatch.setattr(an, "controllable_states", fake_states)
    out = rp.reproduce("controllable-states", quick=True, results=str(tmp_path),
                       print_fn=lambda *a: None)
    assert out == tmp_path / "controllable-states-quick.md"
    text = out.read_text()
    assert "grip_pos" in text and "0.202" in text and "`grip_pos:object_pos`" in text
    assert calls["episodes"] < 200                      # the quick budget
    with pytest.raises(FileNotFoundError, match="--from-run"):
        rp.reproduce("mi-trajectory", from_run=str(tmp_path / "none"), results=str(tmp_path))
    with pytest.raises(ValueError, match="is an analysis"):
        rp.get("mi-trajectory")
    assert {"controllable-states", "mi-before-after", "mi-trajectory",
            "push-table"} <= set(rp.names())


def test_reproduce_playground_analyses_pass_the_run(tmp_path, monkeypatch):
    from misc.paper import analyses as an

    seen = {}
    monkeypatch.setattr(an, "wheel_balance", lambda run, episodes, task_run_dir: seen.update(
        wheel=(run, episodes, task_run_dir)) or [])
    monkeypatch.setattr(an, "wheel_balance_markdown", lambda rows: "| wheel table |")
    monkeypatch.setattr(an, "two_ball", lambda run, one, episodes: seen.update(
        two=(run, one, episodes)) or [])
    monkeypatch.setattr(an, "two_ball_markdown", lambda rows: "| ball table |")
    out = rp.reproduce("wheel-balance", quick=True, results=str(tmp_path), print_fn=print)
    assert seen["wheel"] == (None, 3, None) and "| wheel table |" in out.read_text()
    assert "random policy only" in out.read_text()
    run, base = tmp_path / "run", tmp_path / "base"
    run.mkdir()
    base.mkdir()
    out = rp.reproduce("wheel-balance", from_run=str(run), baseline_run=str(base),
                       results=str(tmp_path), print_fn=print)
    assert seen["wheel"] == (str(run), 20, str(base))
    assert "No trained run given" not in out.read_text()
    out = rp.reproduce("two-ball", from_run=str(run), results=str(tmp_path), print_fn=print)
    assert seen["two"] == (str(run), None, 20) and "| ball table |" in out.read_text()
    rp.reproduce("two-ball", baseline_run=str(base), results=str(tmp_path), print_fn=print)
    assert seen["two"] == (None, str(base), 20)
    with pytest.raises(FileNotFoundError, match="--baseline-run"):
        rp.reproduce("wheel-balance", baseline_run=str(tmp_path / "none"),
                     results=str(tmp_path))
    with pytest.raises(ValueError, match="--baseline-run is for"):
        rp.reproduce("mi-trajectory", baseline_run=str(base), results=str(tmp_path))
    with pytest.raises(ValueError, match="--baseline-run is for"):
        rp.reproduce("push-table", baseline_run=str(base), results=str(tmp_path))
    with pytest.raises(FileNotFoundError, match="--from-run"):
        rp.reproduce("two-ball", from_run=str(tmp_path / "none"), results=str(tmp_path))
