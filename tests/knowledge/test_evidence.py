"""Posteriors and observations: validation, one-hot labels, shared context mass."""

from __future__ import annotations

import numpy as np
import pytest

from affordgrasp.errors import InputError, UnknownLabelError
from affordgrasp.knowledge.evidence import AttributePosterior, observation_from_labels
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


def test_probabilities_near_the_float_limit_are_refused_without_a_warning():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InputError, match="summing to 1"):
            AttributePosterior("shape", ("box", "round"), np.array([1e308, 1e308]), "head")
