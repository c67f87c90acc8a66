"""Tables of the results docs, re-made from exported runs: a manifest, markers in the
markdown, and a check that the doc says what the exports give.

A **manifest** (YAML, read with ``yaml.safe_load``; ``docs/results/tables.yaml`` for this
repository's docs) names each table, the doc it sits in, its kind and the run
directories it is made from. Paths in it are relative to the manifest's folder::

    command: misc tables              # how the caption under each table names the command
    tables:
      push-2026-12-18:
        doc: reproduction.md
        kind: methods
        rows:
          - {label: "DDPG, task reward", runs: "push_runs/2026-12-18/push-task-s[0-9]", paper: "11.65%"}

In the doc, the table sits between two **markers**, each alone on its line (indented, for
a table inside a list item: the generated lines get the opening marker's indentation)::

    <!-- table: push-2026-12-18 -->
    ...                                 (written by `misc tables --write`)
    <!-- /table -->

Everything between the markers is generated: the table and a caption line naming the
command that re-makes it. :func:`check` re-makes every table and compares it with its
doc (a unified diff per table that differs); :func:`write` rewrites the docs between
the markers. A registered table without its markers, a marker of an unregistered table
in a markdown file under the manifest's folder, or a marker left open, is an error.

**Kinds** (:data:`KINDS`). All but ``policy-eval`` and ``analysis`` read ``eval.csv``
only, so re-making them costs nothing:

``methods``
    One row per method: ``rows`` of ``{label, runs (a glob: its seeds), paper}``; columns
    method | seeds | steps reached | best success | final success | paper. A cell is
    :func:`misc.paper.stats.summarise` of the seeds' best (highest) and final (last)
    ``success_rate`` (``metric`` to use another column). A row whose glob matches no run
    with a finite value is an error, not an empty row.
``per-run``
    One row per run (``rows`` of ``{label, run}``), one column per step (``steps``,
    optional ``labels``): the eval.csv row of that step formatted by ``cell``, a Python
    format string over its columns (``"{success_rate:.0%}"``); ``-`` where the run has no
    evaluation at that step.
``per-step``
    One row per step (``steps``, optional ``labels``), one column per entry of
    ``columns`` (``{header, run, cell}``).
``policy-eval``
    Evaluates policies: per row (``{label, run}``), the run's checkpoint (``checkpoint``,
    default ``latest``: the final policy) on ``episodes`` episodes from ``seed``
    (:func:`misc.run.evaluate.evaluate`, what ``misc eval RUN --episodes N --seed S``
    prints); ``columns`` of ``{header, cell}`` formatted over its result
    (``success_rate``, ``mean_task_reward``, ``episodes``). Nothing is cached: every check
    evaluates again, and ``policies=False`` skips these tables, each named as skipped.

``analysis``
    Runs one of the paper's PlayGround analyses (``analysis``: ``wheel-balance`` or
    ``two-ball``, :mod:`misc.paper.analyses`, what ``misc reproduce NAME --from-run RUN
    --baseline-run RUN`` prints) on ``episodes`` episodes from ``seed``: one row per entry
    of ``rows`` (``{label, run, role}``; ``role`` ``run`` (default: the MISC run),
    ``baseline`` (wheel-balance: the task-reward run; two-ball: MISC on the red ball only)
    or ``random`` (no run)), with the analysis's own columns. Evaluates policies, like
    ``policy-eval``.

Common keys: ``doc`` (required), ``kind`` (required), ``corner`` (the first header),
``align`` (one letter per column: ``l``, ``r`` or ``c``), ``note`` (a sentence added to the
caption). Unknown keys are errors, so a typo does not pass silently.
"""
from __future__ import annotations

import difflib
import glob
import math
import re
import string
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

DEFAULT_MANIFEST = Path("docs") / "results" / "tables.yaml"
DEFAULT_COMMAND = "misc tables"
NAME_RE = re.compile(r"^[a-z0-9][a-z0-9._-]*$")
OPEN_RE = re.compile(r"^( *)<!-- table: (\S+) -->\s*$")
CLOSE_RE = re.compile(r"^ *<!-- /table -->\s*$")
MANIFEST_MAX_BYTES = 1 << 20
DOC_MAX_BYTES = 8 << 20


