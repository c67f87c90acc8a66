"""A table filled over several sittings: the trials of one ``misc reproduce NAME`` in one
folder, claimed one at a time, each with a record of what ran it.

``misc reproduce NAME --results DIR`` keeps the table's trials in ``DIR/NAME/`` (one
ordinary ``misc train`` run directory per trial, ``ROW-sSEED``) and, per trial, its claim
and record in ``DIR/NAME/_campaign/TRIAL/``:

* ``.lock``: the claim, a :class:`misc.run.rundir.RunLock` held by the process running the
  trial (an OS lock: it goes away with the process, however it ends). A sitting takes the
  next trial in order that is not finished, whose sources are finished, and that no other
  process holds, so two shells on one folder (``--jobs 1`` each: one run per core) never
  take the same trial;
* ``config.yaml``: the trial's TrainConfig fields (what ``misc train --config`` reads);
* ``train.log``: the output of its ``misc train`` processes;
* ``trial.json``: its record (:func:`new_record`): the command and config, the env's
  physics version, status, and one entry per sitting that ran it (start, end, status,
  exit code, steps from / to, host, and the code: git commit and dirty flags, or the
  package version, :func:`misc.run.provenance.code_version`).

A trial already finished is skipped; one that was interrupted (a checkpoint short of its
total steps) resumes from that checkpoint (``misc train`` resumes a run directory that
holds one, :mod:`misc.run.rundir`); a missing one starts. Ctrl-C or SIGTERM stops the
trials of this sitting with a checkpoint (they get SIGTERM) and records them as
interrupted. The report (:func:`misc.paper.reproduce.write_report`) is rebuilt from every
finished trial in the folder, whichever sitting ran it, and lists the records
(:func:`provenance_markdown`), flagging a table whose trials ran on several physics versions
or on commits whose physics files differ.
"""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Sequence, Set, Tuple

from misc.core.fsio import atomic_write_text
from misc.paper.sweep import DONE, NEW, PARTIAL, Trial, _ordered, _tail, run_status, trial_config

CAMPAIGN_DIR = "_campaign"
RECORD_FILE = "trial.json"
RECORD_FORMAT = 1

#: the command a trial runs (the campaign adds ``--config FILE --no-progress --no-report``)
TRAIN_ARGV: List[str] = [sys.executable, "-m", "misc.commands.cli", "train"]

#: seconds between looks at the running trials (and at trials other processes hold)
POLL_S = 1.0

#: record statuses
RUNNING, INTERRUPTED, FAILED, SKIPPED, LOST = "running", "interrupted", "failed", "skipped", "lost"

_TRIAL_NAME = re.compile(r"^(?P<key>.+)-s(?P<seed>\d+)$")


def now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def claim_dir(trials_dir: Path, name: str) -> Path:
    return Path(trials_dir) / CAMPAIGN_DIR / name


def parse_trial_name(name: str) -> Optional[Tuple[str, int]]:
    """``("miscr", 3)`` of ``miscr-s3``; None for another name."""
    m = _TRIAL_NAME.match(name)
    return (m["key"], int(m["seed"])) if m else None


# ------------------------------------------------------------------ selecting trials
def select(trials: Sequence[Trial], rows: Optional[Iterable[str]] = None,
           seeds: Optional[Iterable[int]] = None) -> Tuple[List[Trial], List[str]]:
    """The trials of ``rows`` (row keys) and ``seeds``, with every trial they need
    (``after``) added. Returns ``(trials, names added as sources)``."""
    by_name = {t.name: t for t in trials}
    keys = {parse_trial_name(t.name)[0] for t in trials if parse_trial_name(t.name)}
    rows = None if rows is None else list(rows)
    if rows is not None:
        unknown = [r for r in rows if r not in keys]
        if unknown:
            raise ValueError(f"--rows {','.join(unknown)}: no such row here; the rows are "
                             f"{', '.join(sorted(keys))}")
    seeds = None if seeds is None else {int(s) for s in seeds}
    chosen: Dict[str, Trial] = {}
    for t in trials:
        key, seed = parse_trial_name(t.name) or (t.name, -1)
        if (rows is None or key in rows) and (seeds is None or seed in seeds):
            chosen[t.name] = t
    added: List[str] = []
    todo = list(chosen.values())
    while todo:
        t = todo.pop()
        for a in t.after:
            if a not in chosen:
                chosen[a] = by_name[a]
                added.append(a)
                todo.append(by_name[a])
    return [t for t in trials if t.name in chosen], sorted(added)


