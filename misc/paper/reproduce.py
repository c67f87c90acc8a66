"""One command per table and figure of the paper: ``misc reproduce NAME``.

Each experiment is a list of rows (a method, its reward mode, the paper's figure), run
for ``--seeds`` seeds at the paper's budget (``--quick``: a small budget that finishes
in minutes, for a first look and for the tests). ``misc reproduce NAME`` lists the runs,
skips the ones that are already finished, runs the rest as a sweep (:mod:`misc.paper.sweep`,
on Ray), then writes the table (and a figure) beside the paper's numbers, into
``report/`` of the runs folder (``RUNS/report/NAME.md``; without ``--runs``
``runs/reproduce/report/NAME.md``), or into ``--results DIR`` (``--out``).

Statistics per row, over seeds: the interquartile mean with a 95% stratified-bootstrap
interval (``rliable``), and mean +- std as the paper reports them, of the best and of the
final evaluation of each run (the paper reports the best mean success over training).
A row whose method does not exist in this install is listed as such, not run.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from misc.core.fsio import atomic_write_text
from misc.paper.sweep import Trial

FETCH_PUSH = "bullet_envs/FetchPush-v0"
FETCH_PNP = "bullet_envs/FetchPickAndPlace-v0"
PLAYGROUND = "bullet_envs/PlayGround-v0"


@dataclass(frozen=True)
class Row:
    """One method of a table: ``key`` (unique in the experiment, names its runs), a
    ``label``, its reward mode, the paper's figure (percent, or None), the row whose run
    of the same seed it loads (``needs``, into ``source_field``), and extra config."""

    key: str
    label: str
    reward: str
    paper: Optional[float] = None
    needs: Optional[str] = None
    source_field: str = "estimator_from"
    env_id: Optional[str] = None        # default: the experiment's
    config: Tuple[Tuple[str, Any], ...] = ()
    scored: bool = True                 # False: a pre-training row, listed but not compared


@dataclass(frozen=True)
class Experiment:
    name: str
    summary: str
    env_id: str
    algo: str
    rows: Tuple[Row, ...]
    metric: str = "success_rate"
    quick_steps: int = 9_600
    quick_eval_every: int = 3_200
    quick_eval_episodes: int = 10
    paper_note: str = ""
    base: Tuple[Tuple[str, Any], ...] = field(default=())


def _fetch_table(name: str, env_id: str, figures: Dict[str, Optional[float]],
                 summary: str) -> Experiment:
    return Experiment(name, summary, env_id, "ddpg", (
        Row("task", "DDPG, task reward", "task", figures.get("task")),
        Row("misc", "MISC pre-training (MI reward only)", "misc", None, scored=False),
        Row("miscr", "Task-r + MISC", "misc-r", figures.get("misc-r"), needs="misc"),
        Row("discern", "DISCERN", "discern", figures.get("discern")),
        Row("rdiscern", "R + DISCERN", "r+discern", figures.get("r+discern")),
        Row("rdiscernmisc", "R + DISCERN + MISC", "misc+discern", figures.get("misc+discern")),
    ), paper_note="The paper reports the best mean success rate over training, over 5 "
                  "seeds (DDPG without HER, the original's schedule).")


EXPERIMENTS: Dict[str, Experiment] = {e.name: e for e in (
    _fetch_table("push-table", FETCH_PUSH,
                 {"task": 11.65, "misc-r": 94.9, "discern": 7.94, "r+discern": 21.15,
                  "misc+discern": 95.15},
                 "FetchPush success: DDPG, MISC pre-training, Task-r + MISC, DISCERN rows"),
    _fetch_table("pickandplace-table", FETCH_PNP,
                 {"task": 4.21, "misc-r": 50.0, "discern": 4.23, "r+discern": 4.28,
                  "misc+discern": 48.91},
                 "FetchPickAndPlace success: the same rows (paper: Task-r + MISC about 50%)"),
    Experiment("variants", "MISC-f / -p / -r against DIAYN, PER and VIME on FetchPush",
               FETCH_PUSH, "ddpg", (
                   Row("misc", "MISC pre-training", "misc", scored=False),
                   Row("miscf", "MISC-f", "misc-f", needs="misc", source_field="policy_from"),
                   Row("diayn", "DIAYN pre-training", "diayn", scored=False),
                   # DIAYN-init: the task reward from a DIAYN run's networks, the skill
                   # input fixed to the skill with the highest task reward (misc.run.skills)
                   Row("diaynf", "DIAYN-init", "diayn-f", needs="diayn",
                       source_field="policy_from"),
                   Row("miscr", "MISC-r", "misc-r", needs="misc"),
                   Row("vime", "VIME (task reward + information gain)", "vime",
                       config=(("w_task", 1.0), ("zero_goals", False))),
                   Row("miscp", "MISC-p", "misc-p", needs="misc"),
                   Row("per", "PER", "per"),
                   Row("task", "DDPG, task reward", "task"),
               ), paper_note="The paper's variants figure pairs MISC-f with DIAYN-init "
                             "(networks initialised by DIAYN), MISC-r with VIME and MISC-p "
                             "with PER on each task; its numbers are read off a plot, so "
                             "none are quoted here."),
    Experiment("transfer", "MISC-t: FetchPush with the frozen estimator of a FetchPickAndPlace "
                           "MISC run", FETCH_PUSH, "ddpg", (
                   Row("pnpmisc", "MISC pre-training on FetchPickAndPlace", "misc",
                       env_id=FETCH_PNP, scored=False),
                   Row("misct", "MISC-t (estimator from PickAndPlace)", "misc-t",
                       needs="pnpmisc"),
                   Row("task", "DDPG, task reward", "task"),
               ), paper_note="The paper reports MISC-t learning Push and Slide with an "
                             "estimator transferred from PickAndPlace (a figure, no table)."),
    Experiment("navigation", "PlayGround navigation, PPO with one intrinsic reward only; "
                             "mean task reward per evaluation", PLAYGROUND, "ppo", (
                   Row("misc", "MISC", "misc"),
                   Row("empowerment", "empowerment I(A; ball_pos)", "empowerment",
                       config=(("intrinsic", {"state": "ball_pos"}),)),
                   Row("icm", "ICM", "icm"),
               ), metric="mean_task_reward", quick_steps=3_072, quick_eval_every=1_536,
               quick_eval_episodes=3,
               paper_note="The paper's ordering: MISC > empowerment > ICM (a figure)."),
)}


#: the paper's analyses (misc.paper.analyses): name -> what it does; mi-before-after and
#: mi-trajectory need a trained MISC run (``--from-run``; default: the MISC pre-training
#: run of seed 0 of pickandplace-table, trained first if it is missing)
ANALYSES: Dict[str, str] = {
    "controllable-states": "MI(action; each named state slice) from random rollouts on "
                           "FetchPickAndPlace (misc discover)",
    "mi-before-after": "MI of state pairs under a random policy and under a trained MISC "
                       "policy",
    "mi-trajectory": "the MI reward along one episode of a trained MISC policy, under "
                     "frames of the episode",
    "wheel-balance": "heading drift and path straightness on PlayGround of a PPO policy "
                     "trained with the MI reward of right_wheel:left_wheel only, against a "
                     "task-reward policy and a random policy (--from-run: the MI run, "
                     "--baseline-run: the task run; without them, the random policy only)",
    "two-ball": "contacts with each ball on PlayGroundTwoBalls of a policy trained with "
                "robot_pos:ball_pos+blue_ball_pos, against MISC on the red ball only and a "
                "random policy (--from-run: the two-ball run, --baseline-run: the one-ball "
                "run; without them, the random policy only)",
}


def names() -> List[str]:
    return sorted(EXPERIMENTS) + sorted(ANALYSES)


def get(name: str) -> Experiment:
    if name not in EXPERIMENTS:
        if name in ANALYSES:
            raise ValueError(f"{name!r} is an analysis, not a table of runs")
        raise ValueError(f"unknown experiment {name!r}; choose one of {', '.join(names())}")
    return EXPERIMENTS[name]


def default_results(runs: Optional[str]) -> Path:
    """Where the reports go without ``--results``: ``report/`` in the runs folder the user
    gave (``--runs``), else ``runs/reproduce/report`` (beside the default runs folders
    ``runs/reproduce/NAME``), never into the source tree or the working directory itself."""
    return (Path(runs) if runs else Path("runs") / "reproduce") / "report"


def available(row: Row) -> bool:
    from misc.configuration.modes import mode_names

    return row.reward in mode_names()


def trials(exp: Experiment, runs: Path, seeds: Sequence[int], quick: bool = False
           ) -> Tuple[List[Trial], List[Row]]:
    """The sweep of ``exp`` and the rows left out (their method does not exist here)."""
    missing = [r for r in exp.rows if not available(r)]
    keep = {r.key for r in exp.rows if available(r)}
    # a row whose source row is missing cannot run either
    for r in exp.rows:
        if r.key in keep and r.needs is not None and r.needs not in keep:
            keep.discard(r.key)
            missing.append(r)
    out = []
    for r in exp.rows:
        if r.key not in keep:
            continue
        for s in seeds:
            cfg: Dict[str, Any] = {"env_id": r.env_id or exp.env_id, "algo": exp.algo,
                                   "reward": r.reward, "preset": "paper", "seed": int(s)}
            cfg.update(dict(exp.base))
            cfg.update(dict(r.config))
            if quick:
                cfg.update(total_steps=exp.quick_steps, eval_every=exp.quick_eval_every,
                           eval_episodes=exp.quick_eval_episodes, checkpoint_every=0)
            after: Tuple[str, ...] = ()
            if r.needs is not None:
                src = f"{r.needs}-s{s}"
                cfg[r.source_field] = str(Path(runs) / src)
                after = (src,)
            out.append(Trial(f"{r.key}-s{s}", cfg, after))
    return out, missing


def _scores(exp: Experiment, runs: Path, row: Row, seeds) -> Dict[str, List[float]]:
    from misc.paper.sweep import DONE, run_status, summarise_run

    best, final, steps = [], [], []
    for s in seeds:
        rd = Path(runs) / f"{row.key}-s{s}"
        if run_status(rd)[0] != DONE:
            continue
        sm = _metric_summary(rd, exp.metric) if exp.metric != "success_rate" else summarise_run(rd)
        if "best_success" not in sm:
            continue
        best.append(sm["best_success"])
        final.append(sm["final_success"])
        steps.append(sm.get("last_step", 0))
    return {"best": best, "final": final, "steps": steps}


def _metric_summary(run_dir: Path, metric: str) -> Dict[str, Any]:
    """Like summarise_run, for another eval.csv column (the names keep 'success')."""
    import csv
    import math

    with open(Path(run_dir) / "eval.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    vals = []
    for r in rows:
        try:
            v = float(r[metric])
        except (KeyError, ValueError):
            continue
        if math.isfinite(v):
            vals.append(v)
    if not vals:
        return {}
    return {"best_success": max(vals), "final_success": vals[-1],
            "last_step": int(float(rows[-1]["step"]))}


def write_report(exp: Experiment, runs: Path, seeds: Sequence[int], out_md: Path,
                 quick: bool, missing: Sequence[Row], command: str, reps: int = 2000) -> Path:
    """The table (markdown) and a figure of the finished runs of ``exp``."""
    from misc.paper.stats import aggregate, fmt_aggregate, fmt_pct

    out_md = Path(out_md)
    out_md.parent.mkdir(parents=True, exist_ok=True)
    pct = exp.metric == "success_rate"
    scored = {}
    lines = [f"# {exp.name}{' (quick budget)' if quick else ''}", "", exp.summary + ".", "",
             f"Command: `{command}`", "",
             f"Runs in `{runs}`; {len(list(seeds))} seed(s) per row. "
             "IQM: interquartile mean over seeds with a 95% stratified-bootstrap interval "
             "(rliable); mean +- std (ddof 1) beside it. Best: the best evaluation of a run; "
             "final: its last.", ""]
    if quick:
        lines += ["**Quick budget**: a few thousand steps per run, far from the paper's; "
                  "these figures only show that the pipeline works.", ""]
    metric_name = "success" if pct else exp.metric
    lines += [f"| method | runs | steps | best {metric_name}: IQM [95% CI] | mean +- std | "
              f"final {metric_name}: IQM [95% CI] | mean +- std | paper |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    data = {r.key: _scores(exp, runs, r, seeds) for r in exp.rows}
    agg_best = aggregate({k: v["best"] for k, v in data.items() if v["best"]}, reps=reps) \
        if pct else {}
    agg_final = aggregate({k: v["final"] for k, v in data.items() if v["final"]}, reps=reps) \
        if pct else {}
    for r in exp.rows:
        d = data[r.key]
        paper = "-" if r.paper is None else f"{r.paper:g}%"
        if r in missing:
            lines.append(f"| {r.label} | - | - | not available in this install "
                         f"(reward `{r.reward}`) | | | | {paper} |")
            continue
        if not d["best"]:
            lines.append(f"| {r.label} | 0 | - | - | - | - | - | {paper} |")
            continue
        steps = f"{max(d['steps']) / 1e6:.2f} M" if max(d["steps"]) >= 1e5 else str(max(d["steps"]))
        if pct:
            bi, bm = fmt_aggregate(agg_best.get(r.key))
            fi, fm = fmt_aggregate(agg_final.get(r.key))
            if r.scored:
                scored[r.key] = d["final"]
        else:
            import numpy as np

            def ms(v):
                v = np.asarray(v, float)
                return f"{v.mean():.3g}" + (f" +- {v.std(ddof=1):.3g}" if len(v) > 1 else "")
            bi, bm, fi, fm = "-", ms(d["best"]), "-", ms(d["final"])
        lines.append(f"| {r.label} | {len(d['best'])} | {steps} | {bi} | {bm} | {fi} | {fm} "
                     f"| {paper} |")
    if exp.paper_note:
        lines += ["", exp.paper_note]
    fig = out_md.with_suffix(".png")
    groups = [(r.label, [str(Path(runs) / f"{r.key}-s{s}") for s in seeds])
              for r in exp.rows if data[r.key]["best"]]
    if groups:
        from misc.paper.plot import plot_runs

        pats, labels = [], []
        for label, dirs in groups:
            for d in dirs:
                if (Path(d) / "eval.csv").is_file():
                    pats.append(d)
                    labels.append(label)
        plot_runs(pats, fig, metrics=[exp.metric], labels=labels, title=exp.name)
        lines += ["", f"![{exp.name}]({fig.name})"]
    if pct and scored:
        from misc.paper.stats import performance_profiles, plot_profiles
        import numpy as np

        taus = np.linspace(0, 1, 21)
        prof = performance_profiles(scored, taus, reps=reps)
        labels = {r.key: r.label for r in exp.rows}
        pfig = out_md.with_name(out_md.stem + "_profile.png")
        plot_profiles({labels[k]: v for k, v in prof.items()}, taus, pfig,
                      xlabel="final success rate threshold")
        lines += ["", "Performance profile of the final success (fraction of runs above "
                      "each threshold, 95% bootstrap band):", "",
                  f"![profile]({pfig.name})"]
    _ = fmt_pct
    atomic_write_text(out_md, "\n".join(lines) + "\n")
    return out_md


def reproduce(name: str, *, quick: bool = False, seeds: Optional[int] = None,
              runs: Optional[str] = None, results: Optional[str] = None,
              dry_run: bool = False, cpus: Optional[int] = None,
              address: Optional[str] = None, threads: int = 1, interval: float = 60.0,
              command: str = "", from_run: Optional[str] = None,
              baseline_run: Optional[str] = None, print_fn=print) -> Optional[Path]:
    """Run experiment ``name`` (skipping finished runs) and write its report; returns the
    report's path (None for a dry run). ``name`` may also be one of :data:`ANALYSES`
    (``from_run`` / ``baseline_run``: the runs an analysis reads)."""
    from misc.paper.sweep import run_sweep

    if name in ANALYSES:
        return analysis(name, quick=quick, from_run=from_run, runs=runs, results=results,
                        dry_run=dry_run, cpus=cpus, address=address, threads=threads,
                        interval=interval, command=command, baseline_run=baseline_run,
                        print_fn=print_fn)
    if baseline_run is not None:
        raise ValueError(f"--baseline-run is for the analyses wheel-balance and two-ball, "
                         f"not {name!r}")
    exp = get(name)
    n = int(seeds if seeds is not None else (2 if quick else 5))
    if n < 1:
        raise ValueError(f"--seeds must be >= 1, got {n}")
    tag = f"{name}-quick" if quick else name
    runs_p = Path(runs) if runs else Path("runs") / "reproduce" / tag
    results_p = Path(results) if results else default_results(runs)
    seed_list = list(range(n))
    ts, missing = trials(exp, runs_p, seed_list, quick=quick)
    for r in missing:
        print_fn(f"reproduce {name}: row {r.label!r} left out: reward {r.reward!r} is not "
                 "available in this install")
    if ts:
        res = run_sweep(ts, runs_p, cpus=cpus, address=address, threads=threads,
                        interval=interval, dry_run=dry_run, print_fn=print_fn)
        if res.failed:
            print_fn(f"reproduce {name}: {len(res.failed)} run(s) failed or were skipped: "
                     f"{', '.join(res.failed)}; the report holds the finished ones")
    if dry_run:
        return None
    out = write_report(exp, runs_p, seed_list, results_p / f"{tag}.md", quick, missing,
                       command or f"misc reproduce {name}{' --quick' if quick else ''} "
                                   f"--seeds {n}")
    print_fn(f"reproduce {name}: {out}")
    return out


def _source_run(quick: bool, from_run: Optional[str], runs: Optional[str], dry_run: bool,
                **sweep_kw) -> Optional[Path]:
    """The trained MISC run an analysis reads: ``from_run``, else seed 0 of the
    pickandplace-table's MISC pre-training (run first if it is not finished)."""
    from misc.paper.sweep import DONE, run_sweep, run_status

    if from_run is not None:
        p = Path(from_run)
        if not p.is_dir():
            raise FileNotFoundError(f"--from-run {p}: no such run directory")
        return p
    exp = get("pickandplace-table")
    tag = f"{exp.name}-quick" if quick else exp.name
    runs_p = Path(runs) if runs else Path("runs") / "reproduce" / tag
    ts, _ = trials(exp, runs_p, [0], quick=quick)
    src = [t for t in ts if t.name == "misc-s0"]
    if run_status(src[0].run_dir(runs_p))[0] != DONE or dry_run:
        run_sweep(src, runs_p, dry_run=dry_run, **sweep_kw)
    return None if dry_run else src[0].run_dir(runs_p)


