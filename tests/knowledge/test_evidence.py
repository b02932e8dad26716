"""Posteriors, observations, and pracmln evidence turned into them."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from affordgrasp.datasets.pracmln import parse_evidence
from affordgrasp.errors import InputError, UnknownLabelError
from affordgrasp.knowledge.evidence import (
    AttributePosterior,
    observation_from_labels,
    observations_from_annotations,
    observations_from_evidence,
)
from affordgrasp.knowledge.schema import default_schema

SCHEMA = default_schema()


def test_posterior_validation():
    shape = SCHEMA.attribute("shape")
    with pytest.raises(InputError, match="summing to 1"):
        AttributePosterior("shape", shape.entities, np.full(5, 0.3), "head")
    with pytest.raises(InputError, match="5 probabilities"):
        AttributePosterior("shape", shape.entities, np.ones(3) / 3, "head")
    with pytest.raises(InputError, match="summing to 1"):
        AttributePosterior("shape", shape.entities, np.array([np.nan, 1, 0, 0, 0]), "head")
    p = AttributePosterior("shape", shape.entities, np.array([0.1, 0.6, 0.1, 0.1, 0.1]), "head")
    assert p.best == "cylinder" and p.ranked(2)[0] == ("cylinder", 0.6)
    with pytest.raises(ValueError):
        p.probabilities[0] = 1.0  # read-only


def test_labels_become_one_hot_and_contexts_share_mass():
    obs = observation_from_labels(SCHEMA, {"shape": "box", "environment": ["kitchen", "office"]})
    env = obs.posteriors["environment"]
    assert env.probabilities[env.entities.index("kitchen")] == pytest.approx(0.5)
    assert env.probabilities[env.entities.index("office")] == pytest.approx(0.5)
    assert obs.posteriors["shape"].best == "box"
    assert "texture" not in obs.posteriors
    with pytest.raises(UnknownLabelError, match="'sphere'"):
        observation_from_labels(SCHEMA, {"shape": "sphere"})


DB = """
hasShape(cup,cylinder)
0.8 hasTexture(cup,smooth)
!hasTexture(cup,glass)
hasAffordance(cup,to_contain)
hasAffordance(cup,to_hand_over)
hasGraspRegion(cup,handle)
---
hasCategory(apple,food)
hasAffordance(apple,to_eat)
"""


def test_evidence_records_to_observations(caplog):
    database = parse_evidence(DB, source="test.db")
    with caplog.at_level(logging.WARNING):
        cup, apple = observations_from_evidence(SCHEMA, database.records)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "hasGraspRegion" in warnings[0].getMessage()
    texture = cup.observation.posteriors["texture"]
    assert texture.probabilities[texture.entities.index("smooth")] == pytest.approx(0.8)
    assert texture.probabilities[texture.entities.index("glass")] == 0.0
    # what is left of 1 is shared among the six textures not mentioned
    assert texture.probabilities[texture.entities.index("plastic")] == pytest.approx(0.2 / 6)
    assert dict(cup.affordances) == {"to_contain": 1.0, "to_hand_over": 1.0}
    assert set(apple.observation.posteriors) == {"category"}
    assert apple.observation.name == "apple"


def test_unknown_values_in_evidence_are_named():
    database = parse_evidence("hasShape(x,sphere)\nhasAffordance(x,to_eat)\n")
    with pytest.raises(UnknownLabelError, match="'sphere'"):
        observations_from_evidence(SCHEMA, database.records)
    database = parse_evidence("hasShape(x,box)\nhasAffordance(x,to_fly)\n")
    with pytest.raises(UnknownLabelError, match="'to_fly'"):
        observations_from_evidence(SCHEMA, database.records)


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
