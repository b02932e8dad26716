"""SIGINT and SIGTERM, the two signals that stop the command line and the service.

Both hand these signals to a handler of their own for a while and then put back the handlers
they found (:func:`handling`). Before the command line has loaded the code that handles a stop
(its imports take seconds), :func:`exit_now` ends the process with the same one line a stop
gets later.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from collections.abc import Callable, Iterable, Iterator
from types import FrameType
from typing import Any

__all__ = ["STOP_SIGNALS", "exit_now", "handling", "stop_line"]

STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)
"""The signals that stop a command or the service: Ctrl-C, and ``kill`` or a supervisor."""

_WHAT = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated"}

Handler = Callable[[int, FrameType | None], Any] | int | signal.Handlers
"""What :func:`signal.signal` accepts: a function of (signal number, frame), SIG_DFL or SIG_IGN."""


def stop_line(signum: int) -> str:
    """The one line a stop by ``signum`` is reported with, e.g. ``error: interrupted (SIGINT)``."""
    return f"error: {_WHAT.get(signal.Signals(signum), 'stopped')} ({signal.Signals(signum).name})"


@contextlib.contextmanager
def handling(handler: Handler, signums: Iterable[int] = STOP_SIGNALS) -> Iterator[bool]:
    """``handler`` handles each of ``signums`` while the block runs; the handlers found come back after it.

    A signal the process ignores stays ignored (a command started with ``nohup``, in the
    background of a non-interactive shell or by a supervisor that ignores SIGINT is not to be
    stopped by it), and one whose handler was set outside Python (:func:`signal.getsignal`
    gives None, so it could not be put back) is left to that handler. Handlers belong to the
    main thread: in any other thread nothing changes. Yields whether any handler was set.
    """
    previous: dict[int, Any] = {}
    try:
        for signum in signums:
            found = signal.getsignal(signum)
            if found is not None and found is not signal.SIG_IGN:
                previous[signum] = signal.signal(signum, handler)
    except ValueError:  # not the main thread (signal.signal refuses before changing anything)
        yield False
        return
    try:
        yield bool(previous)
    finally:
        for signum, found in previous.items():
            signal.signal(signum, found)


def exit_now(signum: int, frame: FrameType | None) -> None:
    """Signal handler that ends the process at once with :func:`stop_line` and exit code 128 + ``signum``.

    For the time before a program's own handling is installed, when there is nothing to clean
    up. It does not raise: an exception raised while a C extension loads comes out as an
    ``ImportError`` with a traceback, and a library's bare ``except`` around an optional import
    would swallow it and let the command run on.
    """
    for stream in (sys.stdout, sys.stderr):  # what was printed before the signal still goes out
        with contextlib.suppress(Exception):  # None without a console; a flush the signal interrupted
            stream.flush()
    with contextlib.suppress(OSError):  # stderr closed
        os.write(2, (stop_line(signum) + "\n").encode())
    os._exit(128 + signum)