# ------------------------------------------------------------------ records
def physics_of(env_id: str) -> Optional[int]:
    try:
        import bullet_envs

        return int(bullet_envs.physics_version(env_id))
    except Exception:  # an id this install does not know
        return None


def new_record(experiment: str, quick: bool, trial: Trial, run_dir: Path,
               config: Dict[str, Any], command: List[str]) -> Dict[str, Any]:
    env_id = str(config.get("env_id", ""))
    return {"format": RECORD_FORMAT, "experiment": experiment, "quick": bool(quick),
            "trial": trial.name, "run_dir": str(run_dir), "after": list(trial.after),
            "env_id": env_id, "physics_version": physics_of(env_id),
            "command": command, "config": config, "status": NEW,
            "start": None, "end": None, "sittings": []}


def read_record(trials_dir: Path, name: str) -> Optional[Dict[str, Any]]:
    p = claim_dir(trials_dir, name) / RECORD_FILE
    try:
        rec = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def write_record(trials_dir: Path, rec: Dict[str, Any]) -> None:
    d = claim_dir(trials_dir, rec["trial"])
    d.mkdir(parents=True, exist_ok=True)
    atomic_write_text(d / RECORD_FILE, json.dumps(rec, indent=1, default=str) + "\n")


def _close_lost_sittings(rec: Dict[str, Any]) -> None:
    """A sitting still "running" in the record of a trial nobody holds ended without
    writing its end (killed with SIGKILL, the machine went down): mark it lost."""
    for s in rec.get("sittings", []):
        if s.get("status") == RUNNING:
            s["status"] = LOST
            s["note"] = "the sitting ended without recording its end (killed?)"
    if rec.get("status") == RUNNING:
        rec["status"] = LOST


def recorded_physics(run_dir: Path) -> Optional[int]:
    """``physics_version`` as the run's own config.yaml records it (None when absent)."""
    try:
        from misc.configuration.config import read_config_file

        v = read_config_file(Path(run_dir) / "config.yaml").get("physics_version")
        if isinstance(v, dict):
            v = v.get("version", v.get("physics_version"))
        return None if v is None else int(v)
    except (OSError, ValueError, TypeError, AttributeError):
        return None


# ------------------------------------------------------------------ claims
def holder(trials_dir: Path, name: str) -> Optional[str]:
    """Who holds the claim of trial ``name`` ("process 123"), None when nobody does (found
    by taking the lock and letting it go at once)."""
    from misc.run.rundir import RunDirLocked, RunLock

    d = claim_dir(trials_dir, name)
    if not (d / ".lock").exists():
        return None
    try:
        lock = RunLock(d).acquire()
    except RunDirLocked as e:
        m = re.search(r"in use by (process \d+|another process)", str(e))
        return m.group(1) if m else "another process"
    lock.release()
    return None


def try_claim(trials_dir: Path, name: str):
    """The claim of trial ``name`` (a held :class:`RunLock`), or None when another process
    holds it (tried three times 20 ms apart: :func:`holder` takes the lock for a moment to
    see whether it is free)."""
    from misc.run.rundir import RunDirLocked, RunLock

    d = claim_dir(trials_dir, name)
    d.mkdir(parents=True, exist_ok=True)
    for attempt in range(3):   # another process's look (holder()) holds it for microseconds
        try:
            return RunLock(d).acquire()
        except RunDirLocked:
            if attempt < 2:
                time.sleep(0.02)
    return None


# ------------------------------------------------------------------ the plan of a sitting
@dataclass
class TrialState:
    trial: Trial
    state: str                 # done / partial / new (misc.paper.sweep.run_status)
    step: int
    total: Optional[int]
    held_by: Optional[str]     # another process running it now
    record: Optional[Dict[str, Any]]


