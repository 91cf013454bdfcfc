"""The one atomic write: whole or absent, never half, and no temporary file left behind."""

from __future__ import annotations

from pathlib import Path

import pytest

from deeperradar.hwconfig.files import atomic_path, temporary_sibling, write_atomic


def test_write_atomic_writes_text_and_bytes_and_leaves_nothing_else(tmp_path: Path) -> None:
    assert write_atomic(tmp_path / "a.json", '{"x": 1}\n') == tmp_path / "a.json"
    write_atomic(tmp_path / "b.bin", b"\x00\x01", fsync=True)
    write_atomic(tmp_path / "c.txt", "π", unique=True)
    assert (tmp_path / "a.json").read_text() == '{"x": 1}\n'
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    assert (tmp_path / "c.txt").read_text(encoding="utf-8") == "π"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.bin", "c.txt"]


def test_a_failing_writer_keeps_the_old_file_and_removes_its_temporary(tmp_path: Path) -> None:
    target = tmp_path / "state.json"
    target.write_text("old")
    with pytest.raises(RuntimeError, match="disk gone"):
        with atomic_path(target) as tmp:
            tmp.write_text("half of the ne")
            raise RuntimeError("disk gone")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]


def test_an_os_error_comes_through_and_names_nothing(tmp_path: Path) -> None:
    target = tmp_path / "frame.bin"
    temporary_sibling(target).mkdir()  # the temporary name is taken: the write must fail
    with pytest.raises(OSError):
        write_atomic(target, b"data")
    assert not target.exists()


def test_unique_temporaries_differ_so_two_writers_never_share_one(tmp_path: Path) -> None:
    target = tmp_path / "cache.npz"
    assert temporary_sibling(target) == tmp_path / ".cache.npz.part"
    a, b = temporary_sibling(target, unique=True), temporary_sibling(target, unique=True)
    assert a != b and a.name.startswith(".cache.npz.") and a.name.endswith(".part")
