"""Fault injection on the run layer: interruptions at every point, files planted in a run
directory, two writers, deleted checkpoints, leftovers of killed saves, failed starts.

Each test reproduces one way a run directory was found to fail (kills during the final
evaluation, code execution on load, duplicated rows, silent restarts) and checks that it
no longer does. The env layer's faults (closed envs, flips) are in test_envs_faults.py.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from misc.run import checkpoint as ck
from misc.run.runs import load_run
from misc.run.rundir import RunDirError, RunDirLocked, RunLock, clean_leftovers
from misc.run.train import train

sys.path.insert(0, str(Path(__file__).parent))
from tiny_goal_env import tiny_config  # noqa: E402

TESTS = Path(__file__).parent
ENGINES = ["sb3", "lean"]


def eval_steps(run_dir) -> list:
    with open(Path(run_dir) / ck.EVAL_FILE, newline="") as f:
        return [int(r["step"]) for r in csv.DictReader(f)]


class Killed(BaseException):
    """Stands for kill -9: nothing in the trainer catches it, nothing is saved."""


# ---------------------------------------------------------------- interruptions
@pytest.mark.parametrize("engine", ENGINES)
def test_kill_during_the_final_evaluation_then_resume(tmp_path, monkeypatch, engine):
    # the repro: 200 steps, checkpoints every 100, evaluations every 150; killed
    # after the final evaluation's row was written, before the final checkpoint
    cfg = tiny_config(tmp_path / "run", engine=engine, total_steps=200, checkpoint_every=100,
                      eval_every=150)
    if engine == "lean":
        from misc.lean import trainer as lean

        real = lean._eval_row

        def eval_then_die(run, eval_csv, bar):
            row = real(run, eval_csv, bar)
            if run.step >= 200:
                raise Killed
            return row

        monkeypatch.setattr(lean, "_eval_row", eval_then_die)
    else:
        from misc.sb3.trainer import _Run

        real = _Run.evaluate

        def eval_then_die(self, step):
            row = real(self, step)
            if step >= 200:
                raise Killed
            return row

        monkeypatch.setattr(_Run, "evaluate", eval_then_die)
    with pytest.raises(Killed):
        train(cfg, progress=False)
    steps = eval_steps(tmp_path / "run")
    assert steps[-1] >= 200 and ck.read_state(ck.latest_checkpoint(tmp_path / "run"))["step"] >= 200
    monkeypatch.undo()
    for _ in range(2):  # the rerun finishes, and a second rerun changes nothing
        train(cfg, progress=False)
        steps = eval_steps(tmp_path / "run")
        assert len(steps) == len(set(steps)) == 2, steps
        assert steps[-1] == ck.read_state(ck.latest_checkpoint(tmp_path / "run"))["step"]


@pytest.mark.parametrize("engine", ENGINES)
def test_kill_during_a_checkpoint_write_leaves_the_previous_one(tmp_path, monkeypatch, engine):
    cfg = tiny_config(tmp_path / "run", engine=engine, total_steps=300, checkpoint_every=100,
                      keep_checkpoints=1)
    real = ck.save_checkpoint
    calls = []

    def save_then_die(run_dir, step, *a, **kw):
        calls.append(step)
        if len(calls) == 2:  # the second save dies between its two renames
            real_replace = os.replace

            def replace_once(src, dst):
                real_replace(src, dst)
                if ".old-" in str(dst):
                    raise Killed
            monkeypatch.setattr(ck.os, "replace", replace_once)
            try:
                real(run_dir, calls[0], *a, **kw)  # re-save the same step: moves it aside
            finally:
                monkeypatch.setattr(ck.os, "replace", real_replace)
        return real(run_dir, step, *a, **kw)

    monkeypatch.setattr(ck, "save_checkpoint", save_then_die)
    with pytest.raises(Killed):
        train(cfg, progress=False)
    root = tmp_path / "run" / ck.CKPT_DIR
    assert ck.latest_checkpoint(tmp_path / "run") is None  # moved aside, not yet replaced
    assert any(p.name.startswith(".old-") for p in root.iterdir())
    monkeypatch.undo()
    (root / ".tmp-step_0000000200-99999").mkdir()  # and an incomplete save
    train(cfg, progress=False)  # restores the moved-aside checkpoint, resumes from it
    assert not any(p.name.startswith(".") for p in root.iterdir())
    steps = eval_steps(tmp_path / "run")
    assert steps == sorted(set(steps)) and steps[-1] == 300


def test_clean_leftovers_restores_a_checkpoint_moved_aside(tmp_path):
    root = tmp_path / ck.CKPT_DIR
    old = root / ".old-step_0000000100-123"
    old.mkdir(parents=True)
    (old / ck.STATE_FILE).write_text("{}")
    (root / ".tmp-step_0000000200-123").mkdir()
    for name in (".eval.csv.tmp4321", "eval.csv.tmp"):   # a killed eval.csv rewrite
        (tmp_path / name).write_text("step\n")
    (tmp_path / ck.EVAL_FILE).write_text("step\n100\n")
    done = clean_leftovers(tmp_path)
    assert sorted(p.name for p in root.iterdir()) == ["step_0000000100"]
    assert len(done) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [ck.CKPT_DIR, ck.EVAL_FILE]


SIGTERM_SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from tiny_goal_env import tiny_config
    from misc.run.train import train
    cfg = tiny_config({run!r}, engine={engine!r}, total_steps=int(sys.argv[1]),
                      checkpoint_every=10**6, eval_every=400)
    train(cfg, progress=False)
    print("finished")
""")


