"""Atomic file writes: the new bytes or the old file, never a temporary left behind."""

from __future__ import annotations

from pathlib import Path

import pytest

from affordgrasp.io.files import atomic_write, atomic_write_bytes


def test_atomic_write_bytes_replaces_the_file(tmp_path: Path) -> None:
    target = tmp_path / "out.bin"
    atomic_write_bytes(target, b"old")
    atomic_write_bytes(target, b"new \x00 bytes")
    assert target.read_bytes() == b"new \x00 bytes"
    assert [path.name for path in tmp_path.iterdir()] == ["out.bin"]


def test_a_failed_write_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "out.bin"
    atomic_write_bytes(target, b"old")

    def fail(stream) -> None:
        stream.write(b"half")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError, match="interrupted"):
        atomic_write(target, fail)
    assert target.read_bytes() == b"old"
    assert [path.name for path in tmp_path.iterdir()] == ["out.bin"]


def test_a_missing_folder_raises_oserror(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        atomic_write_bytes(tmp_path / "missing" / "out.bin", b"data")
