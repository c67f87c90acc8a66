"""Objective spec parsing, errors and index correctness (numpy and torch)."""
import numpy as np
import pytest
import torch

from bullet_envs.layout import ObsLayout
from misc.estimators.objective import Objective

FETCH = ObsLayout((("grip_pos", 3), ("object_pos", 3), ("object_rel_pos", 3),
                   ("gripper_state", 2), ("object_rot", 3), ("object_velp", 3),
                   ("object_velr", 3), ("grip_velp", 3), ("gripper_vel", 2)))
PLAYGROUND = ObsLayout((("ball_pos", 3), ("robot_pos", 3), ("robot_rpy", 3), ("robot_vel", 3),
                        ("robot_angvel", 3), ("left_wheel", 3), ("right_wheel", 3)))
TWO_BALLS = ObsLayout((("ball_pos", 3), ("blue_ball_pos", 3), ("robot_pos", 3),
                       ("robot_rpy", 3), ("robot_vel", 3), ("robot_angvel", 3),
                       ("left_wheel", 3), ("right_wheel", 3)))


def test_layout_sizes_match_the_envs():
    assert FETCH.size == 25 and PLAYGROUND.size == 21 and TWO_BALLS.size == 24


@pytest.mark.parametrize("spec, layout, c_dim, g_dims, c_idx, g_idx", [
    ("grip_pos:object_pos", FETCH, 3, (3,), [0, 1, 2], [[3, 4, 5]]),
    ("grip_pos,grip_velp:object_pos", FETCH, 6, (3,), [0, 1, 2, 20, 21, 22], [[3, 4, 5]]),
    ("grip_pos:object_pos+object_rot", FETCH, 3, (3, 3), [0, 1, 2], [[3, 4, 5], [11, 12, 13]]),
    ("robot_pos:ball_pos+blue_ball_pos", TWO_BALLS, 3, (3, 3), [6, 7, 8], [[0, 1, 2], [3, 4, 5]]),
    ("right_wheel:left_wheel", PLAYGROUND, 3, (3,), [18, 19, 20], [[15, 16, 17]]),
    ("grip_velp,grip_pos:object_velp,object_pos", FETCH, 6, (6,),
     [20, 21, 22, 0, 1, 2], [[14, 15, 16, 3, 4, 5]]),
])
def test_parse_and_indices(spec, layout, c_dim, g_dims, c_idx, g_idx):
    obj = Objective.parse(spec, layout)
    assert obj.controllable_dim == c_dim and obj.goal_dims == g_dims
    assert obj.n_goals == len(g_dims) and not obj.uses_action and obj.spec == spec
    # obs rows hold their own column index (plus a per-row offset): extraction is checkable.
    obs = np.arange(layout.size, dtype=np.float32)[None] + 100 * np.arange(4, dtype=np.float32)[:, None]
    for x in (obs, torch.as_tensor(obs)):
        c, gs = obj.split(x)
        np.testing.assert_array_equal(np.asarray(c), obs[:, c_idx])
        assert len(gs) == len(g_idx)
        for g, idx in zip(gs, g_idx):
            np.testing.assert_array_equal(np.asarray(g), obs[:, idx])
    # trajectories (B, T, D) work the same way
    traj = np.stack([obs, obs + 1000], axis=0)          # (2, 4, D)
    c, gs = obj.split(torch.as_tensor(traj))
    assert tuple(c.shape) == (2, 4, c_dim)
    np.testing.assert_array_equal(c.numpy(), traj[..., c_idx])
    np.testing.assert_array_equal(gs[-1].numpy(), traj[..., g_idx[-1]])


def test_contiguous_fields_are_views():
    obj = Objective.parse("grip_pos:object_pos", FETCH)
    obs = np.zeros((5, 25), np.float32)
    c, (g,) = obj.split(obs)
    assert np.shares_memory(c, obs) and np.shares_memory(g, obs)


def test_spaces_are_ignored_and_spec_is_canonical():
    obj = Objective.parse(" robot_pos : ball_pos + blue_ball_pos ", TWO_BALLS)
    assert obj.spec == "robot_pos:ball_pos+blue_ball_pos"
    assert Objective.parse(obj.spec, TWO_BALLS).goal_dims == (3, 3)


def test_action_objective():
    obj = Objective.parse("action:ball_pos", PLAYGROUND, action_dim=2)
    assert obj.uses_action and obj.controllable_dim == 2 and obj.goal_dims == (3,)
    obs = np.random.default_rng(0).normal(size=(6, 21)).astype(np.float32)
    act = np.random.default_rng(1).normal(size=(6, 2)).astype(np.float32)
    c, (g,) = obj.split(obs, act)
    np.testing.assert_array_equal(c, act)
    np.testing.assert_array_equal(g, obs[:, 0:3])
    with pytest.raises(ValueError, match="actions are required"):
        obj.split(obs)
    # mixed: action then an observation field (order kept)
    mixed = Objective.parse("action,robot_vel:ball_pos", PLAYGROUND, action_dim=2)
    c, _ = mixed.split(torch.as_tensor(obs), torch.as_tensor(act))
    assert mixed.controllable_dim == 5
    np.testing.assert_array_equal(c.numpy(), np.concatenate([act, obs[:, 9:12]], axis=1))


