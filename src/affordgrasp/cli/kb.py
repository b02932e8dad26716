"""``affordgrasp kb``: learn, query and explain the affordance knowledge base."""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Any

import typer
from rich.table import Table
from rich.text import Text

from affordgrasp.cli._app import app
from affordgrasp.cli._common import (
    check_output_file,
    console,
    print_json,
    refuse_overwriting_inputs,
    reported_errors,
    schema,
    warn,
)
from affordgrasp.cli._options import (
    EVIDENCE,
    KB,
    REASONER,
    ReasonerName,
    json_option,
    output_file_option,
    schema_option,
)
from affordgrasp.errors import InputError
from affordgrasp.knowledge.schema import Schema

kb_app = typer.Typer(help="Learn, query and explain the affordance knowledge base.", no_args_is_help=True)
app.add_typer(kb_app, name="kb")


def _evidence(path: Path) -> Any:
    from affordgrasp.datasets.pracmln import read_evidence

    database = read_evidence(path)
    for skipped in database.skipped:
        warn(f"{skipped.path}: {skipped.reason}")
    return database


def _schema_for_evidence(database: Any, evidence: Path, schema_name: str | None) -> Schema:
    """The schema named (a complete one, or a mapping resolved on the evidence), else the
    evidence's own vocabulary."""
    from affordgrasp.knowledge.schema import read_schema_or_mapping

    facts = [(p, v) for r in database.records for (p, v), t in r.truth.items() if t > 0.0]
    if schema_name is None:
        return Schema.from_evidence(facts, name=evidence.stem, domains=database.domains)
    chosen = read_schema_or_mapping(schema_name)
    if isinstance(chosen, Schema):
        return chosen
    return Schema.from_evidence(facts, name=evidence.stem, domains=database.domains, mapping=chosen)


def _report_unlabelled(chosen: Schema, database: Any) -> list[Any]:
    """The records that state an affordance; each other one named in a warning."""
    from affordgrasp.datasets.pracmln import unlabelled_records

    unlabelled = unlabelled_records(chosen, database.records)
    shown = unlabelled[:5]
    if unlabelled:
        warn(f"{len(unlabelled)} record(s) state no {chosen.affordance_predicate} and were not learnt from: "
             + "; ".join(shown) + ("; ..." if len(unlabelled) > len(shown) else ""))
    return [r for r in database.records if r.facts.get(chosen.affordance_predicate)]


@kb_app.command("fit")
def kb_fit(
    out: Path = output_file_option(..., "--out", help="Knowledge-base file to write (Turtle)."),
    evidence: Path = typer.Option(None, "--evidence", exists=True, help="pracmln evidence file (.db) or folder."),
    builtin: bool = typer.Option(False, "--builtin", help="Learn from the built-in annotation table instead."),
    split: str = typer.Option("train", "--split", help="With --builtin: 'train', 'test' or 'all' objects."),
    schema_name: str = schema_option("Schema file or built-in name, or a mapping of predicates to attributes "
                                     "(ardon2019; entities from the evidence). Default: from the evidence."),
    json_output: bool = json_option(),
) -> None:
    """Learn the knowledge base (entities, relations Psi, reasoners, grasp regions) and store it as RDF/Turtle."""
    from affordgrasp.datasets.annotations import observations_from_annotations
    from affordgrasp.datasets.pracmln import observations_from_evidence, source_digest
    from affordgrasp.knowledge.kb import KnowledgeBase
    from affordgrasp.knowledge.store import save_kb

    unlabelled = 0
    source: dict[str, Any] = {}
    with reported_errors():
        if (evidence is None) == (not builtin):
            raise InputError("expected exactly one of --evidence FILE or --builtin, got "
                             + ("both" if builtin else "neither"))
        refuse_overwriting_inputs({"--evidence": evidence}, {"--out": out})
        check_output_file(out)
        if builtin:
            chosen = schema(schema_name)
            labelled = observations_from_annotations(chosen, split=None if split == "all" else split)
        else:
            database = _evidence(evidence)
            chosen = _schema_for_evidence(database, evidence, schema_name)
            records = _report_unlabelled(chosen, database)
            unlabelled = len(database.records) - len(records)
            if not records:
                raise InputError(f"expected records with {chosen.affordance_predicate} facts in {evidence}, got none")
            labelled = observations_from_evidence(chosen, records)
            source = {"source": str(evidence), "source_sha256": source_digest(database.paths)}
        kb = KnowledgeBase(chosen).fit(labelled)
        save_kb(kb, out, **source)
    summary = {"kb": str(out), **kb.describe(), "attributes": list(chosen.attribute_names),
               "affordances": list(chosen.affordances), "regions": list(chosen.regions),
               "unlabelled_records": unlabelled, **source}
    if json_output:
        print_json(summary)
    else:
        console.print(f"learnt {summary['observations']} observations, {summary['entities']} entities, "
                      f"{summary['relations']} relations"
                      + (f", {len(chosen.regions)} grasp regions" if chosen.regions else "")
                      + f" (schema {chosen.name}) -> {out}", markup=False)