@pytest.mark.parametrize("engine", ENGINES)
def test_sigterm_checkpoints_and_the_run_resumes(tmp_path, engine):
    run = tmp_path / "run"
    script = SIGTERM_SCRIPT.format(tests=str(TESTS), run=str(run), engine=engine)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", script, "1000000"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:  # until it has evaluated once
        if (run / ck.EVAL_FILE).is_file() and eval_steps(run):
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "finished" not in out
    ckpt = ck.latest_checkpoint(run)
    assert ckpt is not None and f"checkpoint {ckpt}" in err
    stopped_at = ck.read_state(ckpt)["step"]
    assert 0 < stopped_at < 1000000
    total = stopped_at + 800
    done = subprocess.run([sys.executable, "-c", script, str(total)], capture_output=True,
                          text=True, env=env, timeout=300)
    assert done.returncode == 0 and "finished" in done.stdout, done.stderr
    steps = eval_steps(run)
    assert steps == sorted(set(steps)) and steps[-1] >= total


@pytest.mark.parametrize("engine", ENGINES)
def test_resume_writes_no_duplicate_tensorboard_points(tmp_path, monkeypatch, engine):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = tiny_config(tmp_path / "run", engine=engine, total_steps=400, checkpoint_every=200,
                      eval_every=100)
    if engine == "lean":
        from misc.lean import trainer as lean

        real = lean._eval_row

        def die_at_300(run, eval_csv, bar):
            row = real(run, eval_csv, bar)
            if run.step >= 300:
                run.close()  # flush TensorBoard as a killed run would have, mostly
                raise Killed
            return row

        monkeypatch.setattr(lean, "_eval_row", die_at_300)
    else:
        from misc.sb3.trainer import _Run

        real = _Run.evaluate

        def die_at_300(self, step):
            row = real(self, step)
            if step >= 300:
                self.model.logger.dump(step)
                self.model.logger.close()
                raise Killed
            return row

        monkeypatch.setattr(_Run, "evaluate", die_at_300)
    with pytest.raises(Killed):
        train(cfg, progress=False)
    monkeypatch.undo()
    train(cfg, progress=False)
    folder = tmp_path / "run" / "tb" / ("lean" if engine == "lean" else "sb3")
    acc = EventAccumulator(str(folder))
    acc.Reload()
    tags = acc.Tags()["scalars"]
    assert "eval/success_rate" in tags
    for tag in tags:
        steps = [e.step for e in acc.Scalars(tag)]
        assert len(steps) == len(set(steps)), (tag, steps)
    assert [e.step for e in acc.Scalars("eval/success_rate")] == eval_steps(tmp_path / "run")


