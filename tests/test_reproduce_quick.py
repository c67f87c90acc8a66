"""Every ``misc reproduce NAME --quick`` end to end, through the command line, as the
README tells a user to run it (slow: about 15-30 minutes on 2 cores; ``--runslow``).

All names run in one working directory with the default runs folders
(``runs/reproduce/NAME-quick``), in ``misc.paper.reproduce.names()`` order, so the analyses that
need a trained MISC run (mi-before-after, mi-trajectory) reuse the quick MISC run of
pickandplace-table, as a user's later command would."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from misc.paper import reproduce as rp

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("reproduce-quick")


def _run(args, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "misc.commands.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=3600)


@pytest.mark.parametrize("name", rp.names())
def test_reproduce_quick_writes_its_report(name, workdir):
    results = workdir / "results"
    proc = _run(["reproduce", name, "--quick", "--results", str(results)], workdir)
    assert proc.returncode == 0, f"misc reproduce {name} --quick failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    report = results / f"{name}-quick.md"
    assert report.is_file(), f"no report {report}; output:\n{proc.stdout[-2000:]}"
    text = report.read_text()
    assert text.startswith(f"# {name} (quick budget)")
    if name in rp.EXPERIMENTS:
        assert "|---" in text, text[:2000]
        for row in rp.get(name).rows:
            if getattr(row, "scored", True):
                assert row.label in text, f"row {row.label!r} missing from {report}"
        # a second call finds every run done
        again = _run(["reproduce", name, "--quick", "--results", str(results), "--dry-run"],
                     workdir)
        assert again.returncode == 0, again.stderr[-2000:]
        assert "0 to resume, 0 to start" in again.stdout, again.stdout[-2000:]
    elif name == "mi-trajectory":
        assert (results / f"{name}-quick.png").is_file()
    else:
        assert "|---" in text, text[:2000]
