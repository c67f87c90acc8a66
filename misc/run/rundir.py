"""Opening a run directory for training: one writer at a time, leftovers of killed saves
cleaned up, results never wiped silently, graceful stops on SIGTERM / SIGINT.

Both engines' trainers go through :func:`open_run_dir` and :class:`GracefulStop`:

* **one writer**: an exclusive OS lock (``fcntl.flock``) on ``run_dir/.lock``, held for
  the whole run (opened without following symlinks; a ``.lock`` that is not a regular
  file of its own, e.g. a planted symlink or hard link, is refused). A second trainer on the same directory gets :class:`RunDirLocked`
  (a ValueError: the command line exits 2) naming the process that holds it. The lock
  goes away with the process, however it ends (``kill -9`` included).
* **leftovers**: a save killed half-way leaves ``checkpoints/.tmp-*`` (an incomplete
  checkpoint: removed) or ``checkpoints/.old-*`` (a complete checkpoint moved aside while
  its replacement was renamed in: moved back when the replacement is missing, else
  removed).
* **refuse rather than wipe**: a directory with results (``eval.csv`` rows, TensorBoard
  logs) but no checkpoint to resume from is an error unless ``restart=True``, which
  deletes those results and starts again from step 0. A run killed before its first
  checkpoint is not such a directory: a start from step 0 leaves the marker
  ``.no-checkpoint-yet``, which the first checkpoint removes; while it is there the
  same command starts again from step 0 (the killed attempt's rows are replaced).
* **a failed start leaves nothing**: :func:`open_run_dir` returns a handle whose
  :meth:`RunDirHandle.abandon` removes a directory this start created (used when the
  set-up fails before training begins).
* :class:`GracefulStop`: the first SIGTERM or SIGINT sets a flag that the training loop
  checks between steps; the loop then writes a checkpoint and the trainer exits with
  143 (SIGTERM) or 130 (SIGINT). A second SIGINT raises KeyboardInterrupt at once.
"""
from __future__ import annotations

import csv
import errno
import os
import shutil
import signal
import stat
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from misc.run import checkpoint as ck
from misc.configuration.config import TrainConfig, short_repr
from misc.core.fsio import leftovers

LOCK_FILE = ".lock"


class RunDirError(ValueError):
    """A run directory that cannot be used as asked (the command line exits 2)."""


class RunDirLocked(RunDirError):
    """Another process is training into this run directory."""


# ------------------------------------------------------------------------------ lock
class RunLock:
    """An exclusive, non-blocking ``flock`` on ``run_dir/.lock``; the file holds the pid of
    the holder (for the error message of the next one)."""

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / LOCK_FILE
        self._fd: Optional[int] = None

    def acquire(self) -> "RunLock":
        import fcntl

        # never follow a planted symlink (O_NOFOLLOW), never block on a FIFO (O_NONBLOCK)
        flags = (os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK
                 | getattr(os, "O_CLOEXEC", 0))
        not_ours = (f"run directory lock {self.path} is not a regular file of its own "
                    "(a symlink, a hard link, a FIFO or a device); remove it and run again")
        try:
            fd = os.open(self.path, flags, 0o644)
        except OSError as e:
            if e.errno in (errno.ELOOP, errno.ENXIO, errno.EOPNOTSUPP, errno.ENODEV):
                raise RunDirError(not_ours) from None
            raise
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
            os.close(fd)
            raise RunDirError(not_ours)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = _read_pid(fd)
            os.close(fd)
            if e.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise
            who = f"process {holder}" if holder else "another process"
            raise RunDirLocked(f"run directory {self.path.parent} is in use by {who} "
                               f"(lock {self.path}); wait for it to finish, stop it, or "
                               "choose another run_dir") from None
        # written only now that the lock is held (a refused start leaves the file alone)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        os.fsync(fd)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        import fcntl

        try:
            os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
        finally:
            os.close(self._fd)
            self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None


def _read_pid(fd: int) -> Optional[int]:
    try:
        text = os.pread(fd, 64, 0).decode().strip()
        return int(text) if text else None
    except (OSError, ValueError):
        return None