def test_split_trajectories_alignment():
    traj = np.random.default_rng(0).normal(size=(3, 5, 21)).astype(np.float32)   # T = 4
    acts = np.random.default_rng(1).normal(size=(3, 4, 2)).astype(np.float32)
    state = Objective.parse("robot_pos:ball_pos", PLAYGROUND)
    c, (g,) = state.split_trajectories(traj)
    assert c.shape == (3, 5, 3) and g.shape == (3, 5, 3)
    act = Objective.parse("action:ball_pos", PLAYGROUND, action_dim=2)
    c, (g,) = act.split_trajectories(traj, acts)
    # a_t goes with the goal state it produced, s^g_{t+1}
    np.testing.assert_array_equal(c, acts)
    np.testing.assert_array_equal(g, traj[:, 1:, 0:3])
    with pytest.raises(ValueError, match="traj_actions are required"):
        act.split_trajectories(traj)


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError) as e:
        Objective.parse("grip_pos:ball_pos", FETCH)
    msg = str(e.value)
    assert "'ball_pos'" in msg
    for name in FETCH.names + ("action",):
        assert name in msg
    with pytest.raises(ValueError, match="left_wheel"):
        Objective.parse("wheel:ball_pos", PLAYGROUND)


@pytest.mark.parametrize("spec, match", [
    ("grip_pos", "exactly one ':'"),
    ("grip_pos:object_pos:object_rot", "exactly one ':'"),
    (":object_pos", "empty controllable"),
    ("grip_pos:", "empty goal side"),
    ("grip_pos:object_pos+", "empty goal state"),
    ("grip_pos:+object_pos", "empty goal state"),
    ("grip_pos,:object_pos", "empty name"),
    ("grip_pos:object_pos,,object_rot", "empty name"),
    ("grip_pos,grip_pos:object_pos", "repeated"),
    ("grip_pos:action", "controllable side"),
])
def test_malformed_specs(spec, match):
    with pytest.raises(ValueError, match=match):
        Objective.parse(spec, FETCH, action_dim=4)


def test_action_needs_action_dim():
    with pytest.raises(ValueError, match="action_dim"):
        Objective.parse("action:ball_pos", PLAYGROUND)
    with pytest.raises(ValueError, match="string"):
        Objective.parse(None, PLAYGROUND)


@pytest.mark.parametrize("env_id, spec, layout", [
    ("bullet_envs/FetchPush-v1", "grip_pos:object_pos", FETCH),
    ("bullet_envs/PlayGround-v1", "robot_pos:ball_pos", PLAYGROUND),
    ("bullet_envs/PlayGroundTwoBalls-v1", "robot_pos:ball_pos+blue_ball_pos", TWO_BALLS),
])
def test_objective_on_real_env_layout(env_id, spec, layout):
    """Optional integration: the spec resolves against a real env's published layout, and
    that layout is the one these tests assume."""
    gym = pytest.importorskip("gymnasium")
    try:
        import bullet_envs  # noqa: F401
        env = gym.make(env_id)
    except Exception as e:  # envs are being written in parallel
        pytest.skip(f"{env_id} cannot be made yet: {type(e).__name__}: {e}")
    try:
        real = env.unwrapped.obs_layout
        assert real.fields == layout.fields
        obj = Objective.parse(spec, real)
        obs, _ = env.reset(seed=0)
        key = env.unwrapped.obs_key
        flat = np.asarray(obs[key] if key else obs)
        assert flat.shape == (real.size,)
        c, gs = obj.split(flat[None])
        assert c.shape == (1, 3) and [g.shape for g in gs] == [(1, 3)] * obj.n_goals
    finally:
        env.close()


REACH = ObsLayout((("grip_pos", 3), ("gripper_state", 2), ("grip_velp", 3), ("gripper_vel", 2)))
WHEELS = ObsLayout((("left_wheel", 3), ("right_wheel", 3)))


@pytest.mark.parametrize("layout, example", [
    (FETCH, "grip_pos:object_pos"), (TWO_BALLS, "robot_pos:ball_pos+blue_ball_pos"),
    (PLAYGROUND, "robot_pos:ball_pos"), (REACH, None), (WHEELS, None),
])
def test_errors_suggest_only_names_of_the_layout(layout, example):
    """A malformed spec or an unknown name gets the layout's own names (and an example
    only where one fits: FetchReach has no object_pos, the image env only wheels)."""
    from misc.estimators.objective import example_spec

    assert example_spec(layout) == example
    for spec in ("nope", "nope:nope"):
        with pytest.raises(ValueError) as e:
            Objective.parse(spec, layout)
        msg = str(e.value)
        for name in layout.names:
            assert name in msg
        hint = msg.split("valid state names for this layout:")[1]
        named = {w.strip(" ',;.") for w in hint.replace(":", " ").replace("+", " ").split()}
        known = set(FETCH.names) | set(TWO_BALLS.names) | set(PLAYGROUND.names)
        assert (named & known) <= set(layout.names)
