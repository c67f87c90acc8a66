"""``misc reproduce NAME --results DIR`` as a campaign over several sittings
(misc.paper.campaign): a first sitting interrupted after one trial, a second that runs only
the missing trials and resumes the interrupted one, ``--report-only``, ``--dry-run``, the
per-trial record (command, config, commit, physics version, sittings), two processes on one
folder never taking the same trial (the claim lock).

Most trials run a stand-in for ``misc train`` (``FAKE_TRAIN`` below: it writes what a run
leaves, config, eval rows and checkpoints, resumes from its latest checkpoint, and can be
told to stop half-way with exit 143 as a SIGTERM'd run does), so the campaign's own logic is
tested in seconds; one test trains a real 200-step trial on FetchReach-v1."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from misc.commands.cli import main
from misc.paper import campaign
from misc.paper import reproduce as rp
from misc.run import checkpoint as ck

ROOT = Path(__file__).resolve().parents[1]
#: the test table (also run by the child processes of the two-process test)
TINY_SRC = """
from misc.paper import reproduce as rp
REACH = "bullet_envs/FetchReach-v1"
BASE = (("n_envs", 2), ("total_steps", 200), ("eval_every", 100), ("eval_episodes", 2),
        ("checkpoint_every", 100))
TINY = rp.Experiment(
    "tiny", "A test table on FetchReach", REACH, "ddpg", (
        rp.Row("misc", "MISC pre-training", "misc", None, scored=False),
        rp.Row("miscr", "Task-r + MISC", "misc-r", 90.0, needs="misc"),
    ), base=BASE)
"""
_ns: dict = {}
exec(TINY_SRC, _ns)
REACH, BASE, TINY = _ns["REACH"], _ns["BASE"], _ns["TINY"]

FAKE_TRAIN = textwrap.dedent('''
    """A stand-in for misc train --config FILE: what a run leaves in its directory."""
    import json, os, sys, time
    from pathlib import Path
    import yaml

    cfg = yaml.safe_load(open(sys.argv[sys.argv.index("--config") + 1]))
    rd = Path(cfg["run_dir"])
    name, total = rd.name, int(cfg["total_steps"])
    ckdir = rd / "checkpoints"
    steps = sorted(int(p.name[5:]) for p in ckdir.glob("step_*")) if ckdir.is_dir() else []
    start = steps[-1] if steps else 0
    with open(os.environ["FAKE_LOG"], "a") as f:
        f.write(f"{name} {start} {os.getpid()}\\n")
    time.sleep(float(os.environ.get("FAKE_SLEEP", "0")))
    if name in os.environ.get("FAKE_FAIL", "").split(","):
        sys.exit(1)
    rd.mkdir(parents=True, exist_ok=True)
    (rd / "config.yaml").write_text(yaml.safe_dump(cfg))
    stop = total // 2 if name in os.environ.get("FAKE_INTERRUPT", "").split(",") else total
    score = 0.5 + 0.1 * int(cfg["seed"]) + (0.3 if cfg["reward"] == "misc-r" else 0.0)
    rows = [] if start else ["step,success_rate,wall_time"]
    for step in range(start + 100, stop + 1, 100):
        rows.append(f"{step},{score * step / total:.3f},1.0")
        c = ckdir / f"step_{step:010d}"
        c.mkdir(parents=True, exist_ok=True)
        (c / "state.json").write_text(json.dumps({"format": os.environ["FAKE_FORMAT"],
                                                  "step": step, "files": {}}))
    with open(rd / "eval.csv", "a") as f:
        f.write("\\n".join(rows) + "\\n")
    sys.exit(143 if stop < total else 0)
''')


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    """The test table registered, ``misc train`` replaced by the stand-in; returns the
    results folder and the stand-in's log (one line per start: trial, first step, pid)."""
    fake = tmp_path / "fake_train.py"
    fake.write_text(FAKE_TRAIN)
    log = tmp_path / "fake.log"
    log.write_text("")
    monkeypatch.setitem(rp.EXPERIMENTS, "tiny", TINY)
    monkeypatch.setattr(campaign, "TRAIN_ARGV", [sys.executable, str(fake)])
    monkeypatch.setattr(campaign, "POLL_S", 0.05)
    monkeypatch.setenv("FAKE_LOG", str(log))
    monkeypatch.setenv("FAKE_FORMAT", ck.FORMAT)
    return tmp_path / "results", log


def _starts(log: Path):
    return [(ln.split()[0], int(ln.split()[1])) for ln in log.read_text().splitlines()]


def _head() -> str:
    return subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True).stdout.strip()


