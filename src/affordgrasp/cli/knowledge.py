"""``affordgrasp train | kb | evaluate kb``: attribute heads and the knowledge base."""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Any

import typer
from rich.table import Table
from rich.text import Text

from affordgrasp.cli._app import app
from affordgrasp.cli._common import (
    console,
    err_console,
    print_json,
    progress_bar,
    reported_errors,
    staged_progress,
    warn,
)
from affordgrasp.datasets.builtin import DEFAULT_DIR
from affordgrasp.errors import DatasetError, InputError
from affordgrasp.knowledge.schema import BUILTIN_SCHEMAS, Schema, builtin_schema, default_schema

train_app = typer.Typer(help="Train attribute heads.", no_args_is_help=True)
kb_app = typer.Typer(help="Learn, query and explain the affordance knowledge base.", no_args_is_help=True)
evaluate_app = typer.Typer(help="Reproduce the thesis's experiments.", no_args_is_help=True)
app.add_typer(train_app, name="train")
app.add_typer(kb_app, name="kb")
app.add_typer(evaluate_app, name="evaluate")

DATA_ROOT = Path(DEFAULT_DIR).parent
DEFAULT_MODEL = DATA_ROOT / "models" / "attributes.npz"
DEFAULT_CACHE = DATA_ROOT / "cache" / "features"


class TrainFormat(str, enum.Enum):
    builtin = "builtin"
    washington = "washington"
    mit67 = "mit67"


class EvaluationFormat(str, enum.Enum):
    builtin = "builtin"
    washington = "washington"


class ReasonerName(str, enum.Enum):
    bayes = "bayes"
    tree = "tree"


class ExecutorName(str, enum.Enum):
    """Where per-item batch work runs (:mod:`affordgrasp.batch.executors`)."""

    local = "local"
    process = "process"
    ray = "ray"


_EXECUTOR = typer.Option(ExecutorName.process, "--executor",
                         help="Where the per-image work runs: this process, a process pool, or a Ray cluster.")
_WORKERS = typer.Option(None, "--workers", min=1, help="Processes or Ray workers (default: one per CPU).")
_RAY_ADDRESS = typer.Option(None, "--ray-address", metavar="ADDR",
                            help="With --executor ray: the cluster to join (default: start a local one).")


def _executor(name: ExecutorName, workers: int | None, ray_address: str | None) -> Any:
    from affordgrasp.batch.executors import make_executor

    return make_executor(name.value, workers=workers, ray_address=ray_address)


def _schema(value: str | None) -> Schema:
    """A schema file, or the name of one that ships with the package; the default without."""
    if value is None:
        return default_schema()
    if value in BUILTIN_SCHEMAS:
        return builtin_schema(value)
    path = Path(value)
    if not path.is_file():
        raise InputError(f"expected a schema file or one of {', '.join(BUILTIN_SCHEMAS)}, got {value!r}")
    return Schema.from_file(path)


