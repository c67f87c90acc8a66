"""Videos of a policy's rollouts, optionally with the per-step MI reward drawn under them.

The MP4 itself is written by :func:`bullet_envs.video.write_mp4`. This module adds

* :func:`draw_mi_strip` -- a small plot strip appended under a frame: the intrinsic
  reward of every step of the episode so far as a curve, the current step highlighted,
  drawn with OpenCV (matplotlib per frame would be far too slow);
* :func:`rollout` -- one episode of ``policy(obs) -> action`` with its frames, the
  intrinsic reward of each transition and the success flag;
* :func:`record_video` -- several episodes of a policy in an env to one MP4;
* :func:`video_from_run` -- the same for the checkpoint of a training run directory.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, List, Optional, Sequence, Tuple

import cv2
import numpy as np

from bullet_envs.video import write_mp4

STRIP_HEIGHT = 64                     # pixels added under each frame by the MI strip
MIN_FRAME_SIDE, MAX_FRAME_SIDE = 16, 4096   # allowed --width / --height (pixels)
MAX_FPS = 1000.0                      # allowed --fps: (0, MAX_FPS]
_BG = (24, 24, 24)                    # RGB colours of the strip
_AXIS = (90, 90, 90)
_CURVE = (80, 200, 120)
_CURRENT = (255, 70, 70)
_TEXT = (230, 230, 230)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def draw_mi_strip(frame: np.ndarray, values: Sequence[float], t: int, length: int,
                  vmax: Optional[float] = None, height: int = STRIP_HEIGHT,
                  caption: str = "", vmin: Optional[float] = None) -> np.ndarray:
    """Return ``frame`` (RGB uint8, (H, W, 3)) with a strip of ``height`` pixels appended
    below it, shape (H + height, W, 3).

    The strip plots ``values[0..t]`` (the MI reward of each step so far) as a curve over
    an x axis of ``length`` steps (the episode length), from ``vmin`` at the bottom to
    ``vmax`` at the top (defaults: 0, or the minimum of the finite ``values`` if that is
    below 0, such as empowerment's negative bound; the maximum of the finite ``values``),
    with the zero line drawn, highlights the current
    value ``values[t]`` with a dot and prints it. ``t = -1`` draws an empty strip (the
    frame before the first step). ``caption`` is printed at the top left.
    """
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"frame must be a uint8 (H, W, 3) array, got {frame.dtype} {frame.shape}")
    if height < 16:
        raise ValueError(f"strip height must be at least 16 pixels, got {height}")
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    length = max(int(length), 1)
    if t >= len(values):
        raise ValueError(f"step {t} out of range for {len(values)} values")
    h, w = frame.shape[:2]
    out = np.empty((h + height, w, 3), dtype=np.uint8)
    out[:h] = frame
    strip = out[h:]
    strip[:] = _BG

    left, right = 6, w - 6
    top, bottom = 16, height - 6                     # plot area inside the strip
    finite = values[np.isfinite(values)]
    if vmax is None:
        vmax = float(finite.max()) if len(finite) else 0.0
    if vmin is None:
        vmin = min(float(finite.min()), 0.0) if len(finite) else 0.0
    vmin = min(float(vmin), 0.0)
    label = f"max {max(float(vmax), 0.0):.3g}" + (f"  min {vmin:.3g}" if vmin < 0 else "")
    vmax = max(float(vmax), 1e-8)
    span = vmax - vmin
    zero = int(round(bottom - (0.0 - vmin) / span * (bottom - top)))
    cv2.line(strip, (left, zero), (right, zero), _AXIS, 1)
    scale = 0.35 if w < 400 else 0.45
    if caption:
        cv2.putText(strip, caption, (left, 12), _FONT, scale, _TEXT, 1, cv2.LINE_AA)
    (tw, _), _ = cv2.getTextSize(label, _FONT, scale, 1)
    cv2.putText(strip, label, (right - tw, 12), _FONT, scale, _AXIS, 1, cv2.LINE_AA)
    if t < 0:
        return out

    steps = np.arange(t + 1)
    xs = left + steps * (right - left) / max(length - 1, 1)
    v = np.nan_to_num(values[: t + 1], nan=0.0)
    ys = bottom - np.clip((v - vmin) / span, 0.0, 1.0) * (bottom - top)
    pts = np.stack([xs, ys], axis=1).round().astype(np.int32)
    if len(pts) > 1:
        cv2.polylines(strip, [pts.reshape(-1, 1, 2)], False, _CURVE, 1, cv2.LINE_AA)
    cx, cy = int(pts[-1, 0]), int(pts[-1, 1])
    cv2.circle(strip, (cx, cy), 3, _CURRENT, -1, cv2.LINE_AA)
    now = f"MI r={values[t]:.3g}"
    (tw, _), _ = cv2.getTextSize(now, _FONT, scale, 1)
    cv2.putText(strip, now, ((left + right - tw) // 2, 12), _FONT, scale, _CURRENT, 1,
                cv2.LINE_AA)
    return out


def flat_state(obs, obs_key: Optional[str]) -> np.ndarray:
    """The flat state vector an intrinsic reward reads: ``obs[obs_key]`` or ``obs``,
    as float32 of shape (obs_dim,)."""
    x = obs[obs_key] if obs_key is not None else obs
    return np.asarray(x, dtype=np.float32).reshape(-1)


@dataclass
class Episode:
    """One recorded episode: ``frames`` (T + 1 RGB uint8 (H, W, 3) images, the first one
    after reset), ``mi_rewards`` (T intrinsic rewards, NaN without an intrinsic reward),
    ``task_return`` (sum of env rewards) and ``success`` (``info["is_success"]`` at the
    last step, False if the env does not report it)."""

    frames: List[np.ndarray] = field(default_factory=list)
    mi_rewards: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    task_return: float = 0.0
    success: bool = False


def _resize(frame: np.ndarray, size: Optional[Tuple[int, int]]) -> np.ndarray:
    """``frame`` as RGB uint8 of ``size`` = (width, height): centre-cropped to that aspect
    ratio (no distortion), then resized. ``size=None`` keeps it as it is."""
    frame = np.ascontiguousarray(np.asarray(frame, dtype=np.uint8)[:, :, :3])
    if size is None:
        return frame
    w, h = int(size[0]), int(size[1])
    fh, fw = frame.shape[:2]
    if (fw, fh) == (w, h):
        return frame
    if fw * h > fh * w:  # too wide: crop columns
        cw = max(1, round(fh * w / h))
        x0 = (fw - cw) // 2
        frame = frame[:, x0:x0 + cw]
    elif fw * h < fh * w:  # too tall: crop rows
        ch = max(1, round(fw * h / w))
        y0 = (fh - ch) // 2
        frame = frame[y0:y0 + ch]
    interp = cv2.INTER_AREA if frame.shape[1] > w else cv2.INTER_LINEAR
    return np.ascontiguousarray(cv2.resize(frame, (w, h), interpolation=interp))


def rollout(env, policy: Callable, seed: Optional[int] = None, intrinsic=None,
            obs_key: Optional[str] = None, size: Optional[Tuple[int, int]] = None,
            max_steps: Optional[int] = None) -> Episode:
    """Run one episode of ``policy(obs) -> action`` in ``env`` (made with
    ``render_mode="rgb_array"``), rendering every state.

    ``intrinsic`` (an :class:`misc.rewards.IntrinsicReward` or None) is asked, once the
    episode has ended, for the rewards of all its transitions in one call on the flat
    states ``obs[obs_key]``, as training scores an episode. (Empowerment's state reward is
    a Monte-Carlo average with a fixed seed per call: asked one state at a time it reuses
    the same draws at every step, and its mean on the navigation runs came out 0.016 nats
    above the 1,024-draw value, positive where the whole-episode call and the 1,024-draw
    value are both negative.) ``size`` = (width,
    height) crops and resizes frames that the env renders at another size. ``max_steps`` stops
    an episode that neither terminates nor truncates (default: 10,000 steps)."""
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError("rollout needs an env made with render_mode='rgb_array'")
    if obs_key is None:
        obs_key = getattr(env.unwrapped, "obs_key", None)
    limit = max_steps or 10_000
    ep = Episode()
    obs, _ = env.reset(seed=seed)
    ep.frames.append(_resize(env.render(), size))
    states, next_states, actions, goals, last = [], [], [], [], []
    info: dict = {}
    for _ in range(limit):
        action = np.asarray(policy(obs))
        next_obs, reward, terminated, truncated, info = env.step(action)
        ep.task_return += float(reward)
        if intrinsic is not None:
            states.append(flat_state(obs, obs_key))
            next_states.append(flat_state(next_obs, obs_key))
            actions.append(np.asarray(action, dtype=np.float32).reshape(-1))
            if intrinsic.uses_goals:  # DISCERN: the goal of the episode
                goals.append(flat_state(obs, "desired_goal"))
                last.append(bool(terminated or truncated))
        ep.frames.append(_resize(env.render(), size))
        obs = next_obs
        if terminated or truncated:
            break
    n = len(ep.frames) - 1
    if intrinsic is None or n == 0:
        ep.mi_rewards = np.full(n, np.nan, dtype=np.float32)
    else:
        kw = {"goals": np.stack(goals), "last": np.asarray(last)} if intrinsic.uses_goals else {}
        r = intrinsic.reward(np.stack(states), np.stack(next_states), np.stack(actions), **kw)
        ep.mi_rewards = np.asarray(r, dtype=np.float32).reshape(-1)
        if ep.mi_rewards.shape[0] != n:
            raise ValueError(f"{type(intrinsic).__name__}.reward gave {ep.mi_rewards.shape[0]} "
                             f"rewards for an episode of {n} transitions")
    ep.success = bool(info.get("is_success", False))
    return ep


def episode_frames(ep: Episode, mi_strip: bool, index: int = 0,
                   strip_height: int = STRIP_HEIGHT) -> Iterator[np.ndarray]:
    """The frames of a recorded episode, each with its MI strip if ``mi_strip``: frame k
    (the state after k steps) shows the rewards of the first k transitions."""
    n = len(ep.mi_rewards)
    has_mi = n > 0 and bool(np.isfinite(ep.mi_rewards).any())
    vmax = float(np.nanmax(ep.mi_rewards)) if has_mi else 0.0
    vmin = min(float(np.nanmin(ep.mi_rewards)), 0.0) if has_mi else 0.0
    for k, frame in enumerate(ep.frames):
        if not mi_strip:
            yield frame
            continue
        caption = f"ep {index + 1}  step {k}/{n}" + ("  success" if ep.success and k == n else "")
        if not has_mi:
            caption += "  (no MI reward)"
        yield draw_mi_strip(frame, ep.mi_rewards, k - 1, n, vmax=vmax, vmin=vmin,
                            height=strip_height, caption=caption)


@dataclass
class VideoResult:
    """What :func:`record_video` wrote: the path, each episode's success flag, MI-reward
    sum and task return."""

    path: Path
    successes: List[bool]
    mi_sums: List[float]
    task_returns: List[float]

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.successes)) if self.successes else float("nan")


def record_video(env, policy: Callable, out, episodes: int = 1, seed: int = 0,
                 intrinsic=None, obs_key: Optional[str] = None, mi_strip: bool = True,
                 size: Optional[Tuple[int, int]] = None, fps: Optional[float] = None,
                 progress: bool = False) -> VideoResult:
    """Record ``episodes`` episodes (seeds ``seed, seed + 1, ...``) of ``policy`` in
    ``env`` to the MP4 ``out``; with ``mi_strip`` every frame gets the MI strip of
    :func:`draw_mi_strip`. Frames are (height, width) = ``size[::-1]`` if given, else the
    env's render size. Episodes are rendered one at a time (only one episode's frames
    are held in memory)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    fps = float(fps or env.metadata.get("render_fps", 25))
    result = VideoResult(Path(out), [], [], [])
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=episodes, desc="video", unit="episode")

    def frames():
        for i in range(episodes):
            ep = rollout(env, policy, seed=seed + i, intrinsic=intrinsic, obs_key=obs_key,
                         size=size)
            result.successes.append(ep.success)
            result.mi_sums.append(float(np.nansum(ep.mi_rewards)))
            result.task_returns.append(ep.task_return)
            yield from episode_frames(ep, mi_strip, index=i)
            if bar is not None:
                bar.update(1)

    try:
        write_mp4(frames(), str(out), fps=fps)
    finally:
        if bar is not None:
            bar.close()
    return result


