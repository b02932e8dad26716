"""What every command shares: one-line errors with exit codes, JSON output, the console."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import sys
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from affordgrasp.errors import AffordGraspError, CloudFormatError, DatasetError, InputError

console = Console(highlight=False)
err_console = Console(stderr=True, highlight=False)

# Exit codes: 0 success, 1 unexpected failure, 2 usage (typer's own), 3 bad input or file,
# 4 the computation failed on valid input.
EXIT_BAD_INPUT = 3
EXIT_FAILED = 4


@contextlib.contextmanager
def reported_errors() -> Iterator[None]:
    """Turn library errors into one line on stderr and a non-zero exit code."""
    try:
        yield
    except (InputError, CloudFormatError, DatasetError) as exc:
        err_console.print(f"error: {exc}", markup=False, soft_wrap=True)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    except AffordGraspError as exc:
        err_console.print(f"error: {exc}", markup=False, soft_wrap=True)
        raise typer.Exit(EXIT_FAILED) from None


def warn(text: str) -> None:
    """One ``warning: ...`` line on stderr, printed as is (no markup, never wrapped)."""
    err_console.print(f"warning: {text}", markup=False, soft_wrap=True)


class _WarningLine(logging.Handler):
    """The library's warnings as ``warning: ...`` lines on stderr."""

    def emit(self, record: logging.LogRecord) -> None:
        warn(record.getMessage())


def show_library_warnings() -> None:
    """Show the library's warnings (once per process, however many commands run)."""
    logger = logging.getLogger("affordgrasp")
    if not any(isinstance(h, _WarningLine) for h in logger.handlers):
        handler = _WarningLine(level=logging.WARNING)
        logger.addHandler(handler)


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def print_json(payload: Any) -> None:
    """Write one JSON document to stdout (numpy values converted, non-finite as null)."""
    sys.stdout.write(json.dumps(_jsonable(payload), indent=2) + "\n")
    sys.stdout.flush()


def progress_bar() -> Progress:
    """A progress bar on stderr, gone when done; silent when stderr is not a terminal."""
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
        console=err_console, transient=True, disable=not err_console.is_terminal,
    )


def staged_progress(progress: Progress) -> Callable[[str, int, int], None]:
    """A ``progress(stage, done, total)`` callback drawing one bar per stage on ``progress``."""
    tasks: dict[str, Any] = {}

    def update(stage: str, done: int, total: int) -> None:
        if stage not in tasks:
            tasks[stage] = progress.add_task(stage, total=total)
        progress.update(tasks[stage], completed=done, total=total)

    return update
