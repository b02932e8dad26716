"""Root typer application; each command group lives in its own module and registers here."""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import sys
import threading
import traceback
from collections.abc import Iterator
from types import FrameType
from typing import Any

import typer
from typer.core import TyperGroup

from affordgrasp import __version__
from affordgrasp._signals import handling, stop_line

DEBUG_ENV = "AFFORDGRASP_DEBUG"
"""Set to 1 (as ``--debug`` does) for the traceback of every error."""


class Stopped(BaseException):
    """SIGINT or SIGTERM while a command ran.

    A ``BaseException``, like ``KeyboardInterrupt``, so that ``except Exception`` in the
    library does not swallow it and every ``finally`` between the signal and the CLI's
    entry point runs: temporary files and folders are removed on the way out.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


_received: list[int] = []  # the signals received while the command ran


def _raise_stopped(signum: int, frame: FrameType | None) -> None:
    _received.append(signum)
    raise Stopped(signum)


def stop_received() -> Stopped | None:
    """The stop to report if a signal arrived while the command ran, else None.

    Code between the signal and the command line may turn :class:`Stopped` into an error of its
    own (a C extension interrupted while it loads raises ImportError; a batch reports it as a
    failed item): whatever error follows a signal is reported as the signal.
    """
    return Stopped(_received[0]) if _received else None


@contextlib.contextmanager
def _signals_raise() -> Iterator[None]:
    """SIGTERM (by default an exit that runs no cleanup) and SIGINT raise :class:`Stopped` in the
    main thread while the command runs; the previous handlers come back afterwards (an ignored
    signal stays ignored; a command run from another thread leaves signals alone)."""
    _received.clear()
    previous_hook = sys.unraisablehook
    sys.unraisablehook = functools.partial(_stop_again, previous_hook)
    try:
        with handling(_raise_stopped):
            yield
    finally:
        sys.unraisablehook = previous_hook


_REDELIVER_S = 0.01


def _stop_again(previous_hook: Any, unraisable: Any) -> None:
    """``sys.unraisablehook`` while a command runs (``previous_hook`` takes any other).

    A signal that arrives while a finalizer or a weak reference's callback runs raises
    :class:`Stopped` where Python cannot pass it on: it would print a traceback and go on as if
    nothing happened. The stop is sent again a moment later instead, from another thread (the
    handler still runs in the main thread, by then most likely outside the callback; if not,
    this repeats).
    """
    stop = unraisable.exc_value
    if isinstance(stop, Stopped):
        timer = threading.Timer(_REDELIVER_S, os.kill, (os.getpid(), stop.signum))
        timer.daemon = True
        timer.start()
        return
    previous_hook(unraisable)


def debugging() -> bool:
    """Whether ``--debug`` (or ``AFFORDGRASP_DEBUG=1``) asks for tracebacks."""
    return os.environ.get(DEBUG_ENV, "").strip().lower() in ("1", "true", "yes", "on")


class _OneLineErrors(TyperGroup):
    """Every way a command can end badly as one line on stderr (``error: ...``).

    Usage errors keep click's exit code 2; a signal exits with 128 + its number, after the
    command's cleanup has run; any exception the command did not turn into an error of its
    own is the last case, with exit code 4 (``affordgrasp.cli._common.EXIT_FAILED``), and its
    traceback is printed only with ``--debug``.
    """

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        debug_before = os.environ.get(DEBUG_ENV)
        try:
            with _signals_raise():
                code = self._main(*args, **kwargs)
        finally:  # --debug sets the variable for this run only (CliRunner runs many in one process)
            if debug_before is None:
                os.environ.pop(DEBUG_ENV, None)
            else:
                os.environ[DEBUG_ENV] = debug_before
        sys.exit(code)

    def _main(self, *args: Any, **kwargs: Any) -> int:
        from affordgrasp.cli._common import error_line, exit_code

        try:
            code = super().main(*args, standalone_mode=False, **kwargs)
        except typer.TyperException as exc:
            if (stopped := stop_received()) is not None:
                return _stopped(stopped)
            typer.echo(f"error: {exc.format_message()}", err=True)
            return exc.exit_code
        except typer.Abort as exc:
            stopped = exc.__cause__ if isinstance(exc.__cause__, (Stopped, KeyboardInterrupt)) else None
            if stopped is None:
                typer.echo("error: aborted", err=True)
                return 1
            return _stopped(stopped)
        except (Stopped, KeyboardInterrupt) as exc:
            return _stopped(exc)
        except SystemExit as exc:
            return exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 1
        except Exception as exc:
            if (stopped := stop_received()) is not None:
                return _stopped(stopped)
            if debugging():
                traceback.print_exc()
            typer.echo(error_line(exc, unexpected=True), err=True)
            return exit_code(exc)
        code = code if isinstance(code, int) else 0
        if code and (stopped := stop_received()) is not None:  # a failure that followed a signal
            return _stopped(stopped)
        return code

    def invoke(self, ctx: Any) -> Any:
        # click turns KeyboardInterrupt into Abort with a blank line first; a signal is reported here.
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt as exc:
            raise Stopped(signal.SIGINT) from exc


def _stopped(exc: BaseException) -> int:
    signum = exc.signum if isinstance(exc, Stopped) else signal.SIGINT
    if debugging():
        traceback.print_exception(exc)
    typer.echo(stop_line(signum), err=True)
    return 128 + signum


app = typer.Typer(
    name="affordgrasp",
    cls=_OneLineErrors,
    help="Grasp affordances from point clouds: what an object is for, where and how to grasp it.",
    epilog=("Exit codes: 0 done, 1 aborted, 2 bad usage, 3 bad input or an unwritable output, 4 the computation "
            "failed (or an unexpected error: --debug shows its traceback), 5 some items of a batch or messages of a "
            "bag failed or were skipped (each is listed; the others' results were written), 130 and 143 stopped by "
            "SIGINT or SIGTERM (files being written are removed, never left half-written)."),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(__version__)
        raise typer.Exit()


def _debug(value: bool) -> None:
    if value:
        os.environ[DEBUG_ENV] = "1"


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
    debug: bool = typer.Option(False, "--debug", callback=_debug, is_eager=True,
                               help=f"Print the traceback of an error, not only its one line (also {DEBUG_ENV}=1)."),
) -> None:
    """affordgrasp command line."""
    from affordgrasp.cli._common import show_library_warnings

    show_library_warnings()