VIEWS = ("follow", "arena")


def _make_render_env(loaded, width: Optional[int], height: Optional[int],
                     view: str = "follow"):
    """The run's env with ``render_mode="rgb_array"``, asking it for ``width x height``
    frames where its constructor accepts that (otherwise frames are resized), and for its
    ``view`` of the scene where it has several (PlayGround's ``overview``: "follow" frames
    the robot and the red ball, "arena" the whole arena; Fetch has one view)."""
    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r}; choose one of {', '.join(VIEWS)}")
    sizes = [dict(width=width, height=height)] if width is not None or height is not None \
        else []
    for kwargs in [dict(k, overview=view) for k in sizes] + [dict(overview=view)] + sizes:
        try:
            return loaded.make_env(render_mode="rgb_array", **kwargs)
        except TypeError:  # the env's constructor has no such argument
            pass
    return loaded.make_env(render_mode="rgb_array")


def check_video_args(episodes: int = 1, seed: int = 0, width: Optional[int] = None,
                     height: Optional[int] = None, fps: Optional[float] = None) -> None:
    """ValueError for settings that cannot make a video: fewer than one episode, a
    negative seed, a frame size outside [MIN_FRAME_SIDE, MAX_FRAME_SIDE] pixels (a huge
    one aborts inside the renderer) or only one of width / height, an fps that is not
    in (0, MAX_FPS]."""
    import math

    def is_int(x):
        return isinstance(x, (int, np.integer)) and not isinstance(x, bool)

    if not is_int(episodes) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if not is_int(seed) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if (width is None) != (height is None):
        raise ValueError("give both --width and --height, or neither")
    for name, side in (("width", width), ("height", height)):
        if side is not None and (not is_int(side)
                                 or not MIN_FRAME_SIDE <= side <= MAX_FRAME_SIDE):
            raise ValueError(f"video {name} must be an integer in [{MIN_FRAME_SIDE}, "
                             f"{MAX_FRAME_SIDE}] pixels, got {side!r}")
    if fps is not None:
        ok = (isinstance(fps, (int, float, np.number)) and not isinstance(fps, bool)
              and math.isfinite(fps) and 0 < fps <= MAX_FPS)
        if not ok:
            raise ValueError(f"fps must be a number in (0, {MAX_FPS:g}], got {fps!r}")


