"""The schema: thesis table 4.1 as data, another vocabulary without code changes, bad files."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from affordgrasp.errors import DatasetError, UnknownLabelError
from affordgrasp.knowledge.schema import (
    BUILTIN_SCHEMAS,
    Schema,
    SchemaMapping,
    builtin_mapping,
    builtin_schema,
    default_schema,
    read_schema_or_mapping,
)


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
    # A predicate not named hasX is an attribute of its own name.
    assert Schema.from_evidence([("shapeOf", "box"), ("hasAffordance", "to_eat")]).attribute_names == ("shapeOf",)


def test_follow_up_vocabulary_maps_its_predicates_and_keeps_unknown_ones():
    facts = [("hasShape", "sphere"), ("isA", "stationery"), ("canBeFound", "office"), ("hasAffordance", "to_cut"),
             ("graspRegion", "3-2"), ("graspRegion", "-1"), ("weighs", "heavy"), ("hasMaterial", "glass")]
    schema = Schema.from_evidence(facts, name="published")
    assert schema.attribute_names == ("shape", "category", "environment", "weighs", "material")
    assert schema.attribute("category").predicate == "isA"
    assert schema.attribute("environment").predicate == "canBeFound"
    assert schema.region is not None and schema.region.predicate == "graspRegion"
    assert schema.regions == ("3-2", "-1")
    assert "region" not in schema.attribute_names
    # The shipped mapping orders the hierarchy itself.
    mapped = Schema.from_evidence(facts, name="published", mapping=builtin_mapping("ardon2019"))
    assert mapped.attribute_names == ("shape", "material", "category", "environment", "weighs")
    assert Schema.from_dict(mapped.to_dict()) == mapped


def test_a_mapping_file_names_predicates_explicitly(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"format": "affordgrasp-schema", "version": 1, "name": "mine",
                                "attributes": [{"name": "kind", "predicate": "isA"},
                                               {"name": "room", "predicate": "foundIn", "contexts": 2}],
                                "affordance": {"predicate": "affords"}, "region": {"predicate": "holdAt"}}))
    mapping = read_schema_or_mapping(str(path))
    assert isinstance(mapping, SchemaMapping)
    schema = Schema.from_evidence([("foundIn", "office"), ("isA", "pen"), ("affords", "to_write"),
                                   ("holdAt", "tip"), ("foundIn", "kitchen")], mapping=mapping, name="mine")
    assert schema.attribute_names == ("kind", "room")
    assert schema.attribute("room").contexts == 2
    assert schema.affordance_predicate == "affords" and schema.regions == ("tip",)
    with pytest.raises(DatasetError, match="mapping"):
        Schema.from_file(path)
    assert isinstance(read_schema_or_mapping("ardon2018"), Schema)
    with pytest.raises(UnknownLabelError, match="schema file"):
        read_schema_or_mapping(str(tmp_path / "absent.json"))


@pytest.mark.parametrize("contexts", [1.7, True, 1e400, "2", 0, -1, None])
def test_contexts_must_be_a_whole_number(tmp_path, contexts):
    data = default_schema().to_dict()
    data["attributes"][3]["contexts"] = contexts
    path = tmp_path / "s.json"
    # json writes 1e400 as Infinity, which json reads back as a float
    path.write_text(json.dumps(data))
    with pytest.raises(DatasetError, match="contexts"):
        Schema.from_file(path)


@pytest.mark.parametrize("predicate", ["has Shape", "has\tShape", "", "1shape", "a/b", "p(x)"])
def test_predicates_that_cannot_be_saved_are_refused_on_reading(tmp_path, predicate):
    data = default_schema().to_dict()
    data["attributes"][0]["predicate"] = predicate
    with pytest.raises(DatasetError, match="predicate"):
        Schema.from_dict(data)


def test_non_string_names_are_refused():
    data = default_schema().to_dict()
    data["attributes"][0]["entities"] = [1, 2]
    with pytest.raises(DatasetError, match="string"):
        Schema.from_dict(data)


_JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                     lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children,
                                                                                        max_size=4), max_leaves=12)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["name", "attributes", "affordance", "region", "description"]), _JSON))
def test_any_json_is_a_schema_a_mapping_or_a_clear_error(fields):
    data = {"format": "affordgrasp-schema", "version": 1, **fields}
    for read in (Schema.from_dict, SchemaMapping.from_dict):
        try:
            read(data)
        except DatasetError:
            pass
