"""Atomic file writes (the new bytes or the old file, never a temporary left behind) and the user cache."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from affordgrasp.errors import OutputError
from affordgrasp.io.files import atomic_write, atomic_write_bytes, make_dirs, user_cache_dir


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


def test_a_missing_folder_raises_the_output_error(tmp_path: Path) -> None:
    target = tmp_path / "missing" / "out.bin"
    with pytest.raises(OutputError, match="cannot write .*out.bin: No such file or directory") as caught:
        atomic_write_bytes(target, b"data")
    assert isinstance(caught.value, OSError) and caught.value.errno == errno.ENOENT
    assert caught.value.filename == str(target)


def test_make_dirs_creates_parents_and_names_a_folder_it_cannot_make(tmp_path: Path) -> None:
    nested = tmp_path / "a" / "b"
    assert make_dirs(nested) == nested and nested.is_dir()
    assert make_dirs(nested) == nested  # already there
    with pytest.raises(OutputError, match="cannot create the folder .*b: File exists"):
        make_dirs(nested, exist_ok=False)
    (tmp_path / "file").write_bytes(b"")
    with pytest.raises(OutputError, match="cannot create the folder .*file/c: Not a directory"):
        make_dirs(tmp_path / "file" / "c")


def test_the_user_cache_follows_its_variable_then_xdg_then_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AFFORDGRASP_CACHE_DIR", str(tmp_path / "own"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert user_cache_dir() == tmp_path / "own"
    monkeypatch.delenv("AFFORDGRASP_CACHE_DIR")
    assert user_cache_dir() == tmp_path / "xdg" / "affordgrasp"
    monkeypatch.setenv("XDG_CACHE_HOME", "")  # empty counts as unset, as the convention says
    assert user_cache_dir() == tmp_path / "home" / ".cache" / "affordgrasp"
    assert not (tmp_path / "home").exists()  # named, not created


def test_without_a_home_folder_there_is_no_user_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("AFFORDGRASP_CACHE_DIR", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)

    def no_home() -> Path:
        raise RuntimeError("Could not determine home directory.")

    monkeypatch.setattr(Path, "home", staticmethod(no_home))
    assert user_cache_dir() is None