def analysis(name: str, *, quick: bool = False, from_run: Optional[str] = None,
             runs: Optional[str] = None, results: Optional[str] = None, dry_run: bool = False,
             cpus: Optional[int] = None, address: Optional[str] = None, threads: int = 1,
             interval: float = 60.0, command: str = "", baseline_run: Optional[str] = None,
             print_fn=print) -> Optional[Path]:
    """One of the paper's analyses (:data:`ANALYSES`), written to ``results/NAME.md``
    (``--quick``: a small budget, ``NAME-quick.md``; ``results`` by default
    :func:`default_results` of ``runs``).

    ``baseline_run``: the run an analysis compares with (wheel-balance: a task-reward
    run on PlayGround-v0; two-ball: MISC on the red ball only, on PlayGroundTwoBalls-v0)."""
    from misc.paper import analyses as an

    if name not in ANALYSES:
        raise ValueError(f"unknown analysis {name!r}; choose one of {', '.join(ANALYSES)}")
    tag = f"{name}-quick" if quick else name
    results_p = Path(results) if results else default_results(runs)
    out_md = results_p / f"{tag}.md"
    command = command or f"misc reproduce {name}{' --quick' if quick else ''}"
    lines = [f"# {name}{' (quick budget)' if quick else ''}", "", ANALYSES[name] + ".", "",
             f"Command: `{command}`", ""]
    if baseline_run is not None and name not in ("wheel-balance", "two-ball"):
        raise ValueError(f"--baseline-run is for wheel-balance and two-ball, not {name!r}")
    if name == "controllable-states":
        if dry_run:
            print_fn(f"reproduce {name}: random rollouts on {an.DEFAULT_ENV}, one estimator "
                     "per state slice")
            return None
        rows = an.controllable_states(episodes=12 if quick else 200,
                                      steps_per_estimate=40 if quick else 500, progress=True)
        sug = an.suggest_objective(rows)
        lines += [an.to_markdown(rows), "", f"Suggested objective: `{sug.spec}`. "
                  f"{sug.reasoning}"]
    elif name in ("wheel-balance", "two-ball"):
        for flag, d in (("--from-run", from_run), ("--baseline-run", baseline_run)):
            if d is not None and not Path(d).is_dir():
                raise FileNotFoundError(f"{flag} {d}: no such run directory")
        if dry_run:
            return None
        episodes = 3 if quick else 20
        if name == "wheel-balance":
            rows = an.wheel_balance(from_run, episodes=episodes, task_run_dir=baseline_run)
            lines += [an.wheel_balance_markdown(rows)]
        else:
            rows = an.two_ball(from_run, baseline_run, episodes=episodes)
            lines += [an.two_ball_markdown(rows)]
        if from_run is None and baseline_run is None:
            lines += ["", "No trained run given (--from-run, --baseline-run): the random "
                      "policy only."]
    else:
        run = _source_run(quick, from_run, runs, dry_run, cpus=cpus, address=address,
                          threads=threads, interval=interval, print_fn=print_fn)
        if dry_run:
            return None
        lines += [f"Trained run: `{run}`.", ""]
        if name == "mi-before-after":
            rows = an.mi_before_after(run, episodes=12 if quick else 100,
                                      steps=40 if quick else 300)
            lines += [an.before_after_markdown(rows)]
        else:
            out_md.parent.mkdir(parents=True, exist_ok=True)
            png = out_md.with_suffix(".png")
            tr = an.mi_trajectory(run, png)
            import numpy as np

            r = np.asarray(tr.rewards, dtype=float)
            lines += [f"MI reward per step: mean {r.mean():.3f}, max {r.max():.3f} at step "
                      f"{int(r.argmax())}; task success at the last step: {bool(tr.success)}.",
                      "", f"![{name}]({png.name})"]
    out_md.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_md, "\n".join(lines) + "\n")
    print_fn(f"reproduce {name}: {out_md}")
    return out_md


__all__ = ["ANALYSES", "analysis", "EXPERIMENTS", "Experiment", "Row", "reproduce", "trials", "write_report", "names",
           "get", "default_results"]
