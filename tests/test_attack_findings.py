"""Reproducers of the findings of an outside attack on a fresh clone (one test or a few
per finding, each failing on the code before its fix): code execution from a run
directory's files, planted symlinks, hangs on hostile configs, unbounded loads, errors
that were tracebacks or misleading."""
from __future__ import annotations

import json
import os
import pickle
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from misc.run import checkpoint as ck
from misc.run.runs import load_run
from misc.run.train import train

sys.path.insert(0, str(Path(__file__).parent))
from tiny_goal_env import tiny_config  # noqa: E402


class Payload:
    """Unpickling this creates ``marker``: proof that loading ran code from the file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def sb3_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("attack") / "run"
    train(tiny_config(run, total_steps=100), progress=False)
    return run


@pytest.fixture(scope="module")
def lean_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("attack_lean") / "run"
    train(tiny_config(run, total_steps=100, engine="lean"), progress=False)
    return run


@pytest.fixture
def run_copy(sb3_run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(sb3_run, dst)
    return dst


def _ckpt(run):
    c = ck.latest_checkpoint(run)
    return c, ck.read_state(c)


def _name_in_state(ckpt, state, key, name):
    state["files"][key] = name
    (ckpt / ck.STATE_FILE).write_text(json.dumps(state))


# ------------------------------------------------ 1. pickles under any file name
@pytest.mark.parametrize("name", ["replay_buffer.bin", "replay_buffer", "replay_buffer.PKL",
                                  "replay_buffer.pkl.gz"])
def test_pickled_replay_buffer_under_any_name_is_refused_on_resume(run_copy, tmp_path, name):
    marker = tmp_path / "pwned"
    c, state = _ckpt(run_copy)
    (c / name).write_bytes(pickle.dumps(Payload(marker)))
    _name_in_state(c, state, "replay_buffer", name)
    with pytest.raises(ValueError, match="trust-pickles|replay buffer"):
        train(tiny_config(run_copy, total_steps=200), progress=False)
    assert not marker.exists(), "resuming unpickled a replay buffer named in state.json"


@pytest.mark.parametrize("name", ["vecnormalize.PKL", "normalizer.bin", "vecnormalize.pkl.gz"])
def test_pickled_normaliser_under_any_name_is_refused(run_copy, tmp_path, name):
    marker = tmp_path / "pwned"
    c, state = _ckpt(run_copy)
    (c / name).write_bytes(pickle.dumps(Payload(marker)))
    _name_in_state(c, state, "normalizer", name)
    for load in (lambda: load_run(run_copy),
                 lambda: train(tiny_config(run_copy, total_steps=200), progress=False)):
        with pytest.raises(ValueError, match="trust-pickles"):
            load()
    assert not marker.exists()


# ------------------------------------------------ 2. env_id must not import a module
def _package_run(sb3_run, tmp_path, monkeypatch, name):
    """A copy of a run that is also a Python package whose ``__init__`` leaves a marker,
    its config naming ``<package>:TinyGoal-v0``, importable from sys.path."""
    run = tmp_path / name
    shutil.copytree(sb3_run, run)
    marker = tmp_path / f"{name}.pwned"
    (run / "__init__.py").write_text(f"open({str(marker)!r}, 'w').close()\n")
    cfg = run / ck.CONFIG_FILE
    cfg.write_text(cfg.read_text().replace("env_id: TinyGoal-v0",
                                           f"env_id: {name}:TinyGoal-v0"))
    monkeypatch.syspath_prepend(str(tmp_path))
    return run, marker


@pytest.mark.parametrize("entry", ["load_run", "resume", "estimator_from", "policy_from",
                                   "cli_eval", "cli_video"])
def test_config_env_id_cannot_import_a_module(sb3_run, tmp_path, monkeypatch, entry):
    name = f"evilrun_{entry}"
    run, marker = _package_run(sb3_run, tmp_path, monkeypatch, name)
    if entry == "load_run":
        call = lambda: load_run(run)  # noqa: E731
    elif entry == "resume":
        call = lambda: train(tiny_config(run, total_steps=200), progress=False)  # noqa: E731
    elif entry == "estimator_from":
        call = lambda: train(tiny_config(tmp_path / "r", reward="misc-r",  # noqa: E731
                                         estimator_from=str(run)), progress=False)
    elif entry == "policy_from":
        call = lambda: train(tiny_config(tmp_path / "r", reward="misc-f",  # noqa: E731
                                         policy_from=str(run)), progress=False)
    else:
        from misc.commands.cli import main

        argv = ["eval", str(run)] if entry == "cli_eval" else \
            ["video", str(run), "--out", str(tmp_path / "v.mp4")]
        assert main(argv) == 2
        call = None
    if call is not None:
        with pytest.raises(ValueError, match="env id .*:"):
            call()
    assert not marker.exists(), f"{entry} imported the module named by config.yaml's env_id"
    assert name not in sys.modules


def test_env_id_with_a_module_is_refused_in_one_line(tmp_path, capsys):
    from misc.commands.cli import main
    from misc.configuration.config import TrainConfig

    with pytest.raises(ValueError, match="module"):
        TrainConfig.from_dict({"env_id": "os:TinyGoal-v0"})
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("env_id: nosuchmodule_xyz:Env-v0\n")
    assert main(["train", "--config", str(cfg_file), "--no-progress", "--no-report"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nosuchmodule_xyz:Env-v0" in err
    assert main(["train", "--env", "nosuchmodule_xyz:Env-v0", "--run-dir",
                 str(tmp_path / "r"), "--no-progress", "--no-report"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


# ------------------------------------------------ 3. a planted .lock
@pytest.mark.parametrize("kind", ["symlink", "hardlink", "fifo"])
def test_planted_lock_is_refused_and_its_target_left_alone(tmp_path, kind):
    from misc.run.rundir import LOCK_FILE, RunDirError, open_run_dir

    run = tmp_path / "run"
    run.mkdir()
    (run / ck.EVAL_FILE).write_text("step,success_rate\n100,0.5\n")  # then refused anyway
    victim = tmp_path / "precious.txt"
    victim.write_text("precious data\n")
    lock = run / LOCK_FILE
    if kind == "symlink":
        lock.symlink_to(victim)
    elif kind == "hardlink":
        os.link(victim, lock)
    else:
        os.mkfifo(lock)
    with pytest.raises(RunDirError, match="lock"):
        open_run_dir(run)
    assert victim.read_text() == "precious data\n"
    with pytest.raises(RunDirError, match="lock"):
        train(tiny_config(run), progress=False)
    assert victim.read_text() == "precious data\n"



# ------------------------------------------------ 4. predictable temp names
def _victim(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious data\n")
    return victim


def test_video_temp_name_cannot_be_planted(tmp_path):
    from bullet_envs.video import read_mp4, write_mp4

    victim = _victim(tmp_path)
    out = tmp_path / "out" / "video.mp4"
    out.parent.mkdir()
    (out.parent / "video.mp4.part.mp4").symlink_to(victim)
    frames = [np.full((32, 32, 3), 40 * i, np.uint8) for i in range(3)]
    write_mp4(frames, str(out), fps=10, codec="mp4v")
    assert victim.read_text() == "precious data\n"
    assert len(read_mp4(out)) == 3
    assert sorted(p.name for p in out.parent.iterdir()) == ["video.mp4", "video.mp4.part.mp4"]


def test_atomic_open_temp_name_cannot_be_planted(tmp_path):
    from misc.core.fsio import atomic_open

    victim = _victim(tmp_path)
    out = tmp_path / "eval.csv"
    (tmp_path / f".eval.csv.tmp{os.getpid()}").symlink_to(victim)
    with atomic_open(out, "w") as f:
        f.write("step\n1\n")
    assert victim.read_text() == "precious data\n"
    assert out.read_text() == "step\n1\n" and not out.is_symlink()
    assert oct(out.stat().st_mode & 0o777) == oct(0o666 & ~_umask())  # not mkstemp's 0600


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_checkpoint_temp_dir_cannot_be_planted(run_copy, tmp_path):
    from misc.run.runs import load_run as load

    victim_dir = tmp_path / "victim"
    victim_dir.mkdir()
    (victim_dir / "keep.txt").write_text("precious data\n")
    root = run_copy / ck.CKPT_DIR
    for prefix in (".tmp", ".old"):
        (root / f"{prefix}-{ck.checkpoint_name(100)}-{os.getpid()}").symlink_to(victim_dir)
    loaded = load(run_copy)
    c = ck.save_checkpoint(run_copy, 100, loaded.model, intrinsic=loaded.intrinsic,
                           normalizer=loaded.normalizer)
    assert (victim_dir / "keep.txt").read_text() == "precious data\n"
    assert sorted(p.name for p in victim_dir.iterdir()) == ["keep.txt"]
    assert ck.read_state(c)["step"] == 100
    assert oct(c.stat().st_mode & 0o777) == oct(0o777 & ~_umask())


def test_sweep_and_report_temp_names_cannot_be_planted(tmp_path):
    from misc.paper import sweep

    victim = _victim(tmp_path)
    meta = tmp_path / "runs" / sweep.SWEEP_DIR
    meta.mkdir(parents=True)
    (meta / "results.json.tmp").symlink_to(victim)
    sweep._write_results(tmp_path / "runs", sweep.SweepResult(trials={"a": {"status": "done"}}))
    assert victim.read_text() == "precious data\n"
    assert json.loads((meta / "results.json").read_text()) == {"a": {"status": "done"}}


# ------------------------------------------------ 5. a kill before the first checkpoint
class Killed(BaseException):
    """Stands for kill -9: nothing in the trainer catches it, nothing is saved."""


def _eval_steps(run_dir) -> list:
    import csv

    with open(Path(run_dir) / ck.EVAL_FILE, newline="") as f:
        return [int(r["step"]) for r in csv.DictReader(f)]


@pytest.mark.parametrize("engine", ["sb3", "lean"])
def test_kill_before_the_first_checkpoint_then_the_same_command_runs(tmp_path, monkeypatch,
                                                                     engine):
    from misc.run.rundir import RunDirError

    if engine == "lean":
        from misc.lean.trainer import LeanRun as owner
    else:
        from misc.sb3.trainer import _Run as owner

    def killed(*a, **k):
        raise Killed

    run = tmp_path / "run"
    cfg = tiny_config(run, engine=engine, total_steps=200, eval_every=100,
                      checkpoint_every=100)
    monkeypatch.setattr(owner, "checkpoint", killed)
    with pytest.raises(Killed):
        train(cfg, progress=False)
    monkeypatch.undo()
    assert ck.latest_checkpoint(run) is None and _eval_steps(run) == [100]
    train(cfg, progress=False)  # the same command: a fresh start, not "were they deleted?"
    assert _eval_steps(run) == [100, 200]
    shutil.rmtree(run / ck.CKPT_DIR)  # checkpoints written, then deleted: still refused
    with pytest.raises(RunDirError, match="no checkpoint.*--restart"):
        train(cfg, progress=False)
    assert _eval_steps(run) == [100, 200]


# ------------------------------------------------ 6. YAML alias bombs, huge configs
def _alias_bomb(levels: int = 9) -> str:
    """A valid-looking config whose ``intrinsic`` mapping expands to 9**9 strings."""
    lines = ["env_id: TinyGoal-v0", "intrinsic:",
             '  a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, levels):
        lines.append(f"  a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def test_yaml_alias_bomb_is_refused_at_once(run_copy):
    import subprocess
    import time

    bomb = _alias_bomb()
    assert len(bomb) < 1600
    (run_copy / ck.CONFIG_FILE).write_text(bomb)
    t0 = time.monotonic()
    try:
        proc = subprocess.run([sys.executable, "-m", "misc.commands.cli", "eval", str(run_copy)],
                              capture_output=True, text=True, timeout=60,
                              env=dict(os.environ, PYTHONPATH=str(Path(__file__).parent)))
    except subprocess.TimeoutExpired:
        pytest.fail("misc eval hung on a 1.5 KB YAML alias bomb")
    assert time.monotonic() - t0 < 30
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "alias" in proc.stderr


def test_yaml_anchors_and_aliases_are_refused_in_config_files(tmp_path):
    from misc.configuration.config import TrainConfig, read_config_file

    f = tmp_path / "c.yaml"
    f.write_text("algo_kwargs: &k {batch_size: 32}\nintrinsic: *k\n")
    with pytest.raises(ValueError, match="alias|anchor"):
        read_config_file(f)
    f.write_text("algo_kwargs: &k {batch_size: 32}\n")
    with pytest.raises(ValueError, match="anchor"):
        TrainConfig.from_yaml(f)


def test_config_file_size_is_capped(tmp_path):
    from misc.configuration.config import read_config_file

    f = tmp_path / "big.yaml"
    f.write_text("seed: 1\nintrinsic: {hidden: [" + ",".join(["64"] * 1_000_000) + "]}\n")
    with pytest.raises(ValueError, match="too large"):
        read_config_file(f)


def test_field_errors_show_a_bounded_value():
    from misc.configuration.config import FIELD_RULES, TrainConfig

    huge = list(range(1_000_000))
    msg = FIELD_RULES["seed"].problem(huge)
    assert msg is not None and len(msg) < 500
    with pytest.raises(ValueError) as e:
        TrainConfig.from_dict({"seed": huge})
    assert len(str(e.value)) < 500


# ------------------------------------------------ 7. eval while the trainer prunes
@pytest.mark.parametrize("how", ["prune", "replace"])
@pytest.mark.parametrize("engine", ["sb3", "lean"])
def test_load_run_survives_a_prune_of_the_checkpoint_it_reads(sb3_run, lean_run, tmp_path,
                                                               monkeypatch, engine, how):
    from misc.run import runs

    run = tmp_path / "run"
    shutil.copytree(sb3_run if engine == "sb3" else lean_run, run)
    old, state = _ckpt(run)
    real = runs.load_intrinsic
    pruned = []

    def prune_then_read(path, *a, **k):
        """The trainer writes step 200 and prunes step 100 while step 100 is being read."""
        if pruned:
            return real(path, *a, **k)
        if how == "prune":
            new = old.parent / ck.checkpoint_name(200)
            shutil.copytree(old, new)
            (new / ck.STATE_FILE).write_text(json.dumps(dict(state, step=200)))
            shutil.rmtree(old)
            pruned.append(new)
            return real(path, *a, **k)
        # the same step saved again (the final checkpoint): the old one is moved aside,
        # then the new one renamed in; this read falls between the two renames
        new = old.parent / ".tmp-new"
        shutil.copytree(old, new)
        old.rename(old.parent / ".old-x")
        try:
            return real(path, *a, **k)
        finally:
            pruned.append(new.rename(old))

    monkeypatch.setattr(runs, "load_intrinsic", prune_then_read)
    loaded = load_run(run)
    assert pruned and loaded.checkpoint == pruned[0]
    assert loaded.step == (200 if how == "prune" else 100)
    if how == "replace":
        return
    with pytest.raises(FileNotFoundError):  # a checkpoint asked for by name is not swapped
        load_run(run, which=ck.checkpoint_name(100))


# ------------------------------------------------ 8. unbounded loads
def _inflate_npz(path: Path, name: str, rows: int) -> None:
    """Rewrite the npz at ``path`` with array ``name`` grown to ``rows`` rows of zeros
    (compressed: a small file that decompresses to far more than the buffer holds)."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    a = arrays[name]
    arrays[name] = np.zeros((rows,) + a.shape[1:], a.dtype)
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


