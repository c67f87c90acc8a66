"""misc.paper.analyses: the paper's controllable-states table, MI before / after training and
the MI reward over one episode, on tiny budgets with known answers; ``misc discover``."""
import json
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.envs.registration import register, registry

import tiny_goal_env  # noqa: F401  (registers TinyGoal-v0)
from bullet_envs.layout import ObsLayout
from misc.paper import analyses as A
from misc.commands.cli import main
from misc.run.train import train
from tiny_goal_env import tiny_config

TOY = "AnalysesToy-v0"


class ToyEnv(gym.Env):
    """A gripper moved by ``0.1 * action`` (``grip_velp``: that last displacement), an
    object out of its reach (never moves) and a "wind" that drifts by itself: a random
    walk the action has no part in."""

    metadata = {"render_modes": []}
    obs_layout = ObsLayout((("grip_pos", 3), ("object_pos", 3), ("wind", 2), ("grip_velp", 3)))
    obs_key = None

    def __init__(self):
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (11,), np.float64)

    def _obs(self):
        return np.concatenate([self.grip, self.obj, self.wind, self.velp])

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.grip = self.np_random.uniform(-0.2, 0.2, 3)
        self.obj = self.np_random.uniform(0.8, 0.9, 3)
        self.wind = np.zeros(2)
        self.velp = np.zeros(3)
        return self._obs(), {}

    def step(self, action):
        self.velp = 0.1 * np.clip(np.asarray(action, np.float64), -1, 1)
        self.grip = self.grip + self.velp
        self.wind = self.wind + self.np_random.normal(0.0, 0.1, 2)
        return self._obs(), 0.0, False, False, {}


class NoLayoutEnv(ToyEnv):
    obs_layout = None


class DropEnv(tiny_goal_env.TinyGoalEnv):
    """TinyGoal with the object starting at the gripper, dragged along for the first 5
    steps and then dropped: every episode of a moving gripper has steps where the object
    moves and steps where it is still."""

    def _reset_world(self, seed):
        super()._reset_world(seed)
        self.obj = self.grip + 0.05
        self.t = 0

    def _move(self, action):
        if self.t < 5:
            super()._move(action)
        else:
            a = np.clip(np.asarray(action, dtype=np.float64).reshape(3), -1, 1)
            self.grip = np.clip(self.grip + 0.1 * a, -1, 1)
        self.t += 1


for _id, _cls in ((TOY, ToyEnv), ("AnalysesNoLayout-v0", NoLayoutEnv),
                  ("AnalysesDrop-v0", DropEnv)):
    if _id not in registry:
        register(id=_id, entry_point=f"{__name__}:{_cls.__name__}",
                 max_episode_steps=tiny_goal_env.STEPS if _cls is DropEnv else 20)


@pytest.fixture(scope="module")
def toy_rows():
    return A.controllable_states(TOY, episodes=40, steps_per_estimate=100, batch_episodes=30,
                                 seed=0)


def test_controlled_slice_scores_high_and_uncontrolled_ones_about_zero(toy_rows):
    by = {r.slice: r for r in toy_rows}
    assert [r.slice for r in toy_rows][0] == "grip_pos"
    assert by["grip_pos"].mi > 0.5              # its change is a function of the action
    assert abs(by["wind"].mi) < 0.05            # moves, but not with the action
    assert abs(by["object_pos"].mi) < 0.01      # never moves: at most 0
    assert by["object_pos"].mi <= 1e-6
    for r in toy_rows:
        assert r.episodes == 10 and r.target == "delta"
        assert math.isfinite(r.std) and r.sem == pytest.approx(r.std / math.sqrt(10))
    assert [r.mi for r in toy_rows] == sorted((r.mi for r in toy_rows), reverse=True)


def test_next_value_target_pairs_the_action_with_the_state_it_produced():
    """``target="next"`` pairs ``a_t`` with ``s_t+1``: the velocity it set scores high (with
    ``s_t`` it would score 0), the next value of a random-walk position far lower than its
    change does; a slice the action does not move stays at about 0 either way."""
    env = gym.make(TOY)
    ro = A.collect_rollouts(env, 40, seed=1)
    env.close()
    kw = dict(rollouts=ro, slices=["grip_pos", "grip_velp", "wind"], steps_per_estimate=100,
              batch_episodes=30, seed=1)
    delta = {r.slice: r.mi for r in A.controllable_states(target="delta", **kw)}
    nxt = {r.slice: r.mi for r in A.controllable_states(target="next", **kw)}
    assert nxt["grip_velp"] > 0.5
    assert nxt["grip_pos"] < delta["grip_pos"] - 0.3 and nxt["grip_pos"] < nxt["grip_velp"] - 0.3
    assert abs(nxt["wind"]) < 0.05


def test_suggest_objective_and_markdown(toy_rows):
    sug = A.suggest_objective(toy_rows)
    assert sug.spec == "grip_pos:object_pos"
    assert "grip_pos" in sug.reasoning and "object_pos" in sug.reasoning
    md = A.to_markdown(toy_rows)
    assert md.splitlines()[2].startswith("| MI(action; grip_pos) (change) |")
    assert len(md.splitlines()) == 2 + len(toy_rows)
    # relative slices are left out of the controllable side, positions preferred
    rows = [A.SliceMI("object_rel_pos", 3, 1.0, 0, 0), A.SliceMI("gripper_state", 2, 0.9, 0, 0),
            A.SliceMI("grip_pos", 3, 0.5, 0, 0), A.SliceMI("object_velr", 3, 0.0, 0, 0),
            A.SliceMI("object_pos", 3, 0.01, 0, 0)]
    sug = A.suggest_objective(rows)
    assert sug.spec == "grip_pos:object_pos" and "object_rel_pos" in sug.reasoning
    with pytest.raises(ValueError):
        A.suggest_objective(rows[:1])