# ---------------------------------------------------------------------------- manifest
@dataclass
class Table:
    """One registered table: its name, the doc it sits in, its kind and its settings."""

    name: str
    doc: Path
    kind: str
    spec: dict
    base: Path  # the manifest's folder: paths in ``spec`` are relative to it
    manifest: Path

    @property
    def needs_policy(self) -> bool:
        return KINDS[self.kind].needs_policy

    @property
    def manifest_from_doc(self) -> str:
        """The manifest's path relative to the doc's folder (what the caption names)."""
        import os

        return Path(os.path.relpath(self.manifest, self.doc.parent)).as_posix()


@dataclass
class Manifest:
    path: Path
    command: str
    tables: Dict[str, Table] = field(default_factory=dict)

    @property
    def base(self) -> Path:
        return self.path.parent

    def select(self, only: Optional[Sequence[str]] = None) -> List[Table]:
        if not only:
            return list(self.tables.values())
        unknown = [n for n in only if n not in self.tables]
        if unknown:
            raise ValueError(f"{self.path}: no table named {', '.join(unknown)}; registered: "
                             f"{', '.join(self.tables) or 'none'}")
        return [self.tables[n] for n in only]


def load_manifest(path=None) -> Manifest:
    """Read and validate a manifest (default :data:`DEFAULT_MANIFEST`, relative to the
    working directory). Raises FileNotFoundError or ValueError naming the file."""
    import yaml

    path = Path(DEFAULT_MANIFEST if path is None else path)
    if not path.is_file():
        hint = (" (run from the repository root, or give --manifest FILE)"
                if Path(path) == DEFAULT_MANIFEST else "")
        raise FileNotFoundError(f"no table manifest at {path}{hint}")
    if path.stat().st_size > MANIFEST_MAX_BYTES:
        raise ValueError(f"{path}: a table manifest over {MANIFEST_MAX_BYTES} bytes")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None
    if not isinstance(data, dict) or not isinstance(data.get("tables"), dict):
        raise ValueError(f"{path}: a table manifest is a mapping with a 'tables' mapping")
    extra = set(data) - {"command", "tables"}
    if extra:
        raise ValueError(f"{path}: unknown top-level keys {', '.join(sorted(extra))} "
                         "(known: command, tables)")
    command = data.get("command", DEFAULT_COMMAND)
    if not isinstance(command, str) or not command.strip():
        raise ValueError(f"{path}: 'command' must be a non-empty string")
    man = Manifest(path=path, command=" ".join(command.split()))
    for name, spec in data["tables"].items():
        where = f"{path}: table {name!r}"
        if not isinstance(name, str) or not NAME_RE.match(name):
            raise ValueError(f"{where}: a table name is lower-case letters, digits, '.', "
                             "'_' and '-'")
        if not isinstance(spec, dict):
            raise ValueError(f"{where}: must be a mapping")
        kind = spec.get("kind")
        if kind not in KINDS:
            raise ValueError(f"{where}: kind must be one of {', '.join(KINDS)}, got {kind!r}")
        allowed = COMMON_KEYS | KINDS[kind].keys
        extra = set(spec) - allowed
        if extra:
            raise ValueError(f"{where}: unknown keys {', '.join(sorted(map(str, extra)))} "
                             f"(kind {kind}: {', '.join(sorted(allowed))})")
        missing = (REQUIRED_COMMON | KINDS[kind].required) - set(spec)
        if missing:
            raise ValueError(f"{where}: missing {', '.join(sorted(missing))}")
        if not isinstance(spec["doc"], str) or not spec["doc"].endswith(".md"):
            raise ValueError(f"{where}: doc must be the path of a .md file")
        man.tables[name] = Table(name=name, doc=man.base / spec["doc"], kind=kind, spec=spec,
                                 base=man.base, manifest=path)
    return man