def _planned_total(t: Trial, trials_dir: Path) -> Optional[int]:
    """The total steps of a trial not started yet (its config resolved)."""
    try:
        from misc.configuration.config import TrainConfig

        cfg = TrainConfig.from_dict(trial_config(t, trials_dir)).resolve()
        return int(cfg.total_steps)
    except (TypeError, ValueError, AttributeError):
        return None


def states(trials: Sequence[Trial], trials_dir: Path) -> Dict[str, TrialState]:
    out = {}
    for t in trials:
        st, step, total = run_status(t.run_dir(trials_dir))
        if total is None:
            total = _planned_total(t, trials_dir)
        out[t.name] = TrialState(t, st, step, total, holder(trials_dir, t.name),
                                 read_record(trials_dir, t.name))
    return out


def describe(trials: Sequence[Trial], trials_dir: Path, max_trials: Optional[int] = None,
             print_fn=print) -> Dict[str, TrialState]:
    """Print what a sitting would do: per trial done / resumes from step S / starts /
    running elsewhere / waits for its sources. Returns the states."""
    st = states(trials, trials_dir)
    todo = [t for t in _ordered(trials) if st[t.name].state != DONE]
    free = [t for t in todo if st[t.name].held_by is None]
    print_fn(f"campaign: {len(trials)} trials in {trials_dir}: "
             f"{len(trials) - len(todo)} done already, "
             f"{sum(st[t.name].state == PARTIAL for t in free)} to resume, "
             f"{sum(st[t.name].state == NEW for t in free)} to start, "
             f"{len(todo) - len(free)} running in other processes")
    for t in _ordered(trials):
        s = st[t.name]
        where = f"{s.step}/{s.total}" if s.total else str(s.step)
        if s.state == DONE:
            what = "done"
        elif s.held_by:
            what = f"running in {s.held_by}"
        elif s.state == PARTIAL:
            what = f"resumes from step {s.step}"
        else:
            what = "starts"
        if s.state != DONE and s.record and s.record.get("status") in (
                INTERRUPTED, LOST, FAILED) and not s.held_by:
            what += f" (last sitting: {s.record['status']})"
        extra = f" (after {', '.join(t.after)})" if t.after else ""
        print_fn(f"  {t.name:40s} {s.state:8s} {where:>16s}  {what}{extra}")
    if max_trials is not None and free:
        print_fn(f"campaign: this sitting takes at most {max_trials} of them "
                 "(--max-trials), the first free ones in this order whose sources are done")
    return st


# ------------------------------------------------------------------ running a sitting
@dataclass
class SittingResult:
    """What a sitting did: trial name -> done / interrupted / failed / skipped; the
    unfinished trials other processes hold (``elsewhere``) and those left for a later
    sitting (``left``: interrupted, not reached, or waiting for an interrupted source)."""

    ran: Dict[str, str]
    elsewhere: List[str]
    left: List[str]

    @property
    def failed(self) -> List[str]:
        return [k for k, v in self.ran.items() if v in (FAILED, SKIPPED)]


class _Running:
    def __init__(self, trial, proc, lock, log, rec, sitting):
        self.trial, self.proc, self.lock, self.log = trial, proc, lock, log
        self.rec, self.sitting = rec, sitting


def _sigterm_as_interrupt():
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, handler)