# ---------------------------------------------------------------- refuse, not wipe
def test_deleted_checkpoints_are_an_error_not_a_silent_restart(tmp_path):
    cfg = tiny_config(tmp_path / "run", total_steps=100)
    train(cfg, progress=False)
    before = (tmp_path / "run" / ck.EVAL_FILE).read_text()
    shutil.rmtree(tmp_path / "run" / ck.CKPT_DIR)
    with pytest.raises(RunDirError, match="no checkpoint.*--restart"):
        train(cfg, progress=False)
    assert (tmp_path / "run" / ck.EVAL_FILE).read_text() == before
    train(cfg, progress=False, restart=True)
    assert eval_steps(tmp_path / "run") == [100]


def test_cli_restart_flag(tmp_path):
    from misc.commands.cli import main

    cfg = tiny_config(tmp_path / "run", total_steps=100)
    train(cfg, progress=False)
    shutil.rmtree(tmp_path / "run" / ck.CKPT_DIR)
    cfg_file = tmp_path / "cfg.yaml"
    cfg.to_yaml(cfg_file)
    assert main(["train", "--config", str(cfg_file), "--no-progress", "--no-report"]) == 2
    assert main(["train", "--config", str(cfg_file), "--no-progress", "--no-report",
                 "--restart"]) == 0
    assert eval_steps(tmp_path / "run") == [100]


def test_failed_start_leaves_nothing_behind(tmp_path):
    cfg = tiny_config(tmp_path / "run", reward="misc-r", estimator_from=str(tmp_path / "nope"))
    with pytest.raises(FileNotFoundError):
        train(cfg, progress=False)
    assert not (tmp_path / "run").exists()
    lean = tiny_config(tmp_path / "lean", engine="lean", reward="misc-r",
                       estimator_from=str(tmp_path / "nope"))
    with pytest.raises(FileNotFoundError):
        train(lean, progress=False)
    assert not (tmp_path / "lean").exists()


