"""``misc tables``: the tables of docs/results/ re-made from exported runs.

On small data: tiny runs trained and exported here, a manifest and a doc with markers in
tmp_path; --write fills the doc, --check agrees with it, and a changed eval.csv or an
edited number makes --check fail naming the table. On the committed exports: every
registered table of docs/results/ agrees with what its exports give (eval.csv only).
"""
import importlib.util
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from misc.commands.cli import main
from misc.paper import tables
from misc.paper.plot import read_eval_csv

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
DOC_TEXT = """# Tiny results

Some prose above.

<!-- table: tiny-methods -->
<!-- /table -->

Prose between.

- a list item with a table:

  <!-- table: tiny-seeds -->
  <!-- /table -->

<!-- table: tiny-steps -->
<!-- /table -->

Prose below.
"""


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """Two tiny lean runs (task reward, evaluated at 20 and 40 steps), exported with
    config, eval log and final policy."""
    import tiny_goal_env  # noqa: F401
    from misc.run.export import export_run
    from misc.run.train import train
    from tiny_goal_env import tiny_config

    base = tmp_path_factory.mktemp("tables")
    for s in (0, 1):
        run = train(tiny_config(base / "runs" / f"t-s{s}", engine="lean", reward="task",
                                seed=s, total_steps=40, eval_every=20, eval_episodes=4,
                                checkpoint_every=0), progress=False)
        export_run(run, base / "exports" / f"t-s{s}")
    return base / "exports"


def _manifest(d: Path, extra=None) -> Path:
    spec = {
        "command": "misc tables --manifest tables.yaml",
        "tables": {
            "tiny-methods": {
                "doc": "results.md", "kind": "methods",
                "rows": [{"label": "tiny task", "runs": "exports/t-s[0-9]", "paper": "1.5%"},
                         {"label": "tiny seed 0", "runs": "exports/t-s0"}]},
            "tiny-seeds": {
                "doc": "results.md", "kind": "per-run", "corner": "env steps",
                "cell": "{success_rate:.0%}", "steps": [20, 40, 60],
                "rows": [{"label": "seed 0", "run": "exports/t-s0"},
                         {"label": "seed 1", "run": "exports/t-s1"}]},
            "tiny-steps": {
                "doc": "results.md", "kind": "per-step", "steps": [20, 40],
                "columns": [{"header": "seed 1: success / task reward", "run": "exports/t-s1",
                             "cell": "{success_rate:.2f} / {mean_task_reward:.1f}"}]},
        },
    }
    spec["tables"].update(extra or {})
    path = d / "tables.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


@pytest.fixture
def site(tmp_path, exports):
    """A docs folder of its own: the exports (copied, so they can be changed), a doc with
    empty markers and the manifest."""
    shutil.copytree(exports, tmp_path / "exports")
    (tmp_path / "results.md").write_text(DOC_TEXT)
    return tmp_path, _manifest(tmp_path)


def _tables(manifest, *flags):
    return main(["tables", "--manifest", str(manifest), *flags])


def _between(text, name):
    lines = text.split("\n")
    start = next(i for i, x in enumerate(lines) if x.strip() == f"<!-- table: {name} -->")
    end = next(i for i in range(start, len(lines)) if lines[i].strip() == "<!-- /table -->")
    return lines[start + 1:end]


