"""``affordgrasp evaluate``: the thesis's experiments on the knowledge base (4.3) and on grasps (5.4)."""

from __future__ import annotations

import dataclasses
import enum
from pathlib import Path
from typing import Any

import typer
from rich.table import Table
from rich.text import Text

from affordgrasp.cli._app import app
from affordgrasp.cli._common import (
    built_dataset,
    console,
    err_console,
    executor,
    output_folder,
    print_json,
    refuse_overwriting_inputs,
    progress_bar,
    reported_errors,
    schema,
    simulated_views,
    staged_progress,
)
from affordgrasp.cli._options import (
    CACHE,
    EXECUTOR,
    RAY_ADDRESS,
    WORKERS,
    ExecutorName,
    SimSplit,
    json_option,
    output_folder_option,
    schema_option,
    seed_option,
)
from affordgrasp.datasets.builtin import DEFAULT_DIR
from affordgrasp.errors import InputError
from affordgrasp.perception.augment import DEFAULT_COPIES as AUGMENT_COPIES

evaluate_app = typer.Typer(help="Reproduce the thesis's experiments.", no_args_is_help=True)
app.add_typer(evaluate_app, name="evaluate")

DEFAULT_GRASPS_OUT = Path("evaluation-results") / "grasps"
TABLE_NAME = "section_5_4_grasps"
PER_IMAGE_NAME = "section_5_4_per_image"


class EvaluationFormat(str, enum.Enum):
    builtin = "builtin"
    washington = "washington"
    pracmln = "pracmln"


class GraspData(str, enum.Enum):
    """Data sets with labelled grasps (cornell), or whose objects' meshes and poses let the grasps
    be executed in simulation (builtin, with --sim)."""

    cornell = "cornell"
    builtin = "builtin"


# -- evaluate kb ----------------------------------------------------------------------------------
class KBProtocol(str, enum.Enum):
    """How objects are held out."""

    loo = "loo"
    split = "split"


def _show(table: Any) -> None:
    """A :class:`~affordgrasp.evaluation.tables.Table` on the console (first column left-aligned)."""
    shown = Table(title=Text(table.title))
    for k, column in enumerate(table.columns):
        shown.add_column(column, justify="left" if k == 0 else "right")
    for row in table.rows:
        shown.add_row(*(Text(cell) for cell in row))
    console.print(shown)


def _print_split(result: Any) -> None:
    from affordgrasp.evaluation.knowledge import THESIS_AFFORDANCE_ACCURACY, THESIS_ATTRIBUTE_ACCURACY

    table = Table(title=Text(f"attribute accuracy on {result.n_test_views} views of {result.n_test_objects} "
                             f"held-out objects ({result.n_train_objects} for training)"))
    sources = sorted({s for by in result.attribute_accuracy.values() for s in by})
    for column in ("attribute", *sources, "thesis"):
        table.add_column(column, justify="left" if column == "attribute" else "right")
    for attribute, by in result.attribute_accuracy.items():
        table.add_row(attribute, *(f"{100 * by[s]:.1f} %" if s in by else "-" for s in sources),
                      f"{100 * THESIS_ATTRIBUTE_ACCURACY[attribute]:.2f} %" if attribute in THESIS_ATTRIBUTE_ACCURACY else "-")
    console.print(table)
    table = Table(title="affordance accuracy (knowledge base)")
    for column in ("environment", "reasoner", "top-1", "top-3", "views", "thesis top-1"):
        table.add_column(column, justify="left" if column in ("environment", "reasoner") else "right")
    labels = {"none": "without", "head": "with (image head)", "room": "with (room named)"}
    for score in result.affordance:
        thesis = THESIS_AFFORDANCE_ACCURACY["none" if score.condition == "none" else "with"]
        table.add_row(labels[score.condition], score.reasoner, f"{100 * score.top1:.1f} %", f"{100 * score.top3:.1f} %",
                      str(score.n), f"{100 * thesis:.2f} %")
    console.print(table)