@pytest.mark.parametrize("engine", ["sb3", "lean"])
def test_inflated_replay_buffer_is_refused_before_it_is_read(sb3_run, lean_run, tmp_path,
                                                             monkeypatch, engine):
    import tracemalloc

    if engine == "sb3":
        from misc.sb3 import buffer_io as owner
        attr = "load_buffer"
    else:
        from misc.lean.buffer import EpisodeBuffer as owner
        attr = "load"
    real = getattr(owner, attr)
    peaks = []

    def measured(*a, **k):  # the memory the buffer's load allocates, at its peak
        tracemalloc.start()
        try:
            return real(*a, **k)
        finally:
            peaks.append(tracemalloc.get_traced_memory()[1] / 2 ** 20)
            tracemalloc.stop()

    monkeypatch.setattr(owner, attr, measured)
    run = tmp_path / "run"
    shutil.copytree(sb3_run if engine == "sb3" else lean_run, run)
    c, state = _ckpt(run)
    path = c / state["files"]["replay_buffer"]
    name = "observations/observation" if engine == "sb3" else "obs"
    _inflate_npz(path, name, rows=1_000_000 if engine == "sb3" else 400_000)  # ~100 MB
    assert path.stat().st_size < 2 * 2 ** 20
    with pytest.raises(ValueError, match="replay buffer"):
        train(tiny_config(run, engine=engine, total_steps=200), progress=False)
    assert peaks and peaks[0] < 10, f"{peaks[0]:.0f} MiB read before the array was refused"
    assert ck.latest_checkpoint(run) == c


