"""Which code a run ran: the git commit of the checkout this package is imported from, or
the package's version when it is installed without one.

:func:`code_version` is what a campaign (:mod:`misc.paper.campaign`) records for every
sitting of every trial, so a table can say which commits its runs ran on and whether any
of them ran on a tree with uncommitted changes. Git is asked only about the checkout that
holds this package (its top level must be the folder above ``misc/``): an install inside
some other repository (a virtual environment in a project's folder) is not mistaken for
a checkout of this one.

:func:`physics_changed` says whether the env physics (``bullet_envs/``, ``assets/``)
differs between two commits, for the report's check of a table whose trials ran on
several commits.
"""
from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any, Dict, List, Optional

#: the folders whose files make the env physics (a change there may change rollouts)
PHYSICS_PATHS = ("bullet_envs", "assets")

#: the distribution this package is installed as (pyproject.toml)
DISTRIBUTION = "bullet-misc"

_ROOT = Path(__file__).resolve().parents[2]


def _git(args: List[str], cwd: Path, timeout: float = 10.0) -> Optional[str]:
    try:
        out = subprocess.run(["git", *args], cwd=str(cwd), capture_output=True, text=True,
                             timeout=timeout, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def package_version() -> Optional[str]:
    try:
        from importlib.metadata import PackageNotFoundError, version
    except ImportError:  # pragma: no cover
        return None
    try:
        return version(DISTRIBUTION)
    except PackageNotFoundError:
        try:
            import bullet_envs

            return str(getattr(bullet_envs, "__version__", None) or "") or None
        except ImportError:  # pragma: no cover
            return None


def checkout_root(root: Optional[Path] = None) -> Optional[Path]:
    """The git checkout this package lives in (its top level is the folder above
    ``misc/``), or None."""
    root = Path(root or _ROOT).resolve()
    top = _git(["rev-parse", "--show-toplevel"], root)
    if top is None or Path(top.strip()).resolve() != root:
        return None
    return root


def code_version(root: Optional[Path] = None) -> Dict[str, Any]:
    """``{"commit", "dirty", "dirty_physics", "dirty_paths", "version", "source"}``.

    In a checkout: ``commit`` is ``git rev-parse HEAD``, ``dirty`` whether tracked files
    differ from it (untracked files do not count), ``dirty_physics`` whether any of those
    are under :data:`PHYSICS_PATHS`, ``dirty_paths`` the first 20 of them; ``source``
    "git". Elsewhere ``commit`` and the dirty flags are None and ``source`` is "package"
    (``version`` is the installed package's either way)."""
    out: Dict[str, Any] = {"commit": None, "dirty": None, "dirty_physics": None,
                           "dirty_paths": [], "version": package_version(),
                           "source": "package"}
    top = checkout_root(root)
    if top is None:
        return out
    head = _git(["rev-parse", "HEAD"], top)
    if head is None:
        return out
    status = _git(["status", "--porcelain", "--untracked-files=no"], top)
    paths = [] if status is None else [line[3:].strip() for line in status.splitlines()
                                         if line.strip()]
    out.update(commit=head.strip(), source="git",
               dirty=None if status is None else bool(paths),
               dirty_physics=None if status is None else any(
                   p.split("/", 1)[0] in PHYSICS_PATHS for p in paths),
               dirty_paths=paths[:20])
    return out


def physics_changed(a: str, b: str, root: Optional[Path] = None) -> Optional[bool]:
    """Whether :data:`PHYSICS_PATHS` differ between commits ``a`` and ``b`` (None when it
    cannot be told: no checkout, or a commit it does not hold)."""
    if a == b:
        return False
    top = checkout_root(root)
    if top is None:
        return None
    try:
        out = subprocess.run(["git", "diff", "--quiet", a, b, "--", *PHYSICS_PATHS],
                             cwd=str(top), capture_output=True, timeout=30, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return {0: False, 1: True}.get(out.returncode)


def short(commit: Optional[str]) -> str:
    return commit[:7] if commit else "-"


__all__ = ["code_version", "physics_changed", "package_version", "checkout_root",
           "PHYSICS_PATHS", "short"]
