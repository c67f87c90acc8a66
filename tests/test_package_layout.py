"""misc/ is role packages (misc/__init__.py says which); the root holds only __init__.py.
The modules that sat at the root before, and misc.sb3.wrappers, keep their old dotted names
as aliases: each imports as the same module object as its new home, with a
DeprecationWarning naming it, and pickles that name an old path load. The layers between
the packages are checked in test_import_graph.py."""
from __future__ import annotations

import importlib
import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import misc

ROOT = Path(__file__).resolve().parents[1]
#: the modules at the root of misc/ before the role packages
OLD_ROOT_MODULES = ("analyses", "checkpoint", "cli", "config", "demo", "engines", "envs",
                    "episodes", "evaluate", "fsio", "intrinsic", "metrics", "mine", "modes",
                    "normalizer", "objective", "per", "plan", "plot", "presets", "progress",
                    "reproduce", "returns", "rundir", "runs", "skills", "stats", "sweep",
                    "train", "video")


def _fresh_import(old: str):
    """Import ``old`` as a first import would (forgetting an earlier alias import)."""
    sys.modules.pop(old, None)
    parent, _, child = old.rpartition(".")
    parent = importlib.import_module(parent)
    if child in vars(parent):
        delattr(parent, child)
    return importlib.import_module(old)


def test_every_old_root_module_has_a_home():
    assert sorted(m.split(".", 1)[1] for m in misc.MOVED if m.count(".") == 1) \
        == sorted(OLD_ROOT_MODULES)


@pytest.mark.parametrize("old", sorted(misc.MOVED))
def test_an_old_name_is_its_new_module_with_a_warning(old):
    new = misc.MOVED[old]
    with pytest.warns(DeprecationWarning, match=rf"{old} is now {new}"):
        module = _fresh_import(old)
    home = importlib.import_module(new)
    assert module is home and sys.modules[old] is home
    assert home.__name__ == new and home.__spec__.name == new  # it keeps its own spec
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert importlib.import_module(old) is home  # once imported, no second warning


def test_from_misc_import_an_old_name():
    sys.modules.pop("misc.config", None)
    if "config" in vars(misc):
        delattr(misc, "config")
    with pytest.warns(DeprecationWarning, match="misc.configuration.config"):
        from misc import config
    from misc.configuration import config as home

    assert config is home and misc.config is home


def test_a_pickle_that_names_an_old_path_loads():
    from misc.estimators.mine import StatisticsNetwork
    from misc.estimators.per import PERSettings

    sys.modules.pop("misc.mine", None)
    with pytest.warns(DeprecationWarning, match="misc.estimators.mine"):
        assert pickle.loads(b"cmisc.mine\nStatisticsNetwork\n.") is StatisticsNetwork
    settings = PERSettings(alpha=0.5, beta0=0.3, eps=1e-5)
    data = pickle.dumps(settings, protocol=2)
    assert b"misc.estimators.per" in data
    data = data.replace(b"misc.estimators.per", b"misc.per")  # as written before the move
    sys.modules.pop("misc.per", None)
    with pytest.warns(DeprecationWarning, match="misc.estimators.per"):
        loaded = pickle.loads(data)
    assert type(loaded) is PERSettings and loaded == settings


@pytest.mark.parametrize("module", sorted(misc.MOVED_NAMES))
def test_names_that_left_a_module_resolve_there(module):
    here = importlib.import_module(module)
    for name, home in misc.MOVED_NAMES[module].items():
        with pytest.warns(DeprecationWarning, match=rf"{home}.{name}"):
            assert getattr(here, name) is getattr(importlib.import_module(home), name)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        here.nope


def test_the_old_spelling_of_the_sb3_loop_names():
    from misc.sb3 import trainer

    with pytest.warns(DeprecationWarning):
        from misc.train import RunCallback, _Run  # as tests and benchmarks once had it
    assert RunCallback is trainer.RunCallback and _Run is trainer._Run
    with pytest.warns(DeprecationWarning, match="misc.sb3.build.load_model"):
        from misc.checkpoint import load_model
    from misc.sb3.build import load_model as home

    assert load_model is home


def test_a_normaliser_pickled_under_misc_sb3_wrappers_loads():
    """vecnormalize.pkl files of older runs name misc.sb3.wrappers.FlooredVecNormalize."""
    from stable_baselines3.common.vec_env import DummyVecEnv
    import gymnasium as gym

    from misc.run.wrappers import FlooredVecNormalize

    v = FlooredVecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), std_floor=0.02)
    data = pickle.dumps(v)
    assert b"misc.run.wrappers" in data
    old = data.replace(b"\x8c\x11misc.run.wrappers", b"\x8c\x11misc.sb3.wrappers")
    assert old != data
    sys.modules.pop("misc.sb3.wrappers", None)
    with pytest.warns(DeprecationWarning, match="misc.run.wrappers"):
        loaded = pickle.loads(old)
    assert type(loaded) is FlooredVecNormalize and loaded.std_floor == 0.02


def test_python_dash_m_an_old_name_runs_the_new_module():
    out = subprocess.run([sys.executable, "-m", "misc.cli", "--help"], capture_output=True,
                         text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage: misc")


def test_the_root_of_misc_holds_only_packages():
    here = ROOT / "misc"
    modules = sorted(p.name for p in here.iterdir() if p.suffix == ".py")
    assert modules == ["__init__.py"], "a module of misc/ belongs in one of its packages"
    for d in here.iterdir():
        if d.is_dir() and d.name != "__pycache__":
            assert (d / "__init__.py").is_file(), f"misc/{d.name} is not a package"
    for old, new in misc.MOVED.items():
        assert not (ROOT / (old.replace(".", "/") + ".py")).exists(), old
        assert (ROOT / (new.replace(".", "/") + ".py")).is_file(), new


def test_the_readme_layout_names_every_package():
    readme = (ROOT / "README.md").read_text()
    layout = readme[readme.index("## Layout"):readme.index("## Results")]
    for d in sorted((ROOT / "misc").iterdir()):
        if (d / "__init__.py").is_file():
            assert f"misc/{d.name}/" in layout, f"README's Layout does not list misc/{d.name}/"
