"""``affordgrasp demo``: the whole pipeline on the built-in data set's held-out objects, as a report."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from affordgrasp.cli._app import app
from affordgrasp.cli._common import (
    console,
    err_console,
    print_json,
    progress_bar,
    reported_errors,
    staged_progress,
)
from affordgrasp.datasets.builtin import DEFAULT_DIR, BuiltinDataset, build_builtin, is_built, load_builtin


@app.command("demo")
def demo_command(
    data: Path = typer.Option(Path(DEFAULT_DIR), "--data", file_okay=False, help="Built-in data set folder (built when absent)."),
    out: Path = typer.Option(Path("demo-report"), "--out", file_okay=False, help="Folder of the HTML report."),
    models: Path = typer.Option(None, "--models", file_okay=False, help="Where trained models are kept (default: beside the data)."),
    cache: Path = typer.Option(None, "--cache", file_okay=False, help="Feature cache (default: beside the data)."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice."),
    json_output: bool = typer.Option(False, "--json", help="Print one JSON object instead of a summary."),
) -> None:
    """Train what needs training, run the pipeline on the held-out objects, write demo-report/index.html."""
    from affordgrasp.evaluation.demo import REPORT_ELEVATION_DEG, run_demo

    with reported_errors():
        dataset = built_dataset(data, seed)
        with progress_bar() as progress:
            summary = run_demo(dataset, out, models_dir=models or data.parent / "models",
                               cache_dir=cache or data.parent / "cache" / "features", seed=seed,
                               progress=staged_progress(progress))
    if json_output:
        print_json(summary.to_dict())
        return
    table = Table(title=f"held-out objects ({REPORT_ELEVATION_DEG:g} degree views)")
    for column in ("object", "annotated", "best, room named", "best, no room", "top slabs", "ms"):
        table.add_column(column, justify="right" if column == "ms" else "left")
    for o in summary.objects:
        if o.elevation_deg == REPORT_ELEVATION_DEG:
            slabs = "-" if not o.top_slabs else f"{min(o.top_slabs)}-{max(o.top_slabs)}"
            table.add_row(o.name, ", ".join(o.truth), o.best_with_room, o.best_without_room, slabs,
                          f"{1e3 * o.timings_s['total']:.0f}")
    console.print(table)
    held, meant = summary.containers_in_band()
    console.print(f"affordance top-1 over {len(summary.objects)} held-out views: "
                  f"{100 * summary.accuracy(with_room=False):.1f} % without the room, "
                  f"{100 * summary.accuracy(with_room=True):.1f} % with it; "
                  f"{held} of {meant} container views held on the central slabs")
    console.print(f"models {'trained' if summary.trained else 'reused'}: {summary.model}, {summary.kb}")
    console.print(f"report: {summary.report}")


def built_dataset(root: Path, seed: int) -> BuiltinDataset:
    """The built-in data set at ``root``, built first (with a progress bar) when absent."""
    if is_built(root):
        return load_builtin(root)
    err_console.print(f"building the built-in data set in {root} (once)")
    with progress_bar() as progress:
        task = progress.add_task("rendering views", total=None)
        return build_builtin(root, seed=seed, progress=lambda done, total: progress.update(task, completed=done, total=total))
