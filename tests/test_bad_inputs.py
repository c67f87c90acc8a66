"""Issue 9: every bad input to the ``misc`` command line is one line on stderr and exit
status 2, never a traceback; config-file fields get the same checks as the flags;
objective errors only suggest state names the env has.

Most cases call :func:`misc.commands.cli.main` in-process (argparse errors raise SystemExit(2),
errors found later return 2); a few run the console script in a subprocess where the
failure used to abort the interpreter (a huge video frame size aborted inside pybullet,
``--torch-threads 100000`` segfaulted)."""
import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from misc.commands.cli import main
from misc.configuration.config import FIELD_RULES, TrainConfig

REACH = "bullet_envs/FetchReach-v1"
IMAGE = "bullet_envs/PlayGroundImage-v1"
#: flags that make a training run tiny, for the cases that reach the trainer's checks
TINY = ["--steps", "50", "--n-envs", "1", "--eval-every", "50", "--eval-episodes", "1",
        "--checkpoint-every", "50", "--no-progress", "--no-report"]


def run_cli(argv, capsys):
    """``(exit status, the one line on stderr)`` of ``misc ARGV``: asserts that stderr
    holds exactly one non-empty line (pybullet's build banner aside) and no traceback."""
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse
        code = exc.code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("pybullet build")]
    assert len(lines) == 1, f"expected one line on stderr, got {err!r}"
    return code, lines[0]


def assert_bad(argv, capsys, *needles):
    code, line = run_cli(argv, capsys)
    assert code == 2, line
    assert line.startswith(f"misc {argv[0]}: error: "), line
    for needle in needles:
        assert needle in line, line
    return line


# ------------------------------------------------------------------ misc train flags
@pytest.mark.parametrize("argv, needles", [
    (["--device", "foo"], ("--device", "'foo'", "auto, cpu, cuda")),
    (["--seed", "-5"], ("--seed", "non-negative")),
    (["--seed", "abc"], ("--seed", "'abc'")),
    (["--seed", str(2 ** 40)], ("--seed",)),
    (["--steps", "0"], ("--steps", "positive")),
    (["--n-envs", "100000"], ("--n-envs", "1024")),
    (["--eval-episodes", "0"], ("--eval-episodes", "positive")),
    (["--eval-every", "-1"], ("--eval-every", "non-negative")),
    (["--checkpoint-every", "x"], ("--checkpoint-every",)),
    (["--w-mi", "-1"], ("--w-mi", "non-negative")),
    (["--w-mi", "inf"], ("--w-mi",)),
    (["--w-task", "nan"], ("--w-task",)),
    (["--torch-threads", "-1"], ("--torch-threads",)),
    (["--engine", "jax"], ("--engine", "jax")),
    (["--no-such-flag"], ("--no-such-flag",)),
])
def test_train_flag_out_of_range(argv, needles, capsys):
    assert_bad(["train"] + argv, capsys, *needles)


def test_torch_threads_has_an_upper_bound(capsys):
    """100,000 threads used to segfault inside torch."""
    assert_bad(["train", "--torch-threads", "100000"], capsys, "--torch-threads", "256")


def test_no_command_and_unknown_command(capsys):
    for argv in ([], ["frob"]):
        code, line = run_cli(argv, capsys)
        assert code == 2 and line.startswith("misc: error:") and "--help" in line


@pytest.mark.parametrize("env", ["no-such-env", "nope/NoSuch-v0"])
def test_unknown_env(env, capsys):
    assert_bad(["train", "--env", env], capsys, f"unknown env id {env!r}", REACH)


def test_env_without_obs_layout_says_what_is_missing(capsys):
    """CartPole has no obs_layout: the error says so and names the envs that have one
    (it used to suggest the objective 'grip_pos:object_pos')."""
    line = assert_bad(["train", "--env", "CartPole-v1"], capsys, "CartPole-v1", "obs_layout",
                      "--reward task", REACH)
    assert "grip_pos:object_pos" not in line


def test_device_that_this_machine_lacks(capsys):
    try:
        import torch
        if torch.cuda.is_available():
            pytest.skip("this machine has CUDA")
    except ImportError:  # pragma: no cover
        pytest.skip("no torch")
    assert_bad(["train", "--device", "cuda", "--run-dir", "unused"], capsys, "'cuda'",
               "no CUDA device")