def run_sitting(trials: Sequence[Trial], trials_dir: Path, *, experiment: str,
                quick: bool = False, jobs: int = 1, max_trials: Optional[int] = None,
                threads: int = 1, interval: float = 60.0, command: str = "",
                print_fn=print) -> SittingResult:
    """Run the unfinished ``trials`` whose claims are free, ``jobs`` at a time, each as
    ``misc train --config``, at most ``max_trials`` of them; wait for trials another
    process holds when a trial of this sitting needs them. Returns what it did."""
    trials_dir = Path(trials_dir)
    if int(jobs) < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    if max_trials is not None and int(max_trials) < 1:
        raise ValueError(f"--max-trials must be >= 1, got {max_trials}")
    order = _ordered(trials)
    by_name = {t.name: t for t in trials}
    configs = {t.name: trial_config(t, trials_dir) for t in trials}   # bad fields: first
    for cfg in configs.values():
        cfg.setdefault("torch_threads", int(threads))
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    from misc.run.provenance import code_version

    code = code_version()
    ran: Dict[str, str] = {}
    running: Dict[str, _Running] = {}
    started = 0
    last_line = time.time()

    def status_of(name: str) -> str:
        return run_status(by_name[name].run_dir(trials_dir))[0]

    def next_trial():
        """(trial, claim) of the next trial to take, or (None, whether a trial waits for a
        source that is running, here or in another process)."""
        waiting = False
        for t in order:
            if t.name in ran or t.name in running or status_of(t.name) == DONE:
                continue
            blocked = False
            for a in t.after:
                if status_of(a) == DONE:
                    continue
                if ran.get(a) in (FAILED, SKIPPED):
                    ran[t.name] = SKIPPED
                    print_fn(f"campaign: {t.name} skipped: needs {a}, which "
                             f"{'was skipped' if ran[a] == SKIPPED else 'failed'}")
                elif ran.get(a) == INTERRUPTED:
                    pass                     # left for the sitting that resumes its source
                elif a in running or holder(trials_dir, a):
                    waiting = True           # its source runs here or in another process
                blocked = True               # (a source not started yet comes first)
                break
            if blocked:
                continue
            lock = try_claim(trials_dir, t.name)
            if lock is None:                 # another process runs it: not ours to wait for
                continue
            if status_of(t.name) == DONE:    # finished by another process meanwhile
                lock.release()
                continue
            return t, lock
        return None, waiting

    def start(t: Trial, lock) -> None:
        d = claim_dir(trials_dir, t.name)
        cfg_path = d / "config.yaml"
        import yaml

        atomic_write_text(cfg_path, yaml.safe_dump(configs[t.name], sort_keys=False))
        cmd = [*TRAIN_ARGV, "--config", str(cfg_path), "--no-progress", "--no-report"]
        rd = t.run_dir(trials_dir)
        rec = read_record(trials_dir, t.name) or new_record(
            experiment, quick, t, rd, configs[t.name], cmd)
        _close_lost_sittings(rec)
        rec.update(command=cmd, config=configs[t.name], status=RUNNING, end=None,
                   physics_version=physics_of(str(configs[t.name].get("env_id", ""))))
        _, step, _ = run_status(rd)
        sitting = {"start": now(), "end": None, "status": RUNNING, "rc": None,
                   "from_step": step, "to_step": None, "host": socket.gethostname(),
                   "pid": os.getpid(), "campaign_command": command, "code": code}
        rec["sittings"].append(sitting)
        rec["start"] = rec.get("start") or sitting["start"]
        write_record(trials_dir, rec)
        log = open(d / "train.log", "ab")
        log.write(f"\n# {sitting['start']} {' '.join(cmd)}\n".encode())
        log.flush()
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
        sitting["child_pid"] = proc.pid
        write_record(trials_dir, rec)
        running[t.name] = _Running(t, proc, lock, log, rec, sitting)
        what = f"resumes from step {step}" if step else "starts"
        print_fn(f"campaign: {t.name} {what} (process {proc.pid}; log {d / 'train.log'})")

    def finish(name: str, rc: int, stopped: bool = False) -> None:
        r = running.pop(name)
        state, step, _ = run_status(r.trial.run_dir(trials_dir))
        if rc == 0 and state == DONE:
            status = DONE
        elif stopped or rc in (130, 143, -signal.SIGTERM, -signal.SIGINT):
            status = INTERRUPTED
        else:
            status = FAILED
        r.sitting.update(end=now(), status=status, rc=rc, to_step=step)
        r.rec.update(status=status, end=r.sitting["end"])
        write_record(trials_dir, r.rec)
        r.log.close()
        r.lock.release()
        ran[name] = status
        if status == DONE:
            print_fn(f"campaign: {name} finished at step {step}")
        elif status == INTERRUPTED:
            print_fn(f"campaign: {name} stopped at step {step} with a checkpoint; the next "
                     "sitting resumes it")
        else:
            log = claim_dir(trials_dir, name) / "train.log"
            print_fn(f"campaign: {name} FAILED (exit {rc}); log {log}:\n{_tail(log)}")

    old_term = _sigterm_as_interrupt()
    try:
        while True:
            for name, r in list(running.items()):
                rc = r.proc.poll()
                if rc is not None:
                    finish(name, rc)
            waiting = False
            while len(running) < int(jobs) and (max_trials is None or started < int(max_trials)):
                t, lock_or_waiting = next_trial()
                if t is None:
                    waiting = bool(lock_or_waiting)
                    break
                start(t, lock_or_waiting)
                started += 1
            if not running and (not waiting or (max_trials is not None
                                                 and started >= int(max_trials))):
                break
            if time.time() - last_line >= float(interval):
                last_line = time.time()
                print_fn(_progress_line(trials, trials_dir, running, ran))
            time.sleep(POLL_S)
    except KeyboardInterrupt:
        print_fn("campaign: interrupted; stopping this sitting's trials with a checkpoint "
                 "(run the same command to resume)")
        for r in running.values():
            try:
                os.killpg(r.proc.pid, signal.SIGTERM)
            except OSError:
                pass
        for name, r in list(running.items()):
            try:
                rc = r.proc.wait(timeout=600)
            except subprocess.TimeoutExpired:
                r.proc.kill()
                rc = r.proc.wait()
            finish(name, rc, stopped=True)
        raise
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    left = [t.name for t in order if ran.get(t.name) in (None, INTERRUPTED)
            and status_of(t.name) != DONE]
    elsewhere = [n for n in left if holder(trials_dir, n)]
    return SittingResult(ran, elsewhere, [n for n in left if n not in elsewhere])