def _print_loo(result: Any) -> None:
    from affordgrasp.evaluation.loo_tables import (
        ablation_table,
        format_interval,
        headline_table,
        per_object_table,
    )

    scores = result.scores()
    setting, reasoner = result.headline
    console.print(Text(f"leave-one-object-out over {result.n_objects} objects ({result.n_views} views): heads, "
                       f"tuned settings and knowledge base learnt without the held-out object"))
    console.print(Text(f"headline ({result.setting(setting).label}, {reasoner}): balanced top-1 "
                       f"{format_interval(scores.balanced_top1)}, top-3 {format_interval(scores.top3)} "
                       f"(95 % bootstrap intervals over objects; a constant answer scores "
                       f"{100 / len(scores.classes):.1f} % balanced)", style="bold"))
    for table in (headline_table(result), per_object_table(result), ablation_table(result)):
        _show(table)
    chosen: dict[tuple[float, float, str], int] = {}
    for fold in result.folds:
        c = fold.tuning.chosen
        chosen[(c.label_free_weight, c.irregular_residual, c.class_prior)] = chosen.get(
            (c.label_free_weight, c.irregular_residual, c.class_prior), 0) + 1
    console.print(Text("tuned per fold (label-free weight, irregular residual, class prior: folds): " + "; ".join(
        f"{w:g}, {r:g}, {p}: {n}" for (w, r, p), n in sorted(chosen.items(), key=lambda kv: -kv[1]))))
    timing = result.timing
    console.print(Text(f"time: {timing.head_fits} head models {timing.heads_s:.1f} s, {result.n_objects} folds "
                       f"{timing.folds_wall_s:.1f} s ({timing.folds_s / max(result.n_objects, 1):.2f} s of work per "
                       f"fold), total {timing.total_s:.1f} s"))


@evaluate_app.command("kb")
def evaluate_kb_command(
    data_format: EvaluationFormat = typer.Option(EvaluationFormat.builtin, "--data", help="Layout of the data set."),
    path: Path = typer.Argument(None, help="The data set's folder (default: the built-in one, built when absent); "
                                "with --data pracmln, the evidence file."),
    protocol: KBProtocol = typer.Option(
        None, "--protocol", show_default="loo",
        help="loo: leave each annotated object out in turn (heads, tuned perception settings and knowledge base "
             "learnt without it); split: the data set's train/test split (Washington: instance 1 held out). "
             "Not with --data pracmln (--folds, --holdout)."),
    folds: int = typer.Option(10, "--folds", min=2, help="With --data pracmln: folds of the seeded cross-validation."),
    holdout: float = typer.Option(None, "--holdout", min=0.0, max=1.0, metavar="FRACTION",
                                  help="With --data pracmln: hold out this fraction once instead of k folds."),
    mln_path: Path = typer.Option(None, "--mln", exists=True, dir_okay=False,
                                  help="With --data pracmln: a pracmln .mln network to compare (both readings)."),
    schema_name: str = schema_option(),
    cache: Path = CACHE,
    out: Path = output_folder_option(Path("evaluation-results") / "kb", "--out",
                                     help="Folder for the tables (Markdown, CSV), figures (PNG) and the JSON."),
    seed: int = seed_option("Seed of the superquadric fits, of the augmentation and of the bootstrap."),
    augment: int = typer.Option(AUGMENT_COPIES, "--augment", min=0, max=16, metavar="COPIES",
                                help="With --protocol loo: augmented copies of each view the heads train on "
                                     "(light, colour, blur, noise, JPEG, framing, background); 0: none."),
    executor_name: ExecutorName = EXECUTOR,
    workers: int | None = WORKERS,
    ray_address: str | None = RAY_ADDRESS,
    json_output: bool = json_option(),
) -> None:
    """Affordance accuracy on objects never seen in training, per attribute source and per evidence source.

    Default: leave-one-object-out over every annotated object, balanced top-1, top-3 and mAP with
    bootstrap intervals over objects, per object, and a source ablation. --protocol split: thesis
    4.3 on the data set's split (built-in: its test objects; Washington RGB-D Object: instance 1
    of every category, without superquadric fits). --data pracmln FILE: seeded k-fold (or
    --holdout) of the reasoners on an evidence file's records, beside a frequency table and
    --mln's network: top-1, top-3, pattern top-1, log-loss and grasp-region top-1.
    """
    from affordgrasp.cli.kb import evaluate_pracmln

    if data_format is EvaluationFormat.pracmln:
        evaluate_pracmln(path, protocol=protocol, folds=folds, holdout=holdout, mln_path=mln_path,
                         schema_name=schema_name, out=out, seed=seed, json_output=json_output)
        return
    with reported_errors():
        if holdout is not None or mln_path is not None:
            raise InputError("expected --holdout and --mln only with --data pracmln, got --data " + data_format.value)
        if path is not None and not path.is_dir():
            raise InputError(f"expected the data set's folder, got {path} (not a folder)")
    protocol = KBProtocol.loo if protocol is None else protocol
    from affordgrasp.batch.jobs import BackboneSpec, image_features
    from affordgrasp.datasets.labelled import labelled_images
    from affordgrasp.evaluation.knowledge import (
        evaluate_kb,
        items_from_builtin,
        items_from_washington,
        superquadric_fits,
    )
    from affordgrasp.evaluation.metrics import AffordanceScorer
    from affordgrasp.evaluation.outputs import JSON_NAME, write_json, write_kb_outputs, write_loo_outputs
    from affordgrasp.evaluation.protocol import LeaveOneObjectOut
    from affordgrasp.perception.training import augmented_features

    with reported_errors():
        refuse_overwriting_inputs({"PATH": path}, {"--out": out})
    with reported_errors(), output_folder(out), output_folder(cache):
        run_on = executor(executor_name, workers, ray_address)
        chosen_schema = schema(schema_name)
        if data_format is EvaluationFormat.builtin:
            data = Path(DEFAULT_DIR) if path is None else path
            dataset = built_dataset(data, seed)
            by_path = {i.image_path: i for i in labelled_images("builtin", data).images}
            images = [by_path[v.rgb_path] for v in dataset.views]
            items = items_from_builtin(dataset)
        else:
            if path is None:
                raise InputError("expected the Washington RGB-D Object folder after --data washington, got none")
            found = labelled_images("washington", path)
            if found.skipped:
                err_console.print(f"{len(found.skipped)} Washington item(s) skipped (`affordgrasp data inspect` lists them)")
            images = list(found.images)
            items = items_from_washington(found)
        with progress_bar() as progress:
            update = staged_progress(progress)
            features, probs = image_features([i.image_path for i in images], BackboneSpec(cache), executor=run_on,
                                             progress=update)
            # Washington frames are not fitted: their shape has no superquadric source, and no cloud cues.
            fitted = (superquadric_fits(dataset, seed=seed, progress=update, with_cues=True)
                      if data_format is EvaluationFormat.builtin else [(None, None)] * len(items))
            fits, cues = [f for f, _ in fitted], [c for _, c in fitted]
            if protocol is KBProtocol.loo:
                augmented = (augmented_features(BackboneSpec(cache).build(), images, copies=augment, seed=seed,
                                                progress=update) if augment else None)
                result = LeaveOneObjectOut(chosen_schema, scorer=AffordanceScorer(seed=seed)).evaluate(
                    items, images, features, probs, fits, cues=cues, augmented=augmented, executor=run_on,
                    progress=update)
            else:
                result = evaluate_kb(chosen_schema, items, images, features, probs, fits, cues=cues, progress=update)
        if protocol is KBProtocol.loo:
            written = write_loo_outputs(result, out)
        else:
            written = write_kb_outputs(result, out)
            written[JSON_NAME] = write_json({"protocol": "split", **result.to_dict()}, out / JSON_NAME)
    if json_output:
        summary = result.to_dict() if protocol is KBProtocol.loo else {"protocol": "split", **result.to_dict()}
        print_json({**summary, "files": {k: str(v) for k, v in written.items()}})
        return
    if protocol is KBProtocol.loo:
        _print_loo(result)
    else:
        _print_split(result)
    console.print(f"tables and figures written to {out}", markup=False)


