"""misc.paper.analyses on PlayGround: the paper's wheel-balance (heading drift, path straightness
and length) and two-ball (contacts with each ball) analyses. The metrics are checked on
synthetic trajectories with known answers; the rollouts on tiny PPO runs and 2 episodes."""
import math

import numpy as np
import pytest

import tiny_goal_env  # noqa: F401  (tests/ on the path: tiny_config)
from bullet_envs.layout import ObsLayout
from bullet_envs.playground.env import ROBOT_FIELDS, STATE_FIELDS
from misc.paper import analyses as A
from misc.run.train import train
from tiny_goal_env import tiny_config

ONE = ObsLayout(STATE_FIELDS)
TWO = ObsLayout((("ball_pos", 3), ("blue_ball_pos", 3)) + ROBOT_FIELDS)


def _states(layout, **slices):
    """Flat states ``(T+1, d)`` with the given slices filled (the rest zeros)."""
    n = len(next(iter(slices.values())))
    s = np.zeros((n, layout.size), dtype=np.float32)
    for name, v in slices.items():
        s[:, layout.indices([name])] = np.asarray(v, dtype=np.float32).reshape(n, -1)
    return s


# ------------------------------------------------------------------ metrics, known answers
def test_straight_line_is_straight_and_circle_is_not():
    t = np.linspace(0.0, 1.0, 101)
    line = np.stack([3.0 * t - 1.0, 4.0 * t + 2.0, np.full_like(t, 0.16)], axis=1)
    assert A.path_straightness(line) == pytest.approx(1.0, abs=1e-9)
    assert A.path_length(line) == pytest.approx(5.0, rel=1e-9)
    a = np.linspace(0.0, 2.0 * math.pi, 201)
    circle = np.stack([2.0 * np.cos(a), 2.0 * np.sin(a)], axis=1)
    assert A.path_straightness(circle) == pytest.approx(0.0, abs=1e-9)
    assert A.path_length(circle) == pytest.approx(4.0 * math.pi, rel=1e-3)
    half = circle[:101]                        # half a circle: diameter / half circumference
    assert A.path_straightness(half) == pytest.approx(4.0 / (2.0 * math.pi), rel=1e-3)
    assert math.isnan(A.path_straightness(np.ones((5, 2))))   # did not move
    with pytest.raises(ValueError, match="path"):
        A.path_length(np.ones(5))


def test_heading_drift_constant_turn_and_wrap():
    assert A.heading_drift(np.full(50, 0.7)) == (0.0, 0.0)
    # turning left 0.1 rad per step for 40 steps, then back right 0.1 rad per step for 10
    yaw = np.concatenate([0.1 * np.arange(41), 4.0 - 0.1 * np.arange(1, 11)])
    total, net = A.heading_drift(A._wrap_angle(yaw))        # as the env reports it
    assert total == pytest.approx(5.0, abs=1e-9) and net == pytest.approx(3.0, abs=1e-9)
    # crossing +-pi is a small turn, not a jump of 2 pi
    total, net = A.heading_drift([math.pi - 0.05, -math.pi + 0.05])
    assert total == pytest.approx(0.1) and net == pytest.approx(0.1)
    with pytest.raises(ValueError, match="finite"):
        A.heading_drift([0.0, float("nan")])


def test_ball_contacts_on_a_synthetic_pass():
    x = np.arange(-2.0, 2.01, 0.25)            # 17 states, the robot drives along y = 0.1
    robot = np.stack([x, np.full_like(x, 0.1)], axis=1)
    ball = np.zeros_like(robot)
    d = np.hypot(x, 0.1)
    assert A.ball_contacts(robot, ball) == int((d <= 0.5).sum()) == 3    # x in -.25, 0, .25
    assert A.ball_contacts(robot, ball, radius=0.3) == 3
    assert A.ball_contacts(robot, ball, radius=0.2) == 1
    assert A.ball_contacts(robot, ball + [10.0, 0.0]) == 0
    with pytest.raises(ValueError, match="radius"):
        A.ball_contacts(robot, ball, radius=0.0)
    with pytest.raises(ValueError, match="length"):
        A.ball_contacts(robot, ball[:-1])


