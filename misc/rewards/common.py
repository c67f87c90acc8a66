"""Parts the intrinsic reward methods share (misc.rewards.icm, empowerment, vime, diayn,
discern, misc_reward, misc_v): state slices by name, checked input tensors, settings
validation helpers, the record of a method's settings, saving a state dict atomically and
restoring the networks, optimiser and generator of a saved state. Moving code here changes
no behaviour and no saved-file format (tests/test_saved_estimators.py loads files written
before the move)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch import nn

from bullet_envs.layout import ObsLayout
from misc.core.fsio import atomic_open

Index = Union[slice, torch.Tensor]


# ---------------------------------------------------------------------- shared helpers
def select_state(layout: ObsLayout, names: Optional[str], what: str = "state"
                 ) -> Tuple[Optional[Tuple[str, ...]], Index, int]:
    """Parse a ``'+'``-joined list of slice names of ``layout`` (``','`` is accepted as
    well, as in objective specs); ``None`` means the whole flat state.

    Returns ``(names or None, index, size)``: ``index`` is a slice when the named fields
    are one contiguous range, else a LongTensor of positions. ValueError for a malformed
    list, an unknown name (listing the valid ones) or a repeated one."""
    if not isinstance(layout, ObsLayout):
        raise ValueError(f"{what}: needs the env's obs_layout (a bullet_envs.layout.ObsLayout), "
                         f"got {type(layout).__name__}")
    if names is None:
        return None, slice(0, layout.size), layout.size
    if not isinstance(names, str):
        raise ValueError(f"{what} must be a '+'-joined list of state names or None, got "
                         f"{type(names).__name__} {names!r}")
    parts = [p.strip() for p in names.replace(",", "+").split("+")]
    if not parts or any(not p for p in parts):
        raise ValueError(f"{what} {names!r}: empty state name; valid names: "
                         f"{', '.join(layout.names)}")
    unknown = [p for p in parts if p not in layout]
    if unknown:
        raise ValueError(f"{what} {names!r}: unknown state name(s) {', '.join(map(repr, unknown))}; "
                         f"valid names: {', '.join(layout.names)}")
    if len(set(parts)) != len(parts):
        raise ValueError(f"{what} {names!r}: a state name is repeated")
    idx = layout.indices(parts).astype(np.int64)
    if np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return tuple(parts), slice(int(idx[0]), int(idx[0]) + len(idx)), len(idx)
    return tuple(parts), torch.as_tensor(idx), len(idx)


def take(x: torch.Tensor, index: Index) -> torch.Tensor:
    """``x[..., index]`` for a slice or an index tensor (moved to ``x``'s device)."""
    if isinstance(index, slice):
        return x[..., index]
    return x.index_select(-1, index.to(x.device))


def checked(x, name: str, ndim: int, last: int, device) -> torch.Tensor:
    """``x`` as a float32 tensor on ``device`` with ``ndim`` dimensions and last size
    ``last``; ValueError for a missing input, a wrong shape, or NaN/inf entries."""
    if x is None:
        raise ValueError(f"{name} is required")
    t = torch.as_tensor(x, dtype=torch.float32, device=device)
    if t.dim() != ndim or t.shape[-1] != last:
        want = {2: "(N, {})", 3: "(B, T, {})"}[ndim].format(last)
        raise ValueError(f"{name}: expected shape {want}, got {tuple(t.shape)}")
    # one reduction instead of a boolean array; the exact check only if the sum is not
    # finite (NaN/inf propagate into it; so would an overflow of huge finite values)
    if not bool(torch.isfinite(t.sum())) and not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} contains NaN or inf")
    return t


def positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) <= 0:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def widths(value, name: str) -> Tuple[int, ...]:
    """A non-empty list of positive layer widths."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        value = (value,)
    if not isinstance(value, (list, tuple)) or not value:
        raise ValueError(f"{name} must be a non-empty list of positive widths, got {value!r}")
    return tuple(positive_int(v, f"{name} entry") for v in value)


def finite_float(value, name: str, low: Optional[float] = None, high: Optional[float] = None,
                 low_open: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or (low is not None and (v <= low if low_open else v < low)) \
            or (high is not None and v > high):
        rng = f"{'(' if low_open else '['}{low}, {high if high is not None else 'inf'}]"
        raise ValueError(f"{name} must be finite and in {rng}, got {value!r}")
    return v


def mlp(sizes: Sequence[int], activation=nn.ReLU, last_activation: bool = False) -> nn.Sequential:
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or last_activation:
            layers.append(activation())
    return nn.Sequential(*layers)


def default_chunk(device: torch.device, chunk_size: Optional[int]) -> int:
    if chunk_size is None:
        return 2048 if device.type == "cpu" else 1 << 18
    return positive_int(chunk_size, "chunk_size")


def restore_generator(gen: torch.Generator, state, fallback_seed: int) -> None:
    try:
        gen.set_state(state)
    except (RuntimeError, TypeError, ValueError):
        # e.g. a CPU generator state loaded onto CUDA: reproducible, not the same stream
        gen.manual_seed(fallback_seed)


def check_saved(state, fmt: str, mine: Dict[str, Any], what: str) -> None:
    """ValueError unless ``state`` is a state dict of format ``fmt`` whose sizes equal
    ``mine`` (naming each difference)."""
    if not isinstance(state, dict) or state.get("format") != fmt:
        got = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise ValueError(f"not a {what} state (expected format {fmt!r}, got {got!r})")
    norm = lambda v: [norm(x) for x in v] if isinstance(v, (list, tuple)) else v  # noqa: E731
    diffs = [f"{k}: saved {state.get(k)!r}, this one {v!r}" for k, v in mine.items()
             if norm(state.get(k)) != norm(v)]
    if diffs:
        raise ValueError(f"saved {what} does not fit this one: " + "; ".join(diffs))


def checked_transitions(obs, next_obs, actions, obs_dim: int, action_dim: int, device,
                        label: str) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(obs, next_obs, actions)`` checked (:func:`checked`) and of one length; ``label``
    names the method in the error for missing actions."""
    o = checked(obs, "obs", 2, obs_dim, device)
    o1 = checked(next_obs, "next_obs", 2, obs_dim, device)
    if actions is None:
        raise ValueError(f"{label} needs the actions of the transitions (actions=None)")
    a = checked(actions, "actions", 2, action_dim, device)
    if not o.shape[0] == o1.shape[0] == a.shape[0]:
        raise ValueError(f"obs, next_obs and actions have different lengths: "
                         f"{o.shape[0]}, {o1.shape[0]}, {a.shape[0]}")
    return o, o1, a


