"""Write rendered frames to MP4 with OpenCV (offline, no display needed)."""
from __future__ import annotations

import os
from typing import Callable, Iterable, Optional

import cv2
import numpy as np


def write_mp4(frames: Iterable[np.ndarray], path: str, fps: float = 25.0) -> str:
    """Write RGB uint8 frames of shape (H, W, 3) to ``path`` (mp4v codec). Returns the path.

    All frames must share one size. The file is written to a temporary name and moved
    into place, so an interrupted write never leaves a truncated video at ``path``.
    """
    path = str(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".part.mp4"
    writer = None
    count = 0
    try:
        for frame in frames:
            frame = np.asarray(frame)
            if frame.ndim != 3 or frame.shape[2] not in (3, 4) or frame.dtype != np.uint8:
                raise ValueError(
                    f"frames must be uint8 (H, W, 3) arrays, got {frame.dtype} {frame.shape}"
                )
            frame = np.ascontiguousarray(frame[:, :, :3])
            if writer is None:
                h, w = frame.shape[:2]
                writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
                if not writer.isOpened():
                    raise RuntimeError(f"OpenCV could not open a video writer for {tmp}")
            elif frame.shape[:2] != (h, w):
                raise ValueError(f"frame {count} has size {frame.shape[:2]}, expected {(h, w)}")
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
            count += 1
    finally:
        if writer is not None:
            writer.release()
    if count == 0:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise ValueError("no frames to write")
    os.replace(tmp, path)
    return path


def read_mp4(path: str) -> np.ndarray:
    """Read an MP4 back as an RGB uint8 array of shape (N, H, W, 3) (for tests and checks)."""
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    cap.release()
    if not frames:
        raise ValueError(f"could not read any frame from {path}")
    return np.stack(frames)


def record_rollout(env, policy: Callable, path: str, episodes: int = 1, seed: Optional[int] = None,
                   fps: Optional[float] = None) -> str:
    """Roll out ``policy(obs) -> action`` in an env made with ``render_mode="rgb_array"``
    for ``episodes`` episodes and write every frame to ``path``."""
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError("record_rollout needs an env made with render_mode='rgb_array'")
    fps = fps or env.metadata.get("render_fps", 25)

    def frames():
        for ep in range(episodes):
            obs, _ = env.reset(seed=None if seed is None else seed + ep)
            yield env.render()
            done = False
            while not done:
                obs, _, terminated, truncated, _ = env.step(policy(obs))
                done = terminated or truncated
                yield env.render()

    return write_mp4(frames(), path, fps=fps)