def test_rows_from_synthetic_episodes():
    t = np.linspace(0.0, 1.0, 11)
    straight = _states(ONE, robot_pos=np.stack([t, 0 * t, 0 * t + 0.16], 1),
                       robot_rpy=np.zeros((11, 3)))
    a = np.linspace(0.0, 2.0 * math.pi, 11)
    loop = _states(ONE, robot_pos=np.stack([np.cos(a), np.sin(a), 0 * a], 1),
                   robot_rpy=np.stack([0 * a, 0 * a, A._wrap_angle(a + math.pi / 2)], 1))
    row = A.wheel_rows("random", [straight, loop], ONE)
    assert row.episodes == 2 and row.policy == "random"
    assert row.drift == pytest.approx(math.pi, abs=1e-6)     # (0 + 2 pi) / 2
    assert row.net_yaw == pytest.approx(math.pi, abs=1e-6)
    assert row.straightness == pytest.approx(0.5, abs=1e-6)
    assert row.straightness_std == pytest.approx(math.sqrt(0.5), abs=1e-6)
    md = A.wheel_balance_markdown([row])
    assert "| random | 2 | 3.142 +- 4.443 |" in md and "0.500 +- 0.707" in md
    with pytest.raises(ValueError, match="robot_rpy"):
        A.wheel_rows("random", [straight[:, :6]], ObsLayout((("ball_pos", 3),
                                                              ("robot_pos", 3))))

    x = np.linspace(-1.0, 1.0, 9)              # passes the red ball at the origin, not blue
    ep = _states(TWO, robot_pos=np.stack([x, 0 * x, 0 * x], 1),
                 ball_pos=np.zeros((9, 3)), blue_ball_pos=np.tile([5.0, 5.0, 0.1], (9, 1)))
    far = _states(TWO, robot_pos=np.tile([-3.0, 0.0, 0.0], (9, 1)),
                  ball_pos=np.zeros((9, 3)), blue_ball_pos=np.tile([-3.0, 0.4, 0.1], (9, 1)))
    row = A.two_ball_rows("two", [ep, far], TWO)
    # x in -.5 .. .5 (5 states, 0.5 m inclusive) then none; blue: none then all 9
    assert (row.red, row.blue) == (2.5, 4.5)
    assert (row.red_share, row.blue_share) == (0.5, 0.5)
    assert row.both_share == 0.0 and row.hits == 0.0 and row.hit_share == 0.0
    assert ("| two | 2 | 2.5 +- 3.5 | 4.5 +- 6.4 | 50% | 50% | 0% | 0.00 +- 0.00 | 0% |"
            in A.two_ball_markdown([row]))
    # one episode touching both balls, the red ball rolling into the blue one and away and
    # back: two hits; the other episode as before
    xb = np.array([-1.0, -0.5, -0.1, -0.05, -0.5, -0.1, -0.5, -0.9, -1.0])
    both = _states(TWO, robot_pos=np.stack([xb - 0.2, 0 * xb, 0 * xb], 1),
                   ball_pos=np.stack([xb, 0 * xb, 0 * xb + 0.127], 1),
                   blue_ball_pos=np.tile([0.1, 0.0, 0.127], (9, 1)))
    row = A.two_ball_rows("two", [both, ep], TWO)
    assert row.both_share == 0.5 and row.red_share == 1.0
    assert (row.hits, row.hit_share) == (1.0, 0.5)     # (2 + 0) / 2
    assert "| 50% | 1.00 +- 1.41 | 50% |" in A.two_ball_markdown([row])
    with pytest.raises(ValueError, match="PlayGroundTwoBalls"):
        A.two_ball_rows("two", [straight], ONE)


def test_ball_hits_counts_the_onsets_of_contact():
    d = np.array([1.0, 0.5, 0.26, 0.2, 0.25, 0.4, 0.2, 0.3, 0.27])   # planar distances
    a = np.stack([0 * d, 0 * d], 1)
    b = np.stack([d, 0 * d], 1)
    assert A.BALL_TOUCH == pytest.approx(0.264)
    assert A.ball_hits(a, b) == 2                 # in at 0.26 (<= 0.264), out, in at 0.2
    assert A.ball_hits(a[2:4], b[2:4]) == 0       # touching from the first state on
    assert A.ball_hits(a, b, touch=0.1) == 0
    with pytest.raises(ValueError, match="differ in length"):
        A.ball_hits(a, b[:-1])
    with pytest.raises(ValueError, match="touch"):
        A.ball_hits(a, b, touch=0.0)


