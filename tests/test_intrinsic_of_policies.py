"""experiments/intrinsic_of_policies.py: a navigation run's estimator scores reference
policies and the run's own policy on the same seeded episodes."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "docs/results/navigation_runs/2026-12-22/nav-empowerment-s0"


def load():
    spec = importlib.util.spec_from_file_location(
        "intrinsic_of_policies", ROOT / "experiments" / "intrinsic_of_policies.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.skipif(not RUN.is_dir(), reason="the exported navigation run is not in this checkout")
def test_scores_every_policy_with_the_runs_estimator(capsys):
    assert load().main([str(RUN), "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    rows = {line.split(" | ")[0].lstrip("| "): line.strip("|").split(" | ")
            for line in out.splitlines() if line.startswith("| ") and "---" not in line}
    assert set(rows) >= {"standing still", "uniform random", "scripted chaser",
                         "the run's final policy"}
    still, chaser = rows["standing still"], rows["scripted chaser"]
    assert float(still[5]) == 0.0                       # robot path: it does not move
    assert still[2] == "-"                             # never within reach of the ball
    assert float(chaser[4]) > 20                        # the chaser reaches the ball
    assert chaser[2] != "-" and float(chaser[6]) > 0    # ... and moves it


def test_refuses_zero_episodes():
    with pytest.raises(SystemExit):
        load().main([str(RUN), "--episodes", "0"])
