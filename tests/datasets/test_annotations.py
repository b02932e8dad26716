"""The built-in annotation table as labelled observations, and the knowledge base learnt from it."""

from __future__ import annotations

import pytest

from affordgrasp.datasets._assets import catalogue
from affordgrasp.datasets.annotations import builtin_knowledge_base, observations_from_annotations
from affordgrasp.errors import UnknownLabelError
from affordgrasp.knowledge.schema import default_schema

SCHEMA = default_schema()


def test_builtin_annotations_as_observations():
    train = observations_from_annotations(SCHEMA, split="train")
    test = observations_from_annotations(SCHEMA, split="test")
    assert len(train) + len(test) == len(observations_from_annotations(SCHEMA))
    assert {o.observation.name for o in train}.isdisjoint({o.observation.name for o in test})
    mug = next(o for o in train if o.observation.name == "coffee_mug")
    assert mug.observation.posteriors["category"].best == "container"
    assert "to_contain" in mug.affordances
    with pytest.raises(UnknownLabelError):
        observations_from_annotations(SCHEMA, split="validation")


def test_the_builtin_knowledge_base_learns_every_annotated_object():
    kb = builtin_knowledge_base()
    assert kb.schema == SCHEMA
    assert sorted(o.observation.name for o in kb.training_) == sorted(a.name for a in catalogue())