def video_from_run(run_dir, out=None, episodes: int = 2, seed: int = 0,
                   checkpoint: str = "latest", mi_strip: bool = True,
                   width: Optional[int] = None, height: Optional[int] = None,
                   fps: Optional[float] = None, progress: bool = False,
                   trust_pickles: bool = False, view: str = "follow") -> VideoResult:
    """Record the deterministic policy of a run's checkpoint to ``out`` (default
    ``RUN_DIR/video.mp4``), with the run's own estimator drawing the MI strip when the
    run has one. Missing or corrupt checkpoints raise what :func:`misc.run.runs.load_run`
    raises (FileNotFoundError / ValueError). ``view``: "follow" (default) or "arena", for
    envs with more than one overview camera (PlayGround)."""
    from misc.run.runs import load_run

    check_video_args(episodes=episodes, seed=seed, width=width, height=height, fps=fps)
    if out is not None and Path(out).suffix.lower() != ".mp4":
        raise ValueError(f"--out {out}: misc video writes MP4 files; give a name ending in "
                         ".mp4")
    run_dir = Path(run_dir)
    loaded = load_run(run_dir, which=checkpoint, trust_pickles=trust_pickles)
    out = Path(out) if out is not None else run_dir / "video.mp4"
    env = _make_render_env(loaded, width, height, view)
    try:
        size = (int(width), int(height)) if width is not None else None
        return record_video(env, loaded.predict, out, episodes=episodes, seed=seed,
                            intrinsic=loaded.intrinsic, obs_key=env.unwrapped.obs_key,
                            mi_strip=mi_strip, size=size, fps=fps, progress=progress)
    finally:
        env.close()
