"""The two evaluation protocols (misc.run.protocols): held-out episodes (the same at every
evaluation) and the paper's fresh episodes (new ones every time). Fresh seeds never repeat
and never meet a held-out or training seed; the fresh columns of eval.csv in tiny lean
DDPG, SB3 PPO and lean PPO runs (training unchanged by them); old eval.csv files without
the columns still load everywhere; the best-of-K formula against a simulation; the
zero-action levels on FetchReach."""
import csv
import json
import math
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import bullet_envs  # noqa: F401
from misc.commands.cli import main
from misc.configuration.config import EVAL_EPISODES_MAX, N_ENVS_MAX, SEED_MAX, TrainConfig
from misc.run import protocols as pr
from misc.run.metrics import EVAL_COLUMNS, EvalCSV

from tiny_goal_env import TINY_LEAN, TINY_PPO

ROOT = Path(__file__).resolve().parents[1]
REACH = "bullet_envs/FetchReach-v1"
#: an eval.csv written before the fresh columns (a recorded 4 M-step Task-r + MISC run)
OLD_RUN = ROOT / "docs/results/push_runs/2026-12-18/push-miscr-s0"


def rows(run_dir):
    with open(Path(run_dir) / "eval.csv", newline="") as f:
        return list(csv.DictReader(f))


# ------------------------------------------------------------------------------ seeds
def test_fresh_seeds_never_repeat_and_meet_no_heldout_or_training_seed():
    steps = list(range(80_000, 4_000_001, 80_000)) + [4_000_000 + 1_600]
    for run_seed in (0, 1, 7, SEED_MAX):
        seen = set()
        for step in steps:
            s = pr.fresh_seeds(run_seed, step, pr.PAPER_FRESH_EPISODES)
            assert len(set(s)) == len(s) and not seen & set(s)
            seen |= set(s)
        held = set(pr.heldout_seeds(run_seed, 100))
        assert not seen & held and min(seen) >= pr.FRESH_SEED_BASE
    # run seeds never share a fresh episode either
    a, b = set(pr.fresh_seeds(0, 80_000, 320)), set(pr.fresh_seeds(1, 80_000, 320))
    assert not a & b
    # every held-out, baseline and training seed lies below the zero-action sample, and
    # that below the fresh seeds (the largest of each: the largest seed, step and count)
    step_max = pr.FRESH_STEP_SPAN - 1
    heldout_max = pr.HELDOUT_SEED_BASE + pr.HELDOUT_SEED_STRIDE * SEED_MAX + EVAL_EPISODES_MAX
    training_max = 100_003 * SEED_MAX + step_max + N_ENVS_MAX   # lean DDPG's resets
    assert max(heldout_max, 2_000_000 + 1000 * SEED_MAX + 1000, training_max,
               SEED_MAX + step_max + N_ENVS_MAX) < pr.ZERO_ACTION_SEED_BASE
    assert pr.ZERO_ACTION_SEED_BASE + pr.ZERO_ACTION_EPISODES_MAX <= pr.FRESH_SEED_BASE
    assert pr.FRESH_EPISODE_SPAN >= EVAL_EPISODES_MAX
    # the same evaluation (a resumed run redoing it) gets the same seeds
    assert pr.fresh_seeds(3, 160_000, 10) == pr.fresh_seeds(3, 160_000, 10)
    with pytest.raises(ValueError):
        pr.fresh_seeds(0, pr.FRESH_STEP_SPAN, 10)
    with pytest.raises(ValueError):
        pr.fresh_seeds(-1, 0, 10)


def test_heldout_seeds_are_the_engines():
    from misc.lean.trainer import EVAL_SEED_BASE as LEAN
    from misc.sb3.trainer import EVAL_SEED_BASE as SB3

    assert LEAN == SB3 == pr.HELDOUT_SEED_BASE
    assert pr.heldout_seeds(2, 3) == [LEAN + 2000, LEAN + 2001, LEAN + 2002]


def test_fresh_episodes_by_preset():
    assert TrainConfig(preset="paper").resolve().eval_fresh_episodes == pr.PAPER_FRESH_EPISODES
    assert TrainConfig(preset="paper", algo="sac").resolve().eval_fresh_episodes == 320
    assert TrainConfig(preset="paper", algo="ppo", env_id="bullet_envs/PlayGround-v1"
                       ).resolve().eval_fresh_episodes == 0
    for preset in ("schedule", "demo", None):
        assert TrainConfig(preset=preset).resolve().eval_fresh_episodes == 0
    assert TrainConfig(preset="paper", eval_fresh_episodes=0).resolve().eval_fresh_episodes == 0
    with pytest.raises(ValueError, match="eval_fresh_episodes"):
        TrainConfig.from_dict({"eval_fresh_episodes": -1})


