"""The knowledge base as RDF/Turtle: round trip, SPARQL, recorded predictions, bad files."""

from __future__ import annotations

import pytest

from affordgrasp.datasets.annotations import observations_from_annotations
from affordgrasp.errors import DatasetError, InputError
from affordgrasp.knowledge.evidence import observation_from_labels
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.schema import default_schema
from affordgrasp.knowledge.store import load_kb, query, record_predictions, save_kb

SCHEMA = default_schema()


@pytest.fixture()
def kb_file(tmp_path):
    kb = KnowledgeBase(SCHEMA).fit(observations_from_annotations(SCHEMA))
    return kb, save_kb(kb, tmp_path / "kb.ttl")


def test_round_trip_predicts_the_same(kb_file):
    kb, path = kb_file
    again = load_kb(path)
    assert again.schema == kb.schema
    for item in observations_from_annotations(SCHEMA)[:6]:
        for reasoner in ("bayes", "tree"):
            a = kb.predict(item.observation, reasoner=reasoner)
            b = again.predict(item.observation, reasoner=reasoner)
            assert [x for x, _ in a.affordances] == [x for x, _ in b.affordances]
            assert [p for _, p in a.affordances] == pytest.approx([p for _, p in b.affordances], abs=1e-12)


def test_sparql_answers_beyond_the_label(kb_file):
    kb, path = kb_file
    rows = query(path, """SELECT ?name WHERE { ?o a ag:Object ; rdfs:label ?name ;
                          ag:hasEnvironment ag:environment_kitchen ;
                          ag:hasAffordance ag:affordance_to_contain . } ORDER BY ?name""")
    names = [r["name"] for r in rows]
    expected = sorted(o.observation.name for o in observations_from_annotations(SCHEMA)
                      if "to_contain" in o.affordances and o.observation.posteriors["environment"].probabilities[
                          SCHEMA.attribute("environment").index("kitchen")] > 0)
    assert names == expected and "coffee_mug" in names
    weights = query(path, """SELECT ?w WHERE { ?r a ag:Relation ; ag:from ag:category_container ;
                             ag:to ag:environment_kitchen ; ag:weight ?w . }""")
    assert len(weights) == 1 and 0.0 < weights[0]["w"] <= 1.0
    assert query(path, "ASK { ag:shape_box a ag:Entity }") == [{"ask": True}]


def test_recorded_predictions_say_which_attribute_decided(kb_file):
    kb, path = kb_file
    obs = observation_from_labels(SCHEMA, {"category": "food"}, name="mystery")
    prediction = kb.predict(obs)
    record_predictions(path, [prediction], [obs])
    rows = query(path, """SELECT ?attr ?best WHERE { ?p a ag:Prediction ; rdfs:label "mystery" ;
                          ag:decidedBy ?a ; ag:bestAffordance ?best . ?a rdfs:label ?attr . }""")
    assert rows == [{"attr": "category", "best": f"ag:affordance_{prediction.best}"}]
    load_kb(path)  # still a loadable knowledge base


def test_bad_files_and_queries(tmp_path, kb_file):
    _, path = kb_file
    with pytest.raises(DatasetError, match="no such file"):
        load_kb(tmp_path / "missing.ttl")
    (tmp_path / "broken.ttl").write_text("@prefix ag: <urn:affordgrasp:> .\nag:kb a ")
    with pytest.raises(DatasetError, match="Turtle"):
        load_kb(tmp_path / "broken.ttl")
    (tmp_path / "other.ttl").write_text("<urn:x> <urn:y> <urn:z> .\n")
    with pytest.raises(DatasetError, match="knowledge base"):
        load_kb(tmp_path / "other.ttl")
    text = path.read_text().replace("posteriorsJson", "posteriorsJsn")
    (tmp_path / "cut.ttl").write_text(text)
    with pytest.raises(DatasetError, match="posteriors"):
        load_kb(tmp_path / "cut.ttl")
    with pytest.raises(InputError, match="SPARQL"):
        query(path, "SELEC nothing")
