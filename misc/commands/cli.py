"""The ``misc`` command line: train, eval, video, export, plot, sweep, reproduce and tables.

``misc train`` with no arguments runs the short MISC demo on FetchPush (preset
``demo``) and ends with a plot and a video in the run directory. Every subcommand has
``--help``. Heavy imports (torch, stable-baselines3, matplotlib, the envs) happen inside
the subcommands so that ``misc --help`` is fast.

Every bad input is one line on stderr and exit status 2, never a traceback:

* flags are parsed with range checks (numbers) by argparse, whose errors are printed as
  one line (no usage block; ``--help`` has it). The flags that set TrainConfig fields
  use that field's rule (:data:`misc.configuration.config.FIELD_RULES`), so ``--seed -1`` and
  ``seed: -1`` in a ``--config`` file are refused alike;
* what the config, trainer or loaders report as ValueError, or as a path error
  (FileNotFoundError, NotADirectoryError, IsADirectoryError, FileExistsError,
  PermissionError): unknown env ids, algorithms, objectives, presets or config keys, a
  config field of the wrong type or range (naming the field and the file), a run
  directory that is a file or cannot be created, a missing or corrupt checkpoint, an
  estimator whose input sizes do not fit, an output path inside a file ...

A full disk, a read-only file system or too many open files (OSError ENOSPC, EDQUOT,
EROFS, EIO, EMFILE, ENFILE, ENOMEM) is one line too, with exit status 1.

Set ``MISC_TRACEBACK=1`` in the environment to get the full traceback instead (for
debugging: a ValueError can also be a bug).
"""
from __future__ import annotations

import argparse
import errno
import os
import sys
from pathlib import Path
from typing import List, Optional

EXIT_BAD_INPUT = 2
#: errors reported as bad input (one line, exit 2); anything else is a bug: a traceback
BAD_INPUT_ERRORS = (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError,
                    FileExistsError, PermissionError)
#: the machine, not the input: a full disk, a read-only file system, too many open files
#: (one line, exit 1)
EXIT_ENVIRONMENT = 1
ENVIRONMENT_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO, errno.EMFILE,
                      errno.ENFILE, errno.ENOMEM)
SEED_MAX = 2 ** 31 - 1          # = misc.configuration.config.SEED_MAX (not imported: --help stays light)
EVAL_EPISODES_MAX = 100_000     # = misc.configuration.config.EVAL_EPISODES_MAX
VIDEO_EPISODES_MAX = 1_000
VIDEO_SIDE = (16, 4096)         # = misc.commands.video.MIN_FRAME_SIDE, MAX_FRAME_SIDE
VIDEO_FPS_MAX = 1000.0          # = misc.commands.video.MAX_FPS

# Maps ``misc train`` flags (argparse dest) to TrainConfig fields.
_TRAIN_FIELDS = {
    "env": "env_id", "algo": "algo", "reward": "reward", "objective": "objective",
    "seed": "seed", "steps": "total_steps", "preset": "preset", "run_dir": "run_dir",
    "her": "her", "w_task": "w_task", "w_intrinsic": "w_intrinsic", "estimator_from": "estimator_from",
    "policy_from": "policy_from", "n_envs": "n_envs", "device": "device",
    "eval_every": "eval_every", "eval_episodes": "eval_episodes",
    "eval_fresh_episodes": "eval_fresh_episodes",
    "checkpoint_every": "checkpoint_every", "zero_goals": "zero_goals",
    "engine": "engine", "torch_threads": "torch_threads",
}
#: old flags (argparse dest) kept working, hidden from --help: dest -> the dest they stand for
_OLD_TRAIN_FLAGS = {"w_mi": "w_intrinsic"}


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (exit status 2)."""

    def error(self, message: str):
        message = " ".join(str(message).split())
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


class _Formatter(argparse.HelpFormatter):
    """Shows ``(default: X)`` only for options whose default is set and not a flag."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("%(default)" not in text and action.default is not None
                and action.default is not argparse.SUPPRESS
                and not isinstance(action.default, bool) and action.option_strings):
            text += " (default: %(default)s)"
        return text


def _number(kind: str, lo=None, hi=None, lo_open: bool = False):
    """An argparse type: ``int`` or ``float`` (finite) text in ``[lo, hi]`` (``lo_open``:
    ``lo`` excluded). The message says what is valid."""
    import math

    noun = "integer" if kind == "int" else "number"
    article = "an" if kind == "int" else "a"
    if lo == 0 and not lo_open:
        what = f"a non-negative {noun}"
    elif (lo == 0 and lo_open) or (kind == "int" and lo == 1):
        what = f"a positive {noun}"
    elif lo is not None and hi is not None:
        what = f"{article} {noun} in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
    elif lo is not None:
        what = f"{article} {noun} {'>' if lo_open else '>='} {lo:g}"
    else:
        what = f"{article} {noun}"
    if hi is not None and " in " not in what:
        what += f" <= {hi:_}" if isinstance(hi, int) and hi >= 10_000 else f" <= {hi:g}"

    def parse(text: str):
        try:
            value = int(text) if kind == "int" else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if (kind == "float" and not math.isfinite(value)) \
                or (lo is not None and (value <= lo if lo_open else value < lo)) \
                or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    parse.__name__ = kind
    return parse


def _field(name: str):
    """The argparse type of the flag that sets TrainConfig field ``name``: the text parsed
    (int / float / str) and checked with that field's rule of misc.configuration.config.FIELD_RULES,
    so that a flag and a config-file field are refused alike. Imported when parsing only
    (misc.configuration.config is light: no torch, no envs)."""
    def parse(text: str):
        from misc.configuration.config import FIELD_RULES

        rule = FIELD_RULES[name]
        try:
            value = {"int": int, "float": float}.get(rule.kind, str)(text)
        except ValueError:
            value = text
        if rule.problem(value) is not None:
            raise argparse.ArgumentTypeError(
                f"expected {rule.describe(null=False)}, got {text!r}")
        return value

    parse.__name__ = name
    return parse


def _reward_modes() -> List[str]:
    """The reward modes (misc.configuration.modes), without importing the reward methods' modules."""
    from misc.configuration.modes import mode_names

    return list(mode_names())