def _predictions(kb_path: Path, evidence: Path, reasoner: ReasonerName) -> tuple[Any, list[Any], list[Any]]:
    from affordgrasp.datasets.pracmln import observations_from_evidence
    from affordgrasp.knowledge.store import load_kb

    kb = load_kb(kb_path)
    labelled = observations_from_evidence(kb.schema, _evidence(evidence).records)
    observations = [item.observation for item in labelled]
    return kb, observations, kb.predict_many(observations, reasoner=reasoner.value)


class PredictReasoner(str, enum.Enum):
    bayes = "bayes"
    tree = "tree"
    mln = "mln"


class MLNReading(str, enum.Enum):
    functional = "functional"
    declared = "declared"


def _mln_predictions(mln_path: Path, evidence: Path, reading: MLNReading, kb_path: Path | None) -> list[Any]:
    """Predictions of a pracmln network on every record (the KB, when given, names the affordance
    and region predicates and adds its affordances and regions as candidates)."""
    from affordgrasp.knowledge.mln import mln_prediction, read_mln
    from affordgrasp.knowledge.store import load_schema

    network = read_mln(mln_path)
    kb_schema = load_schema(kb_path) if kb_path is not None else None
    options: dict[str, Any] = {"reading": reading.value}
    if kb_schema is not None:
        options.update(affordance_predicate=kb_schema.affordance_predicate, affordances=kb_schema.affordances,
                       region_predicate=kb_schema.region.predicate if kb_schema.region else "graspRegion",
                       regions=kb_schema.regions)
    reasoner = network.reasoner(**options)
    query = {reasoner.affordance_predicate, reasoner.region_predicate}
    return [mln_prediction(reasoner, record.entity, {k: v for k, v in record.truth.items() if k[0] not in query})
            for record in _evidence(evidence).records]


@kb_app.command("predict")
def kb_predict(
    kb_path: Path = typer.Option(None, "--kb", exists=True, dir_okay=False,
                                 help="Knowledge-base file (needed except with --reasoner mln)."),
    evidence: Path = EVIDENCE,
    reasoner: PredictReasoner = typer.Option(PredictReasoner.bayes, "--reasoner",
                                             help="bayes (calibrated), tree (thesis) or mln (a pracmln "
                                                  "network, --mln)."),
    mln_path: Path = typer.Option(None, "--mln", exists=True, dir_okay=False,
                                  help="With --reasoner mln: the pracmln .mln file (weighted formulas)."),
    reading: MLNReading = typer.Option(MLNReading.functional, "--reading",
                                       help="With --reasoner mln: one affordance and region per object "
                                            "(functional) or every atom on its own (declared)."),
    record: bool = typer.Option(False, "--record", help="Also store the predictions in the KB file for queries."),
    json_output: bool = json_option("Print a JSON list, one object per record."),
) -> None:
    """Ranked affordances and grasp regions for every record of an evidence file (absent attributes are
    missing evidence)."""
    from affordgrasp.knowledge.store import record_predictions

    with reported_errors():
        if reasoner is PredictReasoner.mln:
            if mln_path is None:
                raise InputError("expected --mln FILE with --reasoner mln, got none")
            if record:
                raise InputError("expected --record with the knowledge base's own reasoners, got --reasoner mln")
            predictions = _mln_predictions(mln_path, evidence, reading, kb_path)
        else:
            if kb_path is None:
                raise InputError(f"expected --kb FILE with --reasoner {reasoner.value}, got none")
            if mln_path is not None:
                raise InputError(f"expected --mln only with --reasoner mln, got --reasoner {reasoner.value}")
            if record:  # a read-only or unwritable knowledge base is refused before the predictions
                refuse_overwriting_inputs({"--evidence": evidence}, {"--kb": kb_path})
                check_output_file(kb_path)
            _, observations, predictions = _predictions(kb_path, evidence, ReasonerName(reasoner.value))
            if record:
                record_predictions(kb_path, predictions, observations)
    if json_output:
        print_json([p.to_dict() for p in predictions])
        return
    table = Table(title=Text(f"affordances ({reasoner.value})"))
    with_regions = any(p.regions is not None for p in predictions)
    for column in ("record", "best", "p", "also holds", "decided by", "missing", *(("region", "p region")
                                                                                   if with_regions else ())):
        table.add_column(column)
    for p in predictions:
        region = (p.regions.regions[0] if p.regions is not None and p.regions.regions else None)
        table.add_row(Text(p.name), p.best, f"{p.affordances[0][1]:.2f}", ", ".join(p.holds[1:]) or "-",
                      p.decided_by or "-", ", ".join(p.missing) or "-",
                      *((region[0] if region else "-", f"{region[1]:.2f}" if region else "-") if with_regions else ()))
    console.print(table)