# ---------------------------------------------------------------------------- cells
def _clean_zero(text: str) -> str:
    """``-0.000`` -> ``0.000``, ``-0%`` -> ``0%``: a value that rounds to zero has no sign."""
    return re.sub(r"-(0(?:\.0+)?)(?![0-9.])", r"\1", text)


def format_cell(template: str, values: Dict[str, float], where: str) -> str:
    """``template`` (a Python format string over ``values``' names) filled in; ``-`` when
    a value it uses is missing (NaN). An unknown name is a ValueError naming ``where``."""
    try:
        names = [f for _, f, _, _ in string.Formatter().parse(template) if f is not None]
    except ValueError as exc:
        raise ValueError(f"{where}: bad cell format {template!r} ({exc})") from None
    if any(not n or not n.isidentifier() for n in names):
        raise ValueError(f"{where}: cell format {template!r}: each field names a column, "
                         "as in {success_rate:.0%}")
    unknown = [n for n in names if n not in values]
    if unknown:
        raise ValueError(f"{where}: cell format {template!r} names {', '.join(unknown)}, "
                         f"not a column of it (columns: {', '.join(values)})")
    used = {n: values[n] for n in names}
    if any(isinstance(v, float) and not math.isfinite(v) for v in used.values()):
        return "-"
    try:
        return _clean_zero(template.format(**used))
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{where}: cell format {template!r}: {exc}") from None


def step_label(step: int) -> str:
    """40 -> ``40``; 80000 -> ``80k``; 1120000 -> ``1.12 M``."""
    if step < 1000:
        return str(step)
    return f"{step / 1000:g}k" if step < 1_000_000 else f"{step / 1e6:.2f} M"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]],
                   align: Optional[str] = None) -> List[str]:
    """The lines of a markdown table; ``align``: one of ``l r c`` per column (default: the
    first column left, the others right)."""
    n = len(header)
    align = align or ("l" + "r" * (n - 1))
    if len(align) != n or set(align) - set("lrc"):
        raise ValueError(f"align must be {n} letters of l, r, c (one per column), got {align!r}")
    sep = {"l": "---", "r": "---:", "c": ":---:"}
    for row in rows:
        if len(row) != n:
            raise ValueError(f"a row of {len(row)} cells under a header of {n}")
    clean = [[str(c).replace("|", "\\|").replace("\n", " ") for c in r] for r in [header, *rows]]
    lines = ["| " + " | ".join(clean[0]) + " |", "|" + "|".join(sep[a] for a in align) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in clean[1:]]
    return lines


# ---------------------------------------------------------------------------- eval.csv
def _read(run: Path) -> Dict[str, np.ndarray]:
    from misc.paper.plot import read_eval_csv

    return read_eval_csv(Path(run) / "eval.csv")


def eval_row(columns: Dict[str, np.ndarray], step: int) -> Optional[Dict[str, float]]:
    """The eval.csv row of ``step`` (its last one if logged twice) as ``{column: value}``,
    None when the run has no evaluation at that step."""
    hit = np.nonzero(columns["step"] == step)[0]
    if not len(hit):
        return None
    i = int(hit[-1])
    return {k: float(v[i]) for k, v in columns.items()}


def metric_runs(pattern: str, metric: str = "success_rate") -> List[dict]:
    """The run directories matching ``pattern`` (sorted) that have an eval.csv with a finite
    ``metric``: per run its dir, steps, values, best (max), final (last), last step and
    the step of the best."""
    runs = []
    for d in sorted(glob.glob(str(pattern))):
        p = Path(d) / "eval.csv"
        if not p.is_file():
            continue
        cols = _read(Path(d))
        if metric not in cols:
            raise ValueError(f"{p} has no column {metric!r}")
        ok = np.isfinite(cols[metric]) & np.isfinite(cols["step"])
        if not ok.any():
            continue
        steps, vals = cols["step"][ok], cols[metric][ok]
        runs.append({"dir": d, "steps": steps, "succ": vals, "best": float(vals.max()),
                     "final": float(vals[-1]), "last_step": int(steps[-1]),
                     "best_step": int(steps[int(np.argmax(vals))])})
    return runs


METHODS_HEADER = ("method", "seeds", "steps reached", "best success", "final success", "paper")
METHODS_ALIGN = "lrlrrr"