# ------------------------------------------------------------------ config files
def write_config(tmp_path, text, name="cfg.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, field", [
    ('seed: "abc"\n', "seed"),
    ("seed: -1\n", "seed"),
    ("clip_obs: -1\n", "clip_obs"),
    ("clip_obs: 0\n", "clip_obs"),
    ("w_intrinsic: -0.5\n", "w_intrinsic"),
    ("w_task: .nan\n", "w_task"),
    ('her: "yes"\n', "her"),
    ("her: 1\n", "her"),
    ('total_steps: "1e5"\n', "total_steps"),
    ("total_steps: 1000.0\n", "total_steps"),
    ("n_envs: 0\n", "n_envs"),
    ("eval_episodes: 0\n", "eval_episodes"),
    ("keep_checkpoints: -3\n", "keep_checkpoints"),
    ('replay_buffer_max_mb: "x"\n', "replay_buffer_max_mb"),
    ('norm_obs: "no"\n', "norm_obs"),
    ("device: 3\n", "device"),
    ("device: gpu\n", "device"),
    ("torch_threads: 100000\n", "torch_threads"),
    ("objective: 5\n", "objective"),
    ("mi: 3\n", "mi"),
    ("algo_kwargs: [1, 2]\n", "algo_kwargs"),
    ("run_dir: 7\n", "run_dir"),
])
def test_config_field_of_wrong_type_or_range(text, field, tmp_path, capsys):
    cfg = write_config(tmp_path, text)
    assert_bad(["train", "--config", str(cfg)], capsys, f"config file {cfg}", repr(field))


@pytest.mark.parametrize("text, needle", [
    ("algo: a2c\n", "unknown algo 'a2c'"),
    ("reward: bonus\n", "unknown reward 'bonus'"),
    ("vec_env: ray\n", "unknown vec_env 'ray'"),
    ("engine: jax\n", "unknown engine 'jax'"),
    ("preset: huge\n", "unknown preset 'huge'"),
    ("learning_rate: 0.1\n", "learning_rate"),
    ("- a\n- b\n", "mapping"),
])
def test_config_choices_keys_and_shape_name_the_file(text, needle, tmp_path, capsys):
    cfg = write_config(tmp_path, text)
    assert_bad(["train", "--config", str(cfg)], capsys, str(cfg), needle)


def test_every_field_of_every_type_is_checked(tmp_path, capsys):
    """Each TrainConfig field has a rule, and a value of a wrong type for it is refused
    with an error naming the field and the file."""
    names = TrainConfig.field_names()
    assert set(FIELD_RULES) == set(names)
    wrong = {"int": "seven", "float": "x", "bool": "maybe", "str": 12, "path": 12,
             "choice": 12, "mapping": "m"}
    for field in names:
        cfg = write_config(tmp_path, yaml.safe_dump({field: wrong[FIELD_RULES[field].kind]}))
        assert_bad(["train", "--config", str(cfg)], capsys, str(cfg), field)


def test_config_values_in_range_are_accepted():
    data = {"seed": 7, "clip_obs": 10, "w_intrinsic": 0.5, "her": False, "n_envs": 1024,
            "eval_every": 0, "checkpoint_every": 0, "torch_threads": 0, "device": "cuda:1"}
    cfg = TrainConfig.from_dict(data, source="config file x")
    assert cfg.clip_obs == 10 and cfg.device == "cuda:1"


def test_config_file_that_is_a_directory(tmp_path, capsys):
    assert_bad(["train", "--config", str(tmp_path)], capsys, str(tmp_path), "directory")


def test_python_api_gets_the_same_checks():
    with pytest.raises(ValueError, match="'clip_obs'"):
        TrainConfig(clip_obs=-1).resolve()
    with pytest.raises(ValueError, match="'seed'"):
        TrainConfig(seed="abc").resolve()
    with pytest.raises(ValueError, match="'her'"):
        TrainConfig(her="yes").resolve()
    # Path objects are fine for path fields from Python code, and stored as str
    cfg = TrainConfig(run_dir=Path("somewhere")).resolve()
    assert cfg.run_dir == "somewhere"