def test_n_envs_is_bounded_by_available_memory(monkeypatch):
    from misc.configuration import config as config_mod
    from misc.configuration.config import TrainConfig

    monkeypatch.setattr(config_mod, "available_memory", lambda: 4 * 2 ** 30, raising=False)
    cfg = TrainConfig(env_id="bullet_envs/FetchPush-v1", algo="ddpg", reward="task",
                      n_envs=1024, total_steps=1000)
    with pytest.raises(ValueError, match="n_envs 1024.*memory.*at most"):
        cfg.validate()
    cfg.n_envs = 8
    cfg.validate()


# ------------------------------------------------ 9. one line, not a traceback
def _one_line_error(capsys, code, expected):
    assert code not in (0, None)
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert expected in err, err
    return err


def test_disk_full_during_a_checkpoint_is_one_line_and_leaves_no_tmp(tmp_path, monkeypatch,
                                                                     capsys):
    import errno

    from misc.commands.cli import main

    cfg = tiny_config(tmp_path / "run", total_steps=100)
    cfg_file = tmp_path / "c.yaml"
    cfg.to_yaml(cfg_file)
    real = ck.save_normalizer

    def full(norm, path):
        real(norm, path)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(ck, "save_normalizer", full)
    code = main(["train", "--config", str(cfg_file), "--no-progress", "--no-report"])
    _one_line_error(capsys, code, "No space left on device")
    root = tmp_path / "run" / ck.CKPT_DIR
    assert [p.name for p in root.iterdir()] == [], "the incomplete save was left behind"