def method_row(label: str, runs: Sequence[dict], paper: str, reps: int = 2000) -> List[str]:
    """One row of a ``methods`` table (also what ``experiments/reproduction_table.py``
    prints): per-seed best and final as :func:`misc.paper.stats.summarise` cells."""
    from misc.paper.stats import summarise

    paper = paper if paper else "-"
    if not runs:
        return [label, "0", "-", "-", "-", paper]
    reached = ", ".join(f"{r['last_step'] / 1e6:.2f} M" for r in runs)
    cells = [summarise([r[k] for r in runs], bounds=(0.0, 1.0), reps=reps).text(pct=True)
             for k in ("best", "final")]
    return [label, str(len(runs)), reached, cells[0], cells[1], paper]


# ---------------------------------------------------------------------------- kinds
def _list_of(spec: dict, key: str, where: str, need: Sequence[str]) -> List[dict]:
    items = spec.get(key)
    if not isinstance(items, list) or not items:
        raise ValueError(f"{where}: '{key}' must be a non-empty list")
    for i, it in enumerate(items):
        if not isinstance(it, dict):
            raise ValueError(f"{where}: {key}[{i}] must be a mapping")
        missing = [k for k in need if k not in it]
        if missing:
            raise ValueError(f"{where}: {key}[{i}] lacks {', '.join(missing)}")
        for k, v in it.items():
            if not isinstance(v, (str, int, float)) or isinstance(v, bool):
                raise ValueError(f"{where}: {key}[{i}].{k} must be a string or a number")
    return items


def _steps(spec: dict, where: str) -> Tuple[List[int], List[str]]:
    steps = spec.get("steps")
    if not isinstance(steps, list) or not steps or \
            not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in steps):
        raise ValueError(f"{where}: 'steps' must be a non-empty list of env steps (integers)")
    labels = spec.get("labels")
    if labels is None:
        labels = [step_label(s) for s in steps]
    elif not isinstance(labels, list) or len(labels) != len(steps):
        raise ValueError(f"{where}: 'labels' must give one label per step ({len(steps)})")
    return steps, [str(x) for x in labels]


def _run_dir(table: Table, rel, where: str) -> Path:
    d = table.base / str(rel)
    if not (d / "eval.csv").is_file():
        raise FileNotFoundError(f"{where}: no eval.csv in {d}")
    return d


def _kind_methods(table: Table, where: str):
    rows = _list_of(table.spec, "rows", where, ("label", "runs"))
    metric = str(table.spec.get("metric", "success_rate"))
    reps = int(table.spec.get("reps", 2000))
    body = []
    for r in rows:
        runs = metric_runs(table.base / str(r["runs"]), metric)
        if not runs:
            raise FileNotFoundError(f"{where}: row {r['label']!r}: no run directory with an "
                                    f"eval.csv and a finite {metric} matches "
                                    f"{table.base / str(r['runs'])}")
        body.append(method_row(str(r["label"]), runs, str(r.get("paper", "") or ""), reps))
    return list(METHODS_HEADER), body


def _kind_per_run(table: Table, where: str):
    rows = _list_of(table.spec, "rows", where, ("label", "run"))
    steps, labels = _steps(table.spec, where)
    cell = str(table.spec["cell"])
    body = []
    for r in rows:
        cols = _read(_run_dir(table, r["run"], where))
        line = [str(r["label"])]
        for s in steps:
            row = eval_row(cols, s)
            line.append("-" if row is None else format_cell(cell, row, f"{where}, {r['run']}"))
        body.append(line)
    return [str(table.spec.get("corner", "run")), *labels], body


def _kind_per_step(table: Table, where: str):
    columns = _list_of(table.spec, "columns", where, ("header", "run", "cell"))
    steps, labels = _steps(table.spec, where)
    logs = [_read(_run_dir(table, c["run"], where)) for c in columns]
    body = []
    for s, lab in zip(steps, labels):
        line = [lab]
        for c, cols in zip(columns, logs):
            row = eval_row(cols, s)
            line.append("-" if row is None else
                        format_cell(str(c["cell"]), row, f"{where}, {c['run']}"))
        body.append(line)
    return [str(table.spec.get("corner", "env steps")), *[str(c["header"]) for c in columns]], body


