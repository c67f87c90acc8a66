"""Control feel of the PyBullet Fetch envs against the recorded Fetch-v4 profiles: grip
motion per full action, finger timing, blocked fingers, gripper held pointing down,
reach limits and the arm drawn on the gripper."""
import json
import os

import numpy as np
import pytest

from bullet_envs.fetch import (FetchPickAndPlaceEnv, FetchPushEnv, FetchReachEnv,
                               FetchSlideEnv)

REFERENCE = os.path.join(os.path.dirname(__file__), "data", "fetch_v4_reference.json")
ENVS = {"Reach": FetchReachEnv, "Push": FetchPushEnv, "PickAndPlace": FetchPickAndPlaceEnv,
        "Slide": FetchSlideEnv}
DIRECTIONS = {"+x": (0, 1.0), "-y": (1, -1.0), "+z": (2, 1.0)}


@pytest.fixture(scope="module")
def reference():
    with open(REFERENCE) as fh:
        return json.load(fh)["control_profiles"]


def _profile(env, axis, sign, steps=10, grip=0.0):
    obs, _ = env.reset(seed=0)
    out = [obs["observation"][:3].copy()]
    a = np.zeros(4)
    a[axis], a[3] = sign, grip
    for _ in range(steps):
        obs = env.step(a)[0]
        out.append(obs["observation"][:3].copy())
    return np.array(out)


@pytest.mark.parametrize("task", list(ENVS))
def test_grip_profiles_match_fetch_v4_in_shape_and_scale(reference, task):
    env = ENVS[task]()
    for name, (axis, sign) in DIRECTIONS.items():
        ours = _profile(env, axis, sign)
        ref = np.asarray(reference[task][name])
        step_ours = np.diff(ours, axis=0)
        step_ref = np.diff(ref, axis=0)
        along = step_ours[:, axis] * sign
        along_ref = step_ref[:, axis] * sign
        # The first step agrees with Fetch-v4's within 2 mm (in Push and Slide the set-up
        # leaves the fingers pressed into the table, which holds the first sideways step
        # back to 0.022-0.024 m there), every later step moves the grip the commanded way
        # by 0.025-0.035 m (Fetch-v4: 0.024-0.034) ...
        assert abs(along[0] - along_ref[0]) < 0.002, (task, name, along[0], along_ref[0])
        assert np.all(along[1:] > 0.025) and np.all(along[1:] < 0.035), (task, name, along)
        # ... the 10-step travel agrees with Fetch-v4 within 15 % ...
        travel, travel_ref = ours[-1, axis] - ours[0, axis], ref[-1, axis] - ref[0, axis]
        assert travel == pytest.approx(travel_ref, rel=0.15), (task, name)
        # ... and the other two coordinates stay put (Fetch-v4 drifts by up to 2 mm;
        # Push/Slide lift off the table by up to 1.3 cm there).
        others = [i for i in range(3) if i != axis]
        drift = np.abs(ours[:, others] - ours[0, others]).max()
        drift_ref = np.abs(ref[:, others] - ref[0, others]).max()
        assert drift < max(0.004, 1.2 * drift_ref), (task, name, drift)
        assert np.all(step_ref[1:, axis] * sign > 0.02)  # the reference itself is sane
    env.close()


def test_fingers_open_in_two_steps_and_close_in_three(reference):
    env = FetchPickAndPlaceEnv()
    obs, _ = env.reset(seed=0)
    fingers = [obs["observation"][9:11].copy()]
    for k in range(10):
        obs = env.step(np.array([0.0, 0.0, 0.0, 1.0 if k < 5 else -1.0]))[0]
        fingers.append(obs["observation"][9:11].copy())
    f = np.array(fingers)
    ref = np.asarray(reference["PickAndPlace"]["gripper_open5_close5"])
    assert f.shape == ref.shape == (11, 2)
    np.testing.assert_allclose(f[:, 0], f[:, 1], atol=1e-3)       # symmetric
    assert f[1, 0] > 0.03 and f[2, 0] > 0.045                     # open in ~2 steps
    assert np.all(f[3:6] > 0.049) and np.all(f <= 0.0505)         # fully open, in range
    assert f[6, 0] < 0.045 and f[7, 0] < 0.025 and f[8, 0] < 0.005  # closed in ~3 steps
    # Step by step within 1.2 cm of Fetch-v4's recorded fingers.
    np.testing.assert_allclose(f, ref, atol=0.012)
    env.close()


