"""Sweeps: many training runs (method x env x seed x any config field) on Ray.

Each trial is an ordinary ``misc train`` run in its own run directory, started as a
subprocess (``misc train --config RUNS/_sweep/NAME.yaml``) inside a Ray task that
reserves ``torch_threads`` CPUs, so trials never oversubscribe the cores. On one machine
Ray is started locally with one CPU per core (``--cpus`` to change it); with
``--address`` the trials go to an existing Ray cluster (every node needs this package
installed and the run directory on a shared file system).

Nothing is lost when a sweep is interrupted: finished trials are skipped when the sweep
is started again, unfinished ones resume from their checkpoints (``misc train`` resumes a
run directory that holds one), and Ctrl-C or SIGTERM stops every running trial with a
checkpoint (the trials receive SIGTERM). A trial that fails is reported with the end of
its log and does not stop the others; trials that depend on it (``after``: a MISC-r run
needs its MISC run's estimator) are skipped.

Progress is one line, every ``interval`` seconds: trials done / running / waiting /
failed, env steps done, and an ETA from the running trials' rates. The results are
collected into ``RUNS/_sweep/results.json``.

Ray is an optional dependency: ``pip install ".[sweep]"``.
"""
from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

from misc.core.fsio import atomic_write_text

SWEEP_DIR = "_sweep"
DONE, PARTIAL, NEW = "done", "partial", "new"


def _ray():
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError('misc sweep needs Ray: pip install ".[sweep]" (or pip install "ray")'
                          ) from e
    return ray


@dataclass
class Trial:
    """One run of a sweep: its ``name`` (also its run directory's name), the TrainConfig
    fields that define it, and the names of the trials that must finish first."""

    name: str
    config: Dict[str, Any]
    after: Tuple[str, ...] = ()

    def run_dir(self, runs: Path) -> Path:
        return Path(runs) / self.name


# ------------------------------------------------------------------ describing sweeps
def _short_env(env_id: str) -> str:
    name = env_id.split("/")[-1]
    return name.split("-v")[0].lower().replace("fetch", "")


def _value_tag(v: Any) -> str:
    return str(v).replace("/", "_").replace(" ", "")


def grid(runs_common: Mapping[str, Any], axes: Mapping[str, Sequence[Any]],
         name: Optional[str] = None) -> List[Trial]:
    """Every combination of the ``axes`` (TrainConfig field -> values) over the common
    fields. Trial names: ``ENV-REWARD[-FIELD=VALUE...]-sSEED`` (only the axes that vary
    besides env, reward and seed are named)."""
    for k, vals in axes.items():
        if isinstance(vals, (str, bytes)) or not isinstance(vals, Sequence) or not vals:
            raise ValueError(f"sweep axis {k!r} needs a non-empty list of values, got {vals!r}")
    runs_common, axes = _new_field_names(runs_common), _new_field_names(axes, axis=True)
    keys = list(axes)
    trials = []
    for combo in itertools.product(*(axes[k] for k in keys)):
        cfg = dict(runs_common)
        cfg.update(dict(zip(keys, combo)))
        parts = []
        if "env_id" in cfg:
            parts.append(_short_env(str(cfg["env_id"])))
        parts.append(str(cfg.get("reward", "task")))
        for k, v in zip(keys, combo):
            if k not in ("env_id", "reward", "seed") and len(axes[k]) > 1:
                parts.append(f"{k.split('.')[-1]}={_value_tag(v)}")
        parts.append(f"s{cfg.get('seed', 0)}")
        trials.append(Trial(("" if name is None else f"{name}-") + "-".join(parts), cfg))
    names = [t.name for t in trials]
    if len(set(names)) != len(names):
        raise ValueError("sweep trials would share run directories: " + ", ".join(
            sorted({n for n in names if names.count(n) > 1})))
    return trials


def _new_field_names(fields: Mapping[str, Any], axis: bool = False) -> Dict[str, Any]:
    """``fields`` with the old TrainConfig field names renamed (``w_mi`` -> ``w_intrinsic``,
    ``mi.alpha`` -> ``intrinsic.alpha``: misc.configuration.config.LEGACY_FIELDS); a ValueError when a
    field is given under both names with different values (``axis``: at all)."""
    from misc.configuration.config import LEGACY_FIELDS

    out: Dict[str, Any] = {}
    given: Dict[str, str] = {}
    for key, value in fields.items():
        head, dot, rest = str(key).partition(".")
        new = LEGACY_FIELDS.get(head, head) + dot + rest
        if new in out and (axis or out[new] != value):
            raise ValueError(f"sweep fields {given[new]!r} and {key!r} name the same field "
                             f"{new!r} (w_mi and mi are the old names); give only {new!r}")
        out[new] = value
        given[new] = str(key)
    return out


