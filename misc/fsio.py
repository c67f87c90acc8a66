"""Atomic file writes: a run that is killed mid-write leaves the old file or the new one,
never a torn one."""
from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator, Union

__all__ = ["atomic_open", "leftovers"]


@contextmanager
def atomic_open(path: Union[str, Path], mode: str = "wb", **open_kw) -> Iterator[IO]:
    """Open a temp file beside ``path`` for writing; on a clean exit it is flushed, fsynced
    and renamed over ``path`` (``os.replace``), on an exception it is removed and ``path``
    is left as it was. Creates the parent folder. ``mode``: "w" or "wb" (plus text-mode
    keywords such as ``newline``)."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes whole files: mode 'w' or 'wb', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, mode, **open_kw) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def leftovers(path: Union[str, Path]) -> list:
    """The temp files that a process killed inside :func:`atomic_open` of ``path`` left
    beside it (normally none: a clean exit or an exception removes its own)."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    return sorted(path.parent.glob(f".{path.name}.tmp*"))