def _progress_line(trials, trials_dir: Path, running, ran) -> str:
    done = sum(run_status(t.run_dir(trials_dir))[0] == DONE for t in trials)
    steps = []
    for name in running:
        t = next(t for t in trials if t.name == name)
        _, step, total = run_status(t.run_dir(trials_dir))
        steps.append(f"{name} {step}/{total or '?'}")
    failed = sum(v in (FAILED, SKIPPED) for v in ran.values())
    return (f"campaign: {done}/{len(trials)} done, {len(running)} running here"
            + (f" ({', '.join(steps)})" if steps else "") + f", {failed} failed")


def run_on_ray(trials: Sequence[Trial], trials_dir: Path, *, experiment: str,
               quick: bool = False, address: Optional[str] = None,
               cpus: Optional[int] = None, max_trials: Optional[int] = None,
               threads: int = 1, interval: float = 60.0, command: str = "",
               print_fn=print) -> SittingResult:
    """The same sitting on a Ray cluster (``--address``; :func:`misc.paper.sweep.run_sweep`):
    this process claims every trial it hands to Ray (at most ``max_trials``) for the
    whole sweep, and records each."""
    from misc.paper.sweep import run_sweep
    from misc.run.provenance import code_version

    trials_dir = Path(trials_dir)
    by_name = {t.name: t for t in trials}
    st = {t.name: run_status(t.run_dir(trials_dir))[0] for t in trials}
    code = code_version()
    claims: Dict[str, Any] = {}
    elsewhere: List[str] = []
    for t in _ordered(trials):
        if st[t.name] == DONE or (max_trials is not None and len(claims) >= int(max_trials)):
            continue
        if any(st[a] != DONE and a not in claims for a in t.after):
            continue                    # its source is not done and not run by this sweep
        lock = try_claim(trials_dir, t.name)
        if lock is None:
            elsewhere.append(t.name)
            continue
        claims[t.name] = lock
    chosen = set(claims)
    for name in list(chosen):           # the finished sources the sweep checks against
        chosen.update(a for a in by_name[name].after)
    sub = [t for t in trials if t.name in chosen]
    configs = {t.name: trial_config(t, trials_dir) for t in sub}
    recs = {}
    for name in claims:
        t = by_name[name]
        rec = read_record(trials_dir, name) or new_record(
            experiment, quick, t, t.run_dir(trials_dir), configs[name],
            [*TRAIN_ARGV, "--config", str(trials_dir / "_sweep" / f"{name}.yaml"),
             "--no-progress", "--no-report"])
        _close_lost_sittings(rec)
        sitting = {"start": now(), "end": None, "status": RUNNING, "rc": None,
                   "from_step": run_status(t.run_dir(trials_dir))[1], "to_step": None,
                   "host": socket.gethostname(), "pid": os.getpid(), "runner": "ray",
                   "address": address, "campaign_command": command, "code": code}
        rec["sittings"].append(sitting)
        rec.update(status=RUNNING, start=rec.get("start") or sitting["start"], end=None)
        write_record(trials_dir, rec)
        recs[name] = rec
    ran: Dict[str, str] = {}
    try:
        if claims:
            res = run_sweep(sub, trials_dir, cpus=cpus, address=address, threads=threads,
                            interval=interval, print_fn=print_fn)
            for name in claims:
                v = res.trials.get(name, {}).get("status")
                ran[name] = {DONE: DONE, "failed": FAILED, "skipped": SKIPPED}.get(v, FAILED)
                recs[name]["sittings"][-1]["rc"] = res.trials.get(name, {}).get("rc")
    except KeyboardInterrupt:
        for name in claims:
            ran.setdefault(name, INTERRUPTED)
        raise
    finally:
        for name, lock in claims.items():
            state, step, _ = run_status(by_name[name].run_dir(trials_dir))
            status = DONE if state == DONE else ran.get(name, INTERRUPTED)
            rec = recs[name]
            rec["sittings"][-1].update(end=now(), status=status, to_step=step)
            rec.update(status=status, end=rec["sittings"][-1]["end"])
            write_record(trials_dir, rec)
            lock.release()
    left = [t.name for t in trials if t.name not in ran
            and run_status(t.run_dir(trials_dir))[0] != DONE]
    return SittingResult(ran, elsewhere, [n for n in left if n not in elsewhere])


