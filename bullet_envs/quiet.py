"""Silence PyBullet's C-level chatter: the ``pybullet build time`` banner printed when the
module is imported, the EGL plugin's driver report when it loads, and the lines
``URDF_MERGE_FIXED_LINKS`` prints per merged link. None of it goes through Python's
``sys.stdout``/``sys.stderr``, so the only way to hide it is to point the process's file
descriptors 1 and 2 at ``/dev/null`` around the C call.

Set ``BULLET_ENVS_VERBOSE=1`` to let all of it through (to debug an EGL set-up, say).

The redirection is process-wide for the duration of the block: output that another
thread writes to the same descriptor meanwhile is lost. Python-level output is not: the
Python streams are flushed before and their later writes reach the real descriptors.
"""
from __future__ import annotations

import ctypes
import os
import sys
from contextlib import contextmanager
from typing import Iterator, Sequence

try:
    _libc = ctypes.CDLL(None)
except OSError:  # pragma: no cover - non-POSIX
    _libc = None

VERBOSE_ENV = "BULLET_ENVS_VERBOSE"


def _flush_python_streams() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError, AttributeError):  # closed or odd replacement streams
            pass


def _flush_c_streams() -> None:
    if _libc is not None:
        try:
            _libc.fflush(None)  # C stdio buffers (full buffering when fd 1 is not a tty)
        except Exception:  # pragma: no cover - libc without fflush
            pass


@contextmanager
def quiet_fds(fds: Sequence[int] = (1,)) -> Iterator[None]:
    """Redirect the given file descriptors to ``/dev/null`` for the block and restore them
    afterwards (also when the block raises). A descriptor that is not open is left alone;
    with ``BULLET_ENVS_VERBOSE=1`` nothing is redirected."""
    if os.environ.get(VERBOSE_ENV, "") not in ("", "0"):
        yield
        return
    _flush_python_streams()
    _flush_c_streams()  # earlier C output goes where it was meant to go
    saved = []
    devnull = None
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        for fd in fds:
            try:
                copy = os.dup(fd)
            except OSError:  # fd not open: nothing to silence
                continue
            saved.append((fd, copy))
            os.dup2(devnull, fd)
    except OSError:  # no /dev/null, or dup2 failed: undo what was done and go on loudly
        for fd, copy in reversed(saved):
            os.dup2(copy, fd)
            os.close(copy)
        saved = []
    try:
        yield
    finally:
        if saved:
            _flush_c_streams()  # what C buffered inside the block goes to /dev/null
        for fd, copy in reversed(saved):
            try:
                os.dup2(copy, fd)
            finally:
                os.close(copy)
        if devnull is not None:
            os.close(devnull)


def quiet_stdout():
    """Silence C-level stdout (file descriptor 1) for the block."""
    return quiet_fds((1,))


def quiet_output():
    """Silence C-level stdout and stderr (file descriptors 1 and 2) for the block."""
    return quiet_fds((1, 2))