def test_controllable_states_bad_input():
    with pytest.raises(ValueError, match="unknown env"):
        A.controllable_states("NoSuchEnv-v9", episodes=4, steps_per_estimate=1)
    with pytest.raises(ValueError, match="obs_layout"):
        A.controllable_states("AnalysesNoLayout-v0", episodes=4, steps_per_estimate=1)
    with pytest.raises(ValueError, match="unknown state name"):
        A.controllable_states(TOY, slices=["grip_pos", "nope"], episodes=4, steps_per_estimate=1)
    with pytest.raises(ValueError, match="episodes"):
        A.controllable_states(TOY, episodes=3, steps_per_estimate=1)
    with pytest.raises(ValueError, match="steps_per_estimate"):
        A.controllable_states(TOY, episodes=4, steps_per_estimate=0)
    with pytest.raises(ValueError, match="target"):
        A.controllable_states(TOY, episodes=4, steps_per_estimate=1, target="both")


def test_episode_bound_of_a_static_goal_is_at_most_zero():
    env = gym.make(TOY)
    ro = A.collect_rollouts(env, 6, seed=2)
    env.close()
    est = A.train_estimator("grip_pos:object_pos+wind", ro.layout, ro.states, None, steps=5,
                            seed=0)
    b = A.episode_bounds(est, ro.states)
    assert b.shape == (2, 6) and np.isfinite(b).all()
    assert (b[0] <= 1e-6).all()                 # object_pos constant in every episode


# ------------------------------------------------------------------ trained run
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("analyses") / "run"
    return train(tiny_config(out, env_id="AnalysesDrop-v0", total_steps=200), progress=False)


def test_mi_before_after(run_dir):
    rows = A.mi_before_after(run_dir, episodes=16, steps=30, batch_episodes=8)
    assert [r.spec for r in rows] == ["grip_pos:object_pos"]   # the paper's pairs in the layout
    r = rows[0]
    assert r.paper == (0.003, 0.164) and r.episodes == 4
    for v in (r.before, r.after, r.before_std, r.after_std, r.before_sem, r.after_sem):
        assert math.isfinite(v)
    md = A.before_after_markdown(rows)
    assert "MI(grip_pos; object_pos)" in md and "0.164" in md
    again = A.mi_before_after(run_dir, pairs=["grip_pos:object_pos"], episodes=16, steps=30,
                              batch_episodes=8)
    assert again[0].to_dict() == r.to_dict()   # seeded: the same numbers
    with pytest.raises(ValueError, match="unknown state name"):
        A.mi_before_after(run_dir, pairs=[("grip_pos", "ball_pos")], episodes=4, steps=1)
    with pytest.raises(ValueError, match="episodes"):
        A.mi_before_after(run_dir, episodes=2, steps=1)


def test_mi_trajectory(run_dir, tmp_path):
    png = tmp_path / "traj.png"
    tr = A.mi_trajectory(run_dir, png, episode_seed=3, n_frames=4)
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    steps = tiny_goal_env.STEPS
    assert tr.rewards.shape == (steps,) and tr.object_speed.shape == (steps,)
    assert tr.object_height.shape == (steps + 1,) and tr.distance.shape == (steps + 1,)
    assert tr.mi.shape == (steps, 1) and tr.frame_steps[0] == 0 and tr.frame_steps[-1] == steps
    assert len(tr.frame_steps) == 4
    assert ((tr.rewards >= 0) & (tr.rewards <= 1)).all()
    # a transition where the object does not move earns exactly nothing
    still = tr.object_speed == 0
    assert (still == (np.arange(steps) >= 5)).all()    # dragged for 5 steps, then dropped
    assert (tr.rewards[still] == 0).all() and (tr.mi[still, 0] <= 0).all()
    assert tr.rewards[~still].max() > 0         # the (seeded) run's estimator rewards the drag
    assert json.dumps(tr.to_dict())
    with pytest.raises(ValueError, match="n_frames"):
        A.mi_trajectory(run_dir, png, n_frames=1)


# ------------------------------------------------------------------------ CLI
def _one_error_line(err):
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    return lines[0]


def test_cli_discover_prints_the_table(capsys):
    assert main(["discover", TOY, "--episodes", "8", "--steps", "5"]) == 0
    out = capsys.readouterr().out
    assert "| MI(action; grip_pos) (change) |" in out and "suggested objective:" in out
    assert main(["discover", TOY, "--episodes", "8", "--steps", "5", "--json",
                 "--slices", "grip_pos,wind"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert {r["slice"] for r in data["rows"]} == {"grip_pos", "wind"}
    assert data["suggestion"]["spec"].count(":") == 1


@pytest.mark.parametrize("argv, text", [
    (["discover", "NoSuchEnv-v9", "--episodes", "4", "--steps", "1"], "unknown env"),
    (["discover", "AnalysesNoLayout-v0", "--episodes", "4", "--steps", "1"], "obs_layout"),
    (["discover", TOY, "--episodes", "3"], "--episodes"),
    (["discover", TOY, "--steps", "0"], "--steps"),
    (["discover", TOY, "--seed", "-1"], "--seed"),
    (["discover", TOY, "--episodes", "4", "--steps", "1", "--slices", "nope"], "nope"),
])
def test_cli_discover_bad_input(capsys, argv, text):
    try:
        code = main(argv)
    except SystemExit as e:         # argparse's range checks exit from parse_known_args
        code = e.code
    assert code == 2
    line = _one_error_line(capsys.readouterr().err)
    assert text in line