# ------------------------------------------------------------------ the report's records
def finished_trials(trials_dir: Path) -> Dict[str, Tuple[str, int]]:
    """Every finished run directory in ``trials_dir`` named ``ROW-sSEED``:
    ``{name: (row key, seed)}``."""
    out = {}
    d = Path(trials_dir)
    if not d.is_dir():
        return out
    for p in sorted(d.iterdir()):
        parsed = parse_trial_name(p.name)
        if parsed and p.is_dir() and run_status(p)[0] == DONE:
            out[p.name] = parsed
    return out


def _commits(rec: Optional[Dict[str, Any]]) -> List[Dict[str, Any]]:
    if not rec:
        return []
    return [s.get("code") or {} for s in rec.get("sittings", [])]


def _commit_text(codes: List[Dict[str, Any]]) -> str:
    from misc.run.provenance import short

    if not codes:
        return "not recorded"
    parts = []
    for c in codes:
        if c.get("commit"):
            t = short(c["commit"])
            if c.get("dirty"):
                t += "+dirty" + (" (physics files)" if c.get("dirty_physics") else "")
        else:
            t = f"package {c.get('version') or '?'}"
        if t not in parts:
            parts.append(t)
    return ", ".join(parts)


def provenance(trials_dir: Path, names: Sequence[str]) -> Tuple[List[Dict[str, Any]], List[str]]:
    """Per trial of ``names`` (finished ones): a row of the report's trial list, and the
    warnings about the table as a whole (several physics versions of one env, commits
    whose physics files differ, dirty or unrecorded code)."""
    from misc.run.provenance import physics_changed, short

    rows, warnings = [], []
    physics: Dict[str, Set[Any]] = {}
    commits: Set[str] = set()
    unknown, dirty, dirty_physics, packages = [], [], [], set()
    for name in names:
        rec = read_record(trials_dir, name)
        rd = Path(trials_dir) / name
        cfg_pv = recorded_physics(rd)
        env_id = (rec or {}).get("env_id") or _config_env(rd)
        pv = cfg_pv if cfg_pv is not None else (rec or {}).get("physics_version")
        pv_note = ""
        if pv is None and env_id:   # neither the run nor a record says: the id's today
            pv = physics_of(env_id)
            pv_note = " (assumed: the id's version today)"
        physics.setdefault(_env_name(env_id), set()).add(pv)
        codes = _commits(rec)
        if not codes:
            unknown.append(name)
        for c in codes:
            if c.get("commit"):
                commits.add(c["commit"])
                if c.get("dirty"):
                    dirty.append(name)
                if c.get("dirty_physics"):
                    dirty_physics.append(name)
            else:
                packages.add(c.get("version"))
        sittings = (rec or {}).get("sittings", [])
        rows.append({"trial": name, "env_id": env_id, "physics": pv, "physics_note": pv_note,
                     "code": _commit_text(codes), "start": (rec or {}).get("start"),
                     "end": (rec or {}).get("end"), "status": (rec or {}).get("status", DONE),
                     "sittings": len(sittings), "command": (rec or {}).get("command")})
    for env, pvs in sorted(physics.items()):
        if len(pvs) > 1:
            warnings.append(f"**Mixed physics**: the trials on {env} ran on physics versions "
                            f"{', '.join(str(v) for v in sorted(pvs, key=str))}; their "
                            "figures do not pool.")
    if len(commits) > 1:
        ordered = sorted(commits)
        base = ordered[0]
        changed = {c: physics_changed(base, c) for c in ordered[1:]}
        if any(v for v in changed.values()):
            diff = ", ".join(short(c) for c, v in changed.items() if v)
            warnings.append(f"**Commits with physics changes**: the trials ran on "
                            f"{len(commits)} commits, and bullet_envs/ or assets/ differ "
                            f"between {short(base)} and {diff}; the pinned rollouts "
                            "(physics versions) say whether the physics itself changed.")
        elif any(v is None for v in changed.values()):
            warnings.append(f"The trials ran on {len(commits)} commits "
                            f"({', '.join(short(c) for c in ordered)}); whether their physics "
                            "files differ could not be checked (not in this checkout).")
        else:
            warnings.append(f"The trials ran on {len(commits)} commits "
                            f"({', '.join(short(c) for c in ordered)}) with the same "
                            "bullet_envs/ and assets/.")
    if dirty_physics:
        warnings.append(f"**Uncommitted physics changes** (bullet_envs/ or assets/) in the tree "
                        f"of {', '.join(sorted(set(dirty_physics)))}.")
    elif dirty:
        warnings.append(f"Uncommitted changes (outside the physics files) in the tree of "
                        f"{', '.join(sorted(set(dirty)))}.")
    if packages and commits:
        warnings.append("Some trials ran from an installed package, others from a checkout.")
    if unknown:
        warnings.append(f"No campaign record for {', '.join(unknown)} (run before "
                        "`misc reproduce` kept records, or by hand): their code is unknown.")
    return rows, warnings