def parse_set(items: Iterable[str]) -> Dict[str, List[Any]]:
    """``FIELD=V1,V2`` strings -> axes; values are read as YAML scalars (numbers, true,
    null) and a dotted field (``algo_kwargs.batch_size``) becomes a nested dict."""
    import yaml

    axes: Dict[str, List[Any]] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE[,VALUE...]")
        key, _, values = item.partition("=")
        key = key.strip().replace("-", "_")
        if not key or not values:
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE[,VALUE...]")
        axes[key] = [yaml.safe_load(v) for v in values.split(",")]
    return axes


def _nest(cfg: Mapping[str, Any]) -> Dict[str, Any]:
    """Dotted keys (``algo_kwargs.batch_size``) into nested dicts."""
    out: Dict[str, Any] = {}
    for k, v in cfg.items():
        node = out
        parts = k.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"sweep field {k!r}: {p!r} is not a settings dict")
        if isinstance(v, dict) and isinstance(node.get(parts[-1]), dict):
            node[parts[-1]].update(v)
        else:
            node[parts[-1]] = v
    return out


def trial_config(trial: Trial, runs: Path) -> Dict[str, Any]:
    """The trial's TrainConfig fields with its run directory, checked as ``misc train``
    checks them before it makes an env: unknown fields, types, ranges
    (``TrainConfig.from_dict``), then the choices and the settings of nested fields
    (``TrainConfig.resolve``: an unknown ``algo_kwargs`` name of the lean engine, ...).
    A ValueError names the trial once."""
    from misc.configuration.config import TrainConfig

    cfg = _nest(trial.config)
    cfg["run_dir"] = str(trial.run_dir(runs))
    prefix = f"sweep trial {trial.name}"
    try:
        TrainConfig.from_dict(cfg, source=prefix).resolve()
    except (TypeError, ValueError) as e:
        text = str(e)   # from_dict's errors already start with the source
        raise ValueError(text if text.startswith(prefix) else f"{prefix}: {text}") from None
    return cfg


# ------------------------------------------------------------------ trial status
def run_status(run_dir: Path) -> Tuple[str, int, Optional[int]]:
    """``(state, step, total_steps)`` of a run directory: ``done`` when its latest
    checkpoint has reached the run's total steps, ``partial`` when it holds a checkpoint
    short of that, ``new`` otherwise."""
    from misc.run import checkpoint as ck

    run_dir = Path(run_dir)
    total = None
    try:
        from misc.configuration.config import read_config_file  # safe, bounded, no anchors or aliases

        total = int(read_config_file(run_dir / ck.CONFIG_FILE).get("total_steps") or 0) or None
    except (OSError, ValueError, TypeError, AttributeError):
        pass
    latest = ck.latest_checkpoint(run_dir) if run_dir.is_dir() else None
    if latest is None:
        return NEW, 0, total
    try:
        step = int(ck.read_state(latest).get("step", 0))
    except (OSError, ValueError):
        return NEW, 0, total
    if total is not None and step >= total:
        return DONE, step, total
    return PARTIAL, step, total


def _eval_progress(run_dir: Path) -> Tuple[int, float]:
    """(last evaluated step, its wall time) from eval.csv; (0, 0.0) without rows."""
    import csv

    p = Path(run_dir) / "eval.csv"
    last = None
    try:
        with open(p, newline="") as f:
            for row in csv.DictReader(f):
                last = row
    except OSError:
        return 0, 0.0
    if not last:
        return 0, 0.0
    try:
        return int(float(last["step"])), float(last.get("wall_time") or 0.0)
    except (KeyError, ValueError):
        return 0, 0.0


def summarise_run(run_dir: Path) -> Dict[str, Any]:
    """Best and final success, last evaluated step and wall time of a finished run."""
    import csv
    import math

    rows = []
    try:
        with open(Path(run_dir) / "eval.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError:
        pass
    succ = []
    for r in rows:
        try:
            v = float(r["success_rate"])
        except (KeyError, ValueError):
            continue
        if math.isfinite(v):
            succ.append(v)
    out: Dict[str, Any] = {"evaluations": len(rows)}
    if succ:
        out.update(best_success=max(succ), final_success=succ[-1])
    if rows:
        out.update(last_step=int(float(rows[-1]["step"])),
                   wall_time=float(rows[-1].get("wall_time") or 0.0))
    return out


# ------------------------------------------------------------------ running
def _run_trial_process(name: str, cmd: List[str], log_path: str, env: Dict[str, str],
                       *deps: Dict[str, Any]) -> Dict[str, Any]:
    """Body of a trial's Ray task: run ``misc train`` as a child process, logging to
    ``log_path``. A dependency that did not finish skips the trial. Cancelling the task
    (Ctrl-C of the sweep) sends the child SIGTERM, so it stops with a checkpoint."""
    for d in deps:
        if d.get("status") != DONE:
            return {"name": name, "status": "skipped", "rc": None,
                    "why": f"needs trial {d.get('name')}, which {d.get('status')}"}
    start = time.time()
    with open(log_path, "ab") as log:
        log.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(cmd)}\n".encode())
        log.flush()
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
        try:
            rc = proc.wait()
        except BaseException:  # cancelled: let the run write its checkpoint, then go
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=600)
            except subprocess.TimeoutExpired:
                proc.kill()
            raise
    return {"name": name, "status": DONE if rc == 0 else "failed", "rc": rc,
            "seconds": time.time() - start}