def test_read_only_run_dir_is_one_line(tmp_path, monkeypatch, capsys):
    import errno

    from misc.run import rundir
    from misc.commands.cli import main

    run = tmp_path / "run"
    run.mkdir()
    real_open = os.open

    def read_only(path, *a, **k):
        if str(path).startswith(str(run)):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(rundir.os, "open", read_only)
    cfg_file = tmp_path / "c.yaml"
    tiny_config(run).to_yaml(cfg_file)
    code = main(["train", "--config", str(cfg_file), "--no-progress", "--no-report"])
    _one_line_error(capsys, code, "Read-only file system")


@pytest.mark.parametrize("bad", ["nested", "negative", "not_int"])
def test_bad_state_json_is_one_line(run_copy, capsys, bad):
    from misc.commands.cli import main

    c, state = _ckpt(run_copy)
    if bad == "nested":
        (c / ck.STATE_FILE).write_text('{"format": "misc-checkpoint-v2", "x": '
                                       + "[" * 200_000 + "]" * 200_000 + "}")
    else:
        state["step"] = -100 if bad == "negative" else "100"
        (c / ck.STATE_FILE).write_text(json.dumps(state))
    with pytest.raises(ValueError, match="state"):
        ck.read_state(c)
    _one_line_error(capsys, main(["eval", str(run_copy), "--episodes", "1"]), str(c))
    cfg_file = run_copy.parent / "c.yaml"
    tiny_config(run_copy, total_steps=200).to_yaml(cfg_file)
    code = main(["train", "--config", str(cfg_file), "--no-progress", "--no-report"])
    _one_line_error(capsys, code, str(c))