# -- evaluate grasps ------------------------------------------------------------------------------
def _grasp_pipeline() -> Any:
    """The pipeline with the built-in knowledge base, reading metres (the clouds are read so)."""
    from affordgrasp.datasets.annotations import builtin_knowledge_base
    from affordgrasp.pipeline.core import Pipeline, PipelineOptions

    defaults = PipelineOptions()
    options = dataclasses.replace(defaults, preprocess=dataclasses.replace(defaults.preprocess, units="m"))
    return Pipeline(builtin_knowledge_base(), options=options)


def _write_grasp_tables(evaluation: Any, table: Any, out: Path) -> dict[str, Path]:
    from affordgrasp.evaluation.grasps import image_table
    from affordgrasp.evaluation.tables import write_csv, write_table

    return {**write_table(table, out, TABLE_NAME),
            f"{PER_IMAGE_NAME}.csv": write_csv(image_table(evaluation), out / f"{PER_IMAGE_NAME}.csv")}


@evaluate_app.command("grasps")
def evaluate_grasps_command(
    data_format: GraspData = typer.Option(..., "--data", help="Layout of the data set."),
    path: Path = typer.Argument(None, file_okay=False,
                                help="The data set's folder (builtin: default the built-in one, built when absent)."),
    out: Path = output_folder_option(DEFAULT_GRASPS_OUT, "--out",
                                     help="Folder for the tables (Markdown, CSV), the per-image CSV or, with --sim, "
                                          "the figure and the JSON."),
    limit: int = typer.Option(None, "--limit", min=1, help="Only the first N images or views (a quick run)."),
    sim: bool = typer.Option(False, "--sim", help="Execute the grasps in PyBullet (--data builtin): the product's, "
                                                 "before and after the affordance constraint, and the baselines."),
    top_k: int = typer.Option(5, "--top-k", min=1, help="With --sim: grasps executed per method and view."),
    split: SimSplit = typer.Option(SimSplit.test, "--split",
                                   help="With --sim: the held-out objects, the others, or all."),
    objects: list[str] = typer.Option(None, "--object", help="With --sim: only this object (repeatable)."),
    every: int = typer.Option(1, "--every", min=1, help="With --sim: every N-th view of each object."),
    seed: int = seed_option(),
    json_output: bool = json_option("Print one JSON object, every image (or view) included."),
) -> None:
    """Grasp centres within 10 mm of a labelled one (thesis 5.4) and the rectangle metric (IoU, angle);
    with --data builtin --sim, grasp success executed in PyBullet with the Franka hand."""
    from affordgrasp.datasets.cornell import read_cornell
    from affordgrasp.evaluation.grasps import GraspEvaluationOptions, evaluate_cornell, grasp_table

    if data_format is GraspData.builtin or sim:
        _evaluate_sim(data_format, path, out, limit=limit, top_k=top_k, split=split, objects=objects, every=every,
                      seed=seed, json_output=json_output, sim=sim)
        return
    with reported_errors():
        refuse_overwriting_inputs({"PATH": path}, {"--out": out})
    with reported_errors(), output_folder(out):
        if path is None or not path.is_dir():
            raise InputError(f"expected the Cornell data set's folder after --data cornell, got {path or 'none'}")
        dataset = read_cornell(path)
        pipeline = _grasp_pipeline()
        with progress_bar() as progress:
            evaluation = evaluate_cornell(dataset, pipeline, options=GraspEvaluationOptions(seed=seed), limit=limit,
                                          progress=staged_progress(progress))
        table = grasp_table(evaluation)
        written = _write_grasp_tables(evaluation, table, out)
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


