"""The robot camera's floor fill skips image rows (issue 23) and must keep every frame bit for
bit: it is compared with the floor test over every pixel (``RobotCamera.floor_mask_full``,
the camera as it was before), along rollouts and at random camera poses (tilted, rolled,
upside down, outside the floor, at the floor's edge)."""
import numpy as np
import pybullet
import pytest

from bullet_envs.playground import PlayGroundEnv


def full_test_frame(cam, eye, forward, up):
    """The frame as the camera made it before it skipped rows: TinyRenderer's frame with
    the floor colour put wherever the floor test over every pixel passes."""
    (ex, ey, ez), (fx, fy, fz) = eye, forward
    view = pybullet.computeViewMatrix(list(eye), [ex + fx, ey + fy, ez + fz], list(up),
                                      physicsClientId=cam.client)
    _, _, rgba, depth, _ = pybullet.getCameraImage(
        cam.size, cam.size, viewMatrix=view, projectionMatrix=cam.projection,
        renderer=pybullet.ER_TINY_RENDERER, shadow=0, flags=pybullet.ER_NO_SEGMENTATION_MASK,
        physicsClientId=cam.client)
    rgb = np.array(rgba, np.uint8).reshape(cam.size, cam.size, 4)[..., :3].copy()
    rgb[cam.floor_mask_full(eye, forward, up, depth)] = cam.floor_rgb
    return rgb


@pytest.mark.parametrize("kw", [{}, {"arena": "open", "distractions": ("table", "can"),
                                     "blue_ball": True}])
def test_rollout_frames_equal_the_full_floor_test(kw):
    env = PlayGroundEnv(observation="image", **kw)
    env.reset(seed=3)
    cam = env.camera
    actions = np.random.default_rng(8).uniform(-1.1, 1.1, (150, 2)).astype(np.float32)
    for k, a in enumerate(actions):
        obs, _, terminated, truncated, _ = env.step(a)
        frame = env.robot.camera_frame(*env.robot.pose())
        np.testing.assert_array_equal(obs["image"], full_test_frame(cam, *frame),
                                      err_msg=f"step {k}")
        if terminated or truncated:
            env.reset(seed=100 + k)
    env.close()


@pytest.mark.parametrize("size", [64, 17])
def test_random_poses_equal_the_full_floor_test(size):
    env = PlayGroundEnv(observation="image", image_size=size, distractions=("table",))
    env.reset(seed=1)
    cam = env.camera
    rng = np.random.default_rng(size)
    kinds = {"skip": 0, "all pass": 0, "mixed": 0}
    for t in range(160):
        z = (rng.uniform(0.01, 0.5), rng.uniform(0.0, 5.0), 1e-6)[t % 3]
        eye = (float(rng.uniform(-17, 17)), float(rng.uniform(-17, 17)), float(z))
        f = rng.normal(size=3)
        if t % 4 == 0:
            f[2] *= 0.05  # near the horizon
        elif t % 4 == 1:
            f[2] = 0.0
        f /= np.linalg.norm(f)
        u = np.array([0.0, 0.0, 1.0]) if t % 8 == 1 else rng.normal(size=3)
        u -= f * (u @ f)
        u /= np.linalg.norm(u)
        forward, up = tuple(map(float, f)), tuple(map(float, u))
        np.testing.assert_array_equal(cam.render(eye, forward, up),
                                      full_test_frame(cam, eye, forward, up),
                                      err_msg=str((eye, forward, up)))
        start, stop, m0, m1 = cam._floor_rows(cam._floor_coefficients(*eye, *forward, *up))
        kinds["skip"] += size - (stop - start)
        kinds["all pass"] += (stop - start) - (m1 - m0)
        kinds["mixed"] += m1 - m0
    assert min(kinds.values()) > 0, kinds  # every kind of row came up
    env.close()


def test_upright_camera_needs_no_matrix_product():
    """The robot camera upright in the arena: the sky rows are skipped and the floor rows
    pass all five tests, so the product is (almost) never needed."""
    env = PlayGroundEnv(observation="image")
    env.reset(seed=0)
    start, stop, m0, m1 = env.camera._floor_rows(env.camera._floor_coefficients(
        *(v for part in env.robot.camera_frame(*env.robot.pose()) for v in part)))
    assert (start, stop) == (32, 64) and m0 == m1
    env.close()
