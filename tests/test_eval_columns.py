"""eval.csv carries the intrinsic reward's statistics (the ``mi_reward_*`` columns) for every
intrinsic reward method on both engines, DISCERN's goal reward included (on the sb3 engine
the recorder keeps the goals the policy pursued, misc.run.metrics.EpisodeRecorder)."""
from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from misc.run import checkpoint as ck
from misc.run.metrics import EpisodeRecorder, mi_stats
from misc.run.train import train

sys.path.insert(0, str(Path(__file__).parent))
from tiny_goal_env import tiny_config  # noqa: E402

#: mode -> its tiny settings (small networks)
MODES = {
    "misc": {"hidden": [16]},
    "icm": {},
    "empowerment": {},
    "vime": {"hidden": [8], "batch_size": 32},
    "misc-v": {"hidden": [8], "embed_dim": 4},
    "discern": {},
    "r+discern": {},
    "misc+discern": {},
    "diayn": {"n_skills": 2, "state": "object_pos", "hidden": [16]},
}


def _rows(run_dir):
    with open(Path(run_dir) / ck.EVAL_FILE, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("engine", ["sb3", "lean"])
@pytest.mark.parametrize("mode", sorted(MODES))
def test_every_method_writes_its_reward_statistics(tmp_path, mode, engine):
    objective = "grip_pos:object_pos" if mode in ("misc", "misc-v", "misc+discern") else None
    cfg = tiny_config(tmp_path / "run", engine=engine, reward=mode, objective=objective,
                      intrinsic=MODES[mode], total_steps=100, eval_every=100,
                      checkpoint_every=100)
    train(cfg, progress=False)
    row = _rows(tmp_path / "run")[-1]
    for col in ("mi_reward_mean", "mi_reward_std", "mi_reward_max"):
        assert row[col] != "", (mode, engine, col)
        assert math.isfinite(float(row[col]))
    assert float(row["mi_reward_max"]) >= float(row["mi_reward_mean"])
    assert float(row["mi_reward_std"]) >= 0.0


class _GoalReward:
    """A reward of a goal: -|achieved x - goal x| at every step (known answer)."""

    uses_goals = True

    def reward(self, obs, next_obs, actions, goals=None, last=None):
        assert goals is not None and last is not None
        return -np.abs(next_obs[:, 0] - goals[:, 0])


class _Model:
    def __init__(self, obs):
        self._last_obs = obs

    def get_vec_normalize_env(self):
        return None


def test_recorder_keeps_the_goal_of_each_step():
    """Two envs, episodes of 2 steps; env 1's goal changes at its reset. The goal of a
    transition is the one of the observation its action was taken in."""
    def obs(x, g):
        return {"observation": np.array(x, np.float32).reshape(2, 1),
                "desired_goal": np.array(g, np.float32).reshape(2, 1)}

    rec = EpisodeRecorder(2, "observation", goal_key="desired_goal")
    start = obs([0, 0], [5, 7])
    rec.reset_tracking(_Model(start))
    acts = np.zeros((2, 1), np.float32)
    rec.step(_Model(start), {"dones": [False, False], "new_obs": obs([1, 1], [5, 7]),
                             "infos": [{}, {}], "actions": acts})
    term = [{"terminal_observation": obs([2, 2], [5, 7])["observation"][0]},
            {"terminal_observation": obs([2, 2], [5, 7])["observation"][1]}]
    rec.step(_Model(start), {"dones": [True, True], "new_obs": obs([0, 0], [6, 9]),
                             "infos": term, "actions": acts})
    traj, a, goals = rec.batch_with_goals()
    assert traj.shape == (2, 3, 1) and a.shape == (2, 2, 1)
    np.testing.assert_array_equal(goals[:, :, 0], [[5, 5], [7, 7]])
    stats = mi_stats(_GoalReward(), (traj, a), goals=goals)
    # rewards: env 0: -|1-5|, -|2-5| ; env 1: -|1-7|, -|2-7|
    assert stats["mi_reward_mean"] == pytest.approx(np.mean([-4, -3, -6, -5]))
    assert stats["mi_reward_max"] == pytest.approx(-3.0)
    # without goals the figures of a reward of a goal are NaN, never a wrong number
    assert math.isnan(mi_stats(_GoalReward(), (traj, a))["mi_reward_mean"])
    rec_plain = EpisodeRecorder(2, "observation")
    rec_plain.reset_tracking(_Model(start))
    assert rec_plain._last_goal is None
