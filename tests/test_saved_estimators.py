"""Saved estimators keep loading: tests/data/estimators holds one file per method (MISC,
MISC-v, ICM, empowerment, VIME) written by an earlier version of the code
(tests/data/make_estimators.py). Loaded with today's code, each gives the recorded rewards,
and one more update on the same fixed episodes gives the recorded rewards after it (so the
optimiser state, generator and update count were restored as well)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from misc.run import checkpoint as ck

DATA = Path(__file__).parent / "data"
sys.path.insert(0, str(DATA))
import make_estimators as fx  # noqa: E402

RECORD = json.loads((DATA / "estimators" / "rewards.json").read_text())
SELF_DESCRIBING = ("misc", "misc-v", "vime")     # rebuilt from the file alone (misc-r of them)


@pytest.mark.parametrize("name", sorted(fx.METHODS))
def test_saved_estimator_loads_into_a_template_and_rewards_match(name):
    est = ck.load_intrinsic(DATA / "estimators" / f"{name}.pt", name, fx.layout(), 3,
                            template=fx.build(name))
    assert type(est).__name__ == RECORD[name]["class"]
    np.testing.assert_allclose(fx.rewards(est), RECORD[name]["rewards"], rtol=1e-6, atol=1e-9)
    est.update(*fx.episodes(2))
    np.testing.assert_allclose(fx.rewards(est), RECORD[name]["rewards_after_update"],
                               rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("name", SELF_DESCRIBING)
def test_self_describing_files_load_without_a_template(name):
    est = ck.load_intrinsic(DATA / "estimators" / f"{name}.pt", name, fx.layout(), 3)
    assert type(est).__name__ == RECORD[name]["class"]
    np.testing.assert_allclose(fx.rewards(est), RECORD[name]["rewards"], rtol=1e-6, atol=1e-9)


def test_the_fixtures_are_not_fresh_estimators():
    """The recorded rewards come from trained weights: a fresh estimator differs."""
    for name in fx.METHODS:
        assert not np.allclose(fx.rewards(fx.build(name)), RECORD[name]["rewards"]), name