def _add_sweep_args(p: argparse.ArgumentParser) -> None:
    """The Ray flags that misc sweep and misc reproduce share."""
    p.add_argument("--threads", type=_number("int", 1, 256), default=1, metavar="N",
                   help="torch threads (and CPUs reserved) per run")
    p.add_argument("--cpus", type=_number("int", 1, 4096), default=None, metavar="N",
                   help="CPUs of the local Ray instance (default: all cores)")
    p.add_argument("--address", default=None, help="address of an existing Ray cluster")
    p.add_argument("--interval", type=_number("float", 0.1, 86400), default=60.0,
                   metavar="S", help="seconds between progress lines")
    p.add_argument("--dry-run", action="store_true", help="list the runs, run nothing")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="misc",
        description="Train, evaluate, film and plot MISC (mutual-information state "
                    "control) agents on the headless PyBullet Fetch and PlayGround envs.",
        epilog="Run 'misc train' with no arguments for the short FetchPush demo.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    # ------------------------------------------------------------------ train
    t = sub.add_parser(
        "train", help="train an agent (no arguments: the short MISC demo on FetchPush)",
        description="Train one run. Settings come from the defaults, then --preset, then "
                    "--config FILE (YAML with TrainConfig fields), then the flags given "
                    "here, later ones overriding earlier ones. With no arguments (other "
                    "than --no-progress / --no-report) this runs the MISC demo on "
                    "FetchPush (preset 'demo') in "
                    "runs/demo-fetchpush-misc and writes plot.png and video.mp4 there. "
                    "A run directory that already holds a checkpoint is resumed.",
        formatter_class=_Formatter)
    t.add_argument("--env", metavar="ID", default=None,
                   help="env id, e.g. bullet_envs/FetchPush-v1 or bullet_envs/PlayGround-v1")
    t.add_argument("--algo", default=None, help="ddpg | td3 | sac | ppo")
    t.add_argument("--reward", default=None,
                   help="reward mode: " + " | ".join(_reward_modes()) + " (misc/configuration/modes.py; "
                        "the default is misc)")
    t.add_argument("--objective", default=None, metavar="SPEC",
                   help="controllable:goal state names, e.g. grip_pos:object_pos or "
                        "robot_pos:ball_pos+blue_ball_pos (default: per env family)")
    t.add_argument("--seed", type=_field("seed"), default=None,
                   help=f"random seed, 0 .. {SEED_MAX}")
    t.add_argument("--steps", type=_field("total_steps"), default=None, metavar="N",
                   help="training budget in environment steps")
    t.add_argument("--preset", default=None,
                   help="named hyper-parameter set: schedule (the default: the paper's envs "
                        "and algorithm settings -- DDPG/TD3/SAC 32 envs, PPO 3 -- with the "
                        "base budget of 100,000 steps), paper (also the paper's budget: 4 M "
                        "steps), demo, or none (1 env, the bare defaults); a resumed run "
                        "keeps its own")
    t.add_argument("--config", default=None, metavar="FILE",
                   help="YAML file of TrainConfig fields; flags given here override it")
    t.add_argument("--run-dir", default=None, metavar="DIR", help="run directory")
    t.add_argument("--her", action="store_true", default=None,
                   help="hindsight experience replay (task reward)")
    t.add_argument("--w-task", type=_field("w_task"), default=None, metavar="W",
                   help="weight of the task reward")
    t.add_argument("--w-intrinsic", type=_field("w_intrinsic"), default=None, metavar="W",
                   help="weight of the intrinsic reward (MISC's MI reward, ICM's, ...)")
    t.add_argument("--w-mi", type=_field("w_intrinsic"), default=None, metavar="W",
                   help=argparse.SUPPRESS)  # the old name of --w-intrinsic
    t.add_argument("--estimator-from", default=None, metavar="RUN_DIR",
                   help="MISC run whose frozen estimator to use (misc-r, misc-p, misc-t)")
    t.add_argument("--policy-from", default=None, metavar="RUN_DIR",
                   help="MISC run whose actor and critic to start from (misc-f)")
    t.add_argument("--n-envs", type=_field("n_envs"), default=None, metavar="N",
                   help="parallel environments (1 .. 1024)")
    t.add_argument("--eval-every", type=_field("eval_every"), default=None, metavar="STEPS",
                   help="evaluate every this many environment steps (0: only at the end)")
    t.add_argument("--eval-episodes", type=_field("eval_episodes"), default=None, metavar="N",
                   help=f"episodes per evaluation (1 .. {EVAL_EPISODES_MAX})")
    t.add_argument("--eval-fresh-episodes", type=_field("eval_fresh_episodes"), default=None,
                   metavar="N",
                   help="also N new episodes at every evaluation, never the same twice (the "
                        "paper's protocol; 0: none; default 320 with --preset paper for "
                        "DDPG/TD3/SAC, else 0)")
    t.add_argument("--checkpoint-every", type=_field("checkpoint_every"), default=None,
                   metavar="STEPS",
                   help="checkpoint every this many environment steps (0: only at the end)")
    goals = t.add_mutually_exclusive_group()
    goals.add_argument("--zero-goals", dest="zero_goals", action="store_true", default=None,
                       help="hide the goal from the policy (default for reward misc)")
    goals.add_argument("--no-zero-goals", dest="zero_goals", action="store_false",
                       help="let the policy see the goal")
    t.add_argument("--device", type=_field("device"), default=None,
                   help="torch device: auto, cpu, cuda, cuda:N or mps")
    from misc.configuration.engines import engine_names

    t.add_argument("--engine", default=None, choices=engine_names(),
                   help="training engine (misc.configuration.engines): lean (the original's DDPG schedule, "
                        "fast; default for DDPG without HER), sb3 (stable-baselines3: every "
                        "algorithm, HER), or one registered in Python")
    t.add_argument("--torch-threads", type=_field("torch_threads"), default=None, metavar="N",
                   help="torch threads of the run, 0 .. 256 (default 1, the measured best "
                        "when runs share the cores; 0: torch's default)")
    t.add_argument("--restart", action="store_true",
                   help="delete the results (eval.csv, TensorBoard logs, checkpoints) of the "
                        "run directory and start again from step 0; needed for a directory "
                        "with results but no checkpoint")
    t.add_argument("--trust-pickles", action="store_true",
                   help="read the pickled files of checkpoints written by older versions "
                        "(vecnormalize.pkl, replay_buffer.pkl) when resuming; only for runs "
                        "from a source you trust: unpickling can run code")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--report", dest="report", action="store_true", default=None,
                   help="after training, write plot.png and video.mp4 into the run "
                        "directory (default: only for the demo)")
    t.add_argument("--no-report", dest="report", action="store_false",
                   help="skip the plot and video after training")
    t.set_defaults(parser=t, func=cmd_train)

    # ------------------------------------------------------------------ eval
    e = sub.add_parser(
        "eval", help="success rate of a run's checkpoint",
        description="Evaluate the deterministic policy of a run's checkpoint on seeded "
                    "episodes; success = info['is_success'] at the last step. For a run "
                    "whose policy never sees the goal (zero_goals: reward misc), whose "
                    "success stays near zero, also the MI reward per step and the "
                    "object's path per episode (Fetch), each beside a random policy's on "
                    "the same seeds.",
        formatter_class=_Formatter)
    e.add_argument("run_dir", metavar="RUN_DIR",
                   help="run directory written by 'misc train', or pretrained:NAME (one of the "
                        "agents shipped with the package: misc.pretrained.names())")
    e.add_argument("--episodes", type=_number("int", 1, EVAL_EPISODES_MAX), default=20,
                   help=f"number of episodes (1 .. {EVAL_EPISODES_MAX})")
    e.add_argument("--seed", type=_number("int", 0, SEED_MAX), default=10_000,
                   help=f"seed of the first episode (episode i uses seed + i), 0 .. {SEED_MAX}")
    e.add_argument("--checkpoint", default="latest",
                   help="which checkpoint: latest, or a checkpoint name / step")
    e.add_argument("--trust-pickles", action="store_true",
                   help="read the pickled files of checkpoints written by older versions; "
                        "only for runs from a source you trust: unpickling can run code")
    e.add_argument("--protocols", action="store_true",
                   help="evaluate nothing: the final and best success the run recorded "
                        "under both protocols (held-out: the same episodes at every "
                        "evaluation; paper: fresh episodes every time), from its eval.csv")
    e.add_argument("--json", action="store_true",
                   help="with --protocols: print one JSON object instead")
    e.set_defaults(parser=e, func=cmd_eval)

    # ------------------------------------------------------------------ video
    v = sub.add_parser(
        "video", help="MP4 of a checkpoint's rollouts (with the MI reward strip)",
        description="Roll out the deterministic policy of a run's checkpoint and write "
                    "an MP4. With --mi-strip each frame gets a strip below it plotting the "
                    "per-step MI reward of the episode so far, the current step "
                    "highlighted (computed with the run's own estimator).",
        formatter_class=_Formatter)
    v.add_argument("run_dir", metavar="RUN_DIR",
                   help="run directory written by 'misc train', or pretrained:NAME (a shipped "
                        "agent; the video then goes to ./NAME.mp4 unless --out says otherwise)")
    v.add_argument("--episodes", type=_number("int", 1, VIDEO_EPISODES_MAX), default=2,
                   help=f"number of episodes (1 .. {VIDEO_EPISODES_MAX})")
    v.add_argument("--seed", type=_number("int", 0, SEED_MAX), default=0,
                   help=f"seed of the first episode, 0 .. {SEED_MAX}")
    v.add_argument("--checkpoint", default="latest", help="which checkpoint")
    v.add_argument("--out", default=None, metavar="FILE",
                   help="output MP4 (default: RUN_DIR/video.mp4)")
    v.add_argument("--mi-strip", dest="mi_strip", action="store_true", default=True,
                   help="draw the MI reward strip under the frames")
    v.add_argument("--no-mi-strip", dest="mi_strip", action="store_false",
                   help="frames only")
    v.add_argument("--width", type=_number("int", *VIDEO_SIDE), default=None,
                   help="frame width in pixels, %d .. %d (with --height)" % VIDEO_SIDE)
    v.add_argument("--height", type=_number("int", *VIDEO_SIDE), default=None,
                   help="frame height in pixels, %d .. %d (with --width)" % VIDEO_SIDE)
    v.add_argument("--fps", type=_number("float", 0, VIDEO_FPS_MAX, lo_open=True), default=None,
                   help=f"frames per second, up to {VIDEO_FPS_MAX:g} (default: the env's "
                        "render_fps)")
    v.add_argument("--view", choices=("follow", "arena"), default="follow",
                   help="PlayGround's camera: follow (frames the robot and the red ball; "
                        "default) or arena (the whole arena from above); Fetch has one view")
    v.add_argument("--trust-pickles", action="store_true",
                   help="read the pickled files of checkpoints written by older versions; "
                        "only for runs from a source you trust: unpickling can run code")
    v.set_defaults(parser=v, func=cmd_video)

    # ------------------------------------------------------------------ export
    x = sub.add_parser(
        "export", help="a finished run's small part, re-evaluable (config, eval log, policy)",
        description="Write OUT_DIR: a run directory that misc eval, misc video, "
                    "--estimator-from and --policy-from (PPO) read, with the config, the "
                    "eval log and one checkpoint holding only what evaluation needs: the "
                    "policy (DDPG/TD3/SAC: the actor), the observation normaliser and the "
                    "estimator, without replay buffer, optimiser states or TensorBoard "
                    "logs. Evaluating it gives the same figures as the full run; it cannot "
                    "be resumed for training. Its state.json records where it came from, "
                    "what was kept and left out, the code and the physics version.",
        formatter_class=_Formatter)
    x.add_argument("run_dir", metavar="RUN_DIR", help="run directory written by 'misc train'")
    x.add_argument("out_dir", metavar="OUT_DIR",
                   help="the export's directory (new, or empty; --force to replace an export)")
    x.add_argument("--checkpoint", default="latest",
                   help="which checkpoint: latest (the final policy of a finished run), or a "
                        "checkpoint name / step")
    x.add_argument("--force", action="store_true",
                   help="replace an OUT_DIR that holds an earlier export (or a kept run: "
                        "config and checkpoint, no training logs); never a training run")
    x.add_argument("--trained-commit", default=None, metavar="SHA",
                   help="the commit of the code that trained the run, recorded in the "
                        "export when the run did not record one itself")
    x.set_defaults(parser=x, func=cmd_export)

    # ------------------------------------------------------------------ plot
    p = sub.add_parser(
        "plot", help="learning curves of several runs and seeds",
        description="Plot the evaluation curves (eval.csv) of runs. Runs are grouped by "
                    "label (default: reward mode/algorithm from their config.yaml) and the "
                    "seeds of a group pooled: mean over seeds with a 95% Student-t "
                    "confidence band (mean +- t_0.975,n-1 * s/sqrt(n)); --band for another. "
                    "A group of one seed is its curve, without a band, and the title says "
                    "so.",
        formatter_class=_Formatter)
    p.add_argument("runs", nargs="+", metavar="RUN_DIR_OR_GLOB",
                   help="run directories, globs of them ('runs/push-*'), or folders of runs")
    p.add_argument("--out", default="plot.png", metavar="FILE", help="output PNG")
    p.add_argument("--metric", action="append", default=None,
                   help="eval.csv column(s) to plot, repeatable or comma separated "
                        "(success_rate, mean_task_reward, mi_estimate, mi_reward_mean, ...); "
                        "default success_rate")
    p.add_argument("--label", action="append", default=None,
                   help="group label for the runs of each RUN_DIR_OR_GLOB, one per "
                        "pattern in order (default: from each run's config)")
    p.add_argument("--title", default=None, help="figure title")
    p.add_argument("--band", default="t95", choices=("t95", "range", "none"),
                   help="band round each mean of 2 or more seeds: 95%% t-interval, lowest to "
                        "highest seed, or none (with 2 seeds the t-interval is the mean +- "
                        "12.7 standard errors)")
    p.add_argument("--seeds", action="store_true", help="also draw each seed's curve")
    p.set_defaults(parser=p, func=cmd_plot)
    # ------------------------------------------------------------------ sweep
    w = sub.add_parser(
        "sweep", help="many runs (env x reward x seed x any field) on Ray",
        description="Run every combination of the given values as ordinary 'misc train' "
                    "runs, one run directory each under --runs, on Ray: locally one run per "
                    "core (each with --threads torch threads), or on an existing cluster "
                    "(--address). Finished runs are skipped and unfinished ones resume, so "
                    "an interrupted sweep is continued by running the same command. A "
                    "failed run is reported and does not stop the others. Needs "
                    "pip install \".[sweep]\".",
        formatter_class=_Formatter)
    w.add_argument("--env", default=None, metavar="IDS", help="env id(s), comma separated")
    w.add_argument("--algo", default=None, metavar="NAMES", help="algorithm(s), comma separated")
    w.add_argument("--reward", default=None, metavar="MODES", help="reward mode(s), comma separated")
    w.add_argument("--seeds", default=None, metavar="SEEDS",
                   help="seeds: a count N (seeds 0 .. N-1) or a comma-separated list (e.g. "
                        "0,3,7); default: seed 0 only")
    w.add_argument("--steps", type=_field("total_steps"), default=None, metavar="N",
                   help="training budget of every run")
    w.add_argument("--preset", default=None, help="preset of every run (e.g. paper)")
    w.add_argument("--config", default=None, metavar="FILE",
                   help="YAML of TrainConfig fields common to every run")
    w.add_argument("--set", action="append", default=[], metavar="FIELD=V1,V2",
                   help="another axis of the grid: a TrainConfig field (dotted for nested "
                        "settings, e.g. algo_kwargs.batch_size=256,4096); repeatable")
    w.add_argument("--runs", default="runs/sweep", metavar="DIR",
                   help="folder of the run directories (and _sweep/ with logs and results)")
    w.add_argument("--name", default=None, help="prefix of the run directory names")
    _add_sweep_args(w)
    w.set_defaults(parser=w, func=cmd_sweep)

    # ------------------------------------------------------------------ reproduce
    r = sub.add_parser(
        "reproduce", help="one table or figure of the paper: run what is missing, write it",
        description="Fill one of the paper's tables over one or several sittings, then "
                    "write it beside the paper's numbers. The trials of NAME live in "
                    "RESULTS/NAME/ (RESULTS/NAME-quick/ with --quick; --results, default "
                    "runs/reproduce): finished trials are skipped, interrupted ones resume "
                    "from their checkpoints, missing ones start, --jobs at a time, each "
                    "claimed with a lock so that two shells on one folder never take the "
                    "same trial, and each recorded (command, config, git commit or package "
                    "version, physics version, start, end, status: "
                    "RESULTS/NAME/_campaign/TRIAL/trial.json). Then RESULTS/NAME.md and its "
                    "figures are rebuilt from every finished trial there: one seed shows "
                    "its value, 2-4 seeds each value, the mean +- std, a 95% t-interval "
                    "and the range, 5 or more the interquartile mean with a 95% stratified-"
                    "bootstrap interval. Rows whose method is not in this install are "
                    "listed as such.",
        formatter_class=_Formatter)
    r.add_argument("name", help="push-table, pickandplace-table, variants, transfer, navigation; "
                                "the analyses controllable-states, mi-before-after, mi-trajectory, "
                                "wheel-balance, two-ball")
    r.add_argument("--from-run", default=None, metavar="RUN_DIR",
                   help="the trained run an analysis reads (mi-before-after / mi-trajectory: "
                        "default seed 0 of pickandplace-table's MISC pre-training; "
                        "wheel-balance / two-ball: default none, the random policy only)")
    r.add_argument("--baseline-run", default=None, metavar="RUN_DIR",
                   help="the run an analysis compares with (wheel-balance: a task-reward "
                        "PPO run on PlayGround-v1; two-ball: MISC on the red ball only, "
                        "robot_pos:ball_pos, on PlayGroundTwoBalls-v1)")
    r.add_argument("--quick", action="store_true",
                   help="a small budget that finishes in minutes (a first look; not the "
                        "paper's figures)")
    r.add_argument("--results", default=None, metavar="DIR",
                   help="the campaign folder: NAME's trials in DIR/NAME/, its report "
                        "DIR/NAME.md (default runs/reproduce)")
    r.add_argument("--seeds", default=None, metavar="SEEDS",
                   help="the seeds to run: a count N (seeds 0 .. N-1) or a comma-separated "
                        "list (0,1; 3, for seed 3 alone); default 5, the paper's (2 with "
                        "--quick). The report holds every finished seed in the folder")
    r.add_argument("--rows", default=None, metavar="KEYS",
                   help="run only these rows (comma-separated keys, e.g. task,miscr), and "
                        "the trials they need (miscr needs misc)")
    r.add_argument("--max-trials", type=_number("int", 1, 100000), default=None, metavar="N",
                   help="start at most N trials in this sitting (then write the report)")
    r.add_argument("--jobs", type=_number("int", 1, 4096), default=None, metavar="N",
                   help="trials at once in this process (default: one per core, --cpus or "
                        "all cores over --threads); two shells with --jobs 1 each take the "
                        "next unclaimed trial")
    r.add_argument("--report-only", action="store_true",
                   help="rebuild the report from the finished trials, run nothing")
    r.add_argument("--runs", default=None, metavar="DIR",
                   help="the trials folder itself, as before --results (its report in "
                        "DIR/report/ unless --results or --out say where)")
    r.add_argument("--out", default=None, metavar="DIR",
                   help="where the report and figures go (default: the --results folder)")
    r.add_argument("--threads", type=_number("int", 1, 256), default=1, metavar="N",
                   help="torch threads (and cores) per trial")
    r.add_argument("--cpus", type=_number("int", 1, 4096), default=None, metavar="N",
                   help="cores this sitting uses (default: all): --jobs defaults to "
                        "CPUS / --threads; with --address, the CPUs of the Ray instance")
    r.add_argument("--address", default=None,
                   help="run the trials on this Ray cluster (pip install \".[sweep]\"; this "
                        "process holds their claims) instead of as local processes")
    r.add_argument("--interval", type=_number("float", 0.1, 86400), default=60.0,
                   metavar="S", help="seconds between progress lines")
    r.add_argument("--dry-run", action="store_true",
                   help="list the trials: done, to resume (from which step), to start, "
                        "running in another process; run nothing")
    r.set_defaults(parser=r, func=cmd_reproduce)
    # ------------------------------------------------------------------ discover
    d = sub.add_parser(
        "discover", help="which state slices the agent controls: MI(action; slice) table",
        description="Roll out uniformly random actions in ENV and estimate, with the MINE "
                    "estimator of MISC (one per slice, on held-out episodes), the MI between "
                    "the action and the change of every named state slice (the paper's "
                    "appendix on discovering controllable states). Prints the table, "
                    "highest first, and a suggested objective CONTROLLABLE:GOAL.",
        formatter_class=_Formatter)
    d.add_argument("env", nargs="?", default="bullet_envs/FetchPickAndPlace-v1", metavar="ENV",
                   help="env id with named state slices (default: %(default)s)")
    d.add_argument("--episodes", type=_number("int", 4, 100_000), default=200, metavar="N",
                   help="random episodes (4 .. 100000; a quarter held out for the estimate)")
    d.add_argument("--steps", type=_number("int", 1, 1_000_000), default=500, metavar="N",
                   help="estimator updates per slice")
    d.add_argument("--seed", type=_number("int", 0, SEED_MAX), default=0,
                   help=f"seed of the first episode and of the estimators, 0 .. {SEED_MAX}")
    d.add_argument("--slices", default=None, metavar="NAMES",
                   help="comma-separated slice names (default: every slice of the layout)")
    d.add_argument("--target", default="delta", choices=("delta", "next"),
                   help="pair the action with the slice's change (delta) or next value")
    d.add_argument("--json", action="store_true", help="print one JSON object instead")
    d.add_argument("--no-progress", action="store_true",
                   help="no progress on stderr (by default: a line in place on a terminal, "
                        "else a log line every 30 s, for the random episodes and then the "
                        "estimators, and each slice's MI as it is measured)")
    d.set_defaults(parser=d, func=cmd_discover)

    # ------------------------------------------------------------------ zero-action
    z = sub.add_parser(
        "zero-action", help="what doing nothing scores under both evaluation protocols",
        description="The success of the zero action held for whole episodes of ENV: its "
                    "population rate p over --episodes episodes (seeds no evaluation or "
                    "training uses); its rate on the held-out episodes of each run seed "
                    "(what a do-nothing run scores, final and best, under the held-out "
                    "protocol); and the expected best of --evaluations evaluations of "
                    "--fresh-episodes fresh episodes (the paper's protocol), exact from "
                    "Binomial(fresh episodes, p).",
        formatter_class=_Formatter)
    z.add_argument("env", metavar="ENV", help="env id, e.g. bullet_envs/FetchPush-v1")
    z.add_argument("--episodes", type=_number("int", 1, 10_000_000), default=1000, metavar="M",
                   help="episodes of the population sample")
    z.add_argument("--seeds", default="3", metavar="SEEDS",
                   help="run seeds whose held-out episodes to replay: a count N (0 .. N-1) "
                        "or a comma-separated list")
    z.add_argument("--heldout-episodes", type=_number("int", 0, EVAL_EPISODES_MAX),
                   default=100, metavar="N", help="held-out episodes per run seed (0: none)")
    z.add_argument("--fresh-episodes", type=_number("int", 1, EVAL_EPISODES_MAX),
                   default=320, metavar="N",
                   help="fresh episodes per evaluation (the original's 16 workers x 10 "
                        "test rollouts x 2 envs)")
    z.add_argument("--evaluations", type=_number("int", 1, 100_000), default=50, metavar="K",
                   help="evaluations per run (the original's 50 epochs)")
    z.add_argument("--json", action="store_true", help="print one JSON object instead")
    z.set_defaults(parser=z, func=cmd_zero_action)

    # ------------------------------------------------------------------ tables
    tb = sub.add_parser(
        "tables", help="re-make the docs' tables from exported runs; check or rewrite them",
        description="Re-make every table registered in a table manifest (YAML; default "
                    "docs/results/tables.yaml, from the repository root) from the run "
                    "directories it names, and compare each with the table between its "
                    "markers in its doc ('<!-- table: NAME -->' ... '<!-- /table -->'). "
                    "--check (the default) prints a diff per table that differs and exits "
                    "1; --write rewrites the docs between the markers. Tables of kind "
                    "methods, per-run and per-step read eval.csv only; policy-eval tables "
                    "evaluate the runs' policies every time (nothing is cached). The "
                    "manifest's format and the kinds: misc.paper.tables.",
        formatter_class=_Formatter)
    mode = tb.add_mutually_exclusive_group()
    mode.add_argument("--check", dest="action", action="store_const", const="check",
                      help="compare the docs with what the exports give (default); exit 1 "
                           "naming each table that differs")
    mode.add_argument("--write", dest="action", action="store_const", const="write",
                      help="rewrite the docs between the markers")
    mode.add_argument("--print", dest="action", action="store_const", const="print",
                      help="print the re-made tables, touch no doc")
    mode.add_argument("--list", dest="action", action="store_const", const="list",
                      help="list the registered tables: name, kind, doc")
    tb.add_argument("--only", default=None, metavar="NAMES",
                    help="comma-separated table names (default: all registered)")
    tb.add_argument("--manifest", default=None, metavar="FILE",
                    help="the table manifest (default: docs/results/tables.yaml)")
    tb.add_argument("--no-policies", dest="policies", action="store_false",
                    help="skip the tables that evaluate policies (each is named as skipped)")
    tb.set_defaults(parser=tb, func=cmd_tables, action=None)  # None: --check
    return parser


