"""The engine seam: a run is planned once (misc.configuration.plan: one resolve, one env before training),
engines live behind a registry (misc.configuration.engines) that the trainer, the loader and the command
line use, a toy engine registered here trains, loads and evaluates like the built-in ones,
and the lean engine's Bellman target clip follows the estimator's own clip."""
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import yaml

import tiny_goal_env  # noqa: F401  (registers TinyGoal-v0)
from misc.run import checkpoint as ck
from misc.commands.cli import main
from misc.configuration.config import TrainConfig
from misc.configuration.engines import (BUILTIN, engine_names, get_engine, register_engine,
                          unregister_engine)
from misc.configuration.plan import RunPlan, make_plan
from misc.estimators.returns import auto_target_clip, target_clip, term_range
from misc.rewards import ConstantReward
from tiny_goal_env import tiny_config


# ---------------------------------------------------------------------- a toy engine
class _ToyModel:
    """What misc.run.checkpoint.save_checkpoint needs of a model: ``save``."""

    def __init__(self, action, action_dim):
        self.action, self.action_dim = float(action), int(action_dim)

    def save(self, path):
        Path(path).write_text(json.dumps({"action": self.action, "dim": self.action_dim}))


class _ToyPolicy:
    def __init__(self, action, dim):
        self.action = np.full(dim, action, np.float32)

    def predict(self, obs, deterministic=True):
        return self.action, None


class ToyEngine:
    """Plays one constant action (``algo_kwargs: {action: A}``); refuses HER."""

    name = "toy"
    summary = "a constant action (tests)"

    def __init__(self):
        self.checked, self.trained, self.loaded = [], [], []

    def default_for(self, cfg):
        return False

    def paper_algo_kwargs(self, algo):
        return {"action": 0.0}

    def configure(self, cfg):
        cfg.algo_kwargs = {"action": 0.0, **cfg.algo_kwargs}
        if set(cfg.algo_kwargs) != {"action"}:
            raise ValueError(f"algo_kwargs {sorted(cfg.algo_kwargs)}: the toy engine knows 'action'")

    def check(self, plan):
        self.checked.append(plan)
        if plan.config.her:
            raise ValueError("engine 'toy' has no HER")

    def train(self, plan, *, resume=True, progress=True, restart=False, trust_pickles=False):
        from misc.run.rundir import start_run

        self.trained.append(plan)
        cfg = plan.config
        handle, _, _ = start_run(cfg, resume, restart, engine=self.name)
        try:
            cfg.to_yaml(Path(cfg.run_dir) / ck.CONFIG_FILE)
            ck.save_checkpoint(cfg.run_dir, cfg.total_steps,
                               _ToyModel(cfg.algo_kwargs["action"], plan.env.action_dim),
                               extra={"engine": self.name})
        finally:
            handle.close()
        return Path(cfg.run_dir)

    def load_policy(self, cfg, ckpt, state, *, facts=None, intrinsic=None, device="cpu",
                    trust_pickles=False):
        self.loaded.append(ckpt)
        saved = json.loads(ck.checkpoint_file(ckpt, state, "model").read_text())
        return _ToyPolicy(saved["action"], saved["dim"]), None


@pytest.fixture
def toy():
    engine = register_engine("toy", ToyEngine())
    yield engine
    unregister_engine("toy")


def toy_config(run_dir, **kw):
    base = dict(env_id="TinyGoal-v0", algo="ddpg", reward="task", engine="toy", total_steps=10,
                n_envs=1, eval_every=0, checkpoint_every=0, run_dir=str(run_dir),
                algo_kwargs={"action": 0.25})
    base.update(kw)
    return TrainConfig(**base)


