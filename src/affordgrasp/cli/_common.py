"""What every command shares: one-line errors with exit codes, JSON output, the console, and the
helpers several commands use (executors, schemas, clouds, output folders)."""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import math
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from affordgrasp.cli._options import ExecutorName, Units
from affordgrasp.errors import AffordGraspError, CloudFormatError, DatasetError, InputError, OutputError

if TYPE_CHECKING:
    from affordgrasp.datasets.builtin import BuiltinDataset
    from affordgrasp.io.clouds import Cloud
    from affordgrasp.knowledge.schema import Schema
    from affordgrasp.preprocess import PreprocessOptions

console = Console(highlight=False)
err_console = Console(stderr=True, highlight=False)

# Exit codes: 0 success, 1 unexpected failure, 2 usage (typer's own), 3 bad input or file,
# 4 the computation failed on valid input.
EXIT_BAD_INPUT = 3
EXIT_FAILED = 4

# The one map from library errors to exit codes: the first class the error is an instance of.
EXIT_CODES: tuple[tuple[type[AffordGraspError], int], ...] = (
    (InputError, EXIT_BAD_INPUT),
    (CloudFormatError, EXIT_BAD_INPUT),
    (DatasetError, EXIT_BAD_INPUT),
    (OutputError, EXIT_BAD_INPUT),
    (AffordGraspError, EXIT_FAILED),
)


def exit_code(exc: AffordGraspError) -> int:
    """The exit code of a library error."""
    return next(code for kind, code in EXIT_CODES if isinstance(exc, kind))


@contextlib.contextmanager
def reported_errors() -> Iterator[None]:
    """Turn library errors into one line on stderr and a non-zero exit code."""
    try:
        yield
    except AffordGraspError as exc:
        err_console.print(f"error: {exc}", markup=False, soft_wrap=True)
        raise typer.Exit(exit_code(exc)) from None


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


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON types (numpy values converted, non-finite floats as None)."""
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value


def print_json(payload: Any) -> None:
    """Write one JSON document to stdout (numpy values converted, non-finite as null)."""
    sys.stdout.write(json.dumps(jsonable(payload), indent=2) + "\n")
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


# -- helpers several commands use ----------------------------------------------------------------
def executor(name: ExecutorName, workers: int | None, ray_address: str | None) -> Any:
    """The executor of ``--executor``, ``--workers`` and ``--ray-address``."""
    from affordgrasp.batch.executors import make_executor

    return make_executor(name.value, workers=workers, ray_address=ray_address)


def schema(value: str | None) -> Schema:
    """A schema file, or the name of one that ships with the package; the default without."""
    from affordgrasp.knowledge.schema import BUILTIN_SCHEMAS, Schema, builtin_schema, default_schema

    if value is None:
        return default_schema()
    if value in BUILTIN_SCHEMAS:
        return builtin_schema(value)
    path = Path(value)
    if not path.is_file():
        raise InputError(f"expected a schema file or one of {', '.join(BUILTIN_SCHEMAS)}, got {value!r}")
    return Schema.from_file(path)


def parse_point(text: str, *, option: str = "--viewpoint") -> np.ndarray:
    """``X,Y,Z`` as three finite numbers."""
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        values = np.empty(0)
    if values.shape != (3,) or not np.all(np.isfinite(values)):
        raise InputError(f"expected {option} as X,Y,Z (three numbers), got {text!r}")
    return values


def load_cloud(cloud: Path, units: Units, viewpoint: str | None,
               raw: bool) -> tuple[Cloud, np.ndarray, PreprocessOptions | None]:
    """Read the file; return the cloud (in the file's unit if ``raw``, else metres), camera, options."""
    from affordgrasp.io.clouds import UNIT_TO_METRES, read_cloud
    from affordgrasp.preprocess import PreprocessOptions

    if raw and units is Units.auto:
        raise InputError("expected an explicit --units with --raw (auto detection is a pre-processing step)")
    file_units = units.value if raw else "m"
    data = read_cloud(cloud, units=file_units)
    if viewpoint is not None:
        camera = parse_point(viewpoint) * (UNIT_TO_METRES[units.value] if raw else 1.0)
    elif data.sensor2cloud is not None:
        camera = data.sensor2cloud[:3, 3]
    else:
        camera = np.zeros(3)
    if raw:
        return data, camera, None
    return data, camera, PreprocessOptions(units=units.value)


def built_dataset(root: Path, seed: int) -> BuiltinDataset:
    """The built-in data set at ``root``, built first (with a progress bar) when absent."""
    from affordgrasp.datasets.builtin import build_builtin, is_built, load_builtin

    if is_built(root):
        return load_builtin(root)
    err_console.print(f"building the built-in data set in {root} (once)")
    with progress_bar() as progress:
        return build_builtin(root, seed=seed, progress=staged_progress(progress))


# -- where commands write ------------------------------------------------------------------------
def _output_error(path: Path, exc: OSError, action: str = "write") -> OutputError:
    return OutputError(f"cannot {action} {path}: {exc.strerror or exc}", errno=exc.errno, strerror=exc.strerror,
                       filename=str(path))


@contextlib.contextmanager
def output_folder(path: Path) -> Iterator[Path]:
    """Create the folder ``path`` (and missing parents) for what a command writes.

    Created first, so that an unwritable path fails before any work, as :class:`OutputError`;
    the folders created here are removed again if the command fails leaving them empty.
    """
    try:
        missing = list(itertools.takewhile(lambda p: not p.exists(), (path, *path.parents)))
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _output_error(path, exc, "create the folder") from None
    try:
        yield path
    except BaseException:
        for folder in missing:  # deepest first; stops at the first one holding something
            try:
                folder.rmdir()
            except OSError:
                break
        raise


@contextlib.contextmanager
def writing(path: Path) -> Iterator[None]:
    """An ``OSError`` escaping a library writer of ``path`` as :class:`OutputError`."""
    try:
        yield
    except OSError as exc:
        if isinstance(exc, AffordGraspError):
            raise
        raise _output_error(path, exc) from None
