"""The schema: thesis table 4.1 as data, another vocabulary without code changes, bad files."""

from __future__ import annotations

import json

import pytest

from affordgrasp.errors import DatasetError, UnknownLabelError
from affordgrasp.knowledge.schema import BUILTIN_SCHEMAS, Schema, builtin_schema, default_schema


def test_default_schema_is_thesis_table_4_1():
    schema = default_schema()
    assert schema.attribute_names == ("shape", "texture", "category", "environment")
    assert schema.attribute("shape").entities == ("box", "cylinder", "irregular", "long", "round")
    assert len(schema.attribute("texture").entities) == 8
    assert schema.attribute("category").entities == ("container", "food", "personal", "miscellaneous", "utensils")
    assert schema.attribute("environment").contexts == 2
    assert "play-room" in schema.attribute("environment").entities
    assert schema.affordances == ("to_contain", "to_eat", "to_hand_over", "to_clean", "to_wear", "to_brush",
                                  "to_squeeze")


def test_every_builtin_schema_loads_and_round_trips():
    for name in BUILTIN_SCHEMAS:
        schema = builtin_schema(name)
        assert Schema.from_dict(schema.to_dict()) == schema
    extended = builtin_schema("extended")
    assert "material" in extended.attribute_names
    assert {"to_pour", "to_write", "to_cut", "to_stack"} <= set(extended.affordances)


def test_unknown_labels_are_named():
    schema = default_schema()
    with pytest.raises(UnknownLabelError, match="'sphere'"):
        schema.check_labels("shape", ["box", "sphere"])
    with pytest.raises(UnknownLabelError, match="'to_fly'"):
        schema.check_labels("affordance", ["to_fly"])
    with pytest.raises(UnknownLabelError, match="color"):
        schema.attribute("color")
    with pytest.raises(UnknownLabelError, match="nope"):
        builtin_schema("nope")


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(format="other"), "format"),
    (lambda d: d.update(version=9), "version"),
    (lambda d: d["attributes"][0]["entities"].append("box"), "distinct shape entities"),
    (lambda d: d["attributes"][1].update(name="shape"), "distinct attribute names"),
    (lambda d: d["attributes"][0].update(entities=[]), "expected entities"),
    (lambda d: d["attributes"][3].update(contexts=9), "contexts"),
    (lambda d: d["attributes"][0]["entities"].append("two words"), "names of letters"),
    (lambda d: d.pop("affordance"), "affordance"),
])
def test_malformed_schema_files_raise_dataset_error(tmp_path, mutate, message):
    data = default_schema().to_dict()
    mutate(data)
    path = tmp_path / "schema.json"
    path.write_text(json.dumps(data))
    with pytest.raises(DatasetError, match=message):
        Schema.from_file(path)


def test_unreadable_schema_files(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        Schema.from_file(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(DatasetError, match="JSON"):
        Schema.from_file(tmp_path / "bad.json")


def test_vocabulary_from_evidence_facts():
    facts = [("hasShape", "cylinder"), ("hasMaterial", "glass"), ("hasAffordance", "to_pour"),
             ("hasShape", "box"), ("hasAffordance", "to_stack")]
    schema = Schema.from_evidence(facts, name="kitchen", domains={"shape": ("round",)})
    assert schema.attribute_names == ("shape", "material")
    assert schema.attribute("shape").entities == ("cylinder", "box", "round")
    assert schema.attribute("material").predicate == "hasMaterial"
    assert schema.affordances == ("to_pour", "to_stack")
    with pytest.raises(DatasetError, match="hasAffordance"):
        Schema.from_evidence([("hasShape", "box")])
    with pytest.raises(DatasetError, match="hasX"):
        Schema.from_evidence([("shapeOf", "box"), ("hasAffordance", "to_eat")])
