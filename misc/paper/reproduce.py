"""One command per table and figure of the paper: ``misc reproduce NAME``.

Each experiment is a list of rows (a method, its reward mode, the paper's figure), run
for ``--seeds`` seeds at the paper's budget (``--quick``: a small budget that finishes
in minutes, for a first look and for the tests). A table is a campaign that may take
several sittings (:mod:`misc.paper.campaign`): ``misc reproduce NAME --results DIR``
keeps its trials in ``DIR/NAME/`` (``DIR/NAME-quick/``), skips the finished ones, resumes
the interrupted ones from their checkpoints, starts the missing ones (``--rows``,
``--seeds``, ``--max-trials``: only some; ``--jobs``: how many at once; two processes on
one folder never take the same trial), records who ran each trial on which code, then
rebuilds the report ``DIR/NAME.md`` (and figures) from every finished trial in
``DIR/NAME/``. Without ``--results`` the folder is ``runs/reproduce``.

Statistics per row, over seeds (:func:`misc.paper.stats.summarise`): one seed, its
value; 2-4 seeds, each seed's value, the mean, its 95% Student-t interval and the range;
5 seeds or more, the interquartile mean with a 95% stratified-bootstrap interval
(``rliable``) and mean +- std; of the best and of the final evaluation of each run (the
paper reports the best mean success over training). A row whose method does not exist in
this install is listed as such, not run.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from misc.core.fsio import atomic_write_text
from misc.paper.sweep import Trial

FETCH_PUSH = "bullet_envs/FetchPush-v1"
FETCH_PNP = "bullet_envs/FetchPickAndPlace-v1"
PLAYGROUND = "bullet_envs/PlayGround-v1"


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


#: the campaign folder without ``--results``: the trials of NAME in ``runs/reproduce/NAME``,
#: its report ``runs/reproduce/NAME.md`` (never the source tree or the working directory)
DEFAULT_RESULTS = Path("runs") / "reproduce"


def campaign_paths(name: str, quick: bool = False, runs: Optional[str] = None,
                   results: Optional[str] = None, out: Optional[str] = None
                   ) -> Tuple[Path, Path]:
    """``(trials folder, report folder)`` of table or analysis ``name``.

    ``results``: the campaign folder (default :data:`DEFAULT_RESULTS`): trials in
    ``RESULTS/NAME[-quick]/``, the report ``RESULTS/NAME[-quick].md``, so one folder holds
    every table of a campaign. ``runs`` (the older flag): the trials folder itself, the
    report in ``RUNS/report/`` unless ``results`` says where. ``out``: the report's folder
    only."""
    tag = f"{name}-quick" if quick else name
    root = Path(results) if results else DEFAULT_RESULTS
    trials_dir = Path(runs) if runs else root / tag
    if out:
        report_dir = Path(out)
    elif results or not runs:
        report_dir = root
    else:
        report_dir = Path(runs) / "report"
    return trials_dir, report_dir


def default_results(runs: Optional[str]) -> Path:
    """Where the reports go without ``--results``: ``report/`` in the runs folder the user
    gave (``--runs``), else :data:`DEFAULT_RESULTS`."""
    return campaign_paths("", runs=runs)[1]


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
                # the fresh episodes shrink with the held-out ones (the paper preset: 320)
                from misc.core.presets import PRESETS

                fresh = PRESETS["paper"]["by_algo"].get(exp.algo, {}).get("eval_fresh_episodes", 0)
                cfg.update(total_steps=exp.quick_steps, eval_every=exp.quick_eval_every,
                           eval_episodes=exp.quick_eval_episodes,
                           eval_fresh_episodes=min(fresh, exp.quick_eval_episodes),
                           checkpoint_every=0)
            after: Tuple[str, ...] = ()
            if r.needs is not None:
                src = f"{r.needs}-s{s}"
                cfg[r.source_field] = str(Path(runs) / src)
                after = (src,)
            out.append(Trial(f"{r.key}-s{s}", cfg, after))
    return out, missing


def _scores(exp: Experiment, runs: Path, row: Row,
            seeds: Optional[Sequence[int]] = None) -> Dict[str, List[Any]]:
    """Best and final scores and last steps of the finished trials of ``row`` in ``runs``:
    every seed found there (``seeds``: only those), in seed order."""
    from misc.paper.campaign import finished_trials
    from misc.paper.sweep import summarise_run

    found = sorted(seed for key, seed in finished_trials(runs).values() if key == row.key)
    if seeds is not None:
        found = [s for s in found if s in set(int(x) for x in seeds)]
    best, final, steps, used = [], [], [], []
    for s in found:
        rd = Path(runs) / f"{row.key}-s{s}"
        sm = _metric_summary(rd, exp.metric) if exp.metric != "success_rate" else summarise_run(rd)
        if "best_success" not in sm:
            continue
        best.append(sm["best_success"])
        final.append(sm["final_success"])
        steps.append(sm.get("last_step", 0))
        used.append(s)
    return {"best": best, "final": final, "steps": steps, "seeds": used}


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


def write_report(exp: Experiment, runs: Path, seeds: Optional[Sequence[int]], out_md: Path,
                 quick: bool, missing: Sequence[Row], command: str, reps: int = 2000) -> Path:
    """The table (markdown) and figures of the finished trials of ``exp`` in ``runs``
    (every seed found there; ``seeds``: only those), with the list of the trials' records
    (:func:`misc.paper.campaign.provenance_markdown`). Each cell is
    :func:`misc.paper.stats.summarise` of the row's per-seed values."""
    from misc.paper.campaign import provenance_markdown
    from misc.paper.stats import MIN_BOOTSTRAP_SEEDS, summarise, summary_legend
    from misc.paper.sweep import PARTIAL, run_status

    out_md = Path(out_md)
    out_md.parent.mkdir(parents=True, exist_ok=True)
    pct = exp.metric == "success_rate"
    bounds = (0.0, 1.0) if pct else None
    data = {r.key: _scores(exp, runs, r, seeds) for r in exp.rows}
    counts = sorted({len(d["best"]) for d in data.values() if d["best"]})
    seeds_text = ("no finished trials yet" if not counts else
                  f"{counts[0]} seed(s) per row" if len(counts) == 1 else
                  f"{counts[0]}-{counts[-1]} seeds per row")
    lines = [f"# {exp.name}{' (quick budget)' if quick else ''}", "", exp.summary + ".", "",
             f"Command: `{command}`", "",
             f"Trials in `{runs}`: every finished one, {seeds_text}. Best: the best "
             "evaluation of a run; final: its last. " + summary_legend(pct), ""]
    if quick:
        lines += ["**Quick budget**: a few thousand steps per run, far from the paper's; "
                  "these figures only show that the pipeline works.", ""]
    metric_name = "success" if pct else exp.metric
    lines += [f"| method | runs | steps | best {metric_name} | final {metric_name} | paper |",
              "|---|---:|---:|---:|---:|---:|"]
    scored = {}
    used_names: List[str] = []
    for r in exp.rows:
        d = data[r.key]
        paper = "-" if r.paper is None else f"{r.paper:g}%"
        if r in missing:
            lines.append(f"| {r.label} | - | - | not available in this install "
                         f"(reward `{r.reward}`) | | {paper} |")
            continue
        if not d["best"]:
            lines.append(f"| {r.label} | 0 | - | - | - | {paper} |")
            continue
        used_names += [f"{r.key}-s{s}" for s in d["seeds"]]
        steps = f"{max(d['steps']) / 1e6:.2f} M" if max(d["steps"]) >= 1e5 else str(max(d["steps"]))
        cells = [summarise(d[k], bounds=bounds, reps=reps).text(pct=pct)
                 for k in ("best", "final")]
        if pct and r.scored:
            scored[r.key] = d["final"]
        lines.append(f"| {r.label} | {len(d['best'])} | {steps} | {cells[0]} | {cells[1]} "
                     f"| {paper} |")
    if exp.paper_note:
        lines += ["", exp.paper_note]
    unfinished = []
    if Path(runs).is_dir():
        keys = {r.key for r in exp.rows}
        for p in sorted(Path(runs).iterdir()):
            from misc.paper.campaign import parse_trial_name

            parsed = parse_trial_name(p.name)
            if parsed and parsed[0] in keys and p.is_dir():
                st, step, total = run_status(p)
                if st == PARTIAL:
                    unfinished.append(f"{p.name} ({step}/{total or '?'})")
    if unfinished:
        lines += ["", f"Unfinished trials, not in the table: {', '.join(unfinished)}."]
    fig = out_md.with_suffix(".png")
    groups = [(r.label, [str(Path(runs) / f"{r.key}-s{s}") for s in data[r.key]["seeds"]])
              for r in exp.rows if data[r.key]["best"]]
    few = any(0 < len(data[r.key]["best"]) < MIN_BOOTSTRAP_SEEDS for r in exp.rows)
    if groups:
        from misc.paper.plot import plot_runs

        pats, labels = [], []
        for label, dirs in groups:
            for d in dirs:
                if (Path(d) / "eval.csv").is_file():
                    pats.append(d)
                    labels.append(label)
        plot_runs(pats, fig, metrics=[exp.metric], labels=labels, title=exp.name,
                  seeds=few)
        lines += ["", f"![{exp.name}]({fig.name})"]
    if pct and scored:
        from misc.paper.stats import performance_profiles, plot_profiles
        import numpy as np

        taus = np.linspace(0, 1, 21)
        band = min(len(v) for v in scored.values()) >= MIN_BOOTSTRAP_SEEDS
        if band:
            prof = performance_profiles(scored, taus, reps=reps)
        else:   # the fractions alone: no bootstrap over so few runs
            prof = {k: ((np.asarray(v, float)[:, None] > taus[None]).mean(axis=0), None)
                    for k, v in scored.items()}
        labels = {r.key: r.label for r in exp.rows}
        pfig = out_md.with_name(out_md.stem + "_profile.png")
        plot_profiles({labels[k]: v for k, v in prof.items()}, taus, pfig,
                      xlabel="final success rate threshold", bands=band)
        lines += ["", "Performance profile of the final success (fraction of runs above "
                      "each threshold" + (", 95% stratified-bootstrap band" if band else
                                          f"; no band: a method has fewer than "
                                          f"{MIN_BOOTSTRAP_SEEDS} seeds") + "):", "",
                  f"![profile]({pfig.name})"]
    prov = provenance_markdown(runs, used_names)
    if prov:
        lines += [""] + prov
    atomic_write_text(out_md, "\n".join(lines) + "\n")
    return out_md


