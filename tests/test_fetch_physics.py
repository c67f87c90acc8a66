"""Physics of the PyBullet Fetch envs is good enough to learn on: scripted controllers
succeed, a grasped cube stays in the fingers, nothing tunnels or goes NaN under random
actions. The 100-episode and 100,000-step versions are marked slow."""
import gymnasium as gym
import numpy as np
import pytest

from bullet_envs.fetch import FetchPickAndPlaceEnv
from bullet_envs.fetch.base import FINGER_TIP_BELOW_GRIP
from bullet_envs.fetch.scripted import POLICIES


def success_rate(task, episodes, first_seed=0):
    env = gym.make(f"bullet_envs/Fetch{task}-v1")
    policy = POLICIES[task]
    wins = []
    for seed in range(first_seed, first_seed + episodes):
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            done = terminated or truncated
        wins.append(info["is_success"])
    env.close()
    return float(np.mean(wins))


# Slide: the scripted strike (its travel table measured on Fetch-v4, no aim correction)
# wins 31% on FetchSlide-v4, whose puck curves off the strike line. Ours curves likewise
# (MuJoCo's pyramidal friction, tasks.SLIDE_PYRAMID_U0) and its strikes launch the puck
# as Fetch-v4's do (the spring weld and tasks.SLIDE_FINGER_CONTACT): 33% of seeds 0..99,
# 20% of 1000..1099 and 5 of 1000..1019.
@pytest.mark.parametrize("task,episodes,minimum", [
    ("Reach", 10, 1.0), ("PickAndPlace", 20, 0.95), ("Push", 20, 0.8), ("Slide", 20, 0.1)])
def test_scripted_controllers_succeed(task, episodes, minimum):
    assert success_rate(task, episodes, first_seed=1000) >= minimum


@pytest.mark.slow
@pytest.mark.parametrize("task,minimum", [
    ("Reach", 1.0), ("PickAndPlace", 0.95), ("Push", 0.8), ("Slide", 0.15)])
def test_scripted_controllers_succeed_100_episodes(task, minimum):
    assert success_rate(task, 100) >= minimum


def test_random_policy_rarely_succeeds():
    env = gym.make("bullet_envs/FetchPickAndPlace-v1")
    env.action_space.seed(0)
    wins = []
    for seed in range(10):
        env.reset(seed=seed)
        for _ in range(50):
            _, _, _, _, info = env.step(env.action_space.sample())
        wins.append(info["is_success"])
    assert np.mean(wins) <= 0.2
    env.close()


def _grasp(env, seed):
    """Run the scripted controller until it holds the cube; returns the observation."""
    obs, _ = env.reset(seed=seed)
    for _ in range(40):
        o = obs["observation"]
        if o[9] + o[10] < 0.056 and abs(o[8]) < 0.02 and np.hypot(o[6], o[7]) < 0.02:
            # closed on the cube: give the fingers one more step to squeeze
            return env.step(np.array([0.0, 0.0, 0.0, -1.0]))[0]
        obs = env.step(POLICIES["PickAndPlace"](obs))[0]
    raise AssertionError("scripted controller did not grasp the cube")


def test_grasped_cube_does_not_slip_while_carried():
    env = FetchPickAndPlaceEnv()
    moves = ([0, 0, 1, -1],) * 8 + ([1, 0, 0, -1],) * 6 + ([0, -1, -0.5, -1],) * 6 + \
            ([-1, 1, 1, -1],) * 6 + ([0, 0, 0, -1],) * 4
    for seed in range(6):
        obs = _grasp(env, seed)
        rel0 = obs["observation"][6:9].copy()
        z0 = obs["observation"][5]
        for a in moves:
            obs = env.step(np.array(a, dtype=float))[0]
            o = obs["observation"]
            assert np.abs(o[6:9] - rel0).max() < 0.03, (seed, o[6:9], rel0)
            assert np.abs(o[11:13]).max() < 0.3              # no tumbling in the fingers
            # The fingers stay closed on the cube. (The pair may shift sideways together
            # by up to 2 cm: each finger is its own position motor, as in Fetch.)
            assert 0.045 < o[9] + o[10] < 0.053 and min(o[9], o[10]) > 0.0
        assert obs["observation"][5] > z0 + 0.15             # it was really lifted
    env.close()


