"""``affordgrasp data``: look at data sets on disk."""

from __future__ import annotations

import enum
import importlib
from collections.abc import Callable
from pathlib import Path

import typer
from rich.table import Table
from rich.text import Text

from affordgrasp.cli._app import app
from affordgrasp.cli._common import console, executor, print_json, progress_bar, reported_errors, staged_progress
from affordgrasp.cli._options import (
    EXECUTOR,
    JSON_NOT_SUMMARY,
    JSON_NOT_TABLES,
    RAY_ADDRESS,
    WORKERS,
    ExecutorName,
)
from affordgrasp.datasets._inspect import InspectReport

data_app = typer.Typer(help="Build and inspect data sets on disk.", no_args_is_help=True)
app.add_typer(data_app, name="data")


class DataFormat(str, enum.Enum):
    """Data-set layouts ``data inspect`` understands."""

    builtin = "builtin"
    washington = "washington"
    mit67 = "mit67"
    cornell = "cornell"
    pracmln = "pracmln"


# Format -> "module:function" of its ``inspect_*`` function, called as ``fn(path, verify=...)``;
# imported on use so the CLI starts without loading every reader and image library.
_INSPECTORS: dict[DataFormat, str] = {
    DataFormat.builtin: "affordgrasp.datasets.builtin:inspect_builtin",
    DataFormat.washington: "affordgrasp.datasets.washington:inspect_washington",
    DataFormat.mit67: "affordgrasp.datasets.mit67:inspect_mit67",
    DataFormat.cornell: "affordgrasp.datasets.cornell:inspect_cornell",
    DataFormat.pracmln: "affordgrasp.datasets.pracmln:inspect_pracmln",
}


def _inspector(fmt: DataFormat) -> Callable[..., InspectReport]:
    module_name, func_name = _INSPECTORS[fmt].split(":")
    return getattr(importlib.import_module(module_name), func_name)


def _print_report(report: InspectReport, path: Path) -> None:
    # Text() everywhere a file name or label appears, so brackets are not read as markup.
    counts = Table(title=Text(f"{report.format} data set at {path}"))
    counts.add_column("count")
    counts.add_column("value", justify="right")
    for name, value in report.counts.items():
        counts.add_row(Text(name), str(value))
    console.print(counts)

    if report.labels:
        labels = Table(title=f"labels ({len(report.labels)})")
        labels.add_column("label")
        labels.add_column("items", justify="right")
        for name, value in sorted(report.labels.items()):
            labels.add_row(Text(name), str(value))
        console.print(labels)

    console.print(f"skipped {len(report.skipped)} file(s) that could not be read")
    if report.skipped:
        skipped = Table()
        skipped.add_column("path", overflow="fold")
        skipped.add_column("reason", overflow="fold")
        for item in report.skipped:
            skipped.add_row(Text(item.path), Text(item.reason))
        console.print(skipped)


@data_app.command("inspect")
def inspect(
    fmt: DataFormat = typer.Argument(..., metavar="FORMAT", help="Layout of the data set."),
    path: Path = typer.Argument(
        ..., metavar="PATH", help="Root directory of the data set (or a .db file, for pracmln)."
    ),
    as_json: bool = JSON_NOT_TABLES,
    verify: bool = typer.Option(
        False, "--verify", help="Also decode every image to find damaged ones (slow on large sets)."
    ),
) -> None:
    """Count images, objects, classes, rectangles or records, list the labels, and report
    every file that could not be read. Files are listed, not opened, unless --verify."""
    with reported_errors():
        report = _inspector(fmt)(path, verify=verify)
    if as_json:
        print_json(report.to_dict())
    else:
        _print_report(report, path)


@data_app.command("build")
def build(
    out: Path = typer.Option(None, "--out", metavar="DIR",
                             help="Target directory [default: affordgrasp-data/builtin]."),
    views: int = typer.Option(8, "--views", min=1, help="Azimuths per elevation (30, 45 and 60 degrees)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the azimuth offsets and the depth noise."),
    depth_noise: float = typer.Option(1.0, "--depth-noise", min=0.0,
                                      help="Scale of the Kinect depth-noise model; 0 = exact depth."),
    objects: str = typer.Option("", "--objects", metavar="NAMES",
                                help="Comma-separated object names to render [default: all]."),
    executor_name: ExecutorName = EXECUTOR,
    workers: int | None = WORKERS,
    ray_address: str | None = RAY_ADDRESS,
    as_json: bool = JSON_NOT_SUMMARY,
) -> None:
    """Render the built-in data set (real meshes from installed packages, simulated RGB-D views).

    The same options give byte-identical files; an interrupted build resumes where it stopped."""
    from affordgrasp.datasets.builtin import DEFAULT_DIR, build_builtin, disk_size_bytes

    root = out if out is not None else DEFAULT_DIR
    names = [n.strip() for n in objects.split(",") if n.strip()] or None
    with reported_errors(), progress_bar() as bar:
        dataset = build_builtin(root, views=views, seed=seed, depth_noise=depth_noise, objects=names,
                                progress=staged_progress(bar), executor=executor(executor_name, workers, ray_address))
    summary = {"path": str(root), "objects": len(dataset.objects), "views": len(dataset.views),
               "size_bytes": disk_size_bytes(root), "seed": seed}
    if as_json:
        print_json(summary)
    else:
        console.print(Text(f"built {summary['views']} views of {summary['objects']} objects in {root} "
                           f"({summary['size_bytes'] / 1e6:.1f} MB)"))
