"""Runs with a frozen estimator (misc-r, misc-p, misc-t, misc-f) whose source run trained
another registered method than MISC (ICM, empowerment): they validate without a MISC
objective, train, resume, and ``misc eval`` loads their estimator (built from the source
run's config, misc.run.intrinsic.template_for), also through a chain of such runs."""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from misc.run import checkpoint as ck
from misc.commands.cli import main
from misc.run.intrinsic import estimator_method
from misc.run.runs import load_run
from misc.run.train import train

sys.path.insert(0, str(Path(__file__).parent))
from tiny_goal_env import tiny_config  # noqa: E402


def _rewards(est, n: int = 16) -> np.ndarray:
    """The estimator's rewards of fixed random TinyGoal-v0 transitions (6-d state, 3-d action)."""
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, 6)).astype(np.float32)
    nxt = obs + rng.normal(scale=0.1, size=obs.shape).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, 3)).astype(np.float32)
    return np.asarray(est.reward(obs, nxt, act), dtype=np.float64)


@pytest.mark.parametrize("method,engine", [("icm", "lean"), ("empowerment", "lean"),
                                           ("icm", "sb3")])
def test_misc_r_from_a_registered_method_evaluates_and_resumes(tmp_path, method, engine, capsys):
    src = tmp_path / method
    train(tiny_config(src, engine=engine, reward=method, objective=None, intrinsic={},
                      total_steps=60, eval_every=60, checkpoint_every=60), progress=False)
    r = tmp_path / "r"
    # objective=None: TinyGoal-v0 has no default MISC objective, and ICM needs none
    cfg = tiny_config(r, engine=engine, reward="misc-r", objective=None, intrinsic={},
                      estimator_from=str(src), total_steps=60, eval_every=60,
                      checkpoint_every=60)
    assert estimator_method(cfg.resolve()) == method
    train(cfg, progress=False)
    assert main(["eval", str(r), "--episodes", "1"]) == 0
    assert "success rate" in capsys.readouterr().out
    source, frozen = load_run(src).intrinsic, load_run(r).intrinsic
    assert type(frozen) is type(source) and frozen.frozen
    np.testing.assert_allclose(_rewards(frozen), _rewards(source), rtol=1e-6, atol=1e-7)
    # resume
    train(cfg.replace(total_steps=120), progress=False)
    assert ck.read_state(ck.latest_checkpoint(r))["step"] >= 120
    np.testing.assert_allclose(_rewards(load_run(r).intrinsic), _rewards(source),
                               rtol=1e-6, atol=1e-7)


def test_a_chain_of_frozen_runs_and_a_missing_source(tmp_path, capsys):
    src = tmp_path / "icm"
    train(tiny_config(src, engine="lean", reward="icm", objective=None, intrinsic={},
                      total_steps=60, eval_every=60, checkpoint_every=60), progress=False)
    r1, r2 = tmp_path / "r1", tmp_path / "r2"
    for run, source in ((r1, src), (r2, r1)):
        train(tiny_config(run, engine="lean", reward="misc-r", objective=None, intrinsic={},
                          estimator_from=str(source), total_steps=60, eval_every=60,
                          checkpoint_every=60), progress=False)
    assert main(["eval", str(r2), "--episodes", "1"]) == 0
    np.testing.assert_allclose(_rewards(load_run(r2).intrinsic), _rewards(load_run(src).intrinsic),
                               rtol=1e-6, atol=1e-7)
    # the source run gone: the estimator cannot be rebuilt, and the error says so
    shutil.rmtree(src)
    capsys.readouterr()
    assert main(["eval", str(r1), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "icm" in err and "source run" in err