def _config_env(run_dir: Path) -> str:
    try:
        from misc.configuration.config import read_config_file

        return str(read_config_file(Path(run_dir) / "config.yaml").get("env_id") or "")
    except (OSError, ValueError, TypeError, AttributeError):
        return ""


def _env_name(env_id: str) -> str:
    """The env without its version (``bullet_envs/FetchPush``)."""
    return env_id.rsplit("-v", 1)[0] if env_id else "?"


def provenance_markdown(trials_dir: Path, names: Sequence[str]) -> List[str]:
    """The report's section on the trials: warnings first, then one line per trial."""
    rows, warnings = provenance(trials_dir, names)
    if not rows:
        return []
    lines = ["## Trials", ""]
    if warnings:
        lines += [f"- {w}" for w in warnings] + [""]
    lines += ["| trial | env | physics | code | sittings | start | end | status |",
              "|---|---|---:|---|---:|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['trial']} | {r['env_id'] or '-'} | "
                     f"{'-' if r['physics'] is None else r['physics']}{r['physics_note']} | "
                     f"{r['code']} | {r['sittings']} | {r['start'] or '-'} | "
                     f"{r['end'] or '-'} | {r['status']} |")
    lines += ["", f"Each trial's command, config and sittings: "
                  f"`{Path(trials_dir) / CAMPAIGN_DIR}/TRIAL/{RECORD_FILE}`."]
    return lines


__all__ = ["select", "run_sitting", "run_on_ray", "describe", "states", "provenance",
           "provenance_markdown", "finished_trials", "read_record", "write_record",
           "claim_dir", "try_claim", "holder", "parse_trial_name", "SittingResult",
           "TRAIN_ARGV", "CAMPAIGN_DIR", "RECORD_FILE"]


def cores() -> int:
    """The cores this process may run on (its CPU affinity, else all of the machine's)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)
