"""misc.core.fsio.atomic_open: a whole new file or the old one, never a torn one."""
import pytest

from misc.core.fsio import atomic_open


def test_replaces_on_success_and_keeps_the_old_file_on_error(tmp_path):
    p = tmp_path / "sub" / "state.bin"
    with atomic_open(p) as f:
        f.write(b"first")
    assert p.read_bytes() == b"first"
    with pytest.raises(RuntimeError, match="killed"):
        with atomic_open(p) as f:
            f.write(b"sec")
            raise RuntimeError("killed mid-write")
    assert p.read_bytes() == b"first"
    assert sorted(x.name for x in p.parent.iterdir()) == ["state.bin"]   # no temp file left
    with atomic_open(p, "w", newline="") as f:
        f.write("a,b\r\n")
    assert p.read_bytes() == b"a,b\r\n"


def test_refuses_modes_that_are_not_whole_file_writes(tmp_path):
    for mode in ("a", "r", "ab", "w+"):
        with pytest.raises(ValueError, match="mode"):
            with atomic_open(tmp_path / "x", mode):
                pass
    assert not any(tmp_path.iterdir())