def _evaluate_sim(data_format: GraspData, path: Path | None, out: Path, *, limit: int | None, top_k: int,
                  split: SimSplit, objects: list[str] | None, every: int, seed: int, json_output: bool,
                  sim: bool) -> None:
    """``evaluate grasps --data builtin --sim``: the grasps executed in PyBullet."""
    from affordgrasp.evaluation.sim.results import scores_table, summary, write_sim_outputs
    from affordgrasp.evaluation.sim.run import SimEvaluationOptions, evaluate_views
    from affordgrasp.pipeline.core import Pipeline

    with reported_errors():
        if data_format is not GraspData.builtin:
            raise InputError(f"expected --sim with --data builtin (its objects' meshes and poses), got --data "
                             f"{data_format.value}")
        if not sim:
            raise InputError("expected --sim with --data builtin (its views have no labelled grasps), got none")
        options = SimEvaluationOptions(top_k=top_k, seed=seed)
        refuse_overwriting_inputs({"PATH": path}, {"--out": out})
    with reported_errors(), output_folder(out):
        dataset = built_dataset(Path(DEFAULT_DIR) if path is None else path, seed)
        views = simulated_views(dataset, split, objects, every, limit)
        pipeline = Pipeline(hand="franka_hand")
        with progress_bar() as progress:
            records = evaluate_views(dataset, views, pipeline, options=options, progress=staged_progress(progress))
        result = summary(records, options.methods, top_k, max_tilt_deg=options.checks.max_tilt_deg,
                         settings=options)
        written = write_sim_outputs(result, records, out)
    if json_output:
        print_json({"data": data_format.value, "sim": True, **result, "per_view": [r.to_dict() for r in records],
                    "files": {k: str(v) for k, v in written.items()}})
        return
    _show(scores_table(result))
    failed, errors = result["views_failed"], result["grasp_errors"]
    if failed:
        err_console.print(f"{len(failed)} view(s) without a prediction; the JSON says why", markup=False)
    if errors:
        err_console.print(f"{len(errors)} grasp(s) could not be simulated, e.g. {errors[0]['view']}: "
                          f"{errors[0]['reason']}", markup=False, soft_wrap=True)
    console.print(f"tables, figure and JSON written to {out}", markup=False)