# ------------------------------------------------ 10. misleading or silent cases
def test_random_bytes_estimator_is_not_called_a_pickle(run_copy):
    c, _ = _ckpt(run_copy)
    for junk in (os.urandom(4096), b"PK\x03\x04" + os.urandom(4096)):
        (c / ck.ESTIMATOR_FILE).write_bytes(junk)
        with pytest.raises(ValueError, match="not a valid estimator file") as e:
            load_run(run_copy)
        assert "trust-pickles" not in str(e.value)
    import torch  # a real pickle of an object still invites --trust-pickles

    torch.save({"evil": Payload(run_copy / "pwned")}, c / ck.ESTIMATOR_FILE)
    with pytest.raises(ck.UnsafeFileError, match="trust-pickles"):
        load_run(run_copy)


@pytest.mark.parametrize("kw, match", [
    (dict(objective="grip_pos:grip_pos"), "both sides"),
    (dict(objective="grip_pos:object_pos+grip_pos"), "both sides"),
    (dict(intrinsic={"alpha": -1}), "alpha"),
    (dict(intrinsic={"lr": float("inf")}), "lr"),
    (dict(algo_kwargs={"learning_rate": float("inf")}), "learning_rate"),
    (dict(algo_kwargs={"learning_rate": float("inf")}, engine="lean"), "learning_rate"),
    (dict(algo_kwargs={"learning_rate": -1.0}), "learning_rate"),
    (dict(her=True), "her"),
    (dict(her=True, zero_goals=False), "her"),
])
def test_nonsense_settings_are_refused(tmp_path, kw, match):
    cfg = tiny_config(tmp_path / "run", **kw)
    with pytest.raises(ValueError, match=match):
        cfg.validate()