def _kind_policy_eval(table: Table, where: str):
    from misc.run.evaluate import evaluate
    from misc.run.runs import load_run

    rows = _list_of(table.spec, "rows", where, ("label", "run"))
    columns = _list_of(table.spec, "columns", where, ("header", "cell"))
    episodes, seed = table.spec["episodes"], table.spec["seed"]
    for k, v in (("episodes", episodes), ("seed", seed)):
        if not isinstance(v, int) or isinstance(v, bool) or v < (1 if k == "episodes" else 0):
            raise ValueError(f"{where}: '{k}' must be a {'positive' if k == 'episodes' else 'non-negative'} integer")
    which = table.spec.get("checkpoint", "latest")
    body = []
    for r in rows:
        run = table.base / str(r["run"])
        loaded = load_run(run, which=which)
        env = loaded.make_env()
        try:
            res = evaluate(loaded.predict, env, episodes, seed=seed)
        finally:
            env.close()
        values = {k: float(v) for k, v in res.items() if isinstance(v, (int, float))}
        body.append([str(r["label"])] + [format_cell(str(c["cell"]), values, f"{where}, {r['run']}")
                                         for c in columns])
    return [str(table.spec.get("corner", "run")), *[str(c["header"]) for c in columns]], body


#: the analyses an ``analysis`` table can run (:mod:`misc.paper.analyses`), and the roles
#: its rows may take
ANALYSES = ("wheel-balance", "two-ball")
ROLES = ("run", "baseline", "random")


def _analysis_row(analysis: str, role: str, run: Optional[Path], episodes: int, seed: int,
                  which: str):
    from misc.paper import analyses as an

    if analysis == "wheel-balance":
        policy = {"run": "run", "baseline": "task", "random": "random"}[role]
        (row,) = an.wheel_balance(run if role == "run" else None, episodes=episodes, seed=seed,
                                  policies=(policy,),
                                  task_run_dir=run if role == "baseline" else None,
                                  checkpoint=which)
        return row, an.wheel_balance_markdown
    two = run if role == "run" else None
    one = run if role == "baseline" else None
    rows = an.two_ball(two, one, episodes=episodes, seed=seed, checkpoint=which)
    return rows[0], an.two_ball_markdown


def _split_markdown(md: str) -> Tuple[List[str], List[List[str]]]:
    lines = [ln.strip() for ln in md.strip().splitlines()]
    cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]
    return cells[0], cells[2:]


def _kind_analysis(table: Table, where: str):
    rows = _list_of(table.spec, "rows", where, ("label",))
    analysis = table.spec["analysis"]
    if analysis not in ANALYSES:
        raise ValueError(f"{where}: analysis must be one of {', '.join(ANALYSES)}, got {analysis!r}")
    episodes, seed = table.spec["episodes"], table.spec["seed"]
    for k, v in (("episodes", episodes), ("seed", seed)):
        if not isinstance(v, int) or isinstance(v, bool) or v < (1 if k == "episodes" else 0):
            raise ValueError(f"{where}: '{k}' must be a {'positive' if k == 'episodes' else 'non-negative'} integer")
    which = table.spec.get("checkpoint", "latest")
    header, body = None, []
    for r in rows:
        role = r.get("role", "run")
        if role not in ROLES:
            raise ValueError(f"{where}, row {r['label']!r}: role must be one of {', '.join(ROLES)}, "
                             f"got {role!r}")
        if (role == "random") != ("run" not in r):
            raise ValueError(f"{where}, row {r['label']!r}: " + (
                "a random row takes no run" if role == "random" else "needs a run"))
        run = table.base / str(r["run"]) if "run" in r else None
        row, to_markdown = _analysis_row(analysis, role, run, episodes, seed, which)
        head, (cells,) = _split_markdown(to_markdown([row]))
        header = header or head
        body.append([str(r["label"])] + cells[1:])
    return [str(table.spec.get("corner", header[0])), *header[1:]], body


