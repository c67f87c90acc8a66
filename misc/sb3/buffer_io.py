"""SB3 replay buffers to and from ``.npz`` without pickle: the filled part of every numeric
array the buffer holds (observations, actions, rewards, dones, timeouts, the episode
bookkeeping of HER / MISC buffers, episode priorities), plus ``pos`` and ``full``.

Loading writes the arrays into a buffer freshly built with the same settings (the one a
model rebuilt from its config owns); their shapes and dtypes must match, else ValueError.
Object arrays (HER's per-transition ``infos`` dicts) are not stored: they come back empty,
which the goal-conditioned envs here ignore in ``compute_reward``. Caches keyed on the
buffer's contents are dropped.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Iterator, Tuple

import numpy as np

from misc.core.fsio import atomic_open, check_npz

FORMAT = "misc-replay-v1"
_SCALARS = ("pos", "full", "_add_count")
_CACHES = ("_ep_cache", "_probs_cache")


def _arrays(buffer) -> Iterator[Tuple[str, np.ndarray]]:
    """``(name, array)`` of the buffer's numeric arrays; dict attributes as ``attr/key``."""
    for name, value in vars(buffer).items():
        if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
            yield name, value
        elif isinstance(value, dict) and value and all(isinstance(v, np.ndarray) for v in value.values()):
            for key, arr in value.items():
                if arr.dtype.kind in "biuf":
                    yield f"{name}/{key}", arr


def _filled(buffer) -> int:
    return int(buffer.buffer_size) if bool(getattr(buffer, "full", False)) else int(buffer.pos)


def filled_nbytes(buffer) -> int:
    n, size = _filled(buffer), int(buffer.buffer_size)
    return sum(a[:n].nbytes if a.shape[:1] == (size,) else a.nbytes for _, a in _arrays(buffer))


def save_buffer(buffer, path) -> Path:
    """Write the filled part of ``buffer`` to ``path`` (.npz, atomically)."""
    path = Path(path)
    n, size = _filled(buffer), int(buffer.buffer_size)
    out: Dict[str, np.ndarray] = {"__format__": np.array(FORMAT),
                                  "__buffer_size__": np.array(size, np.int64)}
    for name, arr in _arrays(buffer):
        out[name] = arr[:n] if arr.shape[:1] == (size,) else arr
    for name in _SCALARS:
        if hasattr(buffer, name):
            out[f"__scalar__/{name}"] = np.array(getattr(buffer, name))
    with atomic_open(path) as f:
        np.savez(f, **out)
    return path


def load_buffer(buffer, path) -> None:
    """Fill ``buffer`` (built with the saving buffer's settings) from ``path``."""
    path = Path(path)
    # sizes from the arrays' headers, before any is read: none may exceed this buffer's
    targets = dict(_arrays(buffer))
    check_npz(path, {name: a.nbytes for name, a in targets.items()}, "replay buffer")
    try:
        z = np.load(path, allow_pickle=False)
    except ValueError as e:
        raise ValueError(f"replay buffer file {path} holds pickled objects; refused ({e})") from None
    except (OSError, EOFError) as e:
        raise ValueError(f"corrupt replay buffer file {path} ({type(e).__name__}: {e})") from None
    with z:
        try:
            if str(z["__format__"]) != FORMAT:
                raise ValueError(f"{path} is not a replay buffer file (format {FORMAT!r})")
            size = int(z["__buffer_size__"])
            saved = {k: z[k] for k in z.files if not k.startswith("__")}
            scalars = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith("__scalar__/")}
        except (KeyError, ValueError, OSError, EOFError) as e:
            if isinstance(e, ValueError) and "replay buffer file" in str(e):
                raise
            if "allow_pickle" in str(e):
                raise ValueError(f"replay buffer file {path} holds pickled objects; "
                                 "refused") from None
            raise ValueError(f"corrupt replay buffer file {path} ({type(e).__name__}: {e})") from None
    if size != int(buffer.buffer_size):
        raise ValueError(f"replay buffer {path} holds a buffer of size {size:,}; this run's has "
                         f"{int(buffer.buffer_size):,} (buffer_size differs)")
    targets = dict(_arrays(buffer))
    missing = sorted(set(targets) - set(saved))
    extra = sorted(set(saved) - set(targets))
    if missing or extra:
        raise ValueError(f"replay buffer {path} does not fit this run's buffer "
                         f"({type(buffer).__name__}): missing {missing or 'none'}, "
                         f"unexpected {extra or 'none'}")
    for name, arr in saved.items():
        dst = targets[name]
        full_rows = dst.shape[:1] == (size,)
        if arr.dtype != dst.dtype or arr.shape[1:] != dst.shape[1:] or (
                not full_rows and arr.shape != dst.shape) or (full_rows and len(arr) > size):
            raise ValueError(f"replay buffer {path}: array {name} is {arr.dtype}{arr.shape}, "
                             f"this run's is {dst.dtype}{dst.shape}")
        if full_rows:
            dst[:len(arr)] = arr
        else:
            dst[...] = arr
    for name, value in scalars.items():
        if name in _SCALARS and hasattr(buffer, name):
            setattr(buffer, name, type(getattr(buffer, name))(value.item()))
    for name in _CACHES:
        if hasattr(buffer, name):
            setattr(buffer, name, None)


__all__ = ["save_buffer", "load_buffer", "filled_nbytes"]