# ---------------------------------------------------------------------------- train
def _train_overrides(args: argparse.Namespace) -> dict:
    """TrainConfig field -> value of the train flags given. An old flag (``--w-mi``) sets
    the field of its new name; both of them with different values is a ValueError."""
    for old, new in _OLD_TRAIN_FLAGS.items():
        value = getattr(args, old, None)
        if value is None:
            continue
        if getattr(args, new, None) not in (None, value):
            raise ValueError(f"{_flag(old)} {value} (the old name of {_flag(new)}) and "
                             f"{_flag(new)} {getattr(args, new)} disagree; give only {_flag(new)}")
        setattr(args, new, value)
        setattr(args, old, None)
    return {field: getattr(args, dest) for dest, field in _TRAIN_FIELDS.items()
            if getattr(args, dest, None) is not None}


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def make_train_config(args: argparse.Namespace):
    """The resolved, validated TrainConfig of ``misc train`` flags (that of
    :func:`make_train_plan`)."""
    return make_train_plan(args).config


def make_train_plan(args: argparse.Namespace):
    """The run plan (:func:`misc.configuration.plan.make_plan`) of ``misc train`` flags: the YAML of
    ``--config`` (if any) with the flags given on the command line written over it,
    resolved once.

    The file's fields are checked as strictly as the flags (misc.configuration.config.FIELD_RULES:
    types, ranges, choices; unknown keys), the errors naming the field and the file. Then
    the paths: the run directory must be creatable (not a file, not under one, in a
    writable place) and ``estimator_from`` / ``policy_from`` existing directories; these
    errors name where the path came from (the flag, the file or the default)."""
    from misc.configuration.config import TrainConfig, read_config_file, upgrade_legacy_fields

    data: dict = {}
    origin: dict = {}
    if args.config is not None:
        _refuse_export_config(args)
        source = f"config file {args.config}"
        loaded = upgrade_legacy_fields(read_config_file(args.config), source)  # w_mi, mi
        TrainConfig.from_dict(loaded, source=source)  # unknown keys, types, ranges
        data.update(loaded)
        origin.update({k: source for k in loaded})
    overrides = _train_overrides(args)
    if overrides.get("preset") == "none":  # --preset none: no preset, the bare defaults
        overrides["preset"] = None
    data.update(overrides)
    flags = {field: dest for dest, field in _TRAIN_FIELDS.items()}
    origin.update({k: _flag(flags[k]) for k in overrides})
    if "preset" not in data:  # neither --preset nor the file: the default of misc train
        data["preset"] = _default_preset(TrainConfig.from_dict(data),
                                         restart=bool(getattr(args, "restart", False)))
    cfg = TrainConfig.from_dict(data)
    resolved = cfg.resolve()
    _check_train_paths(resolved, origin)
    from misc.configuration.plan import make_plan

    return make_plan(resolved, resolved=True)


