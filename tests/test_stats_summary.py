"""misc.paper.stats.summarise: the one rule for what a set of per-seed values is reported
as. One seed: the value. 2-4 seeds: the seeds, the mean and std, the Student-t interval
(checked against scipy.stats.t) and the range, never a bootstrap "95% CI". 5 or more: the
IQM with rliable's stratified-bootstrap interval."""
from __future__ import annotations

import numpy as np
import pytest

from misc.paper import stats


def test_summarise_t_interval_matches_scipy():
    from scipy import stats as sst

    v = [0.64, 0.51, 0.71]
    s = stats.summarise(v)
    lo, hi = sst.t.interval(0.95, df=2, loc=np.mean(v), scale=sst.sem(v))
    assert s.method == stats.T_INTERVAL and s.label == "t-interval, n=3"
    assert s.interval == pytest.approx((lo, hi), abs=1e-12)
    assert s.point == pytest.approx(np.mean(v)) and s.range == (0.51, 0.71)
    assert s.std == pytest.approx(np.std(v, ddof=1))
    text = s.text(pct=True)
    assert text.startswith("62.0% +- 10.1% (seeds 64.0%, 51.0%, 71.0%; t-interval, n=3: [")
    assert "range [51.0%, 71.0%]" in text and "95% CI" not in text and "IQM" not in text
    # the interval leaves the range of the data, as a bootstrap over 3 seeds cannot
    assert s.interval[0] < min(v) and s.interval[1] > max(v)


def test_summarise_two_seeds_one_seed_and_bounds():
    from scipy import stats as sst

    s = stats.summarise([0.9, 0.95])
    assert s.label == "t-interval, n=2"
    half = sst.t.ppf(0.975, 1) * np.std([0.9, 0.95], ddof=1) / np.sqrt(2)
    assert s.interval == pytest.approx((0.925 - half, 0.925 + half))
    clipped = stats.summarise([0.9, 0.95], bounds=(0.0, 1.0))
    assert clipped.interval[1] == 1.0 and clipped.interval[0] == pytest.approx(0.925 - half)
    one = stats.summarise([0.55])
    assert one.method == stats.ONE_SEED and one.label == "one seed" and one.interval is None
    assert one.text(pct=True) == "55.0% (one seed)"
    assert stats.summarise([2.5]).text() == "2.5 (one seed)"
    with pytest.raises(ValueError):
        stats.summarise([])
    with pytest.raises(ValueError):
        stats.summarise([0.1, float("nan")])


def test_summarise_five_seeds_uses_the_iqm_bootstrap():
    v = [0.1, 0.2, 0.3, 0.4, 0.9]
    s = stats.summarise(v, reps=300)
    agg = stats.aggregate({"x": v}, reps=300)["x"]
    assert s.method == stats.IQM_BOOTSTRAP and s.n == 5
    assert s.label == "IQM, 95% stratified-bootstrap CI, n=5"
    assert s.point == pytest.approx(agg.iqm) and s.interval == pytest.approx(agg.iqm_ci)
    assert s.mean == pytest.approx(np.mean(v))
    text = s.text(pct=True)
    assert text.startswith("IQM ") and "95% stratified-bootstrap CI, n=5" in text
    assert "mean 38.0% +- " in text
    assert stats.MIN_BOOTSTRAP_SEEDS == 5
    assert stats.summarise(v[:4]).method == stats.T_INTERVAL
