"""What every command shares: one-line errors with exit codes, JSON output, the console, and the
helpers several commands use (executors, schemas, clouds, output folders)."""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import sys
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from affordgrasp.cli._options import ExecutorName, SimSplit, Units
from affordgrasp.errors import AffordGraspError, CloudFormatError, DatasetError, InputError, OutputError

if TYPE_CHECKING:
    from affordgrasp.datasets.builtin import BuiltinDataset
    from affordgrasp.io.clouds import Cloud
    from affordgrasp.knowledge.schema import Schema
    from affordgrasp.preprocess import PreprocessOptions

console = Console(highlight=False)
err_console = Console(stderr=True, highlight=False)

# Exit codes: 0 success, 1 aborted, 2 usage (typer's own), 3 bad input or file, 4 the computation
# failed on valid input, or an error no command expected (the last line of defence, in _app.py);
# 5 some items of a batch or messages of a bag failed or were skipped (each is reported; the
# results of the others were written);
# 128 + the signal's number when SIGINT or SIGTERM stopped a command.
EXIT_BAD_INPUT = 3
EXIT_FAILED = 4
EXIT_PARTIAL = 5

# The one map from errors to exit codes: the first class the error is an instance of. Anything
# else is a failure the library did not foresee.
EXIT_CODES: tuple[tuple[type[BaseException], int], ...] = (
    (InputError, EXIT_BAD_INPUT),
    (CloudFormatError, EXIT_BAD_INPUT),
    (DatasetError, EXIT_BAD_INPUT),
    (OutputError, EXIT_BAD_INPUT),
    (AffordGraspError, EXIT_FAILED),
    (BaseException, EXIT_FAILED),
)


def exit_code(exc: BaseException) -> int:
    """The exit code of an error."""
    return next(code for kind, code in EXIT_CODES if isinstance(exc, kind))


def one_line(text: str) -> str:
    """``text`` on one line: its lines joined with "; " (after a colon, with a space), blank
    lines and caret lines (``^`` under the place a parser points at) left out."""
    joined = ""
    for line in str(text).splitlines():
        line = line.strip()
        if not line.strip("^ "):
            continue
        joined += ("" if not joined else " " if joined.endswith(":") else "; ") + line
    return joined


def error_line(exc: BaseException, *, unexpected: bool = False) -> str:
    """The ``error: ...`` line of ``exc``; an ``unexpected`` one names its type and ``--debug``."""
    if not unexpected:
        return f"error: {one_line(str(exc))}"
    detail = one_line(str(exc))
    return (f"error: unexpected {type(exc).__name__}{': ' + detail if detail else ''} "
            f"(run 'affordgrasp --debug ...' for the traceback)")


@contextlib.contextmanager
def reported_errors() -> Iterator[None]:
    """Turn library errors into one line on stderr and a non-zero exit code (with the traceback
    first under ``--debug``)."""
    from affordgrasp.cli._app import debugging, stop_received

    try:
        yield
    except AffordGraspError as exc:
        if (stopped := stop_received()) is not None:
            raise stopped from exc
        if debugging():
            traceback.print_exc()
        err_console.print(error_line(exc), markup=False, soft_wrap=True)
        raise typer.Exit(exit_code(exc)) from None


def warn(text: str) -> None:
    """One ``warning: ...`` line on stderr, printed as is (no markup, never wrapped)."""
    err_console.print(f"warning: {one_line(text)}", markup=False, soft_wrap=True)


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
    """``value`` as plain JSON types (numpy values converted, non-finite floats as None), as
    every JSON writer of results has it (:func:`affordgrasp.pipeline.result.jsonable`)."""
    from affordgrasp.pipeline.result import jsonable as plain

    return plain(value)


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


MAX_COORDINATE = 1e6
"""Largest magnitude of a number in --viewpoint, --up and --plane (in the cloud's unit; a
kilometre in millimetres): beyond it the geometry overflows or loses every digit of the object."""


_COUNTS = {3: "three", 4: "four"}