def _refuse_export_config(args: argparse.Namespace) -> None:
    """``--config EXPORT/config.yaml`` without ``--run-dir``: a resume of the export
    (refused: it cannot be trained on), not a new run in the folder its run_dir names."""
    from misc.run.export import export_of, refusal_message

    where = Path(args.config).parent
    if args.run_dir is None and export_of(where) is not None:
        raise ValueError(f"{refusal_message(where)} (to train a new run with its settings, "
                         "give --run-dir)")


#: the preset of ``misc train`` when neither --preset nor --config names one
DEFAULT_PRESET = "schedule"


def _default_preset(cfg, restart: bool):
    """The preset of a ``misc train`` that names none: the stored one of the run directory
    ``cfg`` resolves to when it holds a config.yaml (a resume keeps the defaults it started
    with, e.g. ``preset: null`` of a run from before :data:`DEFAULT_PRESET`), else
    :data:`DEFAULT_PRESET`. With ``restart`` the directory's run is dropped: the default."""
    if restart:
        return DEFAULT_PRESET
    from misc.run import checkpoint as ck
    from misc.configuration.config import default_run_dir

    try:
        run_dir = Path(default_run_dir(cfg) if cfg.run_dir is None else cfg.run_dir)
        if not (run_dir / ck.CONFIG_FILE).is_file():
            return DEFAULT_PRESET
        return ck.load_config(run_dir).preset
    except (ValueError, OSError):  # reported where the run directory is opened / resumed
        return DEFAULT_PRESET


