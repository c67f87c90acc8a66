"""Reward modes (misc.configuration.modes) and methods registered through a RewardSpec: a new method is
one module + one registry line, and then trains from the config / CLI like MISC."""
from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from misc.configuration.config import TrainConfig
from misc.configuration.modes import MODES, get_mode, mode_names
from misc.run.runs import load_run
from misc.rewards.base import IntrinsicReward
from misc.rewards.registry import BuildContext, RewardSpec, register_spec, spec

sys.path.insert(0, str(Path(__file__).parent))
from tiny_goal_env import tiny_config  # noqa: E402


@dataclass
class ToySettings:
    scale: float = 0.5
    state: str = "object_pos"


class ToyBonus(IntrinsicReward):
    """Reward = scale * |change of the named slice|; counts its updates."""

    def __init__(self, sl, scale):
        self.sl, self.scale, self.updates = sl, float(scale), 0

    def reward(self, obs, next_obs, actions=None):
        d = np.asarray(next_obs)[:, self.sl] - np.asarray(obs)[:, self.sl]
        return (self.scale * np.abs(d).sum(-1)).astype(np.float32)

    def update(self, trajectories, traj_actions=None):
        if not self.frozen:
            self.updates += 1
        return {"toy_updates": float(self.updates)}

    def state_dict(self):
        return {"updates": self.updates}

    def load_state_dict(self, state):
        self.updates = int(state["updates"])


def _build(ctx: BuildContext, s: ToySettings):
    if s.state not in ctx.layout.names:
        raise ValueError(f"unknown state {s.state!r}")
    return ToyBonus(ctx.layout.slice(s.state) if hasattr(ctx.layout, "slice") else ctx.layout.slices[s.state],
                    s.scale)


TOY = register_spec(RewardSpec("toy_bonus", ToyBonus, ToySettings, _build,
                               needs=frozenset({"actions"}), summary="a test method"),
                    replace=True)


def test_table_defaults_are_the_papers():
    expect = {"task": (1.0, 0.0, False), "misc": (0.0, 1.0, True), "misc-r": (1.0, 1.0, False),
              "misc-p": (1.0, 0.0, False), "misc-t": (1.0, 1.0, False), "misc-f": (1.0, 0.0, False)}
    for name, (wt, wi, zg) in expect.items():
        m = MODES[name]
        assert (m.w_task, m.w_intrinsic, m.zero_goals) == (wt, wi, zg), name
    kw = {"misc-r": {"estimator_from": "x"}, "misc-p": {"estimator_from": "x"},
          "misc-t": {"estimator_from": "x"}, "misc-f": {"policy_from": "x"}}
    for name, (wt, wi, zg) in expect.items():
        cfg = TrainConfig(env_id="TinyGoal-v0", reward=name, **kw.get(name, {})).resolve()
        assert (cfg.w_task, cfg.w_intrinsic, cfg.zero_goals) == (wt, wi, zg), name


def test_registered_method_is_a_mode():
    assert "toy_bonus" in mode_names()
    m = get_mode("toy_bonus")
    assert m.trains_intrinsic and m.method == "toy_bonus" and (m.w_task, m.w_intrinsic) == (0.0, 1.0)
    with pytest.raises(ValueError, match="unknown reward 'nope'.*toy_bonus"):
        get_mode("nope")
    assert spec("toy_bonus") is TOY


@pytest.mark.parametrize("engine", ["sb3", "lean"])
def test_registered_method_trains_and_resumes(tmp_path, engine):
    from misc.run import checkpoint as ck
    from misc.run.train import train

    cfg = tiny_config(tmp_path / "run", engine=engine, reward="toy_bonus", objective=None,
                      intrinsic={"scale": 2.0}, total_steps=100, checkpoint_every=60)
    train(cfg, progress=False)
    loaded = load_run(tmp_path / "run")
    assert isinstance(loaded.intrinsic, ToyBonus) and loaded.intrinsic.scale == 2.0
    assert loaded.intrinsic.updates > 0  # trained online, state saved and loaded back
    train(cfg.replace(total_steps=160), progress=False)
    assert ck.read_state(ck.latest_checkpoint(tmp_path / "run"))["step"] >= 160


def test_method_settings_and_needs_are_checked():
    with pytest.raises(ValueError, match="unknown settings \\['scael'\\].*scale"):
        TrainConfig(env_id="TinyGoal-v0", reward="toy_bonus", intrinsic={"scael": 1}).validate()
    with pytest.raises(ValueError, match="needs continuous actions"):
        TOY.check_context(BuildContext(layout=None, action_dim=None, env_id="X"))


def test_listing_the_modes_imports_no_torch():
    code = ("import sys; from misc.configuration.modes import mode_names; mode_names(); "
            "import misc.configuration.config; print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_resolved_method_settings_are_recorded():
    cfg = TrainConfig(env_id="TinyGoal-v0", reward="toy_bonus", intrinsic={"scale": 2.0}).validate()
    assert cfg.intrinsic == {"scale": 2.0, "state": "object_pos"}


def test_shipped_methods_are_modes():
    for name in ("icm", "empowerment"):
        assert name in mode_names() and spec(name).name == name