def test_write_fills_the_doc_and_check_agrees(site, capsys):
    d, manifest = site
    doc = d / "results.md"
    assert _tables(manifest, "--check") == 1            # empty markers: every table differs
    assert _tables(manifest, "--write") == 0
    text = doc.read_text()
    # prose outside the markers is untouched
    outside = [x for x in text.split("\n") if x and not x.lstrip().startswith(("|", "<!--", "(`"))]
    assert outside == [x for x in DOC_TEXT.split("\n") if x and not x.lstrip().startswith("<!--")]
    # the cells are what the eval.csv files hold
    s0 = read_eval_csv(d / "exports" / "t-s0" / "eval.csv")
    s1 = read_eval_csv(d / "exports" / "t-s1" / "eval.csv")
    assert list(s0["step"]) == [20, 40] and list(s1["step"]) == [20, 40]
    seeds = _between(text, "tiny-seeds")
    assert f"  | seed 0 | {s0['success_rate'][0]:.0%} | {s0['success_rate'][1]:.0%} | - |" in seeds
    assert f"  | seed 1 | {s1['success_rate'][0]:.0%} | {s1['success_rate'][1]:.0%} | - |" in seeds
    steps = _between(text, "tiny-steps")
    assert f"| 40 | {s1['success_rate'][1]:.2f} / {s1['mean_task_reward'][1]:.1f} |" in steps
    methods = _between(text, "tiny-methods")
    row = next(x for x in methods if x.startswith("| tiny task |"))
    assert row.startswith("| tiny task | 2 | 0.00 M, 0.00 M | ") and row.endswith(" | 1.5% |")
    best = [max(s0["success_rate"]), max(s1["success_rate"])]
    final = [s0["success_rate"][-1], s1["success_rate"][-1]]
    assert f"seeds {100 * best[0]:.1f}%, {100 * best[1]:.1f}%" in row
    assert row.count(f"seeds {100 * final[0]:.1f}%, {100 * final[1]:.1f}%") == \
        (2 if best == final else 1)
    assert any(x.startswith("| tiny seed 0 | 1 |") and x.endswith(" | - |") for x in methods)
    # the caption under each table is the command that re-makes it
    for name in ("tiny-methods", "tiny-seeds", "tiny-steps"):
        assert any(f"`misc tables --manifest tables.yaml --write --only {name}`" in x
                   for x in _between(text, name))
    capsys.readouterr()
    assert _tables(manifest, "--check") == 0             # round trip
    assert capsys.readouterr().out.count("ok ") == 3
    assert _tables(manifest, "--write") == 0
    assert doc.read_text() == text                        # a second write changes nothing


def test_a_changed_eval_csv_fails_the_check_naming_the_table(site, capsys):
    d, manifest = site
    assert _tables(manifest, "--write") == 0
    log = d / "exports" / "t-s1" / "eval.csv"
    lines = log.read_text().splitlines()
    head = lines[0].split(",")
    last = lines[-1].split(",")
    col = head.index("success_rate")
    old = float(last[col])
    last[col] = "0.625" if old != 0.625 else "0.125"
    lines[-1] = ",".join(last)
    log.write_text("\n".join(lines) + "\n")
    capsys.readouterr()
    assert _tables(manifest, "--check") == 1
    out, err = capsys.readouterr()
    # seed 1 is in all three tables; each is named, with its diff
    for name in ("tiny-methods", "tiny-seeds", "tiny-steps"):
        assert f"differs  {name}" in out and f"table {name} in " in out and name in err
    assert "62%" in out or "12%" in out                   # the new value, in the diff
    assert _tables(manifest, "--check", "--only", "tiny-seeds") == 1
    assert _tables(manifest, "--write", "--only", "tiny-seeds") == 0
    capsys.readouterr()
    assert _tables(manifest, "--check") == 1              # the other two still differ
    out = capsys.readouterr().out
    assert "ok       tiny-seeds" in out and "differs  tiny-methods" in out


def test_an_edited_number_in_the_doc_fails_the_check(site, capsys):
    d, manifest = site
    assert _tables(manifest, "--write") == 0
    doc = d / "results.md"
    text = doc.read_text()
    lines = text.split("\n")
    i = next(i for i, x in enumerate(lines) if x.startswith("| 20 |"))
    lines[i] = "| 20 | 0.99 / -1.0 |"
    doc.write_text("\n".join(lines))
    capsys.readouterr()
    assert _tables(manifest) == 1                         # --check is the default
    out = capsys.readouterr().out
    assert "differs  tiny-steps" in out and "-| 20 | 0.99 / -1.0 |" in out
    assert "ok       tiny-methods" in out and "ok       tiny-seeds" in out