def _tail(path: Path, n: int = 12) -> str:
    try:
        lines = Path(path).read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join(lines[-n:])


def _fmt_steps(n: int) -> str:
    if n >= 1_000_000:
        return f"{n / 1e6:.2f}M"
    if n >= 10_000:
        return f"{n / 1e3:.0f}k"
    return str(int(n))


def _fmt_eta(seconds: Optional[float]) -> str:
    if seconds is None or seconds != seconds or seconds == float("inf"):
        return "?"
    s = int(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


@dataclass
class SweepResult:
    """What a sweep did, per trial: ``status`` (done, failed, skipped, or done before
    this sweep started: ``existing``), ``rc``, ``run_dir`` and the run's summary."""

    trials: Dict[str, Dict[str, Any]] = field(default_factory=dict)

    @property
    def failed(self) -> List[str]:
        return [k for k, v in self.trials.items() if v["status"] in ("failed", "skipped")]


def run_sweep(trials: Sequence[Trial], runs, *, cpus: Optional[int] = None,
              address: Optional[str] = None, threads: int = 1, interval: float = 60.0,
              dry_run: bool = False, print_fn=print) -> SweepResult:
    """Run ``trials`` (skipping those already done) on Ray and collect their results.

    ``threads``: torch threads per trial, also the CPUs each trial reserves. ``cpus``:
    the CPUs of a local Ray instance (default: all cores). ``address``: an existing Ray
    cluster instead. ``dry_run``: only print what would run."""
    runs = Path(runs)
    names = [t.name for t in trials]
    if len(set(names)) != len(names):
        raise ValueError("two sweep trials have the same name (and run directory)")
    by_name = {t.name: t for t in trials}
    for t in trials:
        for a in t.after:
            if a not in by_name:
                raise ValueError(f"sweep trial {t.name} waits for {a!r}, which is not a trial "
                                 "of this sweep")
    if int(threads) < 1:
        raise ValueError(f"threads per trial must be >= 1, got {threads}")
    configs = {t.name: trial_config(t, runs) for t in trials}  # bad fields: before Ray
    for cfg in configs.values():
        cfg.setdefault("torch_threads", int(threads))
    status = {t.name: run_status(t.run_dir(runs)) for t in trials}
    result = SweepResult()
    todo = [t for t in _ordered(trials) if status[t.name][0] != DONE]
    for t in trials:
        if status[t.name][0] == DONE:
            result.trials[t.name] = {"status": "existing", "rc": 0,
                                     "run_dir": str(t.run_dir(runs)),
                                     **summarise_run(t.run_dir(runs))}
    print_fn(f"sweep: {len(trials)} trials in {runs}: {len(trials) - len(todo)} done already, "
             f"{sum(status[t.name][0] == PARTIAL for t in todo)} to resume, "
             f"{sum(status[t.name][0] == NEW for t in todo)} to start")
    for t in trials:
        state, step, total = status[t.name]
        extra = f" (after {', '.join(t.after)})" if t.after else ""
        where = f"{step}/{total}" if total else str(step)
        print_fn(f"  {t.name:40s} {state:8s} {where}{extra}")
    if dry_run or not todo:
        _write_results(runs, result)
        return result

    meta = runs / SWEEP_DIR
    meta.mkdir(parents=True, exist_ok=True)
    import yaml

    ray = _ray()
    started_here = False
    if not ray.is_initialized():
        kw: Dict[str, Any] = dict(include_dashboard=False, log_to_driver=False,
                                  configure_logging=False)
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=int(cpus or os.cpu_count() or 1), **kw)
        started_here = True
    remote = ray.remote(num_cpus=int(threads), max_retries=0)(_run_trial_process)
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    refs: Dict[str, Any] = {}
    done_marker = {"status": DONE}
    for t in todo:
        cfg_path = meta / f"{t.name}.yaml"
        atomic_write_text(cfg_path, yaml.safe_dump(configs[t.name], sort_keys=False))
        cmd = [sys.executable, "-m", "misc.commands.cli", "train", "--config", str(cfg_path),
               "--no-progress", "--no-report"]
        deps = [refs[a] if a in refs else dict(done_marker, name=a) for a in t.after]
        refs[t.name] = remote.remote(t.name, cmd, str(meta / f"{t.name}.log"), env, *deps)
    pending = {refs[t.name]: t.name for t in todo}
    slots = max(1, int(ray.cluster_resources().get("CPU", 1)) // int(threads))
    start = time.time()
    old_term = _sigterm_as_interrupt()
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=float(interval))
            for ref in ready:
                name = pending.pop(ref)
                try:
                    out = ray.get(ref)
                except Exception as e:  # the task itself broke (a lost node, ...)
                    out = {"status": "failed", "rc": None, "why": f"{type(e).__name__}: {e}"}
                out["name"] = name
                rd = by_name[name].run_dir(runs)
                result.trials[name] = {**out, "run_dir": str(rd), **summarise_run(rd)}
                if out["status"] == DONE:
                    print_fn(f"sweep: {name} finished ({_fmt_eta(out.get('seconds'))})")
                elif out["status"] == "skipped":
                    print_fn(f"sweep: {name} skipped: {out.get('why')}")
                else:
                    print_fn(f"sweep: {name} FAILED (exit {out.get('rc')}); log "
                             f"{meta / (name + '.log')}:\n{_tail(meta / (name + '.log'))}")
            print_fn(_progress_line(trials, result, runs, start, slots))
    except KeyboardInterrupt:
        print_fn("sweep: interrupted; stopping the running trials with a checkpoint "
                 "(run the same command to resume)")
        for ref in pending:
            ray.cancel(ref, force=False)
        for ref in pending:
            try:
                ray.get(ref, timeout=660)
            except Exception:
                pass
        raise
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        _write_results(runs, result)
        if started_here:
            ray.shutdown()
    return result


