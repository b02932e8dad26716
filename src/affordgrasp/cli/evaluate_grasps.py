"""``affordgrasp evaluate grasps``: predicted grasps against labelled ones (thesis 5.4)."""

from __future__ import annotations

import dataclasses
import enum
from pathlib import Path
from typing import Any

import typer
from rich.table import Table
from rich.text import Text

from affordgrasp.cli._common import (
    console,
    err_console,
    print_json,
    progress_bar,
    reported_errors,
    staged_progress,
)
from affordgrasp.cli.knowledge import evaluate_app

DEFAULT_OUT = Path("evaluation-results") / "grasps"
TABLE_NAME = "section_5_4_grasps"
PER_IMAGE_NAME = "section_5_4_per_image"


class GraspData(str, enum.Enum):
    """Data sets with labelled grasps."""

    cornell = "cornell"


def _pipeline() -> Any:
    """The pipeline with the built-in knowledge base, reading metres (the clouds are read so)."""
    from affordgrasp.knowledge.kb import builtin_knowledge_base
    from affordgrasp.pipeline.core import Pipeline, PipelineOptions

    defaults = PipelineOptions()
    options = dataclasses.replace(defaults, preprocess=dataclasses.replace(defaults.preprocess, units="m"))
    return Pipeline(builtin_knowledge_base(), options=options)


def _write(evaluation: Any, table: Any, out: Path) -> dict[str, Path]:
    from affordgrasp.evaluation.grasps import image_table
    from affordgrasp.evaluation.tables import write_csv, write_table

    out.mkdir(parents=True, exist_ok=True)
    return {**write_table(table, out, TABLE_NAME),
            f"{PER_IMAGE_NAME}.csv": write_csv(image_table(evaluation), out / f"{PER_IMAGE_NAME}.csv")}


@evaluate_app.command("grasps")
def evaluate_grasps_command(
    data_format: GraspData = typer.Option(..., "--data", help="Layout of the data set with labelled grasps."),
    path: Path = typer.Argument(..., exists=True, file_okay=False, help="The data set's folder."),
    out: Path = typer.Option(DEFAULT_OUT, "--out", file_okay=False,
                             help="Folder for the table (Markdown, CSV) and the per-image CSV."),
    limit: int = typer.Option(None, "--limit", min=1, help="Only the first N images (a quick run)."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice."),
    json_output: bool = typer.Option(False, "--json", help="Print one JSON object, every image included."),
) -> None:
    """Grasp centres within 10 mm of a labelled one (thesis 5.4) and the rectangle metric (IoU, angle)."""
    from affordgrasp.datasets.cornell import read_cornell
    from affordgrasp.evaluation.grasps import GraspEvaluationOptions, evaluate_cornell, grasp_table

    with reported_errors():
        dataset = read_cornell(path)
        pipeline = _pipeline()
        with progress_bar() as progress:
            evaluation = evaluate_cornell(dataset, pipeline, options=GraspEvaluationOptions(seed=seed), limit=limit,
                                          progress=staged_progress(progress))
        table = grasp_table(evaluation)
        written = _write(evaluation, table, out)
    if json_output:
        print_json({"data": data_format.value, **evaluation.to_dict(),
                    "skipped": [{"path": s.path, "reason": s.reason} for s in dataset.skipped],
                    "files": {k: str(v) for k, v in written.items()}})
        return
    shown = Table(title=Text(table.title))
    for column in table.columns:
        shown.add_column(column, justify="left" if column == "metric" else "right")
    for row in table.rows:
        shown.add_row(*(Text(cell) for cell in row))
    console.print(shown)
    if evaluation.failures:
        err_console.print("images without a grasp: " + ", ".join(f"{n} at {stage}" for stage, n in
                                                                  evaluation.failures.items())
                          + f"; {PER_IMAGE_NAME}.csv says why", markup=False, soft_wrap=True)
    if dataset.skipped:
        err_console.print(f"{len(dataset.skipped)} file problem(s) skipped; --json lists them", markup=False)
    console.print(f"tables written to {out}", markup=False)