def _check_train_paths(cfg, origin: dict) -> None:
    from misc.run.rundir import check_run_dir_path

    try:
        check_run_dir_path(Path(cfg.run_dir))
    except ValueError as e:
        where = f"given in {origin['run_dir']}" if "run_dir" in origin else "the default"
        raise type(e)(f"{e} ({where})") from None
    for name in ("estimator_from", "policy_from"):
        value = getattr(cfg, name)
        if value is None:
            continue
        p = Path(value)
        where = f"(given in {origin[name]})" if name in origin else ""
        if not p.exists():
            raise FileNotFoundError(f"{name} {p}: no such run directory {where}".rstrip())
        if not p.is_dir():
            raise ValueError(f"{name} {p} is a file, not a run directory {where}".rstrip())


def is_demo(args: argparse.Namespace) -> bool:
    """``misc train`` runs the demo when no flag that changes the run was given (only
    --no-progress / --report / --no-report / --restart)."""
    return args.config is None and not _train_overrides(args)


def cmd_train(args: argparse.Namespace) -> int:
    if is_demo(args):
        from misc.commands.demo import run_demo
        run_demo(progress=not args.no_progress, report=args.report is not False,
                 restart=args.restart)
        return 0
    plan = make_train_plan(args)  # bad input is reported before the heavy imports
    from misc.run.train import train

    run_dir = Path(train(plan, progress=not args.no_progress, restart=args.restart,
                         trust_pickles=args.trust_pickles))
    print(f"run directory: {run_dir}")
    if args.report:
        from misc.commands.demo import write_report
        write_report(run_dir, progress=not args.no_progress)
    else:
        print(f"next: misc eval {run_dir} | misc video {run_dir} | misc plot {run_dir}")
    return 0


