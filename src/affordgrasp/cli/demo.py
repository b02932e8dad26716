"""``affordgrasp demo``: the whole pipeline on the built-in data set's held-out objects, as a report."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from affordgrasp.cli._app import app
from affordgrasp.cli._common import (
    built_dataset,
    console,
    output_folder,
    print_json,
    progress_bar,
    refuse_overwriting_inputs,
    reported_errors,
    staged_progress,
)
from affordgrasp.cli._options import JSON_NOT_SUMMARY, output_folder_option, seed_option
from affordgrasp.datasets.builtin import DEFAULT_DIR


@app.command("demo")
def demo_command(
    data: Path = typer.Option(Path(DEFAULT_DIR), "--data", file_okay=False, help="Built-in data set folder (built when absent)."),
    out: Path = output_folder_option(Path("demo-report"), "--out", help="Folder of the HTML report."),
    models: Path = output_folder_option(None, "--models", help="Where trained models are kept (default: beside the data)."),
    cache: Path = output_folder_option(None, "--cache", help="Feature cache (default: beside the data)."),
    seed: int = seed_option(),
    json_output: bool = JSON_NOT_SUMMARY,
) -> None:
    """Train what needs training, run the pipeline on the held-out objects, write demo-report/index.html."""
    from affordgrasp.evaluation.demo import REPORT_ELEVATION_DEG, run_demo

    with reported_errors():
        models = models or data.parent / "models"
        cache = cache or data.parent / "cache" / "features"
        refuse_overwriting_inputs({"--data": data}, {"--out": out, "--models": models, "--cache": cache})
        dataset = built_dataset(data, seed)
        with output_folder(out), output_folder(models), output_folder(cache), progress_bar() as progress:
            summary = run_demo(dataset, out, models_dir=models, cache_dir=cache, seed=seed,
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
