"""The installed package must hold every module of the source tree: setuptools installs
only the packages pyproject.toml lists, and the tests import from the checkout, so a
missing entry would pass every other test and break `misc train` after `pip install .`."""
from pathlib import Path

try:
    import tomllib
except ImportError:  # Python < 3.11
    tomllib = None

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(tomllib is None, reason="tomllib needs Python 3.11")
def test_every_source_package_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = set()
    for top in ("bullet_envs", "misc"):
        for py in (ROOT / top).rglob("*.py"):
            rel = py.parent.relative_to(ROOT)
            if "__pycache__" not in rel.parts:
                found.add(".".join(rel.parts))
    assert found - listed == set(), "add these to [tool.setuptools] packages in pyproject.toml"
    for pkg in found:
        assert (ROOT / pkg.replace(".", "/") / "__init__.py").is_file(), f"{pkg} has no __init__.py"