def test_ball_touch_matches_the_env_balls():
    from bullet_envs.playground.scene import BALL

    assert A.BALL_TOUCH == pytest.approx(2 * BALL.radius + 0.01)


# --------------------------------------------------------------------------- bad inputs
def test_bad_inputs():
    with pytest.raises(ValueError, match="unknown policy 'greedy'"):
        A.wheel_balance(None, episodes=1, policies=("random", "greedy"))
    with pytest.raises(ValueError, match="episodes"):
        A.wheel_balance(None, episodes=0)
    with pytest.raises(ValueError, match="episodes"):
        A.two_ball(None, episodes=0)
    with pytest.raises(ValueError, match="radius"):
        A.two_ball(None, episodes=1, radius=-1.0)
    with pytest.raises(ValueError, match="nothing to measure"):
        A.wheel_balance(None, episodes=1, policies=("run",))
    with pytest.raises(FileNotFoundError):
        A.wheel_balance("/nonexistent/run", episodes=1)


# ------------------------------------------------------------------------------ rollouts
def test_random_rows_on_both_envs():
    (row,) = A.wheel_balance(None, episodes=2, seed=3)
    assert row.policy == "random" and row.episodes == 2 and row.run_dir is None
    assert row.length > 0 and 0.0 <= row.straightness <= 1.0 and row.drift >= abs(row.net_yaw)
    (again,) = A.wheel_balance(None, episodes=2, seed=3, policies=("random",))
    assert again == row                        # seeded: the same episodes
    (row2,) = A.two_ball(None, episodes=2)
    assert row2.policy == "random" and row2.episodes == 2
    assert 0 <= row2.red <= 201 and 0 <= row2.blue <= 201
    assert 0.0 <= row2.red_share <= 1.0 and 0.0 <= row2.blue_share <= 1.0


def _tiny_ppo(path, env_id, objective):
    return train(tiny_config(path, env_id=env_id, algo="ppo", objective=objective,
                             total_steps=80, eval_every=80, eval_episodes=1,
                             checkpoint_every=80), progress=False)


def test_wheel_balance_of_a_tiny_run(tmp_path):
    run = _tiny_ppo(tmp_path / "wheels", A.PLAYGROUND, A.WHEEL_OBJECTIVE)
    rows = A.wheel_balance(run, episodes=2, task_run_dir=run)
    assert [r.policy for r in rows] == ["run", "task", "random"]
    assert rows[0].objective == A.WHEEL_OBJECTIVE and rows[0].run_dir == str(run)
    assert rows[0] == A.WheelRow(**{**rows[1].to_dict(), "policy": "run"})  # same policy
    for r in rows:
        assert r.episodes == 2 and r.drift >= abs(r.net_yaw) and r.length >= 0.0
    md = A.wheel_balance_markdown(rows)
    assert md.count("\n") == 4 and f"| run ({A.WHEEL_OBJECTIVE}) | 2 |" in md
    with pytest.raises(ValueError, match="PlayGroundTwoBalls"):
        A.two_ball(run, episodes=1)            # a one-ball run's policy cannot play two


def test_two_ball_of_a_tiny_run(tmp_path):
    run = _tiny_ppo(tmp_path / "two", A.PLAYGROUND_TWO, A.TWO_BALL_OBJECTIVE)
    rows = A.two_ball(run, run, episodes=2)
    assert [r.policy for r in rows] == ["two", "one", "random"]
    assert rows[0].objective == A.TWO_BALL_OBJECTIVE and rows[2].objective is None
    assert (rows[0].red, rows[0].blue) == (rows[1].red, rows[1].blue)    # same policy
    md = A.two_ball_markdown(rows)
    assert md.count("\n") == 4 and "| random | 2 |" in md
    with pytest.raises(ValueError, match="PlayGround-v1"):
        A.wheel_balance(run, episodes=1)