# -------------------------------------------------------------------------- leftovers
def clean_leftovers(run_dir: Path) -> list:
    """Remove incomplete saves in ``checkpoints/`` and restore checkpoints that a killed
    save had moved aside. Returns what it did, one string per action."""
    root = Path(run_dir) / ck.CKPT_DIR
    done = []
    if not root.is_dir():
        return done
    for d in sorted(root.iterdir()):
        if d.is_symlink() and d.name.startswith((".old-", ".tmp-")):
            d.unlink()  # never a save of ours: followed, it would lead out of the run
            done.append(f"removed symlink {d.name}")
            continue
        if not d.is_dir():
            continue
        if d.name.startswith(".old-"):
            name = d.name[len(".old-"):].rsplit("-", 1)[0]
            final = root / name
            if not (final / ck.STATE_FILE).is_file() and (d / ck.STATE_FILE).is_file():
                if final.exists():
                    shutil.rmtree(final)
                os.replace(d, final)
                done.append(f"restored {final.name} (a save was killed while replacing it)")
            else:
                shutil.rmtree(d, ignore_errors=True)
                done.append(f"removed {d.name}")
        elif d.name.startswith(".tmp-"):
            shutil.rmtree(d, ignore_errors=True)
            done.append(f"removed incomplete save {d.name}")
    for tmp_csv in _eval_temps(Path(run_dir)):
        tmp_csv.unlink()
    return done


def _eval_temps(run_dir: Path) -> List[Path]:
    """Temp files of a killed rewrite of eval.csv (today's name and the older
    ``eval.csv.tmp``)."""
    old = run_dir / (ck.EVAL_FILE + ".tmp")
    return [p for p in leftovers(run_dir / ck.EVAL_FILE) + [old] if p.is_file()]


def _has_results(run_dir: Path) -> Optional[str]:
    """What results ``run_dir`` holds without a checkpoint (None when it holds none)."""
    found = []
    eval_path = run_dir / ck.EVAL_FILE
    if eval_path.is_file():
        try:
            with open(eval_path, newline="") as f:
                rows = sum(1 for _ in csv.DictReader(f))
        except (OSError, UnicodeDecodeError, csv.Error):
            rows = 1
        if rows:
            found.append(f"{rows} evaluation rows in {ck.EVAL_FILE}")
    tb = run_dir / "tb"
    if tb.is_dir() and any(p.is_file() for p in tb.rglob("*")):
        found.append("TensorBoard logs in tb/")
    return " and ".join(found) or None


def _never_checkpointed(run_dir: Path) -> bool:
    """Whether the run's marker says no checkpoint was ever written in ``run_dir``
    (:data:`misc.run.checkpoint.NO_CHECKPOINT_MARKER`: made by a start from step 0, removed by
    the first checkpoint). Directories of older versions have none: they count as
    checkpointed, so results without checkpoints there are still refused."""
    marker = run_dir / ck.NO_CHECKPOINT_MARKER
    return marker.is_file() and not marker.is_symlink()