# ---------------------------------------------------------------------------- eval
def _check_run_dir_arg(run_dir: str) -> None:
    """RUN_DIR of eval / video: an existing directory."""
    p = Path(run_dir)
    if not p.exists():
        raise FileNotFoundError(f"run directory not found: {p}")
    if not p.is_dir():
        raise ValueError(f"RUN_DIR {p} is a file, not a run directory")


def _check_out_file(path, flag: str) -> None:
    """An output file path that can be written: not a directory, not under a file, in a
    directory that exists or can be made and is writable."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{flag} {p} is a directory; give a file name")
    for parent in p.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{flag} {p}: {parent} is a file, not a directory")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise ValueError(f"{flag} {p}: {parent} is not writable")
            break


def _pretrained_arg(args: argparse.Namespace):
    """``pretrained:NAME`` in RUN_DIR -> its manifest entry (args.run_dir becomes the
    agent's directory in the package); None for a plain run directory."""
    from misc import pretrained

    if not pretrained.is_pretrained(args.run_dir):
        return None
    agent = pretrained.get(args.run_dir[len(pretrained.PREFIX):])
    args.run_dir = str(agent.path)
    return agent


def cmd_eval(args: argparse.Namespace) -> int:
    agent = _pretrained_arg(args)
    _check_run_dir_arg(args.run_dir)
    if args.protocols:
        return _print_protocols(args.run_dir, args.json)
    if args.json:
        raise ValueError("--json goes with --protocols")
    from misc.run.runs import load_run
    from misc.run.evaluate import evaluate

    loaded = load_run(args.run_dir, which=args.checkpoint, trust_pickles=args.trust_pickles)
    env = loaded.make_env()
    try:
        result = evaluate(loaded.predict, env, args.episodes, seed=args.seed)
        # only an env with a goal in its observation has one to hide (PlayGround has none)
        space = getattr(env.unwrapped, "observation_space", None)
        has_goal = hasattr(space, "spaces") and "desired_goal" in space.spaces
        physics_line = _physics_line(loaded.config, env)
    finally:
        env.close()
    rate = float(result["success_rate"])
    print(f"{args.run_dir}: success rate {rate:.3f} over {result.get('episodes', args.episodes)} "
          f"episodes (seed {args.seed}), mean task reward "
          f"{float(result['mean_task_reward']):.3f}")
    if physics_line:
        print(physics_line)
    if agent is not None:
        rec = agent.recorded
        print(f"  recorded for pretrained:{agent.name}: {rec['metric']} {rec['value']:g} over "
              f"{rec['episodes']} episodes (seed {rec['seed']}); {rec.get('also', '')}".rstrip("; "))
    if getattr(loaded.config, "zero_goals", False) and has_goal:
        _print_goal_blind(loaded, args.episodes, args.seed)
    return 0


def _physics_line(cfg, env) -> Optional[str]:
    """The physics the run was trained on beside the one ``env`` (its evaluation env)
    builds, when they differ or the run records none (made before the physics versions);
    None when they are the same, or the env has no physics versions."""
    from misc.configuration.physics import env_physics_version, physics_text

    now = env_physics_version(env, cfg.env_id)
    trained = getattr(cfg, "physics_version", None)
    if now is None or trained == now:
        return None
    return (f"  physics: trained on {physics_text(trained)}, evaluated on physics version "
            f"{now} ({cfg.env_id} builds it today); the figures are of this physics")


def _print_goal_blind(loaded, episodes: int, seed: int) -> None:
    """For a run whose policy never sees the goal: the MI reward per step and the
    object's path per episode, of the policy and of a random policy on the same seeds,
    and why its success stays near zero."""
    import math

    from misc.run.evaluate import goal_blind_figures

    f = goal_blind_figures(loaded, episodes, seed)
    for column, what, unit in (("mi_reward_mean", "MI reward per step", ""),
                               ("object_motion", "object path per episode", " m")):
        if math.isfinite(f[column]):
            print(f"  {what} {f[column]:.3f}{unit} (random policy "
                  f"{f['random_' + column]:.3f}{unit})")
    print("  the policy of this run never sees the goal (zero_goals, the default of reward "
          "misc), so its success stays near zero; what it learned shows in the figures "
          "above, beside a random policy's")


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def _print_protocols(run_dir: str, as_json: bool) -> int:
    """``misc eval RUN --protocols``: final and best under both protocols, from eval.csv."""
    import json

    from misc.run.protocols import protocol_summary

    s = protocol_summary(run_dir)
    if as_json:
        print(json.dumps(s, indent=1))
        return 0
    h, f = s["heldout"], s["fresh"]
    print(f"{run_dir}: {s['evaluations']} evaluations ({s.get('env_id') or 'env ?'}, seed "
          f"{s.get('seed')})")
    n = f"{h['episodes']} " if h.get("episodes") else ""
    if h["evaluations"]:
        print(f"  held-out ({n}fixed episodes, the same at every evaluation): final "
              f"{_pct(h['final'])}, best {_pct(h['best'])} (step {h['best_step']:,})")
    if f["evaluations"]:
        print(f"  paper ({f['episodes']} fresh episodes per evaluation, new every time): "
              f"final {_pct(f['final'])}, best {_pct(f['best'])} (step {f['best_step']:,}) "
              f"over {f['evaluations']} evaluations")
    else:
        print("  paper (fresh episodes per evaluation): not recorded (its eval.csv has no "
              "fresh_success values: a run from before the fresh protocol, or "
              "eval_fresh_episodes 0)")
    env = s.get("env_id") or "ENV"
    print(f"  a do-nothing policy's level under each: misc zero-action {env}")
    return 0


def cmd_zero_action(args: argparse.Namespace) -> int:
    import json

    from misc.configuration.config import check_env_id
    from misc.run.protocols import zero_action_levels

    check_env_id(args.env)
    seeds = _seeds_arg(args.seeds)
    z = zero_action_levels(args.env, episodes=args.episodes, run_seeds=seeds,
                           heldout_episodes=args.heldout_episodes,
                           fresh_episodes=args.fresh_episodes, evaluations=args.evaluations)
    if args.json:
        print(json.dumps(z, indent=1))
        return 0
    pop, held, paper = z["population"], z["heldout"], z["paper"]
    lo, hi = pop["ci95"]
    print(f"{args.env}: the zero action for whole episodes")
    print(f"  population: {_pct(pop['rate'])} ({pop['successes']} of {pop['episodes']} "
          f"episodes, 95% interval {_pct(lo)} - {_pct(hi)})")
    if held["by_seed"]:
        each = ", ".join(f"seed {k}: {_pct(v)}" for k, v in held["by_seed"].items())
        print(f"  held-out protocol ({held['episodes']} fixed episodes per run seed; final = "
              f"best): {each}; mean {_pct(held['mean'])}")
    blo, bhi = paper["expected_best_at_ci"]
    print(f"  paper protocol (best of {paper['evaluations']} evaluations of "
          f"{paper['episodes']} fresh episodes): expected best {_pct(paper['expected_best'])} "
          f"(5-95%: {_pct(paper['best_5'])} - {_pct(paper['best_95'])}; "
          f"{_pct(blo)} - {_pct(bhi)} over p's interval), expected final "
          f"{_pct(paper['expected_final'])}")
    return 0


# ---------------------------------------------------------------------------- video
def cmd_video(args: argparse.Namespace) -> int:
    if (args.width is None) != (args.height is None):
        raise ValueError("give both --width and --height, or neither")
    agent = _pretrained_arg(args)
    if agent is not None and args.out is None:
        args.out = f"{agent.name}.mp4"  # never into the installed package
    _check_run_dir_arg(args.run_dir)
    _check_out_file(args.out if args.out is not None else Path(args.run_dir) / "video.mp4",
                    "--out")
    from misc.commands.video import video_from_run

    res = video_from_run(args.run_dir, out=args.out, episodes=args.episodes, seed=args.seed,
                         checkpoint=args.checkpoint, mi_strip=args.mi_strip,
                         width=args.width, height=args.height, fps=args.fps,
                         trust_pickles=args.trust_pickles, view=args.view)
    print(f"video: {res.path}  ({len(res.successes)} episodes, success rate "
          f"{res.success_rate:.2f})")
    return 0


# ---------------------------------------------------------------------------- export
def cmd_export(args: argparse.Namespace) -> int:
    _check_run_dir_arg(args.run_dir)
    from misc.run.export import export_run

    res = export_run(args.run_dir, args.out_dir, which=args.checkpoint, force=args.force,
                     trained_commit=args.trained_commit)
    print(res.report())
    print(f"next: misc eval {res.out_dir} | misc video {res.out_dir}")
    return 0


# ---------------------------------------------------------------------------- plot
def cmd_plot(args: argparse.Namespace) -> int:
    _check_out_file(args.out, "--out")
    from misc.paper.plot import metrics_arg, plot_runs

    metrics = metrics_arg(args.metric or ["success_rate"])
    out = plot_runs(args.runs, args.out, metrics=metrics, labels=args.label, title=args.title,
                    band=args.band, seeds=args.seeds)
    print(f"plot: {out}")
    return 0


# ---------------------------------------------------------------------------- sweep
def _list_arg(text: Optional[str]) -> Optional[list]:
    if text is None:
        return None
    items = [x.strip() for x in text.split(",") if x.strip()]
    if not items:
        raise ValueError(f"expected a comma-separated list, got {text!r}")
    return items


def _seeds_arg(text: Optional[str]) -> list:
    """The seeds of ``--seeds``: a count N (seeds 0 .. N-1) or a comma-separated list;
    not given: seed 0 only."""
    if text is None:
        return [0]
    text = str(text).strip()
    try:
        if "," not in text:
            n = int(text)
            if n < 1:
                raise ValueError
            return list(range(n))
        return [int(x) for x in _list_arg(text)]
    except ValueError:
        raise ValueError(f"--seeds {text!r}: a count N >= 1 or a comma-separated list of "
                         "seeds") from None


def cmd_sweep(args: argparse.Namespace) -> int:
    from misc.configuration.config import read_config_file
    from misc.paper.sweep import grid, parse_set, run_sweep

    common: dict = {}
    if args.config is not None:
        common.update(read_config_file(args.config))
    for key, value in (("preset", args.preset), ("total_steps", args.steps)):
        if value is not None:
            common[key] = value
    axes: dict = {}
    for key, text in (("env_id", args.env), ("algo", args.algo), ("reward", args.reward)):
        values = _list_arg(text)
        if values is not None:
            axes[key] = values
    axes.update(parse_set(args.set))
    if "seed" in axes:
        raise ValueError("give the seeds with --seeds (a count N or a list, e.g. --seeds "
                         "0,3,7), not --set seed=...")
    axes["seed"] = _seeds_arg(args.seeds)
    trials = grid(common, axes, name=args.name)
    res = run_sweep(trials, args.runs, cpus=args.cpus, address=args.address,
                    threads=args.threads, interval=args.interval, dry_run=args.dry_run)
    if res.failed:
        print(f"misc sweep: {len(res.failed)} run(s) failed or were skipped: "
              f"{', '.join(res.failed)}", file=sys.stderr)
        return 1
    return 0


def _reproduce_command(args: argparse.Namespace) -> str:
    """The command line of this ``misc reproduce`` call, from its parsed flags (those not
    at their defaults), for the report and the trials' records."""
    import shlex

    parser = args.parser
    parts = ["misc", "reproduce", args.name]
    for action in parser._actions:
        if not action.option_strings or action.dest in ("help", "name"):
            continue
        value = getattr(args, action.dest, None)
        if value == action.default:
            continue
        flag = action.option_strings[0]
        parts += [flag] if isinstance(action, argparse._StoreTrueAction) else [flag, str(value)]
    return " ".join(shlex.quote(p) for p in parts)


def cmd_reproduce(args: argparse.Namespace) -> int:
    from misc.paper.reproduce import reproduce

    command = _reproduce_command(args)
    seeds = None if args.seeds is None else _seeds_arg(args.seeds)
    if args.seeds is not None and "," not in str(args.seeds):
        seeds = len(seeds)   # a count: the table's seeds 0 .. N-1
    rows = None if args.rows is None else _list_arg(args.rows)
    reproduce(args.name, quick=args.quick, seeds=seeds, runs=args.runs,
              results=args.results, out=args.out, rows=rows, max_trials=args.max_trials,
              jobs=args.jobs, report_only=args.report_only, dry_run=args.dry_run,
              cpus=args.cpus, address=args.address, threads=args.threads,
              interval=args.interval, command=command, from_run=args.from_run,
              baseline_run=args.baseline_run)
    return 0


def cmd_discover(args: argparse.Namespace) -> int:
    from misc.paper.analyses import controllable_states, discover_report

    rows = controllable_states(args.env, slices=args.slices, episodes=args.episodes,
                               steps_per_estimate=args.steps, seed=args.seed,
                               target=args.target, progress=not args.no_progress)
    print(discover_report(rows, args.env, as_json=args.json))
    return 0


# ---------------------------------------------------------------------------- tables
def cmd_tables(args: argparse.Namespace) -> int:
    from misc.paper import tables

    man = tables.load_manifest(args.manifest)
    only = _list_arg(args.only)
    args.action = args.action or "check"
    if args.action == "list":
        for t in man.select(only):
            cost = "evaluates policies" if t.needs_policy else "eval.csv"
            print(f"{t.name}  [{t.kind}, {cost}] in {t.doc}")
        return 0
    if args.action == "print":
        for t in man.select(only):
            if t.needs_policy and not args.policies:
                print(f"skipped {t.name} (evaluates policies; --no-policies given)",
                      file=sys.stderr)
                continue
            print(f"<!-- table: {t.name} -->")
            print("\n".join(tables.render(t, man.command)))
            print("<!-- /table -->")
        return 0
    write = args.action == "write"
    out = tables.run(man, only, write=write, policies=args.policies)
    print(tables.report(man, out, write))
    if out.failed:
        bad = [n for n, s in out.status.items() if s == "differs"]
        what = f"{len(bad)} table(s) differ from their exports: {', '.join(bad)}" if bad else \
            "the markers are wrong"
        print(f"misc tables: {what}", file=sys.stderr)
        return 1
    return 0


# ---------------------------------------------------------------------------- main
def _one_line(exc: BaseException) -> str:
    text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
    text = " ".join(text.split())
    return text or type(exc).__name__


def _os_error_line(exc: OSError) -> str:
    where = f" ({exc.filename})" if exc.filename else ""
    hint = {errno.ENOSPC: "free some space and run the same command again (training resumes "
                          "from its last checkpoint)",
            errno.EDQUOT: "free some space and run the same command again (training resumes "
                          "from its last checkpoint)",
            errno.EROFS: "use a writable location",
            errno.EMFILE: "raise the open-file limit (ulimit -n) or use fewer envs",
            errno.ENFILE: "raise the open-file limit (ulimit -n) or use fewer envs",
            errno.ENOMEM: "use fewer envs or a smaller buffer"}.get(exc.errno)
    text = f"{exc.strerror or exc}{where}" + (f"; {hint}" if hint else "")
    return " ".join(text.split())


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of the ``misc`` console script. Returns the exit status (0 on
    success, 2 on bad input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # reported by the subcommand's parser, whose --help lists its flags
        getattr(args, "parser", parser).error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return int(args.func(args) or 0)
    except BAD_INPUT_ERRORS as exc:
        if os.environ.get("MISC_TRACEBACK"):
            raise
        print(f"misc {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        if os.environ.get("MISC_TRACEBACK") or exc.errno not in ENVIRONMENT_ERRNOS:
            raise
        print(f"misc {args.command}: error: {_os_error_line(exc)}", file=sys.stderr)
        return EXIT_ENVIRONMENT
    except RecursionError:
        if os.environ.get("MISC_TRACEBACK"):
            raise
        print(f"misc {args.command}: error: an input is nested too deeply to read "
              "(a hostile or corrupt file?)", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"misc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