def _sigterm_as_interrupt():
    """In the main thread: SIGTERM raises KeyboardInterrupt (so a sweep stopped by a job
    system stops its trials with checkpoints too). Returns the old handler or None."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, handler)


def _ordered(trials: Sequence[Trial]) -> List[Trial]:
    """Trials with every trial after the ones it waits for (ValueError on a cycle)."""
    by_name = {t.name: t for t in trials}
    out: List[Trial] = []
    seen: Dict[str, int] = {}

    def visit(t: Trial) -> None:
        if seen.get(t.name) == 2:
            return
        if seen.get(t.name) == 1:
            raise ValueError(f"sweep trials wait for each other in a cycle at {t.name}")
        seen[t.name] = 1
        for a in t.after:
            visit(by_name[a])
        seen[t.name] = 2
        out.append(t)

    for t in trials:
        visit(t)
    return out


def _progress_line(trials, result: SweepResult, runs: Path, start: float, slots: int) -> str:
    """Trials done / running / waiting / failed, env steps, and an ETA: the steps left
    over the mean rate of the trials with an evaluation, times the trials that can run
    at once. A trial counts as running while its log grows (it logs at least every
    minute)."""
    finished = {k for k, v in result.trials.items() if v["status"] in (DONE, "existing")}
    failed = {k for k, v in result.trials.items() if v["status"] in ("failed", "skipped")}
    meta = Path(runs) / SWEEP_DIR
    steps_done = steps_total = 0
    rates = []
    running = 0
    now = time.time()
    for t in trials:
        _, step, total = run_status(t.run_dir(runs))
        total = total or int(t.config.get("total_steps") or 0)
        ev_step, wall = _eval_progress(t.run_dir(runs))
        step = max(step, ev_step)
        if t.name in finished:
            step = total or step
        elif t.name not in failed:
            if ev_step and wall > 0:
                rates.append(ev_step / wall)
            try:
                if now - (meta / f"{t.name}.log").stat().st_mtime < 180:
                    running += 1
            except OSError:
                pass
        steps_done += min(step, total) if total else step
        steps_total += total
    unfinished = len(trials) - len(finished) - len(failed)
    waiting = unfinished - running
    eta = None
    if rates and unfinished:
        eta = (steps_total - steps_done) / (sum(rates) / len(rates) * min(slots, unfinished))
    return (f"sweep: {len(finished)} done, {running} running, {waiting} waiting, "
            f"{len(failed)} failed; {_fmt_steps(steps_done)}/{_fmt_steps(steps_total)} steps; "
            f"elapsed {_fmt_eta(time.time() - start)}, ETA {_fmt_eta(eta)}")


def _write_results(runs: Path, result: SweepResult) -> None:
    meta = Path(runs) / SWEEP_DIR
    meta.mkdir(parents=True, exist_ok=True)
    path = meta / "results.json"
    old = {}
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        pass
    old.update(result.trials)
    atomic_write_text(path, json.dumps(old, indent=1, default=str))


__all__ = ["Trial", "grid", "parse_set", "run_sweep", "run_status", "summarise_run",
           "SweepResult", "trial_config"]
