"""Atomic file writes: a run that is killed mid-write leaves the old file or the new one,
never a torn one. Temporary files and folders get unpredictable names, created with
``O_EXCL`` (:func:`tempfile.mkstemp` / :func:`tempfile.mkdtemp`) beside their target, so
that a symlink planted under a guessable name is never written through."""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Dict, Iterator, Tuple, Union

__all__ = ["atomic_open", "atomic_write_text", "leftovers", "temp_file_beside",
           "temp_dir_in", "default_mode", "npz_headers", "check_npz"]


def _umask() -> int:
    try:  # Linux: read it without changing it (os.umask would, for every thread)
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def default_mode(directory: bool = False) -> int:
    """The permissions ``open`` / ``mkdir`` would give a new file / folder (0o666 / 0o777
    less the umask); mkstemp and mkdtemp give 0o600 / 0o700."""
    return (0o777 if directory else 0o666) & ~_umask()


def temp_file_beside(path: Union[str, Path], suffix: str = "") -> Tuple[int, Path]:
    """``(fd, temp path)``: a new file ``.NAME.tmpXXXXXXXX[suffix]`` in ``path``'s folder,
    created exclusively (never an existing file or symlink), with the usual permissions."""
    path = Path(path)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.tmp", suffix=suffix, dir=path.parent)
    try:
        os.fchmod(fd, default_mode())
    except OSError:
        pass
    return fd, Path(name)


def temp_dir_in(parent: Union[str, Path], prefix: str) -> Path:
    """A new folder ``PREFIXXXXXXXXX`` in ``parent``, created exclusively, with the usual
    permissions."""
    d = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    try:
        os.chmod(d, default_mode(directory=True))
    except OSError:
        pass
    return d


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
    fd, tmp = temp_file_beside(path)
    try:
        try:
            f = os.fdopen(fd, mode, **open_kw)
        except BaseException:
            os.close(fd)
            raise
        with f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            tmp.unlink()


def atomic_write_text(path: Union[str, Path], text: str) -> Path:
    """Write ``text`` to ``path`` with :func:`atomic_open`."""
    with atomic_open(path, "w") as f:
        f.write(text)
    return Path(path)


def leftovers(path: Union[str, Path]) -> list:
    """The temp files that a process killed inside :func:`atomic_open` of ``path`` left
    beside it (normally none: a clean exit or an exception removes its own)."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    return sorted(path.parent.glob(f".{path.name}.tmp*"))


def npz_headers(path: Union[str, Path]) -> Dict[str, Tuple[tuple, Any]]:
    """``{array name: (shape, dtype)}`` of an ``.npz`` file from the ``.npy`` headers of
    its members, without reading (decompressing) any array data. ValueError for a file
    that is not an npz, a member that is not an ``.npy`` array, or a bad header."""
    import zipfile

    import numpy as np

    path = Path(path)
    out: Dict[str, Tuple[tuple, Any]] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy") or info.filename[:-4] in out:
                    raise ValueError(f"member {info.filename!r} is not an array")
                with zf.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                            else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read(f)
                out[info.filename[:-4]] = (tuple(int(n) for n in shape), dtype)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError) as e:
        raise ValueError(f"{path} is not a valid .npz file ({type(e).__name__}: "
                         f"{' '.join(str(e).split())[:200]})") from None
    return out


def check_npz(path: Union[str, Path], limits: Dict[str, int], what: str,
              max_other_bytes: int = 4096) -> Dict[str, Tuple[tuple, Any]]:
    """The headers of ``path`` (:func:`npz_headers`) after checking, before anything is
    read, that each array named in ``limits`` takes at most that many bytes and every
    other one at most ``max_other_bytes``; object arrays are refused (pickles). Returns the
    headers; ValueError naming the array otherwise."""
    try:
        heads = npz_headers(path)
    except ValueError as e:
        raise ValueError(f"corrupt {what} file {path}: {str(e).replace(f'{path} ', '', 1)}") \
            from None
    for name, (shape, dtype) in heads.items():
        if dtype.hasobject:
            raise ValueError(f"{what} file {path} holds pickled objects (array {name}); refused")
        n = 1
        for d in shape:
            n *= d
        nbytes = n * dtype.itemsize
        cap = limits.get(name, max_other_bytes)
        if nbytes > cap:
            raise ValueError(f"{what} file {path}: array {name} {dtype}{shape} takes "
                             f"{nbytes:,} bytes, more than this run's buffer holds "
                             f"({cap:,}); refused before reading it")
    return heads