def checked_episodes(trajectories, traj_actions, obs_dim: int, action_dim: int, device,
                     missing_actions: str) -> Tuple[torch.Tensor, torch.Tensor]:
    """``(trajectories (B, T+1, obs_dim), traj_actions (B, T, action_dim))`` checked, T >= 1;
    ``missing_actions`` is the error for ``traj_actions=None``."""
    tr = checked(trajectories, "trajectories", 3, obs_dim, device)
    if traj_actions is None:
        raise ValueError(missing_actions)
    acts = checked(traj_actions, "traj_actions", 3, action_dim, device)
    if tr.shape[1] < 2 or acts.shape[:2] != (tr.shape[0], tr.shape[1] - 1):
        raise ValueError(f"trajectories must be (B, T+1, {obs_dim}) with T >= 1 and "
                         f"traj_actions (B, T, {action_dim}); got {tuple(tr.shape)} "
                         f"and {tuple(acts.shape)}")
    return tr, acts


def restore_nets(est, state: Dict[str, Any], fmt: str, what: str) -> None:
    """Restore ``est.nets`` (name -> module), ``est.optimizer`` (its learning rate kept at
    ``est.lr``), ``est.n_updates`` and the generator ``est._gen`` from a state dict of
    format ``fmt`` whose sizes equal ``est._sizes()`` (ValueError naming what differs)."""
    check_saved(state, fmt, est._sizes(), what)
    for k, m in est.nets.items():
        m.load_state_dict(state["nets"][k])
    est.optimizer.load_state_dict(state["optimizer"])
    for group in est.optimizer.param_groups:
        group["lr"] = est.lr
    est.n_updates = int(state["n_updates"])
    restore_generator(est._gen, state["generator"], est.seed + est.n_updates)


def save_state(state: Dict[str, Any], path) -> Path:
    """``torch.save(state)`` to ``path`` atomically (a temp file beside it, fsync, then
    ``os.replace``); the temp file is removed on failure."""
    path = Path(path)
    with atomic_open(path) as f:
        torch.save(state, f)
    return path


class SettingsMixin:
    """``settings()``: the constructor arguments named by the class's ``SETTINGS``, as this
    object holds them (what a frozen copy must match, misc.run.intrinsic.load_run_estimator)."""

    SETTINGS: Tuple[str, ...] = ()

    def settings(self) -> Dict[str, Any]:
        return {k: getattr(self, k) for k in self.SETTINGS}


class ObjectiveInputs:
    """Input checks of the estimators of an MI objective (MISC, MISC-v): ``self.objective``
    (:class:`misc.estimators.objective.Objective`) gives the sizes, ``self.device`` the device."""

    def _tensor(self, x, name: str, ndim: int, last: int) -> torch.Tensor:
        if x is None:
            raise ValueError(f"{name} is required for objective {self.objective.spec!r}")
        return checked(x, name, ndim, last, self.device)

    def _transition_inputs(self, obs, next_obs, actions):
        d = self.objective.obs_dim
        o = self._tensor(obs, "obs", 2, d)
        o1 = self._tensor(next_obs, "next_obs", 2, d)
        if o.shape[0] != o1.shape[0]:
            raise ValueError(f"obs and next_obs have different lengths: {o.shape[0]} vs {o1.shape[0]}")
        a = None
        if self.objective.uses_action:
            a = self._tensor(actions, "actions", 2, self.objective.action_dim)
            if a.shape[0] != o.shape[0]:
                raise ValueError(f"actions have {a.shape[0]} rows, obs {o.shape[0]}")
        return o, o1, a


__all__ = ["Index", "select_state", "take", "checked", "positive_int", "widths",
           "finite_float", "mlp", "default_chunk", "restore_generator", "check_saved",
           "checked_transitions", "checked_episodes", "restore_nets", "save_state",
           "SettingsMixin", "ObjectiveInputs"]