def test_markers_and_manifest_errors(site, capsys):
    d, manifest = site
    doc = d / "results.md"
    assert _tables(manifest, "--write") == 0
    good = doc.read_text()
    # a marker of a table the manifest does not register
    (d / "other.md").write_text("<!-- table: nobody -->\n<!-- /table -->\n")
    capsys.readouterr()
    assert _tables(manifest) == 1
    assert "nobody, which" in capsys.readouterr().out
    (d / "other.md").unlink()
    # a registered table without its markers, an unclosed marker: bad input (exit 2)
    doc.write_text(good.replace("<!-- table: tiny-steps -->", "").replace(
        "<!-- /table -->\n\nProse below", "Prose below"))
    assert _tables(manifest) == 2
    assert "no markers for table tiny-steps" in capsys.readouterr().err
    doc.write_text(DOC_TEXT.replace("<!-- /table -->\n\nProse below", "Prose below"))
    assert _tables(manifest) == 2
    assert "tiny-steps is never closed" in capsys.readouterr().err
    doc.write_text(good)
    # a glob that matches no run, an unknown key, an unknown table name
    _manifest(d, {"tiny-none": {"doc": "results.md", "kind": "methods",
                                "rows": [{"label": "x", "runs": "exports/nothing-*"}]}})
    doc.write_text(good + "\n<!-- table: tiny-none -->\n<!-- /table -->\n")
    assert _tables(manifest) == 2
    assert "no run directory" in capsys.readouterr().err
    _manifest(d, {"tiny-none": {"doc": "results.md", "kind": "methods", "rowz": []}})
    assert _tables(manifest) == 2
    assert "unknown keys rowz" in capsys.readouterr().err
    _manifest(d)
    doc.write_text(good)
    assert _tables(manifest, "--only", "tiny-nope") == 2
    assert "no table named tiny-nope" in capsys.readouterr().err
    assert main(["tables", "--manifest", str(d / "missing.yaml")]) == 2


def test_policy_eval_table_evaluates_the_final_policy(site, capsys, monkeypatch):
    import tiny_goal_env  # noqa: F401
    from misc.run.evaluate import evaluate
    from misc.run.runs import load_run

    d, _ = site
    manifest = _manifest(d, {"tiny-policies": {
        "doc": "results.md", "kind": "policy-eval", "episodes": 5, "seed": 1_000_000,
        "corner": "run", "rows": [{"label": "seed 0", "run": "exports/t-s0"},
                                  {"label": "seed 1", "run": "exports/t-s1"}],
        "columns": [{"header": "final: mean task reward, 5 episodes", "cell": "{mean_task_reward:.2f}"},
                    {"header": "success", "cell": "{success_rate:.0%}"}]}})
    doc = d / "results.md"
    doc.write_text(DOC_TEXT + "\n<!-- table: tiny-policies -->\n<!-- /table -->\n")
    assert _tables(manifest, "--write") == 0
    rows = _between(doc.read_text(), "tiny-policies")
    for s in (0, 1):
        loaded = load_run(d / "exports" / f"t-s{s}")
        env = loaded.make_env()
        res = evaluate(loaded.predict, env, 5, seed=1_000_000)
        env.close()
        assert f"| seed {s} | {res['mean_task_reward']:.2f} | {res['success_rate']:.0%} |" in rows
    assert any("by evaluating the policies of" in x for x in rows)
    capsys.readouterr()
    assert _tables(manifest, "--check") == 0
    assert "ok       tiny-policies" in capsys.readouterr().out
    # skipped, and said so, with --no-policies
    assert _tables(manifest, "--check", "--no-policies") == 0
    out = capsys.readouterr().out
    assert "skipped  tiny-policies" in out and "ok       tiny-methods" in out
    # nothing cached: every check evaluates every run again, and what it scores now is
    # what the check compares with
    import misc.run.evaluate as ev

    calls = []

    def scored(policy, env, episodes, seed=0, seeds=None):
        calls.append((episodes, seed))
        res = evaluate(policy, env, episodes, seed=seed, seeds=seeds)
        return {**res, "mean_task_reward": res["mean_task_reward"] + 0.5}

    monkeypatch.setattr(ev, "evaluate", scored)
    capsys.readouterr()
    assert _tables(manifest, "--check", "--only", "tiny-policies") == 1
    assert calls == [(5, 1_000_000)] * 2
    assert "differs  tiny-policies" in capsys.readouterr().out