# -- train ----------------------------------------------------------------------------------------
@train_app.command("attributes")
def train_attributes(
    data_format: TrainFormat = typer.Option(..., "--data", help="Layout of the labelled images."),
    path: Path = typer.Argument(..., exists=True, file_okay=False, help="The data set's folder."),
    out: Path = typer.Option(DEFAULT_MODEL, "--out", dir_okay=False, help="Model file to write (.npz)."),
    schema_name: str = typer.Option(None, "--schema", help="Schema file or built-in schema name."),
    cache: Path = typer.Option(DEFAULT_CACHE, "--cache", file_okay=False, help="Feature cache folder."),
    split: str = typer.Option("train", "--split", help="Train on this split where the data set has one ('all': every image)."),
    executor_name: ExecutorName = _EXECUTOR,
    workers: int | None = _WORKERS,
    ray_address: str | None = _RAY_ADDRESS,
    json_output: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Train one calibrated head per attribute on frozen backbone features; save a versioned model."""
    from affordgrasp.batch.jobs import BackboneSpec, image_features
    from affordgrasp.datasets.labelled import labelled_images
    from affordgrasp.perception.training import train_attribute_model

    with reported_errors():
        executor = _executor(executor_name, workers, ray_address)
        schema = _schema(schema_name)
        found = labelled_images(data_format.value, path)
        images = [i for i in found.images if split == "all" or i.split in (None, split)]
        if not images:
            raise DatasetError(f"expected labelled images in {path} (split {split!r}), found none")
        backbone = BackboneSpec(cache)
        with progress_bar() as progress:
            task = progress.add_task("extracting features", total=len(images))
            features, _ = image_features([i.image_path for i in images], backbone, executor=executor,
                                         progress=lambda done, total: progress.update(task, completed=done))
        model = train_attribute_model(schema, images, features, backbone_name=backbone.name,
                                      training={"format": data_format.value, "path": str(path), "split": split})
        out.parent.mkdir(parents=True, exist_ok=True)
        model.save(out)
    summary = {"model": str(out), "backbone": model.backbone, "schema": schema.name, "images": len(images),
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


# -- kb -------------------------------------------------------------------------------------------
def _evidence(path: Path) -> Any:
    from affordgrasp.datasets.pracmln import read_evidence

    database = read_evidence(path)
    for skipped in database.skipped:
        warn(f"{skipped.path}: {skipped.reason}")
    return database


@kb_app.command("fit")
def kb_fit(
    out: Path = typer.Option(..., "--out", dir_okay=False, help="Knowledge-base file to write (Turtle)."),
    evidence: Path = typer.Option(None, "--evidence", exists=True, help="pracmln evidence file (.db) or folder."),
    builtin: bool = typer.Option(False, "--builtin", help="Learn from the built-in annotation table instead."),
    split: str = typer.Option("train", "--split", help="With --builtin: 'train', 'test' or 'all' objects."),
    schema_name: str = typer.Option(None, "--schema", help="Schema file or built-in name (default: from the evidence)."),
    json_output: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Learn the knowledge base (entities, relations Psi, reasoners) and store it as RDF/Turtle."""
    from affordgrasp.knowledge.evidence import observations_from_annotations, observations_from_evidence
    from affordgrasp.knowledge.kb import KnowledgeBase
    from affordgrasp.knowledge.store import save_kb

    with reported_errors():
        if (evidence is None) == (not builtin):
            raise InputError("expected exactly one of --evidence FILE or --builtin, got "
                             + ("both" if builtin else "neither"))
        if builtin:
            schema = _schema(schema_name)
            labelled = observations_from_annotations(schema, split=None if split == "all" else split)
        else:
            database = _evidence(evidence)
            if schema_name is None:
                facts = [(p, v) for r in database.records for (p, v), t in r.truth.items() if t > 0.0]
                schema = Schema.from_evidence(facts, name=evidence.stem, domains=database.domains)
            else:
                schema = _schema(schema_name)
            labelled = observations_from_evidence(schema, database.records)
        kb = KnowledgeBase(schema).fit(labelled)
        save_kb(kb, out)
    summary = {"kb": str(out), **kb.describe(), "attributes": list(schema.attribute_names),
               "affordances": list(schema.affordances)}
    if json_output:
        print_json(summary)
    else:
        console.print(f"learnt {summary['observations']} observations, {summary['entities']} entities, "
                      f"{summary['relations']} relations (schema {schema.name}) -> {out}", markup=False)


def _predictions(kb_path: Path, evidence: Path, reasoner: ReasonerName) -> tuple[Any, list[Any], list[Any]]:
    from affordgrasp.knowledge.evidence import observations_from_evidence
    from affordgrasp.knowledge.store import load_kb

    kb = load_kb(kb_path)
    labelled = observations_from_evidence(kb.schema, _evidence(evidence).records)
    observations = [item.observation for item in labelled]
    return kb, observations, [kb.predict(o, reasoner=reasoner.value) for o in observations]


@kb_app.command("predict")
def kb_predict(
    kb_path: Path = typer.Option(..., "--kb", exists=True, dir_okay=False, help="Knowledge-base file."),
    evidence: Path = typer.Option(..., "--evidence", exists=True, help="pracmln evidence file (.db) or folder."),
    reasoner: ReasonerName = typer.Option(ReasonerName.bayes, "--reasoner", help="bayes (calibrated) or tree (thesis)."),
    record: bool = typer.Option(False, "--record", help="Also store the predictions in the KB file for queries."),
    json_output: bool = typer.Option(False, "--json", help="Print a JSON list, one object per record."),
) -> None:
    """Ranked affordances for every record of an evidence file (absent attributes are missing evidence)."""
    from affordgrasp.knowledge.store import record_predictions

    with reported_errors():
        _, observations, predictions = _predictions(kb_path, evidence, reasoner)
        if record:
            record_predictions(kb_path, predictions, observations)
    if json_output:
        print_json([p.to_dict() for p in predictions])
        return
    table = Table(title=Text(f"affordances ({reasoner.value})"))
    for column in ("record", "best", "p", "also holds", "decided by", "missing"):
        table.add_column(column)
    for p in predictions:
        table.add_row(Text(p.name), p.best, f"{p.affordances[0][1]:.2f}", ", ".join(p.holds[1:]) or "-",
                      p.decided_by or "-", ", ".join(p.missing) or "-")
    console.print(table)


@kb_app.command("explain")
def kb_explain(
    kb_path: Path = typer.Option(..., "--kb", exists=True, dir_okay=False, help="Knowledge-base file."),
    evidence: Path = typer.Option(..., "--evidence", exists=True, help="pracmln evidence file (.db) or folder."),
    entity: str = typer.Option(None, "--entity", help="Only the record of this entity."),
    reasoner: ReasonerName = typer.Option(ReasonerName.bayes, "--reasoner", help="bayes (calibrated) or tree (thesis)."),
    json_output: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """The ranked path through the hierarchy and the attributes that moved each decision."""
    with reported_errors():
        _, _, predictions = _predictions(kb_path, evidence, reasoner)
        if entity is not None:
            predictions = [p for p in predictions if p.name == entity]
            if not predictions:
                raise InputError(f"expected a record of entity {entity!r} in {evidence}, got none")
    if json_output:
        print_json([{"name": p.name, "best": p.best, **p.to_dict()["explanation"]} for p in predictions])
        return
    for p in predictions:
        path = " -> ".join(f"{s.attribute}={'/'.join(s.entities)}{'' if s.observed else ' (inferred)'}" for s in p.path)
        console.print(Text(f"{p.name}: {p.best} ({p.affordances[0][1]:.2f}) via {path}"))
        for c in p.contributions:
            console.print(Text(f"    {c.attribute:12s} {c.value:+.3f}  {c.evidence}"))


@kb_app.command("query")
def kb_query(
    sparql: str = typer.Argument(..., help="SPARQL SELECT or ASK; prefix ag: <urn:affordgrasp:> is added if absent."),
    kb_path: Path = typer.Option(..., "--kb", exists=True, dir_okay=False, help="Knowledge-base file."),
    json_output: bool = typer.Option(False, "--json", help="Print a JSON list of rows."),
) -> None:
    """Query the knowledge base with SPARQL."""
    from affordgrasp.knowledge.store import query

    with reported_errors():
        rows = query(kb_path, sparql)
    if json_output:
        print_json(rows)
        return
    if not rows:
        console.print("no rows")
        return
    table = Table()
    for column in rows[0]:
        table.add_column(Text(column))
    for row in rows:
        table.add_row(*(Text("" if v is None else str(v)) for v in row.values()))
    console.print(table)


# -- evaluate kb ------------------------------------------------------------------------------------
@evaluate_app.command("kb")
def evaluate_kb_command(
    data_format: EvaluationFormat = typer.Option(EvaluationFormat.builtin, "--data", help="Layout of the data set."),
    path: Path = typer.Argument(None, file_okay=False,
                                help="The data set's folder (default: the built-in one, built when absent)."),
    cache: Path = typer.Option(DEFAULT_CACHE, "--cache", file_okay=False, help="Feature cache folder."),
    out: Path = typer.Option(Path("evaluation-results") / "kb", "--out", file_okay=False,
                             help="Folder for the tables (Markdown, CSV) and figures (PNG)."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice."),
    executor_name: ExecutorName = _EXECUTOR,
    workers: int | None = _WORKERS,
    ray_address: str | None = _RAY_ADDRESS,
    json_output: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Per-attribute accuracy and affordance top-1/top-3, without and with environment (thesis 4.3).

    Built-in: its annotated test objects are held out.
    Washington RGB-D Object: instance 1 of every category is held out, without superquadric fits.
    """
    from affordgrasp.batch.jobs import BackboneSpec, image_features
    from affordgrasp.cli.demo import built_dataset
    from affordgrasp.datasets.labelled import labelled_images
    from affordgrasp.evaluation.knowledge import (
        THESIS_AFFORDANCE_ACCURACY,
        THESIS_ATTRIBUTE_ACCURACY,
        evaluate_kb,
        items_from_builtin,
        items_from_washington,
        superquadric_fits,
    )
    from affordgrasp.evaluation.outputs import write_kb_outputs

    with reported_errors():
        executor = _executor(executor_name, workers, ray_address)
        schema = default_schema()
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
            features, probs = image_features([i.image_path for i in images], BackboneSpec(cache), executor=executor,
                                             progress=lambda d, t: update("extracting features", d, t))
            # Washington frames are not fitted: their shape has no superquadric source.
            fits = (superquadric_fits(dataset, seed=seed, progress=update)
                    if data_format is EvaluationFormat.builtin else [None] * len(items))
            result = evaluate_kb(schema, items, images, features, probs, fits, progress=update)
        written = write_kb_outputs(result, out)
    if json_output:
        print_json({**result.to_dict(), "files": {k: str(v) for k, v in written.items()}})
        return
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
    console.print(f"tables and figures written to {out}", markup=False)