# ------------------------------------------------------------------ run directories
def test_run_dir_that_is_a_file(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    assert_bad(["train", "--env", REACH, "--reward", "task", "--run-dir", str(f)] + TINY,
               capsys, str(f), "not a directory", "--run-dir")


def test_run_dir_under_a_file_from_a_config_file(tmp_path, capsys):
    """Root ignores permissions, so 'a place that cannot be written' is simulated by a
    path under a regular file; the error names the config file that gave it."""
    f = tmp_path / "afile"
    f.write_text("x")
    cfg = write_config(tmp_path, f"run_dir: {f / 'sub'}\n")
    assert_bad(["train", "--env", REACH, "--reward", "task", "--config", str(cfg)] + TINY,
               capsys, str(f), "not a directory", f"config file {cfg}")


@pytest.mark.skipif(os.geteuid() == 0 if hasattr(os, "geteuid") else True,
                    reason="root writes anywhere")
def test_run_dir_without_write_permission(tmp_path, capsys):  # pragma: no cover - non-root
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        assert_bad(["train", "--env", REACH, "--reward", "task",
                    "--run-dir", str(locked / "run")] + TINY, capsys, "not writable")
    finally:
        locked.chmod(0o700)


@pytest.mark.parametrize("flag, reward", [("--estimator-from", "misc-r"),
                                          ("--policy-from", "misc-f")])
def test_source_run_that_is_missing_or_a_file(flag, reward, tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    base = ["train", "--env", REACH, "--reward", reward, "--objective", "grip_pos:grip_velp",
            "--run-dir", str(tmp_path / "r")] + TINY
    assert_bad(base + [flag, str(f)], capsys, str(f), "not a run directory", flag)
    assert_bad(base + [flag, str(tmp_path / "none")], capsys, "no such run directory", flag)


# ------------------------------------------------------------------ objectives
def test_reach_errors_suggest_only_its_own_state_names(capsys):
    """FetchReach has no object: no error may suggest grip_pos:object_pos."""
    for extra in ([], ["--objective", "grip_pos"], ["--objective", "grip_pos:object_pos"],
                  ["--objective", "grip_pos:nope"]):
        line = assert_bad(["train", "--env", REACH, "--run-dir", "unused"] + extra, capsys,
                          "grip_pos, gripper_state, grip_velp, gripper_vel")
        assert "grip_pos:object_pos" not in line.replace("'grip_pos:object_pos' for", "")
        assert "e.g." not in line


def test_image_env_without_objective_is_no_bad_objective(capsys):
    """PlayGroundImage matched the PlayGround family's default 'robot_pos:ball_pos', which
    its layout (the two wheels) does not have: the user who gave no objective got a 'bad
    objective' error. Now it says that this env needs one and which names it has."""
    line = assert_bad(["train", "--env", IMAGE, "--algo", "ppo", "--run-dir", "unused"],
                      capsys, "needs an objective", "--objective", "left_wheel, right_wheel")
    assert "bad objective" not in line and "robot_pos" not in line and "ball_pos" not in line


def test_image_env_with_its_own_names_passes_validation():
    cfg = TrainConfig(env_id=IMAGE, algo="ppo", objective="left_wheel:right_wheel").validate()
    assert cfg.objective == "left_wheel:right_wheel"


def test_default_objective_that_does_not_fit_is_not_blamed_on_the_user(monkeypatch):
    import misc.configuration.config as config

    monkeypatch.setattr(config, "DEFAULT_OBJECTIVES", (("bullet_envs/FetchReach", "a:b"),))
    with pytest.raises(ValueError) as e:
        TrainConfig(env_id=REACH).validate()
    msg = str(e.value)
    assert "default objective 'a:b'" in msg and "--objective" in msg and "grip_velp" in msg


# ------------------------------------------------------------------ eval / video / plot
@pytest.fixture
def run_dir(tmp_path):
    """A directory that passes the command line's RUN_DIR checks (the errors tested
    here come before any checkpoint is read)."""
    d = tmp_path / "run"
    d.mkdir()
    return d


@pytest.mark.parametrize("argv, needles", [
    (["eval", "RUN", "--seed", "-5"], ("--seed", "non-negative")),
    (["eval", "RUN", "--episodes", "0"], ("--episodes", "positive")),
    (["eval", "RUN", "--episodes", "-3"], ("--episodes",)),
    (["eval", "RUN", "--episodes", "10000000"], ("--episodes",)),
    (["video", "RUN", "--seed", "-1"], ("--seed",)),
    (["video", "RUN", "--episodes", "0"], ("--episodes",)),
    (["video", "RUN", "--fps", "-3"], ("--fps", "positive")),
    (["video", "RUN", "--fps", "0"], ("--fps",)),
    (["video", "RUN", "--fps", "nan"], ("--fps",)),
    (["video", "RUN", "--width", "100000", "--height", "100000"], ("--width", "[16, 4096]")),
    (["video", "RUN", "--width", "64", "--height", "0"], ("--height",)),
    (["video", "RUN", "--width", "64"], ("--height",)),
])
def test_eval_video_numbers(argv, needles, run_dir, capsys):
    argv = [str(run_dir) if a == "RUN" else a for a in argv]
    assert_bad(argv, capsys, *needles)


@pytest.mark.parametrize("cmd", ["eval", "video"])
def test_run_dir_argument_that_is_a_file(cmd, tmp_path, capsys):
    f = tmp_path / "config.yaml"
    f.write_text("x: 1\n")
    assert_bad([cmd, str(f)], capsys, str(f), "is a file")


@pytest.mark.parametrize("cmd", ["video", "plot"])
def test_out_path_that_is_a_directory_or_under_a_file(cmd, run_dir, tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    assert_bad([cmd, str(run_dir), "--out", str(tmp_path)], capsys, "--out", "is a directory")
    assert_bad([cmd, str(run_dir), "--out", str(f / "x.out")], capsys, "--out",
               "is a file, not a directory")


def test_cli_bounds_match_the_video_module():
    import misc.commands.cli as cli
    import misc.commands.video as video

    assert cli.VIDEO_SIDE == (video.MIN_FRAME_SIDE, video.MAX_FRAME_SIDE)
    assert cli.VIDEO_FPS_MAX == video.MAX_FPS
    import misc.configuration.config as config
    assert cli.SEED_MAX == config.SEED_MAX and cli.EVAL_EPISODES_MAX == config.EVAL_EPISODES_MAX


def test_video_and_evaluate_api_checks():
    from misc.run.evaluate import evaluate
    from misc.commands.video import check_video_args

    for kw in ({"width": 100_000, "height": 100_000}, {"fps": -3.0}, {"fps": 0},
               {"seed": -1}, {"episodes": 0}, {"width": 64}):
        with pytest.raises(ValueError):
            check_video_args(**kw)
    check_video_args(episodes=1, seed=0, width=4096, height=16, fps=30)
    with pytest.raises(ValueError, match="seed"):
        evaluate(lambda obs: obs, object(), 1, seed=-5)


def test_huge_frame_size_is_refused_in_a_subprocess(tmp_path):
    """It used to abort the interpreter (std::bad_alloc inside pybullet, exit 134)."""
    d = tmp_path / "run"
    d.mkdir()
    out = subprocess.run([sys.executable, "-m", "misc.commands.cli", "video", str(d), "--width",
                          "100000", "--height", "100000"], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith("misc video: error: argument --width")


def test_traceback_still_available_on_request(monkeypatch, tmp_path):
    monkeypatch.setenv("MISC_TRACEBACK", "1")
    cfg = write_config(tmp_path, "clip_obs: -1\n")
    with pytest.raises(ValueError, match="clip_obs"):
        main(["train", "--config", str(cfg)])


def test_stored_resolved_configs_still_pass():
    """The stricter rules accept every config the trainer writes (resolved configs)."""
    for preset, algo in ((None, "ddpg"), ("demo", "ddpg"), ("paper", "sac"), ("demo", "ppo")):
        cfg = TrainConfig(preset=preset, algo=algo,
                          env_id="bullet_envs/PlayGround-v1" if algo == "ppo" else
                          "bullet_envs/FetchPush-v1").resolve()
        back = TrainConfig.from_dict(cfg.to_dict(), source="config file stored.yaml")
        assert dataclasses.asdict(back.resolve()) == dataclasses.asdict(cfg)
