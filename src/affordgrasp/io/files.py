"""File writing that never leaves a half-written file behind, and where the library keeps its cache."""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from affordgrasp.errors import AffordGraspError, OutputError

__all__ = ["atomic_write", "atomic_write_bytes", "make_dirs", "user_cache_dir"]


def atomic_write(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """Write through a temporary file in the target's directory, then rename it into place.

    A reader sees either the old file or the complete new one; a failure (or an interrupt)
    leaves no temporary file behind.

    Raises
    ------
    OutputError
        The file could not be written (missing or read-only folder, full disk, ...).
    """
    temp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    try:
        # os.open with mode 0o666 lets the umask decide permissions, as a plain open() would.
        fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as exc:
        raise _output_error(path, exc) from None
    try:
        with os.fdopen(fd, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp, path)
    except BaseException as exc:
        temp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and not isinstance(exc, AffordGraspError):
            raise _output_error(path, exc) from None
        raise


def _output_error(path: Path, exc: OSError) -> OutputError:
    return OutputError(f"cannot write {path}: {exc.strerror or exc}", errno=exc.errno, strerror=exc.strerror,
                       filename=str(path))


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through :func:`atomic_write`."""
    atomic_write(path, lambda stream: stream.write(data))


def make_dirs(path: Path, *, exist_ok: bool = True) -> Path:
    """Create the folder ``path`` and its parents; return ``path``.

    Raises
    ------
    OutputError
        The folder could not be created (a parent is a file, read-only, ...), or it exists
        and ``exist_ok`` is False.
    """
    try:
        path.mkdir(parents=True, exist_ok=exist_ok)
    except OSError as exc:
        raise OutputError(f"cannot create the folder {path}: {exc.strerror or exc}", errno=exc.errno,
                          strerror=exc.strerror, filename=str(path)) from None
    return path


def user_cache_dir() -> Path | None:
    """The folder for files the library derives once per machine and keeps.

    ``$AFFORDGRASP_CACHE_DIR`` if set, else ``affordgrasp`` in ``$XDG_CACHE_HOME`` (by default
    ``~/.cache``), as the XDG base-directory convention has it. It is not created here. None
    when neither variable is set and the process has no home folder (a service account
    without ``$HOME`` or a passwd entry, as in some containers).
    """
    chosen = os.environ.get("AFFORDGRASP_CACHE_DIR")
    if chosen:
        return Path(chosen)
    base = os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = str(Path.home() / ".cache")
        except RuntimeError:  # what pathlib raises when no home folder can be found
            return None
    return Path(base) / "affordgrasp"
