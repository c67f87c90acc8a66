import numpy as np
import pytest

from bullet_envs.video import read_mp4, write_mp4


def test_mp4_round_trip(tmp_path):
    frames = []
    for i in range(10):
        f = np.zeros((64, 96, 3), dtype=np.uint8)
        f[:, : 8 * (i + 1), 0] = 255  # a red bar that grows
        frames.append(f)
    path = write_mp4(frames, tmp_path / "out.mp4", fps=10)
    back = read_mp4(path)
    assert back.shape == (10, 64, 96, 3)
    # lossy codec: compare coarse content (red where the bar is, dark elsewhere)
    assert back[-1, :, :40, 0].mean() > 200
    assert back[0, :, 40:, 0].mean() < 40
    assert not (tmp_path / "out.mp4.part.mp4").exists()


def test_bad_frames_raise(tmp_path):
    with pytest.raises(ValueError, match="uint8"):
        write_mp4([np.zeros((8, 8, 3), dtype=np.float32)], tmp_path / "a.mp4")
    with pytest.raises(ValueError, match="no frames"):
        write_mp4([], tmp_path / "b.mp4")
    frames = [np.zeros((8, 8, 3), np.uint8), np.zeros((8, 16, 3), np.uint8)]
    with pytest.raises(ValueError, match="size"):
        write_mp4(frames, tmp_path / "c.mp4")
    assert not (tmp_path / "c.mp4").exists()