@kb_app.command("explain")
def kb_explain(
    kb_path: Path = KB,
    evidence: Path = EVIDENCE,
    entity: str = typer.Option(None, "--entity", help="Only the record of this entity."),
    reasoner: ReasonerName = REASONER,
    json_output: bool = json_option("Print JSON."),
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
        if p.regions is not None and p.regions.regions:
            region, probability = p.regions.regions[0]
            console.print(Text(f"    grasp region {region} ({probability:.2f}) for {p.regions.affordance}, decided by "
                               f"{p.regions.decided_by or '-'}"))


@kb_app.command("query")
def kb_query(
    sparql: str = typer.Argument(..., help="SPARQL SELECT, ASK, CONSTRUCT or DESCRIBE (read-only, this file only); "
                                 "prefixes ag:, rdfs:, rdf: and xsd: are predefined."),
    kb_path: Path = KB,
    timeout: float = typer.Option(10.0, "--timeout", help="Seconds the query may run before it is stopped."),
    json_output: bool = json_option("Print a JSON list of rows (CONSTRUCT and DESCRIBE: subject, predicate, object)."),
) -> None:
    """Query the knowledge base with SPARQL."""
    from affordgrasp.knowledge.store import query

    with reported_errors():
        rows = query(kb_path, sparql, timeout_s=timeout)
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


def evaluate_pracmln(path: Path | None, *, protocol: Any, folds: int, holdout: float | None, mln_path: Path | None,
                     schema_name: str | None, out: Path, seed: int, json_output: bool) -> None:
    """``affordgrasp evaluate kb --data pracmln FILE``: our reasoners, a frequency table and
    (with ``--mln``) a pracmln network on the file's records, k-fold or one held-out fraction."""
    from affordgrasp.cli._common import output_folder
    from affordgrasp.datasets.pracmln import source_digest
    from affordgrasp.evaluation.outputs import JSON_NAME, write_json
    from affordgrasp.evaluation.pracmln_cv import cross_validate, holdout as run_holdout, score_table
    from affordgrasp.evaluation.tables import write_table
    from affordgrasp.knowledge.mln import read_mln

    with reported_errors():
        if path is None:
            raise InputError("expected the evidence file after --data pracmln, got none")
        if protocol is not None:
            raise InputError(f"expected --folds or --holdout with --data pracmln, got --protocol {protocol.value}")
        if not path.exists():
            raise InputError(f"expected a pracmln evidence file, got {path} (no such file)")
        with output_folder(out):
            database = _evidence(path)
            chosen = _schema_for_evidence(database, path, schema_name)
            records = _report_unlabelled(chosen, database)
            network = read_mln(mln_path) if mln_path is not None else None
            if holdout is None:
                result = cross_validate(chosen, records, folds=folds, seed=seed, mln=network)
            else:
                result = run_holdout(chosen, records, test_fraction=holdout, seed=seed, mln=network)
            table = score_table(result)
            summary = {"data": "pracmln", "evidence": str(path), "evidence_sha256": source_digest(database.paths),
                       "mln": None if mln_path is None else str(mln_path), **result.to_dict(),
                       "unlabelled_records": len(database.records) - len(records)}
            written = write_table(table, out, "pracmln_cv")
            written[JSON_NAME] = write_json(summary, out / JSON_NAME)
    if json_output:
        print_json({**summary, "files": {k: str(v) for k, v in written.items()}})
        return
    shown = Table(title=Text(table.title))
    for k, column in enumerate(table.columns):
        shown.add_column(column, justify="left" if k == 0 else "right")
    for row in table.rows:
        shown.add_row(*(Text(cell) for cell in row))
    console.print(shown)
    console.print(f"tables written to {out}", markup=False)