@pytest.mark.parametrize("cls", [FetchReachEnv, FetchPushEnv, FetchSlideEnv])
def test_fingers_blocked_closed(cls):
    env = cls()
    env.reset(seed=0)
    for k in range(15):
        obs = env.step(np.array([0.3, -0.2, 0.5 if k < 8 else -0.5, 1.0]))[0]
        assert np.all(np.abs(obs["observation"][9:11]) < 1e-3)
    env.close()


def test_gripper_held_pointing_down():
    env = FetchPickAndPlaceEnv()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    p = env.sim.p
    for _ in range(100):
        env.step(rng.uniform(-1, 1, 4))
        orn = p.getBasePositionAndOrientation(env.robot.body)[1]
        angle = 2 * np.arccos(min(1.0, abs(orn[3])))
        assert angle < 0.02
    env.close()


def test_reach_limit_stops_the_grip_and_arm_follows():
    env = FetchReachEnv(render_mode="rgb_array", renderer="tiny", width=32, height=32)
    env.reset(seed=0)
    for _ in range(40):
        obs = env.step(np.array([1.0, 0.0, 0.0, 0.0]))[0]
    x = obs["observation"][0]
    assert 1.55 < x < 1.75            # about where Fetch-v4's arm runs out of reach
    after = env.step(np.array([1.0, 0.0, 0.0, 0.0]))[0]["observation"][0]
    assert after - x < 0.002          # stopped
    assert env.robot.sync_arm() < 2e-3  # the drawn arm holds the simulated gripper
    for _ in range(40):
        obs = env.step(np.array([0.0, 0.0, 1.0, 0.0]))[0]
    assert obs["observation"][2] <= 0.9 + 1e-3
    env.close()


def test_visual_arm_tracks_gripper_over_random_motion():
    env = FetchPickAndPlaceEnv(render_mode="rgb_array", renderer="tiny", width=32, height=32)
    rng = np.random.default_rng(0)
    errors = []
    for ep in range(3):
        env.reset(seed=ep)
        for t in range(50):
            if t % 10 == 0:
                a = rng.uniform(-1, 1, 4)
            env.step(a)
            if t % 5 == 0:
                errors.append(env.robot.sync_arm())
    errors = np.array(errors)
    assert np.median(errors) < 1e-3 and errors.max() < 0.02
    env.close()


SUBSTEPS = os.path.join(os.path.dirname(__file__), "data", "fetch_v4_grip_substeps.json")


def _substep_x(env, amp, steps):
    """The grip's x after set-up and after every physics sub-step of ``steps`` steps of
    action (amp, 0, 0, 0) followed by three zero steps."""
    env.reset(seed=0)
    r = env.robot
    out = [r.read()[0][0]]
    real = r._step_sim

    def record(**kw):
        real(**kw)
        out.append(r._base_state(r.body, physicsClientId=r.cid)[0][0])

    r._step_sim = record
    try:
        for k in range(steps + 3):
            env.step(np.array([amp if k < steps else 0.0, 0.0, 0.0, 0.0]))
    finally:
        r._step_sim = real
    return np.array(out) - out[0], env.sim.timestep, env.sim.substeps


@pytest.mark.parametrize("amp", ["0.3", "0.6", "1.0"])
def test_grip_speeds_up_and_slows_down_inside_a_step_as_fetch_v4s(amp):
    # Fetch-v4's mocap target jumps at the start of a step and its soft weld pulls the
    # arm after it (tests/data/fetch_v4_grip_substeps.json, recorded by
    # benchmarks/grip_dynamics.py): the grip starts each step slow, is fastest a
    # quarter of the way in and slows towards the end (at action 0.6: 0.44, 0.58, 0.38
    # m/s), and brakes within one step after a stop. Ours must follow the same speed at
    # every one of its sub-steps, not move at one speed through the step.
    with open(SUBSTEPS) as fh:
        ref = json.load(fh)
    tr = np.asarray(ref["profiles"][amp])[:, 0]
    tr = tr - tr[0]
    env = FetchReachEnv()
    ours, h, n = _substep_x(env, float(amp), steps=len(tr) // ref["substeps_per_step"] - 3)
    env.close()
    t = np.arange(len(ours)) * h
    v4 = np.interp(t, np.arange(len(tr)) * ref["substep_s"], tr)
    sv, so = np.diff(v4) / h, np.diff(ours) / h
    scale = float(amp) * 0.05 / 0.04        # the commanded speed, m/s
    assert np.sqrt(np.mean((sv - so) ** 2)) < 0.06 * scale, (sv.round(2), so.round(2))
    for s in range(1, 5):                   # steady steps: slow - fast - slower
        seg = so[s * n:(s + 1) * n]
        assert seg.max() > 1.2 * seg[0] and seg.max() > 1.2 * seg[-1], seg.round(3)
