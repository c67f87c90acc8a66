import numpy as np
import pytest

import bullet_envs
from bullet_envs.record import main
from bullet_envs.video import read_mp4


def test_scripted_fetch_rollout_to_mp4(tmp_path):
    out = tmp_path / "reach.mp4"
    assert main(["bullet_envs/FetchReach-v1", "--out", str(out), "--width", "96",
                 "--height", "80"]) == 0
    frames = read_mp4(out)
    assert frames.shape == (51, 80, 96, 3)  # reset frame + 50 steps
    assert frames.std() > 5  # a scene, not a blank image
    assert not np.array_equal(frames[0], frames[-1])  # the arm moved to the goal


def test_playground_random_rollout(tmp_path):
    out = tmp_path / "pg.mp4"
    assert main(["bullet_envs/PlayGround-v1", "--policy", "random", "--out", str(out),
                 "--width", "64", "--height", "64"]) == 0
    assert read_mp4(out).shape == (201, 64, 64, 3)


def test_bad_input_exits_2(tmp_path, capsys):
    assert main(["bullet_envs/FetchJump-v1", "--out", str(tmp_path / "x.mp4")]) == 2
    assert "unknown env id" in capsys.readouterr().err
    assert main(["bullet_envs/PlayGroundImage-v1", "--out", str(tmp_path / "y.mp4")]) == 2
    assert "no scripted controller" in capsys.readouterr().err
    # a deprecated -v0 id is accepted as the -v1 it builds (refused here for the same reason)
    with pytest.warns(bullet_envs.EnvIdDeprecationWarning):
        assert main(["bullet_envs/PlayGroundImage-v0", "--out", str(tmp_path / "y.mp4")]) == 2
    assert "no scripted controller" in capsys.readouterr().err
    assert not (tmp_path / "y.mp4").exists()
