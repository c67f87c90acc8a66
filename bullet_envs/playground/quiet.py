"""Silence C-level stdout while PyBullet loads URDFs (``URDF_MERGE_FIXED_LINKS`` prints a
line per merged link from C code, which would flood logs with one block per env)."""
from __future__ import annotations

import ctypes
import os
import sys
from contextlib import contextmanager

try:
    _libc = ctypes.CDLL(None)
except OSError:  # pragma: no cover - non-POSIX
    _libc = None


@contextmanager
def quiet_stdout():
    """Redirect file descriptor 1 to /dev/null for the duration of the block."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):  # no usable fd 1: nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        if _libc is not None:
            _libc.fflush(None)
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