def _numbers(text: str, count: int, option: str, form: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        values = np.empty(0)
    if values.shape != (count,) or not np.all(np.isfinite(values)):
        raise InputError(f"expected {option} as {form} ({_COUNTS[count]} numbers, each finite), got {text!r}")
    if np.max(np.abs(values)) > MAX_COORDINATE:
        raise InputError(f"expected {option} as {form} with every number within +-{MAX_COORDINATE:g}, got {text!r}")
    return values


def parse_point(text: str, *, option: str = "--viewpoint") -> np.ndarray:
    """``X,Y,Z`` as three finite numbers of magnitude at most :data:`MAX_COORDINATE`."""
    return _numbers(text, 3, option, "X,Y,Z")


def parse_plane(text: str | None, *, option: str = "--plane") -> Any:
    """``NX,NY,NZ,D`` as a :class:`~affordgrasp.geometry.plane.SupportPlane` (None for None): four
    finite numbers of magnitude at most :data:`MAX_COORDINATE`, a non-zero normal."""
    from affordgrasp.geometry.plane import SupportPlane

    if text is None:
        return None
    values = _numbers(text, 4, option, "NX,NY,NZ,D")
    if not np.any(values[:3]):
        raise InputError(f"expected {option} with a non-zero normal NX,NY,NZ, got {text!r}")
    return SupportPlane(normal=values[:3], offset_m=float(values[3]))


PRESAMPLE_FACTOR = 3
"""``fit`` and ``grasp`` pre-process at most this many times the voxel step's point budget."""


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
    # As the pipeline does (``predict``), a large cloud is cut to a random subset right after the
    # unit step: plane search and outlier removal cost time in proportion to the points, and the
    # voxel step keeps at most ``max_points`` of them anyway.
    defaults = PreprocessOptions()
    return data, camera, PreprocessOptions(units=units.value,
                                           presample_points=PRESAMPLE_FACTOR * defaults.max_points)


def built_dataset(root: Path, seed: int) -> BuiltinDataset:
    """The built-in data set at ``root``, built first (with a progress bar) when absent."""
    from affordgrasp.datasets.builtin import build_builtin, is_built, load_builtin

    if is_built(root):
        return load_builtin(root)
    err_console.print(f"building the built-in data set in {root} (once)")
    with progress_bar() as progress:
        return build_builtin(root, seed=seed, progress=staged_progress(progress))


# -- where commands write ------------------------------------------------------------------------
def _same_place(first: Path, second: Path) -> bool:
    try:
        if first.exists() and second.exists():
            return first.samefile(second)
        return first.resolve() == second.resolve()
    except OSError:  # unreadable or a loop of links: the write or the read will say so
        return False


def _within(inner: Path, outer: Path) -> bool:
    try:
        return outer.is_dir() and inner.resolve().is_relative_to(outer.resolve())
    except OSError:
        return False


def refuse_overwriting_inputs(inputs: dict[str, Path | None], outputs: dict[str, Path | None], *,
                              replaced_whole: tuple[str, ...] = ()) -> None:
    """Refuse, before any work, an output that names one of the command's inputs.

    ``inputs`` and ``outputs`` map an option (or argument) name to its path (None when not
    given). An output is refused when it is the same file or folder as an input once links
    are followed; an output named in ``replaced_whole`` (a folder the command replaces as a
    whole, such as a ROS 2 bag) also when an input lies inside it.

    Raises
    ------
    InputError
        Which output names which input.
    """
    for out_name, out_path in outputs.items():
        if out_path is None:
            continue
        for in_name, in_path in inputs.items():
            if in_path is None:
                continue
            inside = out_name in replaced_whole and _within(in_path, out_path)
            if _same_place(out_path, in_path) or inside:
                relation = "holds" if inside and not _same_place(out_path, in_path) else "is"
                raise InputError(f"expected {out_name} apart from the inputs, got {out_path}, which {relation} the "
                                 f"input {in_name} ({in_path}): writing it would destroy the input")


def check_output_file(path: Path | None) -> None:
    """Fail now, with one line, if the file ``path`` could not be written at the end (see
    :func:`affordgrasp.io.files.check_writable`); nothing if None."""
    from affordgrasp.io.files import check_writable

    if path is not None:
        check_writable(path)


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


def simulated_views(dataset: Any, split: SimSplit, objects: list[str] | None, every: int,
                    limit: int | None) -> list[Any]:
    """The views of ``dataset`` a simulation command runs: those of ``split`` and ``objects``,
    every ``every``-th of each object, the first ``limit``; none is an error."""
    from affordgrasp.evaluation.sim.run import select_views

    views = select_views(dataset, split=None if split is SimSplit.all else split.value, objects=objects or None,
                         every=every)
    if limit is not None:
        views = views[:limit]
    if not views:
        raise InputError(f"expected views to simulate in {dataset.root}, got none for the split and objects given")
    return views