def test_a_file_as_run_dir_is_an_error(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    for run_dir in (f, f / "sub"):
        with pytest.raises(RunDirError, match="is a file"):
            train(tiny_config(run_dir), progress=False)
    assert f.read_text() == "x"


# ---------------------------------------------------------------- one writer
def test_second_writer_is_refused_naming_the_holder(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from misc.run.rundir import RunLock
        RunLock({str(run)!r}).acquire()
        print("locked", flush=True)
        time.sleep(60)
    """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(RunDirLocked, match=f"in use by process {holder.pid}"):
            train(tiny_config(run), progress=False)
        assert not (run / ck.EVAL_FILE).exists()
    finally:
        holder.kill()
        holder.wait()
    train(tiny_config(run, total_steps=100), progress=False)  # the lock died with its holder
    assert eval_steps(run) == [100]


def test_lock_is_exclusive_within_a_process_too(tmp_path):
    a = RunLock(tmp_path).acquire()
    with pytest.raises(RunDirLocked, match=f"process {os.getpid()}"):
        RunLock(tmp_path).acquire()
    a.release()
    RunLock(tmp_path).acquire().release()


# ---------------------------------------------------------------- safe loading
class Payload:
    """Unpickling this creates ``marker``: proof that loading ran code from the file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def sb3_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("safe") / "run"
    train(tiny_config(run, total_steps=100), progress=False)
    return run


@pytest.fixture
def run_copy(sb3_run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(sb3_run, dst)
    return dst


def _ckpt(run):
    c = ck.latest_checkpoint(run)
    return c, ck.read_state(c)


def _assert_refused_without_running(load, marker, match):
    with pytest.raises(ValueError, match=match):
        load()
    assert not Path(marker).exists(), "loading ran code planted in the run directory"


def test_checkpoint_holds_no_pickles(sb3_run):
    c, state = _ckpt(sb3_run)
    assert state["files"]["normalizer"] == "normalizer.json"
    assert state["files"]["replay_buffer"] == "replay_buffer.npz"
    json.loads((c / "normalizer.json").read_text())
    with np.load(c / "replay_buffer.npz", allow_pickle=False) as z:
        assert "observations/observation" in z.files
    torch.load(c / ck.ESTIMATOR_FILE, weights_only=True)


def test_planted_estimator_payload_is_refused(run_copy, tmp_path):
    marker = tmp_path / "pwned"
    c, _ = _ckpt(run_copy)
    torch.save({"format": "x", "evil": Payload(marker)}, c / ck.ESTIMATOR_FILE)
    _assert_refused_without_running(lambda: load_run(run_copy), marker, "trust-pickles")
    cfg = tiny_config(run_copy, total_steps=200)
    _assert_refused_without_running(lambda: train(cfg, progress=False), marker, "trust-pickles")
    other = tiny_config(tmp_path / "r", reward="misc-r", estimator_from=str(run_copy))
    _assert_refused_without_running(lambda: train(other, progress=False), marker,
                                    "trust-pickles")


def test_planted_normalizer_pickle_is_refused(run_copy, tmp_path):
    import pickle

    marker = tmp_path / "pwned"
    c, state = _ckpt(run_copy)
    (c / "vecnormalize.pkl").write_bytes(pickle.dumps(Payload(marker)))
    state["files"]["normalizer"] = "vecnormalize.pkl"
    (c / ck.STATE_FILE).write_text(json.dumps(state))
    _assert_refused_without_running(lambda: load_run(run_copy), marker, "trust-pickles")
    cfg = tiny_config(run_copy, total_steps=200)
    _assert_refused_without_running(lambda: train(cfg, progress=False), marker, "trust-pickles")


def test_planted_replay_buffer_payloads_are_refused(run_copy, tmp_path):
    import pickle

    marker = tmp_path / "pwned"
    c, state = _ckpt(run_copy)
    cfg = tiny_config(run_copy, total_steps=200)
    # an npz whose array is a pickled object
    arr = np.empty(1, dtype=object)
    arr[0] = Payload(marker)
    with open(c / "replay_buffer.npz", "wb") as f:
        np.savez(f, __format__=np.array("misc-replay-v1"), __buffer_size__=np.array(2000),
                 evil=arr)
    _assert_refused_without_running(lambda: train(cfg, progress=False), marker, "pickled")
    # a pickled buffer of an older version
    (c / "replay_buffer.pkl").write_bytes(pickle.dumps(Payload(marker)))
    state["files"]["replay_buffer"] = "replay_buffer.pkl"
    (c / ck.STATE_FILE).write_text(json.dumps(state))
    _assert_refused_without_running(lambda: train(cfg, progress=False), marker, "trust-pickles")


def test_model_zip_data_is_never_unpickled(run_copy, tmp_path):
    import base64
    import pickle

    marker = tmp_path / "pwned"
    c, _ = _ckpt(run_copy)
    src = c / ck.MODEL_FILE
    with zipfile.ZipFile(src) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    data = json.loads(entries["data"])
    blob = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    data["observation_space"] = {":type:": "<class 'x'>", ":serialized:": blob}
    data["lr_schedule"] = {":type:": "<class 'x'>", ":serialized:": blob}
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(src, "w") as z:
        for n, b in entries.items():
            z.writestr(n, b)
    loaded = load_run(run_copy)  # the data entry is ignored; the weights still load
    assert not marker.exists()
    assert loaded.predict(loaded.make_env().reset(seed=0)[0]).shape == (3,)
    # a parameter file that is a pickle of an object, not of tensors
    buf = __import__("io").BytesIO()
    torch.save({"evil": Payload(marker)}, buf)
    entries["policy.pth"] = buf.getvalue()
    with zipfile.ZipFile(src, "w") as z:
        for n, b in entries.items():
            z.writestr(n, b)
    _assert_refused_without_running(lambda: load_run(run_copy), marker, "model file")


def test_config_and_state_cannot_name_code_to_import(run_copy, tmp_path):
    marker = tmp_path / "pwned"
    c, state = _ckpt(run_copy)
    state["model_class"] = "os:system"
    (c / ck.STATE_FILE).write_text(json.dumps(state))
    load_run(run_copy)  # the model class in state.json is informative only
    state["intrinsic_class"] = "os:system"
    (c / ck.STATE_FILE).write_text(json.dumps(state))
    _assert_refused_without_running(lambda: load_run(run_copy), marker, "registry")
    state["intrinsic_class"] = "misc"
    (c / ck.STATE_FILE).write_text(json.dumps(state))
    text = (run_copy / "config.yaml").read_text()
    (run_copy / "config.yaml").write_text(
        text + f"\nextra: !!python/object/apply:builtins.open [{str(marker)!r}, w]\n")
    _assert_refused_without_running(lambda: load_run(run_copy), marker, "config")
    _assert_refused_without_running(
        lambda: train(tiny_config(tmp_path / "r", intrinsic={"cls": "os:system"}), progress=False),
        marker, "registry")
    assert not (tmp_path / "r").exists()


def _make_push():
    import gymnasium as gym

    import bullet_envs  # noqa: F401  (registers the ids in the worker)

    return gym.make("bullet_envs/FetchPush-v1")


def test_subproc_fetch_envs_get_the_auto_target_clip():
    # envs refuse to be pickled, so nothing may ask a SubprocVecEnv worker for the env itself
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from misc.core.presets import PAPER_DDPG
    from misc.sb3.offpolicy import make_offpolicy_model

    venv = SubprocVecEnv([_make_push for _ in range(2)])
    try:
        model = make_offpolicy_model("ddpg", venv, **{**PAPER_DDPG, "buffer_size": 1000})
        assert model.target_clip == pytest.approx((-50.0, 0.0))
    finally:
        venv.close()


@pytest.mark.parametrize("where", ["collect", "train_cycle"])
def test_kill_during_collection_or_an_update_then_resume(tmp_path, monkeypatch, where):
    from misc.lean.trainer import LeanRun

    cfg = tiny_config(tmp_path / "run", engine="lean", total_steps=300, checkpoint_every=100,
                      eval_every=100)
    real = getattr(LeanRun, where)
    calls = []

    def die_on_the_12th(self, *a, **kw):
        calls.append(1)
        if len(calls) == 12:  # cycle 12 of 20-step cycles: past the step-200 checkpoint
            raise Killed
        return real(self, *a, **kw)

    monkeypatch.setattr(LeanRun, where, die_on_the_12th)
    with pytest.raises(Killed):
        train(cfg, progress=False)
    monkeypatch.undo()
    train(cfg, progress=False)
    steps = eval_steps(tmp_path / "run")
    assert steps == [100, 200, 300]


def test_resume_a_run_whose_config_recorded_less(tmp_path):
    # older versions stored mi: {} for MISC runs; today the estimator's settings are recorded
    import yaml

    cfg = tiny_config(tmp_path / "run", total_steps=100, intrinsic={})
    train(cfg, progress=False)
    path = tmp_path / "run" / ck.CONFIG_FILE
    stored = yaml.safe_load(path.read_text())
    assert stored["intrinsic"]["alpha"] == 5000.0 and stored["intrinsic"]["seed"] == 0
    stored["intrinsic"] = {}
    path.write_text(yaml.safe_dump(stored, sort_keys=False))
    train(cfg.replace(total_steps=200), progress=False)
    assert eval_steps(tmp_path / "run") == [100, 200]
