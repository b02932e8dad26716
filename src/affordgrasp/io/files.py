"""File writing that never leaves a half-written file behind, and where the library keeps its cache."""

from __future__ import annotations

import errno
import os
import secrets
import stat
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from affordgrasp.errors import AffordGraspError, OutputError

__all__ = ["atomic_write", "atomic_write_bytes", "check_writable", "make_dirs", "user_cache_dir", "writable_target"]


def atomic_write(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """Write through a temporary file in the target's directory, then rename it into place.

    A reader sees either the old file or the complete new one; a failure (or an interrupt)
    leaves no temporary file behind. A symbolic link is written through: the file it points
    to is replaced, the link stays.

    Raises
    ------
    OutputError
        The file could not be written (missing or read-only folder, full disk, ...), or it
        exists and is read-only (no write permission for anyone: replacing it would undo that).
    """
    target = writable_target(Path(path))
    temp = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
    try:
        # os.open with mode 0o666 lets the umask decide permissions, as a plain open() would.
        fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as exc:
        raise _output_error(target, exc) from None
    try:
        with os.fdopen(fd, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        _keep_mode(target, temp)
        os.replace(temp, target)
    except BaseException as exc:
        temp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and not isinstance(exc, AffordGraspError):
            raise _output_error(target, exc) from None
        raise


def writable_target(path: Path) -> Path:
    """The file a write to ``path`` replaces: ``path``, or the end of its chain of links.

    Raises
    ------
    OutputError
        ``path`` is a folder, or an existing read-only file.
    """
    target = Path(os.path.realpath(path)) if path.is_symlink() else path
    if target.is_dir():
        raise OutputError(f"cannot write {path}: it is a folder, expected a file", filename=str(path))
    try:
        mode = target.stat().st_mode
    except OSError:  # absent (or unreadable): the write itself will tell
        return target
    # A file nobody may write is one its owner meant to keep as it is, whoever runs this (root
    # passes every access check, so the bits are read rather than asked of os.access).
    if stat.S_ISREG(mode) and (not mode & 0o222 or not os.access(target, os.W_OK)):
        raise OutputError(f"cannot write {path}: the file is read-only", errno=errno.EACCES,
                          strerror="Permission denied", filename=str(path))
    return target


def check_writable(path: Path) -> None:
    """Fail now, as a later :func:`atomic_write` of ``path`` would, rather than after the work.

    Creates and removes a temporary file beside the target (so a missing, read-only or
    special folder is found), and refuses a read-only target. Nothing is left behind.

    Raises
    ------
    OutputError
        ``path`` could not be written.
    """
    target = writable_target(Path(path))
    temp = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
    try:
        fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as exc:
        raise _output_error(target, exc) from None
    os.close(fd)
    temp.unlink(missing_ok=True)


def _keep_mode(target: Path, temp: Path) -> None:
    """Give the new file the permissions of the one it replaces (a rename would drop them)."""
    try:
        mode = stat.S_IMODE(target.stat().st_mode)
    except FileNotFoundError:
        return
    os.chmod(temp, mode)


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
