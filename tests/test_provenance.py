"""misc.run.provenance: the code a run ran (git commit and dirty flags in a checkout, the
package version elsewhere) and whether the physics files differ between two commits."""
from __future__ import annotations

import subprocess
from pathlib import Path

from misc.run import provenance

ROOT = Path(__file__).resolve().parents[1]


def _git(*args) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()


def test_code_version_in_this_checkout():
    v = provenance.code_version()
    assert v["source"] == "git" and v["commit"] == _git("rev-parse", "HEAD")
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    assert v["dirty"] is dirty and isinstance(v["dirty_physics"], bool)
    assert len(v["dirty_paths"]) <= 20 and v["version"]


def test_code_version_outside_a_checkout_is_the_package_version(tmp_path):
    # a folder inside no checkout, and one inside another repository: neither is ours
    other = tmp_path / "repo"
    (other / "misc").mkdir(parents=True)
    subprocess.run(["git", "init", "-q", str(other)], check=True)
    for root in (tmp_path, other / "misc"):
        v = provenance.code_version(root)
        assert v["source"] == "package" and v["commit"] is None and v["dirty"] is None
        assert v["version"] == provenance.package_version()


def test_physics_changed():
    head = _git("rev-parse", "HEAD")
    assert provenance.physics_changed(head, head) is False
    assert provenance.physics_changed(head, "0" * 40) is None
    assert provenance.short(head) == head[:7] and provenance.short(None) == "-"