def test_a_registered_engine_trains_through_misc_train(toy, tmp_path):
    from misc.run.runs import load_run
    from misc.run.train import train

    out = train(toy_config(tmp_path / "run"), progress=False)
    assert out == tmp_path / "run" and len(toy.trained) == 1 and len(toy.checked) == 1
    plan = toy.trained[0]
    assert plan is toy.checked[0] and plan.engine == "toy" and plan.env.action_dim == 3
    stored = ck.load_config(out)
    assert stored.engine == "toy" and stored.algo_kwargs == {"action": 0.25}  # configure ran
    loaded = load_run(out)                       # through engine.load_policy
    assert toy.loaded == [loaded.checkpoint]
    np.testing.assert_array_equal(loaded.predict(loaded.make_env().reset(seed=0)[0]),
                                  np.full(3, 0.25, np.float32))
    with pytest.raises(ValueError, match="engine 'toy' has no HER"):
        train(toy_config(tmp_path / "her", her=True, zero_goals=False, w_task=1.0),
              progress=False)
    assert not (tmp_path / "her").exists()       # refused before the run directory


def test_a_registered_engine_trains_and_evaluates_through_the_cli(toy, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--env", "TinyGoal-v0", "--reward", "task", "--engine", "toy",
                 "--steps", "10", "--n-envs", "1", "--run-dir", str(run), "--no-progress"]) == 0
    assert "run directory" in capsys.readouterr().out and len(toy.trained) == 1
    assert main(["eval", str(run), "--episodes", "1"]) == 0
    assert "success rate" in capsys.readouterr().out


def test_engine_choices_come_from_the_registry(toy, capsys):
    from misc.commands.cli import build_parser

    train = build_parser()._subparsers._group_actions[0].choices["train"]
    choices = next(a.choices for a in train._actions if "--engine" in a.option_strings)
    assert tuple(choices) == engine_names() == ("lean", "sb3", "lean-ppo", "toy")
    unregister_engine("toy")
    with pytest.raises(SystemExit):
        main(["train", "--engine", "toy"])
    assert "invalid choice: 'toy'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown engine 'toy'; choose one of lean, sb3, lean-ppo"):
        TrainConfig(engine="toy").resolve()


def test_the_registry():
    assert tuple(BUILTIN) == ("lean", "sb3", "lean-ppo") and engine_names()[:3] == tuple(BUILTIN)
    assert all(get_engine(name).name == name for name in BUILTIN)
    with pytest.raises(ValueError, match="unknown engine 'jax'; choose one of lean, sb3, lean-ppo"):
        get_engine("jax")
    with pytest.raises(ValueError, match="taken"):
        register_engine("sb3", ToyEngine())
    with pytest.raises(ValueError, match="lacks .*load_policy"):
        register_engine("half", type("Half", (), {"default_for": lambda s, c: False,
                                                  "paper_algo_kwargs": lambda s, a: {},
                                                  "configure": lambda s, c: None,
                                                  "check": lambda s, p: None,
                                                  "train": lambda s, p: None})())
    assert TrainConfig(algo="ddpg").resolve().engine == "lean"      # the defaults, as before
    assert TrainConfig(algo="ddpg", her=True, zero_goals=False, reward="task").resolve().engine == "sb3"
    assert TrainConfig(algo="ppo").resolve().engine == "sb3"