def test_two_sittings_skip_finished_resume_interrupted_start_missing(tiny, monkeypatch,
                                                                     capsys):
    results, log = tiny
    trials_dir = results / "tiny"
    # sitting 1: two trials, one finishes, the next is stopped half-way (SIGTERM'd: 143)
    monkeypatch.setenv("FAKE_INTERRUPT", "misc-s1")
    assert main(["reproduce", "tiny", "--results", str(results), "--seeds", "2", "--jobs", "1",
                 "--max-trials", "2", "--interval", "1000"]) == 0
    out = capsys.readouterr().out
    assert _starts(log) == [("misc-s0", 0), ("misc-s1", 0)]
    assert "left for a later sitting: misc-s1, miscr-s0, miscr-s1" in out
    assert "skipped" not in out and "failed" not in out
    rec = campaign.read_record(trials_dir, "misc-s1")
    assert rec["status"] == "interrupted" and rec["sittings"][0]["rc"] == 143
    assert rec["sittings"][0]["to_step"] == 100
    report = (results / "tiny.md").read_text()
    assert "MISC pre-training | 1 |" in report and "(one seed)" in report
    assert "Unfinished trials, not in the table: misc-s1 (100/200)" in report

    # sitting 2: misc-s0 is skipped, misc-s1 resumes from its checkpoint, the rest start
    monkeypatch.delenv("FAKE_INTERRUPT")
    log.write_text("")
    assert main(["reproduce", "tiny", "--results", str(results), "--seeds", "2", "--jobs", "1",
                 "--interval", "1000"]) == 0
    assert sorted(_starts(log)) == [("misc-s1", 100), ("miscr-s0", 0), ("miscr-s1", 0)]
    rec = campaign.read_record(trials_dir, "misc-s1")
    assert [s["status"] for s in rec["sittings"]] == ["interrupted", "done"]
    assert rec["sittings"][1]["from_step"] == 100 and rec["status"] == "done"
    # miscr waits for its source: it started after misc-s1 finished
    assert _starts(log).index(("misc-s1", 100)) < _starts(log).index(("miscr-s1", 0))

    # the record of a trial: command, config, code, physics version, times, status
    rec = campaign.read_record(trials_dir, "miscr-s0")
    assert rec["experiment"] == "tiny" and rec["trial"] == "miscr-s0"
    assert rec["env_id"] == REACH and rec["physics_version"] == 1
    assert rec["config"]["estimator_from"] == str(trials_dir / "misc-s0")
    assert rec["config"]["run_dir"] == str(trials_dir / "miscr-s0")
    assert rec["command"][-4:] == ["--config", str(trials_dir / "_campaign" / "miscr-s0" /
                                                   "config.yaml"), "--no-progress",
                                   "--no-report"]
    assert rec["after"] == ["misc-s0"] and rec["start"] and rec["end"]
    code = rec["sittings"][0]["code"]
    assert code["source"] == "git" and code["commit"] == _head()
    assert isinstance(code["dirty"], bool) and code["version"]
    assert "misc reproduce tiny" in rec["sittings"][0]["campaign_command"]

    report = (results / "tiny.md").read_text()
    row = next(ln for ln in report.splitlines() if ln.startswith("| Task-r + MISC"))
    assert "| 2 |" in row and "t-interval, n=2" in row and "range" in row and "90%" in row
    assert "95% CI" not in row
    assert "## Trials" in report and "| miscr-s1 | bullet_envs/FetchReach-v1 | 1 |" in report
    assert _head()[:7] in report
    # a third sitting has nothing to do
    log.write_text("")
    assert main(["reproduce", "tiny", "--results", str(results), "--seeds", "2"]) == 0
    assert _starts(log) == []