def _mark_fresh(run_dir: Path) -> None:
    """Record that this start begins from step 0 (no checkpoint written yet)."""
    try:
        fd = os.open(run_dir / ck.NO_CHECKPOINT_MARKER,
                     os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        os.close(fd)
    except OSError:  # no marker: a kill before the first checkpoint is refused, not wiped
        pass


def _wipe_results(run_dir: Path) -> None:
    for p in [run_dir / ck.EVAL_FILE] + _eval_temps(run_dir):
        if p.is_file():
            p.unlink()
    for name in ("tb", ck.CKPT_DIR):
        p = run_dir / name
        if p.is_dir():
            shutil.rmtree(p)


# ---------------------------------------------------------------------------- opening
class RunDirHandle:
    """A run directory opened for training (locked). ``close()`` releases the lock;
    ``abandon()`` also removes the directory when this start created it."""

    def __init__(self, run_dir: Path, lock: RunLock, created: bool):
        self.run_dir, self.lock, self.created = run_dir, lock, created

    def close(self) -> None:
        self.lock.release()

    def abandon(self) -> None:
        """The set-up failed before training started: leave the disk as it was."""
        self.lock.release()
        if self.created:
            shutil.rmtree(self.run_dir, ignore_errors=True)

    def __enter__(self) -> "RunDirHandle":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def check_run_dir_path(run_dir: Path) -> None:
    """RunDirError for a path that cannot be a run directory (a file, or under one)."""
    p = Path(run_dir)
    if p.exists() and not p.is_dir():
        raise RunDirError(f"run_dir {p} is a file, not a directory")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise RunDirError(f"run_dir {p}: {parent} is a file, not a directory")
            if not os.access(parent, os.W_OK | os.X_OK) and not p.exists():
                raise RunDirError(f"run_dir {p}: cannot create it, {parent} is not writable")
            break


def open_run_dir(run_dir, restart: bool = False) -> RunDirHandle:
    """Create (if needed) and lock ``run_dir``, clean leftovers of killed saves, and refuse
    a directory with results but no checkpoint unless ``restart`` (which deletes them).
    A directory with a checkpoint is left as it is: resuming is the caller's decision."""
    run_dir = Path(run_dir)
    check_run_dir_path(run_dir)
    created = not run_dir.exists()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunDirError(f"run_dir {run_dir}: cannot create it ({e.strerror or e})") from None
    try:
        lock = RunLock(run_dir).acquire()
    except OSError as e:
        if not isinstance(e, PermissionError) and e.errno not in (
                errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOSPC, errno.EDQUOT):
            raise
        raise RunDirError(f"run_dir {run_dir}: cannot write to it ({e.strerror or e}); "
                          "choose a writable run_dir") from None
    handle = RunDirHandle(run_dir, lock, created)
    try:
        for line in clean_leftovers(run_dir):
            print(f"{run_dir}: {line}", file=sys.stderr)
        if restart:
            _wipe_results(run_dir)
            _mark_fresh(run_dir)
        elif ck.latest_checkpoint(run_dir) is None:
            results = _has_results(run_dir)
            if results and _never_checkpointed(run_dir):
                # killed before its first checkpoint: nothing to resume, nothing kept
                print(f"{run_dir}: no checkpoint was written before the last run stopped; "
                      f"starting again from step 0 (its {results} are replaced)",
                      file=sys.stderr)
                _wipe_results(run_dir)
            elif results:
                raise RunDirError(
                    f"run directory {run_dir} holds {results} but no checkpoint to resume "
                    "from (were the checkpoints deleted?); pass --restart (restart: true) to "
                    "delete its results and start again from step 0, or choose another run_dir")
            else:
                _mark_fresh(run_dir)
    except BaseException:
        handle.close()
        raise
    return handle


# ------------------------------------------------------------------------------ resume
#: fields that may differ between a run's stored config and the config resuming it
RESUMABLE_CHANGES = ("total_steps", "eval_every", "eval_episodes", "eval_fresh_episodes",
                     "checkpoint_every", "keep_checkpoints", "save_replay_buffer",
                     "replay_buffer_max_mb", "device", "run_dir", "vec_env", "torch_threads")


#: how many differing settings the refusal of a resume names (then "and N more")
_DIFFS_SHOWN = 5
_UNSET = object()


def _setting_diffs(a: Dict[str, Any], b: Dict[str, Any], prefix: str = "") -> List[tuple]:
    """``(dotted name, stored, given)`` of the settings that differ; nested settings
    (algo_kwargs, intrinsic, per) are compared name by name, not as whole dicts."""
    out: List[tuple] = []
    for k in list(a) + [k for k in b if k not in a]:
        va, vb = a.get(k, _UNSET), b.get(k, _UNSET)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _setting_diffs(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append((f"{prefix}{k}", va, vb))
    return out


def _check_physics(stored: TrainConfig, cfg: TrainConfig, run_dir: Path) -> Tuple[Optional[int], List[str]]:
    """``(physics version the resumed run records, notes)``: ValueError when the run was
    trained on another physics version than ``cfg``'s env builds (one line naming both);
    a run that records none (made before the versions) resumes with a note, and stays
    unknown (None) in its config.yaml: its first part ran on a physics nobody knows."""
    from misc.configuration.physics import current_physics_version, physics_text, task_name

    current = cfg.physics_version
    if current is None:
        current = current_physics_version(cfg.env_id)
    if current is None:  # an env without physics versions
        return None, []
    recorded = stored.physics_version
    if recorded is None:
        return None, [f"note: {run_dir} records no physics_version (it was made before the "
                      f"env ids were versioned), so the physics it was trained on is "
                      f"unknown; resuming it on physics version {current} of {cfg.env_id} "
                      "(its config.yaml keeps physics_version unknown)"]
    if recorded != current:
        raise ValueError(f"run directory {run_dir} was trained on {physics_text(recorded)} "
                         f"of {task_name(stored.env_id)} (physics_version {recorded} in its "
                         f"{ck.CONFIG_FILE}), and {cfg.env_id} builds physics version "
                         f"{current}: a resume would go on on other physics; evaluate it as "
                         "it is (misc eval), or start a new run (--restart, or another "
                         "--run-dir)")
    return recorded, []


def _check_resumable(stored: TrainConfig, cfg: TrainConfig, run_dir: Path) -> Optional[int]:
    """ValueError when ``cfg`` is not the run ``stored`` (its config.yaml) holds: other
    physics (:func:`_check_physics`), or other settings than :data:`RESUMABLE_CHANGES`
    (the env ids compared by the physics they build: a ``-v0`` run resumes as ``-v1``).
    Returns the physics version the resumed run records; notes go to stderr."""
    from misc.configuration.physics import same_env

    physics, notes = _check_physics(stored, cfg, run_dir)
    try:  # what the stored config resolves to today (older versions recorded less)
        stored = stored.resolve()
    except ValueError:
        pass
    a, b = stored.to_dict(), cfg.to_dict()
    if a.get("env_id") != b.get("env_id") and same_env(a.get("env_id"), b.get("env_id")):
        notes.append(f"note: resuming {run_dir}, a run of {a['env_id']}, as {b['env_id']} "
                     "(the same physics)")
        b["env_id"] = a["env_id"]
    # physics_version: compared above (a resume of a run made before it records it)
    keys = [k for k in a if k not in RESUMABLE_CHANGES and k != "physics_version"]
    diffs = _setting_diffs({k: a[k] for k in keys}, {k: b.get(k) for k in keys})
    diffs.sort(key=lambda d: "." in d[0])  # the fields themselves before nested settings
    if diffs:
        def show(v):
            return "(unset)" if v is _UNSET else short_repr(v, limit=40)

        detail = ", ".join(f"{k} {show(x)} -> {show(y)}" for k, x, y in diffs[:_DIFFS_SHOWN])
        if len(diffs) > _DIFFS_SHOWN:
            detail += f" and {len(diffs) - _DIFFS_SHOWN} more"
        raise ValueError(f"run directory {run_dir} holds a different run (stored -> given: "
                         f"{detail}); add --restart to start it over, give a new --run-dir, "
                         f"or repeat its settings ({Path(run_dir) / ck.CONFIG_FILE})")
    for line in notes:
        print(line, file=sys.stderr)
    return physics


def resume_point(cfg: TrainConfig, resume: bool, engine: str) -> Tuple[Optional[Path], Dict[str, Any]]:
    """``(latest checkpoint, its state)`` of ``cfg.run_dir``, or ``(None, {})`` for a fresh
    run. RunDirError when there is one and ``resume`` is False; ValueError when the
    directory holds another run (:func:`_check_resumable`: other settings or other physics)
    or another engine's checkpoint. On a resume ``cfg.physics_version`` becomes what the
    run records (None for a run made before the physics versions)."""
    run_dir = Path(cfg.run_dir)
    ckpt = ck.latest_checkpoint(run_dir) if run_dir.is_dir() else None
    if ckpt is None:
        return None, {}
    if not resume:
        raise RunDirError(f"run directory {run_dir} already holds checkpoint "
                          f"{ckpt.name}; resume it or choose another run_dir")
    # the physics the run records: a run from before the versions stays unknown
    cfg.physics_version = _check_resumable(ck.load_config(run_dir), cfg, run_dir)
    state = ck.read_state(ckpt)
    from misc.configuration.engines import checkpoint_engine

    if checkpoint_engine(state) != engine:
        raise ValueError(f"run directory {run_dir} holds a checkpoint of another engine "
                         f"({checkpoint_engine(state)})")
    return ckpt, state


def start_run(cfg: TrainConfig, resume: bool, restart: bool, engine: str):
    """Open ``cfg.run_dir`` for training (:func:`misc.run.rundir.open_run_dir`: lock, clean-up,
    refuse-rather-than-wipe) and find the resume point. Returns ``(handle, ckpt, state)``;
    the caller closes the handle (``abandon()`` when its set-up fails). An export
    (``misc export``) is refused before anything in it is touched."""
    from misc.run.export import refuse_training

    try:
        refuse_training(cfg.run_dir)
    except ValueError as e:
        raise RunDirError(str(e)) from None
    handle = open_run_dir(cfg.run_dir, restart=restart)
    try:
        ckpt, state = resume_point(cfg, resume, engine)
    except BaseException:
        handle.abandon() if handle.created else handle.close()
        raise
    return handle, ckpt, state


# ------------------------------------------------------------------------------ signals
class GracefulStop:
    """Within ``with GracefulStop() as stop:`` the first SIGTERM or SIGINT sets
    ``stop.signum`` instead of killing the process; the training loop polls ``stop.requested``
    between steps. A second SIGINT raises KeyboardInterrupt. Outside the main thread it
    installs nothing (``requested`` stays False)."""

    def __init__(self):
        self.signum: Optional[int] = None
        self._old = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def exit_code(self) -> int:
        return 128 + int(self.signum or 0)

    def _handler(self, signum, frame) -> None:
        if self.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        if self.signum is None:
            self.signum = signum
            name = signal.Signals(signum).name
            print(f"\n{name} received: stopping after this step and saving a checkpoint "
                  "(Ctrl-C again to stop at once, without one)", file=sys.stderr, flush=True)

    def __enter__(self) -> "GracefulStop":
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                self._old[sig] = signal.signal(sig, self._handler)
            except ValueError:  # not the main thread
                pass
        return self

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}


__all__ = ["open_run_dir", "start_run", "resume_point", "RESUMABLE_CHANGES", "RunDirHandle", "RunDirError", "RunDirLocked", "RunLock",
           "clean_leftovers", "check_run_dir_path", "GracefulStop"]
