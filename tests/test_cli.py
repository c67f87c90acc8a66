"""The ``misc`` command line: --help everywhere, bad input -> one line on stderr and exit
status 2, and an end-to-end tiny train -> eval -> video -> plot on a real env (skipped
while the trainer or the env cannot be used yet)."""
import importlib
import shutil
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import yaml

from bullet_envs.layout import ObsLayout
from misc.commands.cli import build_parser, main

SUBCOMMANDS = ("train", "eval", "video", "plot")
FETCH = "bullet_envs/FetchPush-v1"


def _usable(env_id):
    """Whether the trainer modules import and ``env_id`` can be made and stepped."""
    try:
        for mod in ("misc.run.train", "misc.run.checkpoint", "misc.run.evaluate"):
            importlib.import_module(mod)
        import gymnasium as gym

        import bullet_envs  # noqa: F401
        env = gym.make(env_id)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()
        return True
    except Exception:
        return False


def _one_error_line(err):
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got: {err!r}"
    assert "Traceback" not in err
    return lines[0]


# ------------------------------------------------------------------------ help
def test_console_script_help_is_installed():
    exe = shutil.which("misc")
    cmd = [exe] if exe else [sys.executable, "-m", "misc.commands.cli"]
    out = subprocess.run(cmd + ["--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for name in SUBCOMMANDS:
        assert name in out.stdout


def test_help_does_not_import_heavy_modules():
    code = ("import sys; from misc.commands.cli import build_parser; build_parser(); "
            "heavy = [m for m in ('torch', 'stable_baselines3', 'matplotlib', 'pybullet') "
            "if m in sys.modules]; print(heavy); sys.exit(bool(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_every_subcommand_has_help(name, capsys):
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert f"usage: misc {name}" in text


def test_train_flags_cover_the_brief():
    train = build_parser()._subparsers._group_actions[0].choices["train"]
    flags = {s for a in train._actions for s in a.option_strings}
    for flag in ("--env", "--algo", "--reward", "--objective", "--seed", "--steps", "--preset",
                 "--config", "--run-dir", "--her", "--w-task", "--w-intrinsic", "--w-mi", "--estimator-from",
                 "--policy-from", "--no-progress"):
        assert flag in flags


def test_missing_subcommand_or_argument_is_usage_error(capsys):
    for argv in ([], ["eval"], ["video"], ["plot"], ["train", "--steps", "0"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
    capsys.readouterr()


def test_train_without_run_flags_runs_the_demo(monkeypatch):
    import misc.commands.demo

    calls = []
    monkeypatch.setattr(misc.commands.demo, "run_demo",
                        lambda progress=True, report=True, restart=False:
                        calls.append((progress, report, restart)))
    assert main(["train"]) == 0
    assert main(["train", "--no-progress", "--no-report", "--restart"]) == 0
    assert calls == [(True, True, False), (False, False, True)]
    parser = build_parser()
    from misc.commands.cli import is_demo
    assert not is_demo(parser.parse_args(["train", "--seed", "1"]))
    assert not is_demo(parser.parse_args(["train", "--config", "x.yaml"]))


def test_demo_config_is_misc_on_fetchpush():
    if not _usable(FETCH):
        pytest.skip("trainer or Fetch env not usable yet")
    from misc.commands.demo import demo_config

    cfg = demo_config("somewhere")
    assert (cfg.env_id, cfg.reward, cfg.preset, cfg.run_dir) == (FETCH, "misc", "demo",
                                                                 "somewhere")
    assert cfg.w_task == 0.0 and cfg.zero_goals


# ------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("argv, needle", [
    (["--env", "nope/NoSuchEnv-v0"], "unknown env id 'nope/NoSuchEnv-v0'"),
    (["--algo", "a2c"], "unknown algo 'a2c'"),
    (["--reward", "bonus"], "unknown reward 'bonus'"),
    (["--preset", "huge"], "unknown preset 'huge'"),
    (["--reward", "misc-r"], "needs estimator_from"),
    (["--config", "/nonexistent/cfg.yaml"], "config file not found"),
])
def test_train_bad_input_exits_2_with_one_line(argv, needle, capsys):
    assert main(["train", "--no-progress"] + argv) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("misc train: error:") and needle in line


def test_traceback_on_request(monkeypatch):
    monkeypatch.setenv("MISC_TRACEBACK", "1")
    with pytest.raises(ValueError, match="unknown algo"):
        main(["train", "--algo", "a2c"])


def test_train_bad_config_file(tmp_path, capsys):
    bad_key = tmp_path / "a.yaml"
    bad_key.write_text("algo: ddpg\nlearning_rate: 0.1\n")
    assert main(["train", "--config", str(bad_key)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "learning_rate" in line and "valid keys" in line
    broken = tmp_path / "b.yaml"
    broken.write_text("algo: [ddpg\n")
    assert main(["train", "--config", str(broken)]) == 2
    assert "could not parse" in _one_error_line(capsys.readouterr().err)
    not_a_map = tmp_path / "c.yaml"
    not_a_map.write_text("- ddpg\n")
    assert main(["train", "--config", str(not_a_map)]) == 2
    _one_error_line(capsys.readouterr().err)


def test_config_file_with_flag_overrides(tmp_path):
    if not _usable(FETCH):
        pytest.skip("trainer or Fetch env not usable yet")
    from misc.commands.cli import make_train_config

    cfg_file = tmp_path / "cfg.yaml"
    cfg_file.write_text(yaml.safe_dump({"algo": "sac", "seed": 5, "total_steps": 1234,
                                        "algo_kwargs": {"learning_starts": 7}}))
    args = build_parser().parse_args(["train", "--config", str(cfg_file), "--seed", "9",
                                      "--run-dir", str(tmp_path / "r")])
    cfg = make_train_config(args)
    assert (cfg.algo, cfg.seed, cfg.total_steps) == ("sac", 9, 1234)
    assert cfg.algo_kwargs["learning_starts"] == 7 and cfg.run_dir == str(tmp_path / "r")


def test_bad_objective_exits_2(capsys):
    if not _usable(FETCH):
        pytest.skip("trainer or Fetch env not usable yet")
    assert main(["train", "--objective", "grip_pos:no_such_state"]) == 2
    assert "no_such_state" in _one_error_line(capsys.readouterr().err)


@pytest.mark.parametrize("cmd", ["eval", "video"])
def test_missing_run_dir_exits_2(cmd, tmp_path, capsys):
    pytest.importorskip("misc.run.checkpoint")
    assert main([cmd, str(tmp_path / "no-such-run")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"misc {cmd}: error:") and "no-such-run" in line


def test_video_size_needs_both_dimensions(tmp_path, capsys):
    pytest.importorskip("misc.run.checkpoint")
    assert main(["video", str(tmp_path), "--width", "100"]) == 2
    assert "--height" in _one_error_line(capsys.readouterr().err)


# ------------------------------------------------------------------------ end to end
class TinyGoalEnv(gym.Env):
    """A fast goal-conditioned stand-in for Fetch: a point (grip_pos) moved by the action
    drags an object (object_pos) when near it; success when the object is near the goal.
    ``dim`` sets the size of both states (2 or 3), ``width``/``height`` the render size."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    obs_key = "observation"

    def __init__(self, render_mode=None, dim=2, width=64, height=48):
        self.render_mode, self.dim, self.size = render_mode, dim, (width, height)
        self.obs_layout = ObsLayout((("grip_pos", dim), ("object_pos", dim)))
        box = gym.spaces.Box(-1, 1, (dim,), np.float32)
        self.observation_space = gym.spaces.Dict({
            "observation": gym.spaces.Box(-1, 1, (2 * dim,), np.float32),
            "achieved_goal": box, "desired_goal": box})
        self.action_space = gym.spaces.Box(-1, 1, (dim,), np.float32)

    def _obs(self):
        return {"observation": np.concatenate([self.pos, self.obj]).astype(np.float32),
                "achieved_goal": self.obj.astype(np.float32),
                "desired_goal": self.goal.astype(np.float32)}

    def compute_reward(self, achieved_goal, desired_goal, info):
        far = np.linalg.norm(achieved_goal - desired_goal, axis=-1) > 0.2
        return -far.astype(np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-0.5, 0.5, self.dim)
        self.obj = np.zeros(self.dim)
        self.goal = self.np_random.uniform(-0.8, 0.8, self.dim)
        return self._obs(), {}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.2 * np.asarray(action, float), -1, 1)
        if np.linalg.norm(self.pos - self.obj) < 0.3:
            self.obj = self.pos.copy()
        ok = bool(np.linalg.norm(self.obj - self.goal) < 0.2)
        return self._obs(), float(ok) - 1.0, False, False, {"is_success": ok}

    def render(self):
        w, h = self.size
        img = np.zeros((h, w, 3), np.uint8)
        for p, colour in ((self.pos, (255, 255, 255)), (self.obj, (255, 0, 0))):
            x, y = ((p[:2] + 1) / 2 * [w - 1, h - 1]).astype(int)
            img[max(y - 2, 0):y + 3, max(x - 2, 0):x + 3] = colour
        return img


TINY, TINY3 = "tests/TinyGoal-v0", "tests/TinyGoal3-v0"
for _id, _dim in ((TINY, 2), (TINY3, 3)):
    if _id not in gym.registry:
        gym.register(_id, entry_point=TinyGoalEnv, max_episode_steps=10, kwargs={"dim": _dim})


@pytest.fixture(scope="module")
def tiny_env_run(tmp_path_factory):
    """MISC DDPG on the tiny env through ``misc train``: 300 steps, learning from step 60."""
    pytest.importorskip("misc.run.train")
    root = tmp_path_factory.mktemp("tiny")
    cfg_file = root / "tiny.yaml"
    cfg_file.write_text(yaml.safe_dump({
        "env_id": TINY, "objective": "grip_pos:object_pos", "total_steps": 99_999,
        "algo_kwargs": {"learning_starts": 60, "gradient_steps": 2, "batch_size": 16},
        "intrinsic": {"hidden": [16]}}))
    run_dir = root / "run"
    rc = main(["train", "--config", str(cfg_file), "--preset", "demo", "--steps", "300",
               "--n-envs", "2", "--eval-every", "100", "--eval-episodes", "2", "--checkpoint-every", "100",
               "--run-dir", str(run_dir), "--no-progress", "--no-report"])
    assert rc == 0
    return run_dir


def test_tiny_train_eval_video_plot(tiny_env_run, tmp_path, capsys):
    from bullet_envs.video import read_mp4
    from misc.commands.video import STRIP_HEIGHT

    cfg = yaml.safe_load((tiny_env_run / "config.yaml").read_text())
    assert cfg["env_id"] == TINY and cfg["total_steps"] == 300  # --steps beat the YAML
    assert cfg["algo_kwargs"]["learning_starts"] == 60
    rows = (tiny_env_run / "eval.csv").read_text().strip().splitlines()
    assert len(rows) >= 4  # header + evaluations at 100, 200, 300 (+ final)
    capsys.readouterr()
    assert main(["eval", str(tiny_env_run), "--episodes", "3"]) == 0
    assert "over 3 episodes" in capsys.readouterr().out
    video = tmp_path / "v.mp4"
    assert main(["video", str(tiny_env_run), "--episodes", "2", "--out", str(video),
                 "--width", "96", "--height", "80"]) == 0
    frames = read_mp4(video)
    assert frames.shape == (2 * 11, 80 + STRIP_HEIGHT, 96, 3)
    # the strip differs from the scene (dark grey background with text and a curve)
    assert (frames[:, 80:] != frames[:1, 80:]).any() or frames[:, 80:].std() > 0
    assert main(["video", str(tiny_env_run), "--episodes", "1", "--out", str(video),
                 "--no-mi-strip"]) == 0
    assert read_mp4(video).shape == (11, 48, 64, 3)
    png = tmp_path / "p.png"
    assert main(["plot", str(tiny_env_run), "--out", str(png), "--metric",
                 "success_rate,mi_estimate"]) == 0
    assert png.is_file()
    capsys.readouterr()


def test_tiny_corrupt_and_missing_checkpoints_exit_2(tiny_env_run, tmp_path, capsys):
    broken = tmp_path / "broken"
    shutil.copytree(tiny_env_run, broken)
    corrupted = []
    for name in ("model.zip", "agent.pt"):  # sb3 / lean engine model files
        for z in (broken / "checkpoints").rglob(name):
            z.write_bytes(b"this is not a model file")
            corrupted.append(name)
    assert corrupted
    assert main(["eval", str(broken)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("misc eval: error:") and corrupted[0] in line
    shutil.rmtree(broken / "checkpoints")
    assert main(["video", str(broken)]) == 2
    assert "no checkpoint" in _one_error_line(capsys.readouterr().err)
    assert main(["eval", str(tiny_env_run), "--checkpoint", "123"]) == 2
    assert "no checkpoint at step 123" in _one_error_line(capsys.readouterr().err)


def test_tiny_estimator_that_does_not_fit_exits_2(tiny_env_run, tmp_path, capsys):
    """MISC-r on a 3-d variant of the env with the 2-d run's estimator."""
    rc = main(["train", "--env", TINY3, "--reward", "misc-r", "--objective",
               "grip_pos:object_pos", "--estimator-from", str(tiny_env_run), "--steps", "50",
               "--run-dir", str(tmp_path / "t"), "--no-progress"])
    assert rc == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "does not fit" in line


def test_tiny_resume_with_other_settings_exits_2(tiny_env_run, capsys):
    rc = main(["train", "--env", TINY, "--objective", "grip_pos:object_pos", "--algo", "sac",
               "--run-dir", str(tiny_env_run), "--no-progress"])
    assert rc == 2
    assert "holds a different run" in _one_error_line(capsys.readouterr().err)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A tiny MISC DDPG run on FetchPush: 400 steps, training from step 100."""
    if not _usable(FETCH):
        pytest.skip("trainer or Fetch env not usable yet")
    root = tmp_path_factory.mktemp("e2e")
    cfg_file = root / "tiny.yaml"
    cfg_file.write_text(yaml.safe_dump({
        "total_steps": 99_999,  # overridden by --steps
        "algo_kwargs": {"learning_starts": 100, "gradient_steps": 2, "batch_size": 32},
        "save_replay_buffer": False,
    }))
    run_dir = root / "run"
    rc = main(["train", "--env", FETCH, "--algo", "ddpg", "--reward", "misc", "--preset",
               "demo", "--config", str(cfg_file), "--steps", "400", "--n-envs", "2",
               "--eval-every", "200",
               "--eval-episodes", "2", "--checkpoint-every", "200", "--seed", "1",
               "--run-dir", str(run_dir), "--no-progress", "--no-report"])
    assert rc == 0
    return run_dir


def test_e2e_train_writes_run_dir(tiny_run):
    cfg = yaml.safe_load((tiny_run / "config.yaml").read_text())
    assert cfg["total_steps"] == 400 and cfg["seed"] == 1 and cfg["reward"] == "misc"
    assert cfg["algo_kwargs"]["learning_starts"] == 100
    header = (tiny_run / "eval.csv").read_text().splitlines()[0].split(",")
    for col in ("step", "success_rate", "mi_estimate"):
        assert col in header


def test_e2e_eval(tiny_run, capsys):
    assert main(["eval", str(tiny_run), "--episodes", "2", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "success rate" in out and "over 2 episodes" in out


def test_e2e_video_with_and_without_strip(tiny_run, tmp_path, capsys):
    from bullet_envs.video import read_mp4
    from misc.commands.video import STRIP_HEIGHT

    out = tmp_path / "v.mp4"
    assert main(["video", str(tiny_run), "--episodes", "1", "--out", str(out),
                 "--width", "160", "--height", "120"]) == 0
    frames = read_mp4(out)
    assert frames.shape == (51, 120 + STRIP_HEIGHT, 160, 3)
    assert frames[:, :120].std() > 1.0  # the scene is not a blank image
    plain = tmp_path / "p.mp4"
    assert main(["video", str(tiny_run), "--episodes", "1", "--out", str(plain),
                 "--no-mi-strip", "--width", "160", "--height", "120"]) == 0
    assert read_mp4(plain).shape == (51, 120, 160, 3)
    capsys.readouterr()


def test_e2e_plot(tiny_run, tmp_path, capsys):
    out = tmp_path / "curves.png"
    assert main(["plot", str(tiny_run), "--out", str(out),
                 "--metric", "success_rate", "--metric", "mi_estimate"]) == 0
    assert out.is_file() and out.stat().st_size > 1000
    capsys.readouterr()


def test_e2e_corrupt_checkpoint_exits_2(tiny_run, tmp_path, capsys):
    broken = tmp_path / "broken"
    shutil.copytree(tiny_run, broken)
    models = sorted((broken / "checkpoints").rglob("model.zip")) + \
        sorted((broken / "checkpoints").rglob("agent.pt"))   # sb3 / lean engine
    assert models, "the run has no model checkpoint"
    for z in models:
        z.write_bytes(b"this is not a model file")
    assert main(["eval", str(broken), "--episodes", "1"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("misc eval: error:") and models[0].name in line


def test_e2e_estimator_that_does_not_fit_exits_2(tiny_run, tmp_path, capsys):
    """A Fetch estimator (grip_pos:object_pos, 3-d + 3-d) used on PlayGround."""
    if not _usable("bullet_envs/PlayGround-v1"):
        pytest.skip("PlayGround env not usable yet")
    rc = main(["train", "--env", "bullet_envs/PlayGround-v1", "--algo", "sac", "--reward",
               "misc-r", "--estimator-from", str(tiny_run), "--steps", "200",
               "--run-dir", str(tmp_path / "t"), "--no-progress", "--no-report"])
    assert rc == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("misc train: error:")
