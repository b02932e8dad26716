"""The RA-L 2019 release's evidence form, read as published: any predicate names, regions learnt."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import pytest

from affordgrasp.datasets.pracmln import (
    observations_from_evidence,
    parse_evidence,
    read_evidence,
    source_digest,
    unlabelled_records,
)
from affordgrasp.errors import DatasetError, InputError
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.regions import RegionModel
from affordgrasp.knowledge.schema import Schema
from affordgrasp.knowledge.store import load_kb, query, save_kb
from tests.knowledge.published_form import PREDICATES, published_records, published_text, write_published


def _schema(database) -> Schema:
    facts = [(p, v) for r in database.records for (p, v), t in r.truth.items() if t > 0]
    return Schema.from_evidence(facts, name="published")


@pytest.mark.parametrize("crlf", [True, False])
@pytest.mark.parametrize("trailing", [True, False])
def test_the_published_form_reads_one_record_per_block(tmp_path: Path, crlf: bool, trailing: bool) -> None:
    records = published_records(40, seed=3)
    path = tmp_path / "data.txt"
    path.write_text(published_text(records, crlf=crlf, trailing_separator=trailing), newline="")
    database = read_evidence(path)
    assert database.skipped == ()
    assert len(database.records) == len(records)
    for record, written in zip(database.records, records):
        assert record.entity == "x"
        assert {p: v[0] for p, v in record.facts.items()} == written
    schema = _schema(database)
    assert schema.attribute_names == ("shape", "material", "texture", "category", "environment")
    assert schema.affordance_predicate == "hasAffordance"
    assert schema.region is not None and set(schema.regions) == {r["graspRegion"] for r in records}


def test_regions_are_learnt_ranked_and_explained(tmp_path: Path) -> None:
    database = read_evidence(write_published(tmp_path / "data.txt", 300, seed=1))
    schema = _schema(database)
    labelled = observations_from_evidence(schema, database.records)
    assert all(sum(item.regions.values()) == 1.0 for item in labelled)
    kb = KnowledgeBase(schema).fit(labelled)
    jug = next(item.observation for item, r in zip(labelled, database.records)
               if r.facts["hasShape"] == ("cylinder",) and r.facts["hasMaterial"] == ("glass",)
               and r.facts["isA"] == ("vessel",))
    prediction = kb.predict(jug)
    assert prediction.best == "to_pour"
    regions = prediction.regions
    assert regions is not None and regions.affordance == "to_pour"
    assert regions.regions[0][0] == "2"  # the jug's pouring region in the fixture
    assert sum(p for _, p in regions.regions) == pytest.approx(1.0)
    assert [g for g, _ in regions.regions] == sorted(schema.regions, key=lambda g: -dict(regions.regions)[g])
    out = prediction.to_dict()
    assert out["regions"][0] == {"name": "2", "probability": pytest.approx(regions.regions[0][1], abs=1e-6)}
    explained = out["explanation"]["regions"]
    assert explained["for_affordance"] == "to_pour"
    assert explained["decided_by"] in {"affordance", *schema.attribute_names}
    ratios = [c["log_ratio"] for c in explained["contributions"]]
    assert ratios == sorted(ratios, reverse=True)
    # The log-ratios add up to the log-odds of the best region over the second.
    (_, p1), (_, p2) = regions.regions[:2]
    assert sum(v for _, v in regions.contributions) == pytest.approx(math.log(p1 / p2))


def test_region_model_refuses_a_schema_or_data_without_regions(tmp_path: Path) -> None:
    database = read_evidence(write_published(tmp_path / "data.txt", 20))
    schema = _schema(database)
    labelled = observations_from_evidence(schema, database.records)
    no_regions = Schema(schema.name, schema.attributes, schema.affordance_predicate, schema.affordances)
    with pytest.raises(InputError, match="grasp regions"):
        RegionModel.fit(no_regions, labelled)
    stripped = [type(item)(item.observation, item.affordances) for item in labelled]
    with pytest.raises(InputError, match="grasp region and an affordance"):
        RegionModel.fit(schema, stripped)
    assert KnowledgeBase(schema).fit(stripped).predict(stripped[0].observation).regions is None


def test_the_kb_file_keeps_regions_source_and_schema(tmp_path: Path) -> None:
    path = write_published(tmp_path / "data.txt", 150, seed=2)
    database = read_evidence(path)
    schema = _schema(database)
    kb = KnowledgeBase(schema).fit(observations_from_evidence(schema, database.records))
    digest = source_digest(database.paths)
    assert digest == hashlib.sha256(path.read_bytes()).hexdigest()
    out = save_kb(kb, tmp_path / "kb.ttl", source="data.txt", source_sha256=digest)
    loaded = load_kb(out)
    assert loaded.schema == schema
    observation = observations_from_evidence(schema, database.records[:1])[0].observation
    assert loaded.predict(observation).regions == kb.predict(observation).regions
    rows = query(out, "SELECT ?sha ?file ?schema WHERE { ag:kb ag:sourceSha256 ?sha ; ag:sourceFile ?file ; "
                      "ag:schemaSha256 ?schema }")
    assert rows[0]["sha"] == digest and rows[0]["file"] == "data.txt" and len(rows[0]["schema"]) == 64
    # Which regions are used to pour: learnt P(region | to_pour), and the objects seen pouring.
    learnt = query(out, "SELECT ?region ?p WHERE { ?r a ag:RegionRelation ; ag:from ag:affordance_to_pour ; "
                        "ag:to ?g ; ag:weight ?p . ?g rdfs:label ?region } ORDER BY DESC(?p)")
    assert learnt[0]["region"] == "2"
    assert sum(row["p"] for row in learnt) == pytest.approx(1.0)
    seen = query(out, "SELECT DISTINCT ?region WHERE { ?o a ag:Object ; ag:hasAffordance ag:affordance_to_pour ; "
                      "ag:graspRegion ?g . ?g rdfs:label ?region }")
    assert {row["region"] for row in seen} == {"2"}


def test_unlabelled_records_are_named(tmp_path: Path) -> None:
    records = published_records(6)
    del records[2]["hasAffordance"]
    database = parse_evidence(published_text(records), source="data.txt")
    schema = _schema(database)
    assert unlabelled_records(schema, database.records) == ["data.txt database 2 entity 'x'"]


def test_a_malformed_line_names_file_and_line(tmp_path: Path) -> None:
    text = published_text(published_records(4), crlf=False).replace("isA(x,", "isA(x;", 1)
    path = tmp_path / "data.txt"
    path.write_text(text)
    database = read_evidence(path)
    assert len(database.records) == 3
    (problem,) = database.skipped
    line = 1 + text.splitlines().index(next(l for l in text.splitlines() if l.startswith("isA(x;")))
    assert problem.path == str(path) and problem.reason.startswith(f"line {line}:")


def test_too_many_records_or_bytes_are_refused_before_parsing(tmp_path: Path) -> None:
    path = write_published(tmp_path / "data.txt", 50)
    with pytest.raises(DatasetError, match="at most 10 evidence records"):
        read_evidence(path, max_records=10)
    with pytest.raises(DatasetError, match="at most 100 bytes"):
        read_evidence(path, max_bytes=100)
    # A database of many entities is counted as it is parsed.
    text = "\n".join(f"hasShape(o{k},box)" for k in range(30))
    with pytest.raises(DatasetError, match="at most 20"):
        parse_evidence(text, max_records=20)
    assert len(read_evidence(path, max_records=50).records) == 50


def test_every_predicate_of_the_form_is_read_as_written() -> None:
    database = parse_evidence(published_text(published_records(3)))
    assert {p for r in database.records for p in r.facts} == set(PREDICATES)
    assert dict(database.domains) == {}