def test_report_only_and_dry_run(tiny, monkeypatch, capsys):
    results, log = tiny
    trials_dir = results / "tiny"
    monkeypatch.setenv("FAKE_INTERRUPT", "misc-s1")
    assert main(["reproduce", "tiny", "--results", str(results), "--seeds", "0,1",
                 "--rows", "misc", "--jobs", "1"]) == 0
    capsys.readouterr()
    # another process holds miscr-s0's claim
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from misc.run.rundir import RunLock
        from pathlib import Path
        d = Path({str(trials_dir / '_campaign' / 'miscr-s0')!r}); d.mkdir(parents=True)
        RunLock(d).acquire(); print("held", flush=True); time.sleep(60)""")],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        before = sorted(p.name for p in trials_dir.rglob("*"))
        assert main(["reproduce", "tiny", "--results", str(results), "--seeds", "2",
                     "--dry-run"]) == 0
        out = capsys.readouterr().out
        assert sorted(p.name for p in trials_dir.rglob("*")) == before   # wrote nothing
        lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.startswith("  ")}
        assert "done" in lines["misc-s0"] and "200/200" in lines["misc-s0"]
        assert "resumes from step 100" in lines["misc-s1"]
        assert "(last sitting: interrupted)" in lines["misc-s1"]
        assert f"running in process {holder.pid}" in lines["miscr-s0"]
        assert "starts" in lines["miscr-s1"] and "after misc-s1" in lines["miscr-s1"]
        assert ("1 done already, 1 to resume, 1 to start, 1 running in other processes"
                in out)
        assert _starts(log) == [("misc-s0", 0), ("misc-s1", 0)]
    finally:
        holder.kill()
        holder.wait()
    # --report-only: no training; the report holds every finished trial in the folder,
    # a seed outside --seeds included
    rp_dir = trials_dir / "misc-s7"
    import shutil

    shutil.copytree(trials_dir / "misc-s0", rp_dir)
    log.write_text("")
    (results / "tiny.md").unlink()
    assert main(["reproduce", "tiny", "--results", str(results), "--seeds", "1",
                 "--report-only"]) == 0
    assert _starts(log) == []
    report = (results / "tiny.md").read_text()
    row = next(ln for ln in report.splitlines() if ln.startswith("| MISC pre-training"))
    assert "| 2 |" in row and "t-interval, n=2" in row
    assert "No campaign record for misc-s7" in report


def test_two_processes_never_take_the_same_trial(tiny, tmp_path):
    results, log = tiny
    script = TINY_SRC + textwrap.dedent(f"""
        import sys
        from misc.paper import campaign
        rp.EXPERIMENTS["tiny"] = TINY
        campaign.TRAIN_ARGV = [sys.executable, {str(tmp_path / 'fake_train.py')!r}]
        campaign.POLL_S = 0.05
        rp.reproduce("tiny", seeds=3, results={str(results)!r}, jobs=1, interval=1000,
                     print_fn=lambda *a: None)
    """)
    env = dict(os.environ, FAKE_SLEEP="0.6", OMP_NUM_THREADS="1")
    procs = [subprocess.Popen([sys.executable, "-c", script], env=env, cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=120)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    starts = [name for name, _ in _starts(log)]
    assert sorted(starts) == sorted(f"{k}-s{s}" for k in ("misc", "miscr") for s in range(3))
    trials_dir = results / "tiny"
    pids = set()
    for name in starts:
        rec = campaign.read_record(trials_dir, name)
        assert len(rec["sittings"]) == 1 and rec["status"] == "done", rec
        pids.add(rec["sittings"][0]["pid"])
    assert pids <= {p.pid for p in procs}
    assert len(pids) == 2   # both shells took trials


def test_a_held_trial_is_left_to_its_holder_and_failures_skip_dependents(tiny, monkeypatch,
                                                                          capsys):
    import threading

    results, log = tiny
    trials_dir = results / "tiny"
    lock = campaign.try_claim(trials_dir, "misc-s0")
    assert lock is not None and campaign.try_claim(trials_dir, "misc-s0") is None
    monkeypatch.setenv("FAKE_FAIL", "misc-s1")
    ts, _ = rp.trials(TINY, trials_dir, [0, 1])
    # the holder of misc-s0 goes away (a killed shell) while this sitting waits to run
    # miscr-s0 after it: this sitting then takes misc-s0 itself
    threading.Timer(1.5, lock.release).start()
    res = campaign.run_sitting(ts, trials_dir, experiment="tiny", jobs=2, print_fn=print)
    out = capsys.readouterr().out
    assert _starts(log) == [("misc-s1", 0), ("misc-s0", 0), ("miscr-s0", 0)]
    assert res.ran == {"misc-s1": "failed", "miscr-s1": "skipped", "misc-s0": "done",
                       "miscr-s0": "done"}
    assert "miscr-s1 skipped: needs misc-s1, which failed" in out
    assert "FAILED (exit 1)" in out and res.failed == ["misc-s1", "miscr-s1"]
    # a trial held elsewhere that nothing here needs is not waited for
    monkeypatch.delenv("FAKE_FAIL")
    lock = campaign.try_claim(trials_dir, "misc-s1")
    try:
        t0 = time.time()
        res = campaign.run_sitting([t for t in ts if t.name == "misc-s1"], trials_dir,
                                   experiment="tiny", print_fn=print)
        assert res.ran == {} and res.elsewhere == ["misc-s1"] and time.time() - t0 < 10
    finally:
        lock.release()


def test_seeds_rows_and_paths():
    assert rp._seed_list(None, False) == [0, 1, 2, 3, 4] and rp._seed_list(None, True) == [0, 1]
    assert rp._seed_list(3, False) == [0, 1, 2] and rp._seed_list([3], False) == [3]
    ts, _ = rp.trials(TINY, Path("r"), [0, 1])
    chosen, added = campaign.select(ts, rows=["miscr"], seeds=[1])
    assert [t.name for t in chosen] == ["misc-s1", "miscr-s1"] and added == ["misc-s1"]
    with pytest.raises(ValueError, match="no such row"):
        campaign.select(ts, rows=["nope"])
    assert rp.campaign_paths("tiny", False, None, "R") == (Path("R/tiny"), Path("R"))
    assert rp.campaign_paths("tiny", True, None, None) == (
        Path("runs/reproduce/tiny-quick"), Path("runs/reproduce"))
    assert rp.campaign_paths("tiny", False, "X", None) == (Path("X"), Path("X/report"))
    assert rp.campaign_paths("tiny", False, "X", "R", out="O") == (Path("X"), Path("O"))


def test_a_real_trial_on_fetchreach(tmp_path, monkeypatch, capsys):
    """The campaign's command line trains a real 200-step trial (misc train in a child
    process) and records it."""
    import dataclasses

    from misc.configuration.config import TrainConfig

    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    # one checkpoint, no replay buffer in it, no extra evaluation protocol: the trial's
    # time is the process's start, not its 200 steps
    base = dict(BASE, checkpoint_every=200, save_replay_buffer=False)
    if "eval_fresh_episodes" in fields:
        base["eval_fresh_episodes"] = 0
    exp = rp.Experiment("tiny-real", "A real test table", REACH, "ddpg", (
        rp.Row("task", "DDPG, task reward", "task"),), base=tuple(base.items()))
    monkeypatch.setitem(rp.EXPERIMENTS, "tiny-real", exp)
    monkeypatch.setattr(campaign, "POLL_S", 0.2)
    results = tmp_path / "results"
    t0 = time.time()
    assert main(["reproduce", "tiny-real", "--results", str(results), "--seeds", "0,",
                 "--jobs", "1", "--interval", "1000"]) == 0
    rd = results / "tiny-real" / "task-s0"
    assert ck.read_state(ck.latest_checkpoint(rd))["step"] >= 200
    rec = campaign.read_record(results / "tiny-real", "task-s0")
    assert rec["status"] == "done" and rec["sittings"][0]["rc"] == 0
    assert rec["physics_version"] == 1 and rec["sittings"][0]["code"]["commit"] == _head()
    report = (results / "tiny-real.md").read_text()
    assert "DDPG, task reward | 1 | 200 |" in report and "(one seed)" in report
    assert time.time() - t0 < 120


def test_report_flags_mixed_physics_and_commits(tmp_path):
    """Trials on two physics versions of one env, and on two commits whose bullet_envs/
    differ, are flagged; the physics version a run's config.yaml records wins over the
    record's."""
    import shutil

    trials_dir = tmp_path / "tiny"
    head = _head()
    root = subprocess.run(["git", "rev-list", "--max-parents=0", "HEAD"], cwd=ROOT,
                          capture_output=True, text=True).stdout.split()[0]
    for name, pv, commit in (("misc-s0", 0, head), ("misc-s1", 1, root)):
        rd = trials_dir / name
        (rd / "checkpoints" / ck.checkpoint_name(200)).mkdir(parents=True)
        (rd / "checkpoints" / ck.checkpoint_name(200) / ck.STATE_FILE).write_text(
            f'{{"format": "{ck.FORMAT}", "step": 200, "files": {{}}}}')
        (rd / "config.yaml").write_text(f"env_id: {REACH}\ntotal_steps: 200\n"
                                        f"physics_version: {pv}\n")
        (rd / "eval.csv").write_text("step,success_rate,wall_time\n200,0.5,1.0\n")
        campaign.write_record(trials_dir, {
            "trial": name, "env_id": REACH, "physics_version": 1, "status": "done",
            "start": "s", "end": "e",
            "sittings": [{"code": {"commit": commit, "dirty": False, "source": "git"}}]})
    rows, warnings = campaign.provenance(trials_dir, ["misc-s0", "misc-s1"])
    assert [r["physics"] for r in rows] == [0, 1]
    text = " ".join(warnings)
    assert "**Mixed physics**" in text and "physics versions 0, 1" in text
    if root != head and subprocess.run(["git", "diff", "--quiet", root, head, "--",
                                        "bullet_envs"], cwd=ROOT).returncode == 1:
        assert "**Commits with physics changes**" in text
    shutil.rmtree(trials_dir / "_campaign" / "misc-s1")
    _, warnings = campaign.provenance(trials_dir, ["misc-s0", "misc-s1"])
    assert any("No campaign record for misc-s1" in w for w in warnings)