def test_analysis_table_runs_the_playground_analysis(tmp_path, capsys):
    """An analysis table: the wheel-balance analysis of a tiny PPO run, the same run as
    the baseline, and random, each row with its label and the analysis's own cells."""
    import tiny_goal_env  # noqa: F401
    from misc.paper import analyses as an
    from misc.run.train import train
    from tiny_goal_env import tiny_config

    run = train(tiny_config(tmp_path / "wheels", env_id=an.PLAYGROUND, algo="ppo",
                            objective=an.WHEEL_OBJECTIVE, total_steps=80, eval_every=80,
                            eval_episodes=1, checkpoint_every=80), progress=False)
    manifest = tmp_path / "tables.yaml"
    manifest.write_text(yaml.safe_dump({"tables": {"tiny-wheels": {
        "doc": "results.md", "kind": "analysis", "analysis": "wheel-balance", "episodes": 2,
        "seed": 0, "rows": [{"label": "MISC, tiny", "run": "wheels"},
                            {"label": "task, tiny", "run": "wheels", "role": "baseline"},
                            {"label": "uniform random", "role": "random"}]}}}))
    doc = tmp_path / "results.md"
    doc.write_text("# t\n\n<!-- table: tiny-wheels -->\n<!-- /table -->\n")
    assert _tables(manifest, "--write") == 0
    rows = _between(doc.read_text(), "tiny-wheels")
    expected = an.wheel_balance_markdown(an.wheel_balance(run, episodes=2, seed=0,
                                                          task_run_dir=run,
                                                          policies=("run", "task", "random")))
    exp_lines = expected.splitlines()
    assert rows[1].replace(" ", "") == exp_lines[0].replace(" ", "")        # the header
    for label, line in zip(("MISC, tiny", "task, tiny", "uniform random"), exp_lines[2:]):
        cells = line.split(" | ", 1)[1]
        assert f"| {label} | {cells}".replace(" ", "") in [x.replace(" ", "") for x in rows]
    capsys.readouterr()
    assert _tables(manifest, "--check") == 0
    # a random row with a run, or a run row without one, is refused
    bad = yaml.safe_load(manifest.read_text())
    bad["tables"]["tiny-wheels"]["rows"][2]["run"] = "wheels"
    manifest.write_text(yaml.safe_dump(bad))
    assert _tables(manifest, "--check") == 2
    assert "a random row takes no run" in capsys.readouterr().err


