"""File writing that never leaves a half-written file behind, and where the library keeps its cache."""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write", "atomic_write_bytes", "user_cache_dir"]


def atomic_write(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """Write through a temporary file in the target's directory, then rename it into place.

    A reader sees either the old file or the complete new one; a failure (or an interrupt)
    leaves no temporary file behind.
    """
    temp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    # os.open with mode 0o666 lets the umask decide permissions, as a plain open() would.
    fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp, path)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through :func:`atomic_write`."""
    atomic_write(path, lambda stream: stream.write(data))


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
