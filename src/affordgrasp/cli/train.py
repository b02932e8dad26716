"""``affordgrasp train``: attribute heads on frozen backbone features, the model shipped in the package, and the
grasp-region ranking learnt from simulated grasps."""

from __future__ import annotations

import contextlib
import enum
import tempfile
import time
from pathlib import Path

import typer
from rich.table import Table
from rich.text import Text

from affordgrasp.cli._app import app
from affordgrasp.cli._common import (
    EXIT_FAILED,
    built_dataset,
    check_output_file,
    console,
    err_console,
    executor,
    output_folder,
    print_json,
    progress_bar,
    refuse_overwriting_inputs,
    reported_errors,
    schema,
    simulated_views,
    staged_progress,
)
from affordgrasp.cli._options import (
    CACHE,
    DEFAULT_MODEL,
    EXECUTOR,
    RAY_ADDRESS,
    WORKERS,
    ExecutorName,
    SimSplit,
    json_option,
    output_file_option,
    output_folder_option,
    schema_option,
    seed_option,
)
from affordgrasp.datasets.builtin import DEFAULT_DIR
from affordgrasp.errors import DatasetError
from affordgrasp.perception.augment import DEFAULT_COPIES as AUGMENT_COPIES

train_app = typer.Typer(help="Train attribute heads, regenerate the model shipped in the package, or learn the "
                             "grasp ranking from simulated grasps.",
                        no_args_is_help=True)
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

    with reported_errors():
        refuse_overwriting_inputs({"PATH": path}, {"--out": out, "--cache": cache})
    with reported_errors(), output_folder(out.parent), output_folder(cache):
        check_output_file(out)  # before the features are computed, not after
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


def _package_model_dir() -> Path:
    """``affordgrasp/data/model`` of the imported package: the source tree's with the editable
    install of a clone (``make``'s ``.venv``)."""
    import affordgrasp

    return Path(affordgrasp.__file__).parent / "data" / "model"


@train_app.command("shipped")
def train_shipped(
    data: Path = typer.Option(Path(DEFAULT_DIR), "--data", file_okay=False,
                              help="Built-in data set folder (built first when absent)."),
    out: Path = output_folder_option(None, "--out",
                                     help="Folder to write into (default: the package's affordgrasp/data/model)."),
    cache: Path = CACHE,
    seed: int = seed_option("Seed of the data set's build (when absent), the fits and the knowledge base's tree."),
    folds: int = typer.Option(3, "--folds", min=2, help="Object groups for the knowledge base's out-of-fold posteriors."),
    augment: int = typer.Option(AUGMENT_COPIES, "--augment", min=0, max=16, metavar="COPIES",
                                help="Augmented copies of each view the heads train on (light, colour, blur, noise, "
                                     "JPEG, framing, background); 0: none."),
    check: bool = typer.Option(False, "--check",
                               help="Regenerate into a temporary folder and compare with --out byte for byte "
                                    "(exit 4 if they differ); --out is left as it is."),
    executor_name: ExecutorName = EXECUTOR,
    workers: int | None = WORKERS,
    ray_address: str | None = RAY_ADDRESS,
    json_output: bool = json_option(),
) -> None:
    """Regenerate the shipped model: heads on every annotated object of the built-in data set, the
    knowledge base from their out-of-fold posteriors, and a manifest. Deterministic: the same data,
    packages and seed give byte-identical files."""
    from affordgrasp.evaluation.shipped import ShippedOptions, build_shipped, differing_files

    target = _package_model_dir() if out is None else out
    start = time.perf_counter()
    with reported_errors():
        refuse_overwriting_inputs({"--data": data}, {"--out": target, "--cache": cache})
    with reported_errors(), output_folder(cache):
        options = ShippedOptions(folds=folds, seed=seed, augment=augment)
        run_on = executor(executor_name, workers, ray_address)
        dataset = built_dataset(data, seed)
        with contextlib.ExitStack() as stack:
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory())) if check else \
                stack.enter_context(output_folder(target))
            with progress_bar() as progress:
                paths = build_shipped(dataset, folder, cache_dir=cache, options=options, executor=run_on,
                                      progress=staged_progress(progress))
            differ = differing_files(folder, target) if check else []
            sizes = {kind: path.stat().st_size for kind, path in paths.items()}
    summary = {"out": str(target), "checked": check, "identical": not differ if check else None, "differ": differ,
               "files": {paths[k].name: sizes[k] for k in paths}, "seconds": round(time.perf_counter() - start, 1)}
    if json_output:
        print_json(summary)
    else:
        files = ", ".join(f"{name} {size / 1024:.0f} KiB" for name, size in summary["files"].items())
        verb = "regenerated and compared with" if check else "wrote"
        console.print(f"{verb} {target}: {files} ({summary['seconds']:.0f} s)", markup=False, soft_wrap=True)
    if differ:
        err_console.print(f"error: expected the regenerated files to equal those in {target}, got "
                          f"{', '.join(differ)} different", markup=False, soft_wrap=True)
        raise typer.Exit(EXIT_FAILED)