def test_reproduction_table_script_prints_the_methods_rows(site, capsys):
    d, manifest = site
    spec = importlib.util.spec_from_file_location(
        "reproduction_table", ROOT / "experiments" / "reproduction_table.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main([str(d / "exports" / "t-s[0-9]"), "--label", "tiny task", "--paper", "1.5"])
    printed = capsys.readouterr().out.strip().split("\n")
    man = tables.load_manifest(manifest)
    made = tables.render(man.tables["tiny-methods"], man.command)
    assert printed[:3] == made[1:4]


def test_cells_and_labels():
    assert tables.format_cell("{x:.3f}", {"x": -4e-6}, "t") == "0.000"
    assert tables.format_cell("{x:.3f}", {"x": -0.25}, "t") == "-0.250"
    assert tables.format_cell("{x:.0%}", {"x": -0.001}, "t") == "0%"
    assert tables.format_cell("{x:.1f} / {y:.1f}", {"x": 1.0, "y": float("nan")}, "t") == "-"
    with pytest.raises(ValueError, match="names z"):
        tables.format_cell("{z}", {"x": 1.0}, "t")
    assert [tables.step_label(s) for s in (40, 80_000, 1_120_000, 4_000_000)] == \
        ["40", "80k", "1.12 M", "4.00 M"]


# ---------------------------------------------------------------------------- committed docs
def test_every_registered_table_of_docs_results_agrees_with_its_exports():
    man = tables.load_manifest(RESULTS / "tables.yaml")
    out = tables.run(man, policies=False)
    assert not out.problems, out.problems
    bad = {n: out.diffs.get(n, s) for n, s in out.status.items() if s not in ("ok", "skipped")}
    assert not bad, "\n".join(f"{n}:\n{d}" for n, d in bad.items())
    # the tables of reproduction.md re-made from eval.csv, the current physics ones first
    names = set(man.tables)
    assert {"push-2026-12-18", "pnp-2026-12-18", "slide-2026-12-18"} <= names
    for t in man.tables.values():
        text = t.doc.read_text()
        assert f"`misc tables --write --only {t.name}`" in "\n".join(
            _between(text, t.name)), t.name


@pytest.mark.slow
def test_every_registered_policy_table_of_docs_results_agrees():
    """The policy-eval tables too (each evaluates its runs' final policies: minutes)."""
    man = tables.load_manifest(RESULTS / "tables.yaml")
    names = [n for n, t in man.tables.items() if t.needs_policy]
    if not names:
        pytest.skip("no policy-eval table is registered in docs/results/tables.yaml")
    out = tables.run(man, names)
    assert set(out.status.values()) == {"ok"}, "\n".join(out.diffs.values())


def test_the_committed_check_can_fail(tmp_path, capsys):
    """The same check on a copy of reproduction.md with one number changed fails, naming
    the table (the exports are linked, not copied)."""
    for d in ("push_runs", "pnp_runs", "slide_runs", "navigation_runs", "analyses_runs"):
        os.symlink(RESULTS / d, tmp_path / d)
    shutil.copy(RESULTS / "tables.yaml", tmp_path / "tables.yaml")
    for doc in ("navigation.md", "analyses.md"):  # their policy tables are skipped
        shutil.copy(RESULTS / doc, tmp_path / doc)
    text = (RESULTS / "reproduction.md").read_text()
    assert text.count("| Task-r + MISC | 3 | 4.00 M, 4.00 M, 4.00 M | 96.7% +- 3.2%") == 1
    (tmp_path / "reproduction.md").write_text(text.replace(
        "| Task-r + MISC | 3 | 4.00 M, 4.00 M, 4.00 M | 96.7% +- 3.2%",
        "| Task-r + MISC | 3 | 4.00 M, 4.00 M, 4.00 M | 97.7% +- 3.2%"))
    assert _tables(tmp_path / "tables.yaml", "--no-policies") == 1
    out, err = capsys.readouterr()
    assert "differs  push-2026-12-18" in out and "push-2026-12-18" in err
    assert "ok       pnp-2026-12-18" in out


def test_the_default_manifest_from_the_repository_root(monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    assert main(["tables", "--list"]) == 0
    listed = capsys.readouterr().out
    assert "push-2026-12-18  [methods, eval.csv] in docs/results/reproduction.md" in listed
    monkeypatch.chdir(ROOT / "docs")
    assert main(["tables"]) == 2
    assert "give --manifest FILE" in capsys.readouterr().err


def test_tables_has_help(capsys):
    with pytest.raises(SystemExit) as e:
        main(["tables", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--check" in out and "--write" in out and "--no-policies" in out
    np.testing.assert_equal(True, "docs/results/tables.yaml" in " ".join(out.split()))