def random_rollout_checks(task, steps, seed=0):
    """Random actions for ``steps`` steps (resets every 50): observations finite, object
    and fingertips never inside the table, object never below the floor."""
    env = gym.make(f"bullet_envs/Fetch{task}-v1")
    u = env.unwrapped
    top = u.table_top
    tc, th = np.array(u.task.table_center[:2]), np.array(u.task.table_half[:2])
    env.action_space.seed(seed)
    env.reset(seed=seed)
    worst_obj, worst_tip = np.inf, np.inf
    for t in range(steps):
        obs, _, _, truncated, _ = env.step(env.action_space.sample())
        o = obs["observation"]
        assert np.all(np.isfinite(o)) and np.all(np.isfinite(obs["desired_goal"])), t
        grip = o[:3]
        if np.all(np.abs(grip[:2] - tc) < th - 0.02):          # fingertips over the table
            worst_tip = min(worst_tip, grip[2] - FINGER_TIP_BELOW_GRIP - top)
        if u.object is not None:
            obj = o[3:6]
            assert obj[2] > -0.01, (t, obj)                      # never through the floor
            if np.all(np.abs(obj[:2] - tc) < th - 0.03):       # resting zone of the table
                worst_obj = min(worst_obj, obj[2] - u.task.height_offset)
        if truncated:
            env.reset()
    env.close()
    return worst_obj, worst_tip


@pytest.mark.parametrize("task", ["Reach", "Push", "PickAndPlace", "Slide"])
def test_random_actions_no_nan_no_tunnelling(task):
    worst_obj, worst_tip = random_rollout_checks(task, 3000)
    assert worst_tip > -0.005        # fingertips at most 5 mm into the table top
    if task != "Reach":
        assert worst_obj > -0.005    # the object at most 5 mm into the table


@pytest.mark.slow
@pytest.mark.parametrize("task", ["Reach", "Push", "PickAndPlace", "Slide"])
def test_random_actions_100k_steps(task):
    worst_obj, worst_tip = random_rollout_checks(task, 100_000, seed=1)
    assert worst_tip > -0.005
    if task != "Reach":
        assert worst_obj > -0.005


def test_fingers_do_not_pass_through_the_cube():
    env = FetchPickAndPlaceEnv()
    obs = _grasp(env, 3)
    for _ in range(10):  # squeeze hard for a while
        obs = env.step(np.array([0.0, 0.0, 0.0, -1.0]))[0]
        o = obs["observation"]
        assert o[9] + o[10] > 0.045   # the 5 cm cube stays between the fingers
    env.close()


def test_dropped_cube_lands_without_bouncing_or_sinking():
    env = FetchPickAndPlaceEnv()
    obs = _grasp(env, 0)
    for _ in range(10):
        obs = env.step(np.array([0.0, 0.0, 1.0, -1.0]))[0]
    rest = env.task.height_offset
    assert obs["observation"][5] > rest + 0.25
    heights = []
    for _ in range(30):  # open: the cube falls about 0.3 m onto the table
        heights.append(env.step(np.array([0.0, 0.0, 0.0, 1.0]))[0]["observation"][5])
    heights = np.array(heights)
    landed = int(np.argmax(heights < rest + 0.005))
    assert landed > 0
    assert heights.min() > rest - 0.01            # no tunnelling into the table
    assert heights[landed:].max() < rest + 0.01   # no bounce (penetration recovery)
    assert abs(heights[-1] - rest) < 1e-3         # at rest on the table again
    env.close()


def _launch(task, heading_deg, speed=0.8, steps=40):
    """Launch the object of ``task`` ("Slide": the puck, "Push" / "PickAndPlace": the
    cube) freely, away from the fingers, at ``speed`` m/s along ``heading_deg`` from the x
    axis; returns (travel m, final direction - heading rad)."""
    from bullet_envs.fetch import FetchPickAndPlaceEnv, FetchPushEnv, FetchSlideEnv
    env = {"Slide": FetchSlideEnv, "Push": FetchPushEnv,
           "PickAndPlace": FetchPickAndPlaceEnv}[task]()
    env.reset(seed=0)
    p, obj = env.sim.p, env.object
    start = (1.15, 0.55, env.task.height_offset) if task == "Slide" else (
        1.2, 0.65, env.task.height_offset)
    p.resetBasePositionAndOrientation(obj, start, (0, 0, 0, 1))
    p.resetBaseVelocity(obj, (0, 0, 0), (0, 0, 0))
    for _ in range(5):
        env.step(np.zeros(4))
    start = np.array(p.getBasePositionAndOrientation(obj)[0][:2])
    th = np.radians(heading_deg)
    p.resetBaseVelocity(obj, (speed * np.cos(th), speed * np.sin(th), 0.0), (0, 0, 0))
    for _ in range(steps):
        env.step(np.zeros(4))
    d = np.array(p.getBasePositionAndOrientation(obj)[0][:2]) - start
    env.close()
    return float(np.linalg.norm(d)), float(np.arctan2(d[1], d[0]) - th)