def _seed_list(seeds: Any, quick: bool) -> List[int]:
    """``--seeds``: None (5, the paper's; 2 with --quick), a count N (seeds 0 .. N-1) or a
    list of seeds."""
    if seeds is None:
        return list(range(2 if quick else 5))
    if isinstance(seeds, (list, tuple)):
        out = sorted({int(s) for s in seeds})
        if not out or out[0] < 0:
            raise ValueError(f"--seeds must be seeds >= 0, got {list(seeds)}")
        return out
    n = int(seeds)
    if n < 1:
        raise ValueError(f"--seeds must be >= 1, got {n}")
    return list(range(n))


def reproduce(name: str, *, quick: bool = False, seeds: Any = None,
              runs: Optional[str] = None, results: Optional[str] = None,
              out: Optional[str] = None, rows: Optional[Sequence[str]] = None,
              max_trials: Optional[int] = None, jobs: Optional[int] = None,
              report_only: bool = False, dry_run: bool = False, cpus: Optional[int] = None,
              address: Optional[str] = None, threads: int = 1, interval: float = 60.0,
              command: str = "", from_run: Optional[str] = None,
              baseline_run: Optional[str] = None, print_fn=print) -> Optional[Path]:
    """One sitting of the campaign of experiment ``name`` (:mod:`misc.paper.campaign`):
    skip its finished trials, resume the interrupted ones, start the missing ones (those
    of ``rows`` and ``seeds``, with the trials they need; at most ``max_trials``; ``jobs``
    at a time, default one per core, :func:`campaign_paths` says where), then rebuild its
    report from every finished trial; returns the report's path (None for a dry run).
    ``report_only``: rebuild the report, run nothing. ``address``: run on that Ray
    cluster instead (:func:`misc.paper.campaign.run_on_ray`). ``name`` may also be one of
    :data:`ANALYSES` (``from_run`` / ``baseline_run``: the runs an analysis reads)."""
    from misc.paper import campaign

    if name in ANALYSES:
        return analysis(name, quick=quick, from_run=from_run, runs=runs, results=results,
                        out=out, dry_run=dry_run, cpus=cpus, address=address,
                        threads=threads, interval=interval, command=command,
                        baseline_run=baseline_run, print_fn=print_fn)
    if baseline_run is not None:
        raise ValueError(f"--baseline-run is for the analyses wheel-balance and two-ball, "
                         f"not {name!r}")
    exp = get(name)
    seed_list = _seed_list(seeds, quick)
    tag = f"{name}-quick" if quick else name
    trials_dir, report_dir = campaign_paths(name, quick, runs, results, out)
    ts, missing = trials(exp, trials_dir, seed_list, quick=quick)
    for r in missing:
        print_fn(f"reproduce {name}: row {r.label!r} left out: reward {r.reward!r} is not "
                 "available in this install")
    if rows is not None:
        rows = [r for r in rows]
        keys = {r.key for r in exp.rows}
        bad = [r for r in rows if r not in keys]
        if bad:
            raise ValueError(f"--rows {','.join(bad)}: {name} has the rows "
                             f"{', '.join(r.key for r in exp.rows)}")
        gone = [r.key for r in missing if r.key in rows]
        if gone:
            raise ValueError(f"--rows {','.join(gone)}: not available in this install")
    chosen, added = campaign.select(ts, rows) if ts else ([], [])
    if added:
        print_fn(f"reproduce {name}: also the trials these need: {', '.join(added)}")
    if chosen and not report_only:
        campaign.describe(chosen, trials_dir, max_trials=max_trials, print_fn=print_fn)
        if dry_run:
            return None
        if address:
            res = campaign.run_on_ray(chosen, trials_dir, experiment=name, quick=quick,
                                      address=address, cpus=cpus, max_trials=max_trials,
                                      threads=threads, interval=interval, command=command,
                                      print_fn=print_fn)
        else:
            n_jobs = int(jobs or max(1, int(cpus or campaign.cores()) // int(threads)))
            res = campaign.run_sitting(chosen, trials_dir, experiment=name, quick=quick,
                                       jobs=n_jobs, max_trials=max_trials, threads=threads,
                                       interval=interval, command=command,
                                       print_fn=print_fn)
        if res.failed:
            print_fn(f"reproduce {name}: {len(res.failed)} trial(s) failed or were skipped: "
                     f"{', '.join(res.failed)}; the report holds the finished ones")
        if res.elsewhere:
            print_fn(f"reproduce {name}: {len(res.elsewhere)} trial(s) are running in other "
                     f"processes ({', '.join(res.elsewhere)}); the report holds them once "
                     "they finish (run again, or with --report-only)")
        if res.left:
            print_fn(f"reproduce {name}: {len(res.left)} trial(s) left for a later sitting: "
                     f"{', '.join(res.left)}")
    elif dry_run:
        if chosen:
            campaign.describe(chosen, trials_dir, print_fn=print_fn)
        return None
    out_md = write_report(exp, trials_dir, None, report_dir / f"{tag}.md", quick, missing,
                          command or f"misc reproduce {name}{' --quick' if quick else ''} "
                                     f"--seeds {len(seed_list)}")
    print_fn(f"reproduce {name}: {out_md}")
    return out_md


def _source_run(quick: bool, from_run: Optional[str], runs: Optional[str], dry_run: bool,
                results: Optional[str] = None, threads: int = 1, interval: float = 60.0,
                command: str = "", print_fn=print, **_ray) -> Optional[Path]:
    """The trained MISC run an analysis reads: ``from_run``, else seed 0 of the
    pickandplace-table's MISC pre-training in the campaign folder (run first, as a
    campaign trial, if it is not finished)."""
    from misc.paper import campaign
    from misc.paper.sweep import DONE, run_status

    if from_run is not None:
        p = Path(from_run)
        if not p.is_dir():
            raise FileNotFoundError(f"--from-run {p}: no such run directory")
        return p
    exp = get("pickandplace-table")
    runs_p, _ = campaign_paths(exp.name, quick, runs, results)
    ts, _ = trials(exp, runs_p, [0], quick=quick)
    src = [t for t in ts if t.name == "misc-s0"]
    if run_status(src[0].run_dir(runs_p))[0] != DONE or dry_run:
        campaign.describe(src, runs_p, print_fn=print_fn)
        if not dry_run:
            campaign.run_sitting(src, runs_p, experiment=exp.name, quick=quick, jobs=1,
                                 threads=threads, interval=interval, command=command,
                                 print_fn=print_fn)
    return None if dry_run else src[0].run_dir(runs_p)


def analysis(name: str, *, quick: bool = False, from_run: Optional[str] = None,
             runs: Optional[str] = None, results: Optional[str] = None,
             out: Optional[str] = None, dry_run: bool = False,
             cpus: Optional[int] = None, address: Optional[str] = None, threads: int = 1,
             interval: float = 60.0, command: str = "", baseline_run: Optional[str] = None,
             print_fn=print) -> Optional[Path]:
    """One of the paper's analyses (:data:`ANALYSES`), written to ``RESULTS/NAME.md``
    (``--quick``: a small budget, ``NAME-quick.md``; where: :func:`campaign_paths`; the
    MISC run that mi-before-after and mi-trajectory read by default is seed 0 of the
    campaign's pickandplace-table).

    ``baseline_run``: the run an analysis compares with (wheel-balance: a task-reward
    run on PlayGround-v1; two-ball: MISC on the red ball only, on PlayGroundTwoBalls-v1)."""
    from misc.paper import analyses as an

    if name not in ANALYSES:
        raise ValueError(f"unknown analysis {name!r}; choose one of {', '.join(ANALYSES)}")
    tag = f"{name}-quick" if quick else name
    _, results_p = campaign_paths(name, quick, runs, results, out)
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
        run = _source_run(quick, from_run, runs, dry_run, results=results, threads=threads,
                          interval=interval, command=command, print_fn=print_fn)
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
           "get", "default_results", "campaign_paths", "DEFAULT_RESULTS"]
