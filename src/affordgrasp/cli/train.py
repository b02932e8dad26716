"""``affordgrasp train``: attribute heads on frozen backbone features."""

from __future__ import annotations

import enum
from pathlib import Path

import typer
from rich.table import Table
from rich.text import Text

from affordgrasp.cli._app import app
from affordgrasp.cli._common import (
    console,
    err_console,
    executor,
    output_folder,
    print_json,
    progress_bar,
    reported_errors,
    schema,
    staged_progress,
)
from affordgrasp.cli._options import (
    CACHE,
    DEFAULT_MODEL,
    EXECUTOR,
    RAY_ADDRESS,
    WORKERS,
    ExecutorName,
    json_option,
    output_file_option,
    schema_option,
)
from affordgrasp.errors import DatasetError

train_app = typer.Typer(help="Train attribute heads.", no_args_is_help=True)
app.add_typer(train_app, name="train")


class TrainFormat(str, enum.Enum):
    builtin = "builtin"
    washington = "washington"
    mit67 = "mit67"


@train_app.command("attributes")
def train_attributes(
    data_format: TrainFormat = typer.Option(..., "--data", help="Layout of the labelled images."),
    path: Path = typer.Argument(..., exists=True, file_okay=False, help="The data set's folder."),
    out: Path = output_file_option(DEFAULT_MODEL, "--out", help="Model file to write (.npz)."),
    schema_name: str = schema_option(),
    cache: Path = CACHE,
    split: str = typer.Option("train", "--split", help="Train on this split where the data set has one ('all': every image)."),
    executor_name: ExecutorName = EXECUTOR,
    workers: int | None = WORKERS,
    ray_address: str | None = RAY_ADDRESS,
    json_output: bool = json_option(),
) -> None:
    """Train one calibrated head per attribute on frozen backbone features; save a versioned model."""
    from affordgrasp.batch.jobs import BackboneSpec, image_features
    from affordgrasp.datasets.labelled import labelled_images
    from affordgrasp.perception.training import train_attribute_model

    with reported_errors(), output_folder(out.parent), output_folder(cache):
        run_on = executor(executor_name, workers, ray_address)
        chosen = schema(schema_name)
        found = labelled_images(data_format.value, path)
        images = [i for i in found.images if split == "all" or i.split in (None, split)]
        if not images:
            raise DatasetError(f"expected labelled images in {path} (split {split!r}), found none")
        backbone = BackboneSpec(cache)
        with progress_bar() as progress:
            features, _ = image_features([i.image_path for i in images], backbone, executor=run_on,
                                         progress=staged_progress(progress))
        model = train_attribute_model(chosen, images, features, backbone_name=backbone.name,
                                      training={"format": data_format.value, "path": str(path), "split": split})
        model.save(out)
    summary = {"model": str(out), "backbone": model.backbone, "schema": chosen.name, "images": len(images),
               "skipped": [{"path": s.path, "reason": s.reason} for s in found.skipped],
               "heads": {name: {"classes": head.classes_.tolist(), "temperature": head.temperature_}
                         for name, head in model.heads.items()},
               "counts": model.training["counts"]}
    if json_output:
        print_json(summary)
        return
    table = Table(title=Text(f"attribute heads -> {out}"))
    for column in ("attribute", "images", "objects", "classes", "temperature"):
        table.add_column(column, justify="left" if column == "attribute" else "right")
    for name, head in model.heads.items():
        counts = model.training["counts"][name]
        table.add_row(name, str(counts["images"]), str(counts["groups"]), str(counts["classes"]), f"{head.temperature_:.2f}")
    console.print(table)
    if found.skipped:
        err_console.print(f"{len(found.skipped)} item(s) skipped; --json lists them")
