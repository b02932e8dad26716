"""``affordgrasp kb``: learn, query and explain the affordance knowledge base."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.table import Table
from rich.text import Text

from affordgrasp.cli._app import app
from affordgrasp.cli._common import console, print_json, reported_errors, schema, warn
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


@kb_app.command("fit")
def kb_fit(
    out: Path = output_file_option(..., "--out", help="Knowledge-base file to write (Turtle)."),
    evidence: Path = typer.Option(None, "--evidence", exists=True, help="pracmln evidence file (.db) or folder."),
    builtin: bool = typer.Option(False, "--builtin", help="Learn from the built-in annotation table instead."),
    split: str = typer.Option("train", "--split", help="With --builtin: 'train', 'test' or 'all' objects."),
    schema_name: str = schema_option("Schema file or built-in name (default: from the evidence)."),
    json_output: bool = json_option(),
) -> None:
    """Learn the knowledge base (entities, relations Psi, reasoners) and store it as RDF/Turtle."""
    from affordgrasp.datasets.annotations import observations_from_annotations
    from affordgrasp.datasets.pracmln import observations_from_evidence
    from affordgrasp.knowledge.kb import KnowledgeBase
    from affordgrasp.knowledge.store import save_kb

    with reported_errors():
        if (evidence is None) == (not builtin):
            raise InputError("expected exactly one of --evidence FILE or --builtin, got "
                             + ("both" if builtin else "neither"))
        if builtin:
            chosen = schema(schema_name)
            labelled = observations_from_annotations(chosen, split=None if split == "all" else split)
        else:
            database = _evidence(evidence)
            if schema_name is None:
                facts = [(p, v) for r in database.records for (p, v), t in r.truth.items() if t > 0.0]
                chosen = Schema.from_evidence(facts, name=evidence.stem, domains=database.domains)
            else:
                chosen = schema(schema_name)
            labelled = observations_from_evidence(chosen, database.records)
        kb = KnowledgeBase(chosen).fit(labelled)
        save_kb(kb, out)
    summary = {"kb": str(out), **kb.describe(), "attributes": list(chosen.attribute_names),
               "affordances": list(chosen.affordances)}
    if json_output:
        print_json(summary)
    else:
        console.print(f"learnt {summary['observations']} observations, {summary['entities']} entities, "
                      f"{summary['relations']} relations (schema {chosen.name}) -> {out}", markup=False)


def _predictions(kb_path: Path, evidence: Path, reasoner: ReasonerName) -> tuple[Any, list[Any], list[Any]]:
    from affordgrasp.datasets.pracmln import observations_from_evidence
    from affordgrasp.knowledge.store import load_kb

    kb = load_kb(kb_path)
    labelled = observations_from_evidence(kb.schema, _evidence(evidence).records)
    observations = [item.observation for item in labelled]
    return kb, observations, [kb.predict(o, reasoner=reasoner.value) for o in observations]


@kb_app.command("predict")
def kb_predict(
    kb_path: Path = KB,
    evidence: Path = EVIDENCE,
    reasoner: ReasonerName = REASONER,
    record: bool = typer.Option(False, "--record", help="Also store the predictions in the KB file for queries."),
    json_output: bool = json_option("Print a JSON list, one object per record."),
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


@kb_app.command("query")
def kb_query(
    sparql: str = typer.Argument(..., help="SPARQL SELECT or ASK; prefix ag: <urn:affordgrasp:> is added if absent."),
    kb_path: Path = KB,
    json_output: bool = json_option("Print a JSON list of rows."),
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