def test_misc_video_refuses_a_name_that_is_not_mp4(sb3_run, tmp_path, capsys):
    from misc.commands.cli import main

    out = tmp_path / "v.avi"
    _one_line_error(capsys, main(["video", str(sb3_run), "--out", str(out), "--episodes", "1"]),
                    ".mp4")
    assert not out.exists()


@pytest.mark.parametrize("kw, match", [
    (dict(blue_ball="no"), "blue_ball"),
    (dict(require_facing="yes"), "require_facing"),
    (dict(success_reward=float("nan")), "success_reward"),
    (dict(failure_reward=float("inf")), "failure_reward"),
    (dict(timeout_reward="1"), "timeout_reward"),
    (dict(failure_distance=float("inf")), "failure_distance"),
])
def test_playground_constructor_checks_types_and_finiteness(kw, match):
    from bullet_envs.playground.env import PlayGroundEnv

    with pytest.raises(ValueError, match=match):
        PlayGroundEnv(**kw).close()


def test_fetch_frame_size_is_bounded():
    from bullet_envs.fetch import FetchPushEnv

    with pytest.raises(ValueError, match="width"):
        FetchPushEnv(render_mode="rgb_array", width=10 ** 6)


@pytest.mark.parametrize("env_id, n", [("bullet_envs/FetchPush-v1", 4),
                                       ("bullet_envs/PlayGround-v1", 2)])
def test_envs_refuse_reset_options_and_complex_actions_alike(env_id, n):
    import gymnasium as gym

    import bullet_envs  # noqa: F401

    env = gym.make(env_id).unwrapped
    try:
        env.reset(seed=0, options=None)
        env.reset(seed=0, options={})
        with pytest.raises(ValueError, match="reset options"):
            env.reset(seed=0, options={"goal": [0, 0, 0]})
        for action in (np.full(n, 0.5 + 1j), [0.5 + 1j] * n):
            with pytest.raises(ValueError, match="complex"):
                env.step(action)
        env.step(np.zeros(n, np.float32))
    finally:
        env.close()


@pytest.mark.parametrize("name", ["/etc/hostname", "../../config.yaml", "sub/../../../x",
                                  "link.pt"])
def test_state_json_file_names_stay_inside_the_checkpoint(run_copy, tmp_path, name):
    c, state = _ckpt(run_copy)
    outside = tmp_path / "outside.pt"
    shutil.copy(c / ck.ESTIMATOR_FILE, outside)
    if name == "link.pt":
        (c / name).symlink_to(outside)
    _name_in_state(c, state, "estimator", name)
    with pytest.raises(ValueError, match="inside the checkpoint"):
        load_run(run_copy)