# --------------------------------------------------------------------- training runs
def _same(a, b, path=""):
    """Equal nested checkpoint contents (tensors bit for bit, generator states too)."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _same(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), path
    elif isinstance(a, np.ndarray):
        assert np.array_equal(a, b), path
    else:
        assert a == b, (path, a, b)


def _lean_reach(run_dir, fresh):
    from misc.run.train import train

    cfg = TrainConfig(env_id=REACH, algo="ddpg", reward="task", engine="lean", n_envs=2,
                      total_steps=200, eval_every=100, eval_episodes=2,
                      eval_fresh_episodes=fresh, checkpoint_every=0, run_dir=str(run_dir),
                      device="cpu", algo_kwargs=dict(TINY_LEAN))
    train(cfg, progress=False)
    return rows(run_dir)


def test_lean_ddpg_run_logs_fresh_episodes_and_trains_as_without(tmp_path):
    with_fresh = _lean_reach(tmp_path / "f", 3)
    assert list(with_fresh[0]) == list(EVAL_COLUMNS)
    assert [r["step"] for r in with_fresh] == ["100", "200"]
    for r in with_fresh:
        assert r["fresh_episodes"] == "3" and 0.0 <= float(r["fresh_success"]) <= 1.0
    without = _lean_reach(tmp_path / "n", 0)
    assert all(r["fresh_success"] == r["fresh_episodes"] == "" for r in without)
    # the fresh episodes change nothing else: same held-out figures, same final weights
    keep = ("step", "episodes", "success_rate", "mean_task_reward")
    assert [[r[k] for k in keep] for r in with_fresh] == [[r[k] for k in keep] for r in without]
    a, b = (torch.load(sorted((tmp_path / d / "checkpoints").iterdir())[-1] / "agent.pt",
                       weights_only=True) for d in ("f", "n"))
    _same(a, b)
    s = pr.protocol_summary(tmp_path / "f")
    assert s["fresh"]["evaluations"] == 2 and s["fresh"]["episodes"] == 3
    assert s["heldout"]["episodes"] == 2 and s["heldout"]["final"] == float(with_fresh[-1]["success_rate"])


@pytest.mark.parametrize("engine,env_id", [("sb3", "TinyBall-v0"),
                                           ("lean-ppo", "bullet_envs/PlayGround-v1")])
def test_ppo_runs_log_fresh_episodes(tmp_path, engine, env_id):
    from misc.run.train import train

    kw = dict(TINY_PPO) if engine == "sb3" else {"n_steps": 40, "batch_size": 40,
                                                  "n_epochs": 1, "net_arch": [16, 16]}
    cfg = TrainConfig(env_id=env_id, algo="ppo", reward="task", engine=engine, n_envs=2,
                      total_steps=160, eval_every=80, eval_episodes=1, eval_fresh_episodes=2,
                      checkpoint_every=0, run_dir=str(tmp_path / engine), device="cpu",
                      algo_kwargs=kw)
    train(cfg, progress=False)
    got = rows(tmp_path / engine)
    assert got and list(got[0]) == list(EVAL_COLUMNS)
    assert all(r["fresh_episodes"] == "2" and r["fresh_success"] != "" for r in got)


def test_fresh_columns_play_the_fresh_seeds():
    class Cfg:
        seed, eval_fresh_episodes = 4, 3

    seen = []
    out = pr.fresh_columns(Cfg, 800, lambda s: seen.extend(s) or [1.0, 0.0, 1.0])
    assert seen == pr.fresh_seeds(4, 800, 3)
    assert out == {"fresh_success": pytest.approx(2 / 3), "fresh_episodes": 3}
    Cfg.eval_fresh_episodes = None                      # a config from before the field
    off = pr.fresh_columns(Cfg, 800, lambda s: pytest.fail("ran episodes"))
    assert math.isnan(off["fresh_success"]) and math.isnan(off["fresh_episodes"])


# ------------------------------------------------------------------- old eval.csv files
def test_an_old_eval_csv_without_the_columns_loads_everywhere(tmp_path, capsys):
    from misc.paper.plot import read_eval_csv
    from misc.paper.reproduce import _metric_summary
    from misc.paper.sweep import summarise_run

    old = tmp_path / "old"
    shutil.copytree(OLD_RUN, old, ignore=shutil.ignore_patterns("checkpoints"))
    assert "fresh_success" not in rows(old)[0]
    s = pr.protocol_summary(old)
    assert s["fresh"] == {"evaluations": 0, "final": None, "best": None, "best_step": None,
                          "episodes": None}
    assert s["heldout"]["evaluations"] == 50 and s["heldout"]["episodes"] == 100
    assert s["heldout"]["best"] == pytest.approx(0.99) and s["heldout"]["final"] == pytest.approx(0.97)
    assert "fresh_success" not in read_eval_csv(old / "eval.csv")
    assert summarise_run(old)["best_success"] == pytest.approx(0.99)
    assert _metric_summary(old, "success_rate")["final_success"] == pytest.approx(0.97)
    assert main(["eval", str(old), "--protocols"]) == 0
    out = capsys.readouterr().out
    assert "best 99.0%" in out and "paper (fresh episodes per evaluation): not recorded" in out
    assert main(["eval", str(old), "--protocols", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["heldout"]["best_step"] == 3_120_000
    # a resume rewrites it with the new header and keeps the old rows, fresh cells empty
    log = EvalCSV(old / "eval.csv", keep_upto=400_000)
    log.append({"step": 480_000, "success_rate": 0.5, "fresh_success": 0.25, "fresh_episodes": 4})
    got = rows(old)
    assert list(got[0]) == list(EVAL_COLUMNS) and len(got) == 6
    assert got[0]["fresh_success"] == "" and got[-1]["fresh_success"] == "0.25"
    assert pr.protocol_summary(old)["fresh"]["best"] == 0.25


# ------------------------------------------------------------------- best of K
@pytest.mark.parametrize("p,n,k", [(0.072, 320, 50), (0.072, 10, 50), (0.3, 20, 5),
                                   (0.0, 10, 3), (0.01, 100, 1)])
def test_best_of_k_formula_matches_a_simulation(p, n, k):
    exact = pr.expected_best_of_k(p, n, k)
    dist = pr.best_of_k_distribution(p, n, k)
    assert dist.sum() == pytest.approx(1.0) and (dist >= 0).all()
    draws = 20_000
    rng = np.random.default_rng(1)
    best = rng.binomial(n, p, size=(draws, k)).max(axis=1) / n
    se = max(best.std() / math.sqrt(draws), 1e-12)
    assert abs(best.mean() - exact) < 4 * se + 1e-12
    assert pr.simulate_best_of_k(p, n, k, 2_000) == pytest.approx(exact, abs=0.01)
    if k == 1:
        assert exact == pytest.approx(p)                 # one evaluation: the mean
    assert pr.best_of_k_quantile(p, n, k, 0.05) <= exact <= pr.best_of_k_quantile(p, n, k, 0.95)


def test_best_of_k_at_the_papers_protocol():
    """A do-nothing policy at 7.2% scores about 10.6% best under the paper's protocol."""
    assert pr.expected_best_of_k(0.072, 320, 50) == pytest.approx(0.106, abs=0.001)