@dataclass(frozen=True)
class Kind:
    build: Callable[[Table, str], Tuple[List[str], List[List[str]]]]
    keys: frozenset
    required: frozenset
    needs_policy: bool = False
    align: Optional[str] = None


COMMON_KEYS = frozenset({"doc", "kind", "corner", "align", "note"})
REQUIRED_COMMON = frozenset({"doc", "kind"})
#: table kind -> how it is built, its keys, and whether it evaluates policies
KINDS: Dict[str, Kind] = {
    "methods": Kind(_kind_methods, frozenset({"rows", "metric", "reps"}), frozenset({"rows"}),
                    align=METHODS_ALIGN),
    "per-run": Kind(_kind_per_run, frozenset({"rows", "steps", "labels", "cell"}),
                    frozenset({"rows", "steps", "cell"})),
    "per-step": Kind(_kind_per_step, frozenset({"columns", "steps", "labels"}),
                     frozenset({"columns", "steps"})),
    "policy-eval": Kind(_kind_policy_eval,
                        frozenset({"rows", "columns", "episodes", "seed", "checkpoint"}),
                        frozenset({"rows", "columns", "episodes", "seed"}), needs_policy=True),
    "analysis": Kind(_kind_analysis,
                     frozenset({"rows", "analysis", "episodes", "seed", "checkpoint"}),
                     frozenset({"rows", "analysis", "episodes", "seed"}), needs_policy=True),
}


# ---------------------------------------------------------------------------- render
def caption(table: Table, command: str) -> str:
    """The line under a generated table: the command that re-makes it."""
    note = str(table.spec.get("note", "")).strip()
    what = "by evaluating the policies of" if table.needs_policy else "from the eval.csv of"
    text = (f"(`{command} --write --only {table.name}` re-makes this table {what} the runs "
            f"listed under `{table.name}` in `{table.manifest_from_doc}`; `{command} --check` "
            "checks it.")
    return text + (f" {note})" if note else ")")


def render(table: Table, command: str) -> List[str]:
    """The lines between ``table``'s markers: a blank line, the table, a blank line, the
    caption, a blank line."""
    where = f"table {table.name}"
    header, body = KINDS[table.kind].build(table, where)
    align = table.spec.get("align", KINDS[table.kind].align)
    if align is not None and not isinstance(align, str):
        raise ValueError(f"{where}: align must be a string of l, r, c")
    lines = markdown_table(header, body, align)
    return ["", *lines, "", caption(table, command), ""]


# ---------------------------------------------------------------------------- markers
@dataclass
class Region:
    name: str
    start: int  # index of the opening marker line
    end: int    # index of the closing marker line
    indent: str = ""  # the opening marker's indentation (a table inside a list item)


def find_regions(lines: Sequence[str], doc: Path) -> Dict[str, Region]:
    """The marked regions of a doc; a marker left open, a stray closing one, nested or
    repeated names are ValueErrors naming the doc and line."""
    regions: Dict[str, Region] = {}
    open_: Optional[Tuple[str, int, str]] = None
    for i, line in enumerate(lines):
        m = OPEN_RE.match(line)
        if m:
            indent, name = m.group(1), m.group(2)
            if open_ is not None:
                raise ValueError(f"{doc}:{i + 1}: table {name} opens inside table "
                                 f"{open_[0]} (opened on line {open_[1] + 1})")
            if name in regions:
                raise ValueError(f"{doc}:{i + 1}: table {name} is marked twice")
            open_ = (name, i, indent)
        elif CLOSE_RE.match(line):
            if open_ is None:
                raise ValueError(f"{doc}:{i + 1}: '<!-- /table -->' closes no table")
            regions[open_[0]] = Region(open_[0], open_[1], i, open_[2])
            open_ = None
    if open_ is not None:
        raise ValueError(f"{doc}:{open_[1] + 1}: table {open_[0]} is never closed "
                         "('<!-- /table -->')")
    return regions