@train_app.command("grasps")
def train_grasps(
    sim: bool = typer.Option(False, "--sim", help="Learn from grasps executed in PyBullet (the Franka hand)."),
    data: Path = typer.Option(Path(DEFAULT_DIR), "--data", file_okay=False,
                              help="Built-in data set folder (built first when absent)."),
    out: Path = output_file_option(..., "--out", help="Grasp ranker file to write (JSON)."),
    split: SimSplit = typer.Option(SimSplit.train, "--split", help="The objects to learn from."),
    objects: list[str] = typer.Option(None, "--object", help="Only this object (repeatable)."),
    every: int = typer.Option(3, "--every", min=1, help="Every N-th view of each object."),
    limit: int = typer.Option(None, "--limit", min=1, help="Only the first N views (a quick run)."),
    pool: int = typer.Option(5, "--pool", min=1,
                             help="Regions per view executed, and re-ranked by the learnt ranker."),
    seed: int = seed_option("Seed of the data set's build (when absent) and of every view's prediction."),
    json_output: bool = json_option(),
) -> None:
    """Learn the ranking of the grasp regions from the robot's own grasps: the first regions after
    the affordance constraint of each view executed in simulation, held or not; writes a ranker
    for `predict --grasp-ranker` and scores it leaving one object out (success@1, policy and learnt)."""
    from affordgrasp.evaluation.sim.learn import LearnOptions, collect_outcomes, leave_one_object_out, train_ranker
    from affordgrasp.errors import InputError
    from affordgrasp.pipeline.core import Pipeline

    start = time.perf_counter()
    with reported_errors():
        if not sim:
            raise InputError("expected --sim (the grasps' outcomes come from the simulation), got none")
        refuse_overwriting_inputs({"--data": data}, {"--out": out})
    with reported_errors(), output_folder(out.parent):
        check_output_file(out)  # before the grasps are simulated, not after
        options = LearnOptions(pool=pool, seed=seed)
        dataset = built_dataset(data, seed)
        views = simulated_views(dataset, split, objects, every, limit)
        with progress_bar() as progress:
            outcomes = collect_outcomes(dataset, views, Pipeline(hand="franka_hand"), options=options,
                                        progress=staged_progress(progress))
        ranker = train_ranker(outcomes, options=options,
                              training={"data": str(dataset.root), "split": split.value, "every": every,
                                        "seed": seed})
        loo = leave_one_object_out(outcomes, options=options) if len(set(outcomes.obj.tolist())) > 1 else None
        ranker.save(out)
    summary = {"ranker": str(out), "views": len(views), "views_failed": [list(v) for v in outcomes.views_failed],
               "grasps": int(outcomes.usable.sum()), "held": int(outcomes.held.sum()), "pool": pool,
               "weights": dict(zip(ranker.to_dict()["features"], ranker.coef_.tolist(), strict=True)),
               "leave_one_object_out": loo, "seconds": round(time.perf_counter() - start, 1)}
    if json_output:
        print_json(summary)
        return
    console.print(f"wrote {out}: learnt from {summary['grasps']} grasps ({summary['held']} held) on "
                  f"{len(views)} views ({summary['seconds']:.0f} s)", markup=False, soft_wrap=True)
    if loo is not None:
        console.print(f"leave one object out, {loo['views']} views of {loo['objects']} objects: success@1 "
                      f"{100 * loo['policy_success_at_1']:.1f} % by the policy, "
                      f"{100 * loo['learnt_success_at_1']:.1f} % learnt", markup=False, soft_wrap=True)
    if outcomes.views_failed:
        err_console.print(f"{len(outcomes.views_failed)} view(s) without grasps; --json says why", markup=False)