def test_listing_the_engines_imports_no_engine():
    code = ("import sys; from misc.configuration.engines import engine_names; engine_names(); "
            "import misc.configuration.config; from misc.commands.cli import build_parser; build_parser(); "
            "print([m for m in ('misc.lean.engine', 'misc.sb3.engine', 'torch') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# ------------------------------------------------------------------ one plan per run
def test_a_plan_is_immutable_and_holds_what_engines_need(tmp_path):
    plan = make_plan(tiny_config(tmp_path / "run", engine="lean", reward="misc-p",
                                 estimator_from=str(tmp_path)))
    assert isinstance(plan, RunPlan) and plan.engine == "lean" and plan.mode.priority_only
    assert plan.estimators.kind == "from_run" and plan.estimators.role == "priority"
    assert plan.estimators.source == str(tmp_path)
    env = plan.env
    assert (env.obs_key, env.action_dim, env.goal_dim, env.horizon, env.task_high) == \
        ("observation", 3, 3, tiny_goal_env.STEPS, None)
    assert env.layout.names == ("grip_pos", "object_pos")
    assert plan.config.algo_kwargs["gamma"] == 0.98                 # resolved: every setting
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.engine = "sb3"
    icm = make_plan(tiny_config(tmp_path / "icm", reward="icm", objective=None, intrinsic={}))
    assert icm.method_spec.name == "icm" and icm.settings == icm.method_spec.make_settings(
        icm.config.intrinsic) and icm.estimators.needs == {"actions"}
    discern = make_plan(tiny_config(tmp_path / "d", reward="discern", objective=None, intrinsic={}))
    assert "goal" in discern.estimators.needs


def test_engine_rules_are_the_engines_own(tmp_path):
    with pytest.raises(ValueError, match="engine 'lean' trains DDPG without HER only"):
        make_plan(tiny_config(tmp_path / "x", engine="lean", her=True, zero_goals=False,
                              reward="task", objective=None))
    with pytest.raises(ValueError, match="always normalises observations"):
        make_plan(tiny_config(tmp_path / "x", engine="lean", norm_obs=False))
    # the config alone resolves: the rule is the engine's, run on the plan
    assert tiny_config(tmp_path / "x", engine="lean", norm_obs=False).resolve().engine == "lean"


class _Counter:
    """Counts TrainConfig.resolve and gymnasium.make calls, and both at the moment the
    engine's train() starts."""

    def __init__(self, monkeypatch):
        self.resolves = self.makes = 0
        self.at_train = None
        real_resolve, real_make = TrainConfig.resolve, gymnasium.make

        def resolve(cfg):
            self.resolves += 1
            return real_resolve(cfg)

        def make(*a, **k):
            self.makes += 1
            return real_make(*a, **k)

        monkeypatch.setattr(TrainConfig, "resolve", resolve)
        monkeypatch.setattr(gymnasium, "make", make)
        for name in ("lean", "sb3"):
            cls = type(get_engine(name))
            real_train = cls.train

            def train(engine, plan, _real=real_train, **kw):
                self.at_train = (self.resolves, self.makes)
                return _real(engine, plan, **kw)

            monkeypatch.setattr(cls, "train", train)


@pytest.mark.parametrize("engine", ["lean", "sb3"])
def test_misc_train_resolves_once_and_makes_one_env_before_training(engine, tmp_path, monkeypatch):
    cfg = tiny_config(tmp_path / "run", engine=engine, total_steps=40, eval_every=20,
                      checkpoint_every=20)
    conf = tmp_path / "run.yaml"
    conf.write_text(yaml.safe_dump({k: v for k, v in cfg.to_dict().items() if v is not None}))
    count = _Counter(monkeypatch)
    assert main(["train", "--config", str(conf), "--no-progress"]) == 0
    assert count.at_train == (1, 1)       # one resolve, one env (the plan's facts)
    assert count.resolves == 1
    # then only the training envs (2) and the evaluation envs (lean: a batch of 2, sb3: 1)
    assert count.makes == 1 + 2 + (2 if engine == "lean" else 1)
    count.resolves = count.makes = 0
    conf.write_text(yaml.safe_dump({**yaml.safe_load(conf.read_text()), "total_steps": 60}))
    assert main(["train", "--config", str(conf), "--no-progress"]) == 0    # a resume
    assert count.at_train == (1, 1)
    # and the stored config once, when the trainer checks it is the same run
    assert count.resolves == 2
    assert ck.read_state(ck.latest_checkpoint(tmp_path / "run"))["step"] == 60


def test_misc_train_of_a_python_config_resolves_once(tmp_path, monkeypatch):
    from misc.run.train import train

    count = _Counter(monkeypatch)
    train(tiny_config(tmp_path / "run", engine="lean", total_steps=20, eval_every=0,
                      checkpoint_every=0), progress=False)
    assert count.at_train == (1, 1) and count.resolves == 1


# ----------------------------------------------------------- the target clip's range
def test_target_clip_follows_the_term_range():
    assert target_clip(0.98, 0.0, 1.0, 1) == pytest.approx((0.0, 50.0))
    assert target_clip(0.98, 0.0, 1.0, 1, term_range=(0.0, 1.0)) == pytest.approx((0.0, 50.0))
    assert target_clip(0.98, 0.0, 1.0, 1, term_range=(0.0, 2.0)) == pytest.approx((0.0, 100.0))
    assert target_clip(0.98, 1.0, 1.0, 1, term_range=(0.0, 2.0)) == pytest.approx((-50.0, 100.0))
    assert target_clip(0.98, 0.0, 1.0, 2, term_range=(-1.0, 1.0)) == pytest.approx((-100.0, 100.0))
    with pytest.raises(ValueError, match="low <= high"):
        target_clip(0.98, 0.0, 1.0, 1, term_range=(1.0, 0.0))


def test_term_range_is_the_estimators_own_clip():
    clipped = ConstantReward(0.5)
    clipped.clip, clipped.n_goals = (0.0, 3.0), 2
    unclipped = ConstantReward(0.5)
    unclipped.clip = None
    assert term_range(None) == (0.0, 1.0)
    assert term_range(clipped) == (0.0, 3.0) and term_range(unclipped) is None
    assert term_range(ConstantReward(0.5)) == (0.0, 1.0)    # reward_range inside [0, 1]
    assert term_range(ConstantReward(2.0)) is None           # outside: unknown bounds
    assert auto_target_clip("auto", 0.98, 0.0, 1.0, clipped, None) == pytest.approx((0.0, 300.0))
    assert auto_target_clip("auto", 0.98, 0.0, 1.0, unclipped, None) is None
    assert auto_target_clip("auto", 0.98, 1.0, 1.0, clipped, None) is None   # task range unknown
    assert auto_target_clip([-1, 2], 0.98, 1.0, 1.0, unclipped, None) == (-1.0, 2.0)
    assert auto_target_clip(None, 0.98, 0.0, 1.0, clipped, 0.0) is None


@pytest.mark.parametrize("clip, bounds", [([0.0, 1.0], (0.0, 50.0)), ([0.0, 2.0], (0.0, 100.0)),
                                          ([0.5, 1.0], (25.0, 50.0)), (None, None)])
def test_the_lean_target_clip_comes_from_the_estimators_clip(tmp_path, clip, bounds):
    """MISC's reward is ``clip(alpha * MI)`` per goal state: the automatic Bellman target
    clip bounds returns of that range (it assumed [0, 1] whatever the clip said)."""
    from misc.lean.trainer import LeanRun

    cfg = tiny_config(tmp_path / "run", engine="lean", intrinsic={"hidden": [16], "clip": clip})
    run = LeanRun(make_plan(cfg), progress=False)
    try:
        assert run.intrinsic.clip == (None if clip is None else tuple(clip))
        if bounds is None:
            assert run.target_clip is None and run.agent.ddpg.target_clip is None
        else:
            assert run.target_clip == pytest.approx(bounds)
            assert run.agent.ddpg.target_clip == pytest.approx(bounds)
    finally:
        run.close()


def test_a_lean_checkpoint_without_its_agent_is_one_line_in_misc_eval(tmp_path, capsys):
    """Runs exported with their estimator only (docs/results/push_runs): the policy cannot
    be loaded, said in one line (it was a TypeError traceback)."""
    from misc.run.train import train

    out = train(tiny_config(tmp_path / "run", engine="lean", total_steps=20, eval_every=0,
                            checkpoint_every=0), progress=False)
    ckpt = ck.latest_checkpoint(out)
    state = json.loads((ckpt / ck.STATE_FILE).read_text())
    del state["files"]["model"]
    (ckpt / "agent.pt").unlink()
    (ckpt / ck.STATE_FILE).write_text(json.dumps(state))
    assert main(["eval", str(out), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "names no model file (agent.pt)" in err[0]


def test_checkpoint_file_is_public_and_keeps_its_old_name():
    assert ck._file is ck.checkpoint_file and "checkpoint_file" in ck.__all__
