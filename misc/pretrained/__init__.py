"""Pretrained agents shipped with the package: ``misc video pretrained:NAME``,
``misc eval pretrained:NAME``, or :func:`load` in Python.

Each agent is a run directory exactly as ``misc train`` writes it (``config.yaml`` and one
checkpoint: the policy, its observation normaliser and the run's estimator), so it is
loaded like any run: weights with ``torch.load(weights_only=True)``, JSON, and an SB3 zip
whose parameter files alone are read (no pickle, no code from the files). ``manifest.json``
says, per agent, what it is (``env_id``: the id to make its env with), the command that
trained it, the code and physics it was trained on (``physics_version``), and the figure
recorded for it (the metric, over which episodes), so that ``misc eval pretrained:NAME``
can print its figure beside the recorded one.

    from misc.pretrained import load
    run = load("playground-nav-misc")       # a misc.run.runs.LoadedRun
    env = run.make_env()
    obs, _ = env.reset(seed=0)
    action = run.predict(obs)
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

PREFIX = "pretrained:"
ROOT = Path(__file__).resolve().parent
MANIFEST = ROOT / "manifest.json"


@dataclass(frozen=True)
class Pretrained:
    name: str
    path: Path
    env_id: str
    what: str
    command: str
    trained_on: str
    recorded: Dict[str, Any]
    #: the physics version it was trained on (docs/envs.md; its config.yaml says the same)
    physics_version: Optional[int] = None


def _manifest() -> Dict[str, Dict[str, Any]]:
    return json.loads(MANIFEST.read_text())


def names() -> Tuple[str, ...]:
    """The names of the shipped agents."""
    return tuple(sorted(_manifest()))


def get(name: str) -> Pretrained:
    """The agent ``name`` (ValueError listing the names for an unknown one)."""
    entries = _manifest()
    if name not in entries:
        raise ValueError(f"unknown pretrained agent {name!r}; choose one of "
                         f"{', '.join(sorted(entries))}")
    e = entries[name]
    return Pretrained(name=name, path=ROOT / name, env_id=e["env_id"], what=e["what"],
                      command=e["command"], trained_on=e["trained_on"],
                      recorded=dict(e["recorded"]), physics_version=e.get("physics_version"))


def is_pretrained(arg) -> bool:
    return isinstance(arg, str) and arg.startswith(PREFIX)


def resolve(arg: str) -> Path:
    """``pretrained:NAME`` -> the agent's run directory; any other string -> itself."""
    if is_pretrained(arg):
        return get(arg[len(PREFIX):]).path
    return Path(arg)


def load(name: str, device: str = "cpu"):
    """The agent ``name`` loaded for inference (:func:`misc.run.runs.load_run`)."""
    from misc.run.runs import load_run

    return load_run(get(name).path, device=device)


__all__ = ["PREFIX", "Pretrained", "names", "get", "is_pretrained", "resolve", "load"]