def _read_doc(doc: Path) -> List[str]:
    if not doc.is_file():
        raise FileNotFoundError(f"no doc at {doc}")
    if doc.stat().st_size > DOC_MAX_BYTES:
        raise ValueError(f"{doc}: a doc over {DOC_MAX_BYTES} bytes")
    return doc.read_text(encoding="utf-8").split("\n")


# ---------------------------------------------------------------------------- check, write
@dataclass
class Outcome:
    """What check or write found: per table ``ok``, ``differs``, ``written`` or
    ``skipped``, and the diff of each that differs."""

    status: Dict[str, str] = field(default_factory=dict)
    diffs: Dict[str, str] = field(default_factory=dict)
    problems: List[str] = field(default_factory=list)  # markers without a table and the like

    @property
    def failed(self) -> bool:
        return bool(self.problems) or any(s == "differs" for s in self.status.values())


def _unregistered_markers(man: Manifest, docs: Sequence[Path]) -> List[str]:
    files = sorted(set(man.base.rglob("*.md")) | set(docs))
    out = []
    for f in files:
        regions = find_regions(_read_doc(f), f)
        for name in regions:
            t = man.tables.get(name)
            if t is None:
                out.append(f"{f}: marks table {name}, which {man.path} does not register")
            elif t.doc.resolve() != f.resolve():
                out.append(f"{f}: marks table {name}, which {man.path} puts in {t.doc}")
    return out


def run(man: Manifest, only: Optional[Sequence[str]] = None, *, write: bool = False,
        policies: bool = True) -> Outcome:
    """Re-make the tables of ``man`` (those of ``only``) and compare each with its doc
    (``write``: rewrite the doc between the markers instead). ``policies=False`` skips the
    tables that evaluate policies (status ``skipped``)."""
    from misc.core.fsio import atomic_write_text

    out = Outcome()
    tables = man.select(only)
    by_doc: Dict[Path, List[Table]] = {}
    for t in tables:
        by_doc.setdefault(t.doc, []).append(t)
    if not only:
        out.problems += _unregistered_markers(man, list(by_doc))
    for doc, group in by_doc.items():
        lines = _read_doc(doc)
        regions = find_regions(lines, doc)
        for t in group:
            if t.name not in regions:
                raise ValueError(f"{doc}: no markers for table {t.name} (put "
                                 f"'<!-- table: {t.name} -->' and '<!-- /table -->' where it "
                                 "goes, then run --write)")
        new = list(lines)
        # replace from the bottom up so that earlier regions keep their line numbers
        for t in sorted(group, key=lambda t: regions[t.name].start, reverse=True):
            if t.needs_policy and not policies:
                out.status[t.name] = "skipped"
                continue
            r = regions[t.name]
            made = [r.indent + x if x else x for x in render(t, man.command)]
            old = lines[r.start + 1:r.end]
            if old == made:
                out.status[t.name] = "ok"
                continue
            new[r.start + 1:r.end] = made
            if write:
                out.status[t.name] = "written"
            else:
                out.status[t.name] = "differs"
                out.diffs[t.name] = "\n".join(difflib.unified_diff(
                    old, made, fromfile=f"{doc}: table {t.name} as the doc has it",
                    tofile=f"table {t.name} as its exports give it", lineterm="",
                    n=1))
        if write and new != lines:
            atomic_write_text(doc, "\n".join(new))
    out.status = {t.name: out.status[t.name] for t in tables}
    out.diffs = {n: out.diffs[n] for n in out.status if n in out.diffs}
    return out


def report(man: Manifest, out: Outcome, write: bool) -> str:
    """Lines for the terminal: one per table, then the diffs and problems."""
    lines = []
    for name, status in out.status.items():
        t = man.tables[name]
        extra = " (evaluates policies; --no-policies given)" if status == "skipped" else ""
        lines.append(f"{status:8s} {name}  [{t.kind}] in {t.doc}{extra}")
    for name, diff in out.diffs.items():
        lines += ["", f"table {name} in {man.tables[name].doc} differs from what its exports "
                      f"give ('{man.command} --write --only {name}' rewrites it):", diff]
    for p in out.problems:
        lines.append(f"error: {p}")
    return "\n".join(lines)

