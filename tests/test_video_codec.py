"""The MP4 writer's codecs: H.264 (yuv420p) through imageio-ffmpeg by default, OpenCV's
mp4v as the fallback."""
import subprocess
import sys
import warnings

import cv2
import numpy as np
import pytest

import bullet_envs.video as video
from bullet_envs.video import read_mp4, write_mp4


def _frames(n=12, h=48, w=64):
    out = []
    for i in range(n):
        f = np.zeros((h, w, 3), dtype=np.uint8)
        f[:, : (i + 1) * w // n, 1] = 255  # a green bar that grows
        out.append(f)
    return out


def _fourcc(path) -> str:
    cap = cv2.VideoCapture(str(path))
    try:
        assert cap.isOpened(), f"OpenCV cannot open {path}"
        code = int(cap.get(cv2.CAP_PROP_FOURCC))
    finally:
        cap.release()
    return code.to_bytes(4, "little").decode("ascii", errors="replace").lower()


def _frame_count(path) -> int:
    cap = cv2.VideoCapture(str(path))
    try:
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()


def _ffmpeg_info(path) -> str:
    """What ffmpeg says about the file's streams (``ffmpeg -i`` prints them to stderr)."""
    import imageio_ffmpeg

    res = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=60)
    return res.stderr.decode(errors="replace")


@pytest.fixture(autouse=True)
def _default_codec(monkeypatch):
    monkeypatch.delenv(video.CODEC_ENV, raising=False)
    monkeypatch.setattr(video, "_FALLBACK_WARNED", False)


def _fake_ffmpeg(tmp_path, body: str) -> str:
    exe = tmp_path / "fake-ffmpeg"
    exe.write_text("#!/bin/sh\n" + body + "\n")
    exe.chmod(0o755)
    return str(exe)


def test_default_writer_is_h264_yuv420p(tmp_path):
    path = write_mp4(_frames(12), tmp_path / "out.mp4", fps=10)
    assert _fourcc(path) in ("h264", "avc1")
    info = _ffmpeg_info(path)
    assert "Video: h264" in info and "yuv420p" in info, info
    assert _frame_count(path) == 12
    back = read_mp4(path)
    assert back.shape == (12, 48, 64, 3)
    # lossy: coarse content only (green where the bar is, dark elsewhere)
    assert back[-1, :, :, 1].mean() > 200 and back[0, :, 16:, 1].mean() < 40
    assert not (tmp_path / "out.mp4.part.mp4").exists()


def test_h264_moov_atom_first_for_streaming(tmp_path):
    # +faststart: browsers can start playing before the whole file has arrived
    path = write_mp4(_frames(4), tmp_path / "out.mp4", fps=10)
    with open(path, "rb") as f:
        data = f.read()
    assert 0 <= data.find(b"moov") < data.find(b"mdat")


def test_odd_size_is_padded_to_even_for_h264(tmp_path):
    frames = [np.full((31, 45, 3), 200, np.uint8) for _ in range(3)]
    frames[0][-1, :] = 0  # the last row is copied into the padding
    back = read_mp4(write_mp4(frames, tmp_path / "odd.mp4", fps=10, codec="h264"))
    assert back.shape == (3, 32, 46, 3)
    assert back[1].mean() > 190  # padding is a copy of the edge, not black


@pytest.mark.parametrize("how", ["argument", "env"])
def test_mp4v_when_forced(tmp_path, monkeypatch, how):
    if how == "env":
        monkeypatch.setenv(video.CODEC_ENV, "mp4v")
        path = write_mp4(_frames(9), tmp_path / "out.mp4", fps=10)
    else:
        path = write_mp4(_frames(9), tmp_path / "out.mp4", fps=10, codec="mp4v")
    assert _fourcc(path) in ("fmp4", "mp4v")
    assert _frame_count(path) == 9
    back = read_mp4(path)
    assert back.shape == (9, 48, 64, 3) and back[-1, :, :, 1].mean() > 200


def test_unknown_codec_raises(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="unknown video codec 'vp9'.*h264"):
        write_mp4(_frames(2), tmp_path / "a.mp4", codec="vp9")
    monkeypatch.setenv(video.CODEC_ENV, "hevc")
    with pytest.raises(ValueError, match="BULLET_VIDEO_CODEC"):
        write_mp4(_frames(2), tmp_path / "b.mp4")
    assert not list(tmp_path.iterdir())


def test_falls_back_to_mp4v_without_imageio_ffmpeg_and_warns_once(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import raises ImportError
    assert "imageio-ffmpeg is not importable" in video.h264_problem()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a = write_mp4(_frames(5), tmp_path / "a.mp4", fps=10)
        b = write_mp4(_frames(5), tmp_path / "b.mp4", fps=10)
    msgs = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(msgs) == 1 and "mp4v" in msgs[0] and "imageio-ffmpeg" in msgs[0], msgs
    for p in (a, b):
        assert _fourcc(p) in ("fmp4", "mp4v") and _frame_count(p) == 5


@pytest.mark.parametrize("broken", ["missing", "exits"])
def test_falls_back_when_ffmpeg_cannot_encode(tmp_path, monkeypatch, broken):
    exe = str(tmp_path / "no-such-ffmpeg") if broken == "missing" else \
        _fake_ffmpeg(tmp_path, "echo 'Unknown encoder libx264' >&2; exit 1")
    monkeypatch.setattr(video, "_ffmpeg_exe", lambda: exe)
    problem = video.h264_problem()
    assert problem is not None and exe in problem
    if broken == "exits":
        assert "Unknown encoder libx264" in problem
    with pytest.warns(RuntimeWarning, match="mp4v"):
        path = write_mp4(_frames(6), tmp_path / "out.mp4", fps=10)
    assert _fourcc(path) in ("fmp4", "mp4v") and read_mp4(path).shape == (6, 48, 64, 3)
    # asking for H.264 explicitly does not fall back
    with pytest.raises(RuntimeError, match="cannot write H.264"):
        write_mp4(_frames(2), tmp_path / "strict.mp4", codec="h264")
    assert not (tmp_path / "strict.mp4").exists()


def test_ffmpeg_failing_mid_write_raises_and_leaves_nothing(tmp_path, monkeypatch):
    exe = _fake_ffmpeg(tmp_path, "echo 'disk quota exceeded' >&2; exit 3")
    monkeypatch.setattr(video, "_ffmpeg_exe", lambda: exe)
    monkeypatch.setattr(video, "_probe_h264", lambda exe: None)  # passed its probe
    with pytest.raises(RuntimeError, match="disk quota exceeded"):
        write_mp4(_frames(20, 120, 160), tmp_path / "out.mp4", fps=10)
    assert not (tmp_path / "out.mp4").exists()
    assert not (tmp_path / "out.mp4.part.mp4").exists()


@pytest.mark.parametrize("codec", ["h264", "mp4v"])
def test_bad_frame_mid_stream_leaves_no_partial_file(tmp_path, codec):
    frames = _frames(3) + [np.zeros((8, 8, 3), np.uint8)]
    with pytest.raises(ValueError, match="frame 3 has size"):
        write_mp4(frames, tmp_path / "out.mp4", codec=codec)
    assert not list(tmp_path.iterdir())


def test_bad_fps_raises(tmp_path):
    with pytest.raises(ValueError, match="fps"):
        write_mp4(_frames(2), tmp_path / "a.mp4", fps=0)
