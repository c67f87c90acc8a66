"""misc.commands.video: the MI reward strip drawn under frames, rollouts with an intrinsic reward,
and MP4s of several episodes (a tiny goal-conditioned test env; no training)."""
import gymnasium as gym
import numpy as np
import pytest

from bullet_envs.layout import ObsLayout
from bullet_envs.video import read_mp4
from misc.rewards import ConstantReward, IntrinsicReward
from misc.commands.video import STRIP_HEIGHT, _resize, draw_mi_strip, record_video, rollout


class TinyGoalEnv(gym.Env):
    """A point (grip_pos, 2-d) pushed by the action towards a goal; the 'object' follows
    the point when it is close. Renders a 48x64 image with the point as a white square."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    obs_layout = ObsLayout((("grip_pos", 2), ("object_pos", 2)))
    obs_key = "observation"

    def __init__(self, render_mode=None, steps=8):
        self.render_mode = render_mode
        self.steps = steps
        box = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.observation_space = gym.spaces.Dict({
            "observation": gym.spaces.Box(-np.inf, np.inf, (4,), np.float32),
            "achieved_goal": box, "desired_goal": box})
        self.action_space = gym.spaces.Box(-1, 1, (2,), np.float32)

    def _obs(self):
        return {"observation": np.concatenate([self.pos, self.obj]).astype(np.float32),
                "achieved_goal": self.obj.astype(np.float32),
                "desired_goal": self.goal.astype(np.float32)}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-0.5, 0.5, 2)
        self.obj = np.zeros(2)
        self.goal = np.array([0.5, 0.5])
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.2 * np.asarray(action, float), -1, 1)
        if np.linalg.norm(self.pos - self.obj) < 0.3:
            self.obj = self.pos.copy()
        self.t += 1
        success = bool(np.linalg.norm(self.obj - self.goal) < 0.2)
        return self._obs(), float(success) - 1.0, False, self.t >= self.steps, \
            {"is_success": success}

    def render(self):
        img = np.zeros((48, 64, 3), np.uint8)
        x, y = ((self.pos + 1) * [31, 23]).astype(int)
        img[max(y - 2, 0):y + 3, max(x - 2, 0):x + 3] = 255
        return img


class StepIndexReward(IntrinsicReward):
    """Reward = grip x-coordinate of next_obs shifted to be positive (varies per step).
    Records the size of every batch it is asked for."""

    def __init__(self):
        self.calls = []

    def reward(self, obs, next_obs, actions=None):
        assert obs.shape == next_obs.shape and obs.shape[1] == 4
        assert actions.shape == (obs.shape[0], 2)
        self.calls.append(obs.shape[0])
        return (next_obs[:, 0] + 1.0).astype(np.float32)


def test_strip_adds_rows_and_keeps_the_frame():
    frame = np.full((40, 120, 3), 77, np.uint8)
    out = draw_mi_strip(frame, [0.0, 0.5, 1.0], t=2, length=3)
    assert out.shape == (40 + STRIP_HEIGHT, 120, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[:40], frame)
    out = draw_mi_strip(frame, [0.1], t=0, length=5, height=30)
    assert out.shape == (70, 120, 3)


def test_strip_pixels_differ_where_the_curve_is():
    frame = np.zeros((10, 200, 3), np.uint8)
    values = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    early = draw_mi_strip(frame, values, t=1, length=10)[10:]
    late = draw_mi_strip(frame, values, t=9, length=10)[10:]
    flat = draw_mi_strip(frame, np.zeros(10), t=9, length=10, vmax=1.0)[10:]
    empty = draw_mi_strip(frame, values, t=-1, length=10)[10:]
    rows = slice(16, STRIP_HEIGHT - 7)  # the plot area, under the text line
    # the rest of the episode is drawn only once reached
    right = slice(110, 200)
    assert np.abs(late[rows, right].astype(int) - early[rows, right]).sum() > 0
    # the peak at steps 2-3 is drawn near the top of the plot area; a flat curve is not
    x2 = 6 + int(round(2 * (200 - 12) / 9))
    top_rows = slice(16, 24)
    assert (late[top_rows, x2 - 2:x2 + 3] != flat[top_rows, x2 - 2:x2 + 3]).any()
    # the current value is highlighted in red, at the right end (step 9, value 0)
    red = (late[..., 0] > 200) & (late[..., 1] < 120)
    assert red[rows, 185:200].any()
    assert not ((empty[rows, 20:190, 0] > 200) & (empty[rows, 20:190, 1] < 120)).any()


def test_strip_rejects_bad_input():
    with pytest.raises(ValueError, match="uint8"):
        draw_mi_strip(np.zeros((4, 4, 3), np.float32), [0.0], 0, 1)
    with pytest.raises(ValueError, match="out of range"):
        draw_mi_strip(np.zeros((4, 40, 3), np.uint8), [0.0], 3, 4)


def test_rollout_records_frames_and_intrinsic_rewards():
    env = TinyGoalEnv(render_mode="rgb_array", steps=6)
    reward = StepIndexReward()
    ep = rollout(env, lambda obs: np.array([1.0, 0.0], np.float32), seed=3, intrinsic=reward)
    assert len(ep.frames) == 7 and len(ep.mi_rewards) == 6
    # the whole episode in one call, as training scores it (a Monte-Carlo reward such as
    # empowerment's would otherwise reuse the same draws at every step)
    assert reward.calls == [6]
    assert ep.frames[0].shape == (48, 64, 3)
    # the point moves right by 0.2 per step until the border: rewards increase
    assert (np.diff(ep.mi_rewards) >= 0).all() and ep.mi_rewards[-1] > ep.mi_rewards[0]
    ep2 = rollout(env, lambda obs: np.zeros(2, np.float32), seed=3, size=(32, 24))
    assert ep2.frames[0].shape == (24, 32, 3) and np.isnan(ep2.mi_rewards).all()
    with pytest.raises(ValueError, match="rgb_array"):
        rollout(TinyGoalEnv(), lambda obs: np.zeros(2))


def test_record_video_writes_every_frame_with_strip(tmp_path):
    env = TinyGoalEnv(render_mode="rgb_array", steps=5)
    res = record_video(env, lambda obs: np.array([0.5, 0.5], np.float32), tmp_path / "v.mp4",
                       episodes=2, seed=0, intrinsic=ConstantReward(0.25), size=(96, 64))
    video = read_mp4(res.path)
    assert video.shape == (2 * 6, 64 + STRIP_HEIGHT, 96, 3)
    assert res.mi_sums == pytest.approx([1.25, 1.25])
    assert len(res.successes) == 2 and 0.0 <= res.success_rate <= 1.0
    plain = record_video(env, lambda obs: np.zeros(2, np.float32), tmp_path / "p.mp4",
                         episodes=1, mi_strip=False)
    assert read_mp4(plain.path).shape == (6, 48, 64, 3)
    with pytest.raises(ValueError, match="episodes"):
        record_video(env, lambda obs: np.zeros(2), tmp_path / "x.mp4", episodes=0)


def test_resize_crops_to_the_aspect_ratio_instead_of_distorting():
    frame = np.zeros((100, 100, 3), np.uint8)
    frame[:10] = 255      # a white band at the top edge, cropped away for a 2:1 frame
    frame[40:60, 40:60] = 128
    out = _resize(frame, (80, 40))
    assert out.shape == (40, 80, 3)
    assert out.max() < 200                  # the top band lay outside the crop
    assert out[20, 40, 0] == 128            # the centre square is kept, undistorted
    sq = (out[..., 0] == 128)
    rows, cols = sq.any(axis=1).sum(), sq.any(axis=0).sum()
    assert abs(rows - cols) <= 2
    assert _resize(frame, None) is not None and _resize(frame, (100, 100)).shape == (100, 100, 3)


def test_playground_video_follows_the_robot_unless_asked_for_the_arena(monkeypatch):
    """misc video frames PlayGround with its follow camera by default (the robot is ~10 px
    long in the arena view); --view arena gives the whole arena; Fetch has one view."""
    from misc.commands import video as mv

    made = []

    class Loaded:
        def make_env(self, **kwargs):
            made.append(kwargs)
            if "overview" in kwargs and not self.playground:
                raise TypeError("unexpected keyword argument 'overview'")
            return kwargs

    pg, fetch = Loaded(), Loaded()
    pg.playground, fetch.playground = True, False
    assert mv._make_render_env(pg, None, None)["overview"] == "follow"
    assert mv._make_render_env(pg, 64, 48, "arena") == dict(
        render_mode="rgb_array", width=64, height=48, overview="arena")
    assert mv._make_render_env(fetch, 64, 48) == dict(render_mode="rgb_array", width=64,
                                                       height=48)
    with pytest.raises(ValueError, match="unknown view"):
        mv._make_render_env(pg, None, None, "top")


def test_strip_draws_negative_rewards_below_the_zero_line():
    """Empowerment's bound is negative: the strip spans [min, max] with the zero line in it,
    so negative values are told apart instead of all lying on the bottom line."""
    frame = np.zeros((10, 200, 3), np.uint8)
    rows = slice(16, STRIP_HEIGHT - 5)

    def curve_rows(values):
        out = draw_mi_strip(frame, values, t=len(values) - 1, length=len(values))[10:]
        green = (out[rows, 20:180, 1] > 150) & (out[rows, 20:180, 0] < 120)
        return np.nonzero(green.any(axis=1))[0]

    spread = curve_rows([-1.0] * 5 + [-0.2] * 5)   # all negative, two levels
    assert spread.max() - spread.min() > 20         # drawn at two heights
    flat = curve_rows([-0.3] * 10)
    assert flat.max() - flat.min() <= 2