# ------------------------------------------------------------------- zero action
def test_zero_action_levels_on_fetchreach(capsys):
    z = pr.zero_action_levels(REACH, episodes=12, run_seeds=(0, 1), heldout_episodes=5,
                              fresh_episodes=10, evaluations=4)
    env = gym.make(REACH)
    direct = []
    for seed in pr.heldout_seeds(0, 5):
        env.reset(seed=seed)
        for _ in range(50):
            *_, info = env.step(np.zeros(4))
        direct.append(float(info["is_success"]))
    env.close()
    assert z["heldout"]["by_seed"][0] == pytest.approx(np.mean(direct))
    pop = z["population"]
    assert pop["episodes"] == 12 and pop["rate"] == pop["successes"] / 12
    assert pop["ci95"][0] <= pop["rate"] <= pop["ci95"][1]
    paper = z["paper"]
    assert paper["expected_best"] == pytest.approx(pr.expected_best_of_k(pop["rate"], 10, 4))
    assert paper["expected_best"] >= paper["expected_final"] == pop["rate"]
    assert main(["zero-action", REACH, "--episodes", "12", "--seeds", "0,1",
                 "--heldout-episodes", "5", "--fresh-episodes", "10", "--evaluations", "4"]) == 0
    out = capsys.readouterr().out
    assert f"({pop['successes']} of 12 episodes" in out and "best of 4 evaluations of 10" in out