@pytest.mark.parametrize("task", ["Slide", "Push", "PickAndPlace"])
def test_object_table_friction_is_mujocos_pyramidal_cone(task):
    # Fetch-v4's puck and cube (MuJoCo's pyramidal friction cone, corners on the world
    # axes; see tasks.SLIDE_PYRAMID_U0 and CUBE_PYRAMID_U0), launched freely: straight
    # along an axis or a diagonal, curving out towards the diagonal in between, and
    # sliding further along a diagonal (friction mu g / sqrt 2 there). Fetch-v4's cube
    # launched at 1 m/s: 4.46 cm along x, 7.17 cm along a diagonal. An isotropic friction
    # does neither.
    speed, turn = (0.8, 0.08) if task == "Slide" else (1.0, 0.05)
    travel0, dev0 = _launch(task, 0.0, speed)
    travel45, dev45 = _launch(task, 45.0, speed)
    _, dev20 = _launch(task, 20.0, speed)
    _, dev_20 = _launch(task, -20.0, speed)
    _, dev70 = _launch(task, 70.0, speed)
    assert abs(dev0) < 0.02 and abs(dev45) < 0.02
    assert dev20 > turn and dev_20 < -turn       # away from the x axis
    assert dev70 < -turn                         # away from the y axis
    assert travel45 > 1.2 * travel0
    if task != "Slide":
        assert 0.035 < travel0 < 0.06 and 0.06 < travel45 < 0.085

def _free_slide(task, speed, steps):
    """The puck of ``task`` launched freely along +x at ``speed`` m/s: its speed (m/s,
    from the step's displacement) after each of ``steps`` steps."""
    from bullet_envs.fetch import FetchEnv
    env = FetchEnv(task)
    env.reset(seed=0)
    p, obj = env.sim.p, env.object
    p.resetBasePositionAndOrientation(obj, (1.15, 0.55, task.height_offset), (0, 0, 0, 1))
    p.resetBaseVelocity(obj, (0, 0, 0), (0, 0, 0))
    for _ in range(5):
        env.step(np.zeros(4))
    p.resetBaseVelocity(obj, (speed, 0.0, 0.0), (0, 0, 0))
    xs = [p.getBasePositionAndOrientation(obj)[0][0]]
    for _ in range(steps):
        env.step(np.zeros(4))
        xs.append(p.getBasePositionAndOrientation(obj)[0][0])
    env.close()
    return np.diff(xs) / env.dt


def test_slide_friction_gain_scales_the_fast_deceleration_only():
    # tasks.SLIDE_FRICTION_GAIN multiplies the pyramidal cone's magnitude above the creep
    # speed (0.2 m/s); below it the creep law (tasks.SLIDE_DECELERATION) holds alone.
    import dataclasses

    from bullet_envs.fetch import tasks
    one = dataclasses.replace(tasks.SLIDE, table_friction_gain=None)
    more = dataclasses.replace(tasks.SLIDE, table_friction_gain=((0.0, 1.5),))
    v1, v2 = _free_slide(one, 0.8, 6), _free_slide(more, 0.8, 6)
    d1, d2 = (v1[1] - v1[-1]) / 4, (v2[1] - v2[-1]) / 4    # m/s lost per step, fast
    assert d2 == pytest.approx(1.5 * d1, rel=0.1)
    s1, s2 = _free_slide(one, 0.15, 4), _free_slide(more, 0.15, 4)
    np.testing.assert_allclose(s1, s2, atol=1e-9)           # slow: the creep law only
    slow = _free_slide(tasks.SLIDE, 0.15, 4)
    assert slow[0] > slow[-1] > 0.0                          # and it does brake
