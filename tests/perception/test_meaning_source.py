"""The meaning source: what WordNet says the ImageNet classes seen in a crop are for."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from affordgrasp.errors import InputError
from affordgrasp.knowledge.schema import builtin_schema, default_schema
from affordgrasp.perception.imagenet import N_CLASSES, imagenet_table
from affordgrasp.perception.perceiver import AttributePerceiver
from affordgrasp.perception.sources import SourceOptions, meaning_from_imagenet

SCHEMA = builtin_schema("affordgrasp")
MEANING = SCHEMA.attribute("meaning")
TABLE = imagenet_table()
MUG, BANANA, HAMMER, TABBY, TENCH = 504, 954, 587, 281, 0
CAP = SourceOptions().meaning_confidence


def _probs(**by_class: float) -> np.ndarray:
    p = np.zeros(N_CLASSES)
    for class_id, value in by_class.items():
        p[int(class_id.lstrip("c"))] = value
    return p


def test_a_sure_classifier_gives_its_class_meaning_exactly_the_cap():
    posterior = meaning_from_imagenet(MEANING, _probs(c504=1.0), TABLE)
    assert posterior.best == "vessel" and posterior.source == "imagenet"
    assert posterior.probabilities.max() == pytest.approx(CAP)
    others = np.delete(posterior.probabilities, MEANING.index("vessel"))
    np.testing.assert_allclose(others, (1.0 - CAP) / (len(MEANING.entities) - 1))
    assert "coffee mug" in posterior.reason and "container.n.01" in posterior.reason


def test_mass_is_renormalised_over_classes_with_a_meaning():
    # A cat says nothing about what the object is for: the same posterior with or without it.
    alone = meaning_from_imagenet(MEANING, _probs(c504=0.6, c954=0.2), TABLE)
    with_cat = meaning_from_imagenet(MEANING, _probs(c504=0.6, c954=0.2, c281=0.2), TABLE)
    np.testing.assert_allclose(alone.probabilities, with_cat.probabilities)
    p = dict(zip(MEANING.entities, alone.probabilities, strict=True))
    assert p["vessel"] > p["edible"] > p["handheld"] == pytest.approx(p["brush"])
    # Without the cap the split would be 3:1; mixing with the uniform keeps the order and the cap.
    uniform = 1.0 / len(MEANING.entities)
    keep = (CAP - uniform) / (1.0 - uniform)
    assert p["vessel"] == pytest.approx(keep * 0.75 + (1.0 - keep) * uniform)


@given(st.integers(0, 2**32 - 1), st.integers(1, N_CLASSES), st.floats(0.2, 1.0))
def test_the_posterior_is_a_distribution_under_the_cap(seed, n_seen, cap):
    # A classifier's belief spread at random over n_seen random classes.
    rng = np.random.default_rng(seed)
    probs = np.zeros(N_CLASSES)
    probs[rng.choice(N_CLASSES, size=n_seen, replace=False)] = rng.dirichlet(np.full(n_seen, 0.3))
    options = SourceOptions(meaning_confidence=cap, min_meaning_mass=0.01)
    posterior = meaning_from_imagenet(MEANING, probs, TABLE, options=options)
    mapped = probs[[m != "" for m in TABLE.meanings]].sum()
    if mapped < 0.01 or cap <= 1.0 / len(MEANING.entities):
        assert posterior is None
        return
    assert posterior.probabilities.sum() == pytest.approx(1.0)
    assert posterior.probabilities.max() <= cap + 1e-9
    assert posterior.probabilities.min() >= (1.0 - cap) / (len(MEANING.entities) - 1) - 1e-9


def test_too_little_mass_on_classes_with_a_meaning_is_no_evidence():
    mostly_animals = _probs(c504=0.3, c281=0.5, c0=0.2)  # 30 % on a class with a meaning
    assert meaning_from_imagenet(MEANING, mostly_animals, TABLE) is None
    assert meaning_from_imagenet(MEANING, _probs(c281=1.0), TABLE) is None
    assert meaning_from_imagenet(MEANING, mostly_animals, TABLE,
                                 options=SourceOptions(min_meaning_mass=0.25)).best == "vessel"
    # A classifier that knows nothing puts about a third of its mass on classes with a meaning.
    assert meaning_from_imagenet(MEANING, np.full(N_CLASSES, 1.0 / N_CLASSES), TABLE) is None


def test_an_attribute_without_meanings_gets_nothing():
    category = default_schema().attribute("category")
    assert meaning_from_imagenet(category, _probs(c504=1.0), TABLE) is None


def test_a_cap_at_or_below_uniform_leaves_nothing_to_say():
    options = SourceOptions(meaning_confidence=1.0 / len(MEANING.entities))
    assert meaning_from_imagenet(MEANING, _probs(c504=1.0), TABLE, options=options) is None


@pytest.mark.parametrize("options", [SourceOptions(meaning_confidence=0.0), SourceOptions(meaning_confidence=1.5),
                                     SourceOptions(min_meaning_mass=0.0), SourceOptions(min_meaning_mass=2.0)])
def test_settings_out_of_range_are_refused(options):
    with pytest.raises(InputError, match="meaning"):
        meaning_from_imagenet(MEANING, _probs(c504=1.0), TABLE, options=options)


def test_probabilities_are_checked():
    with pytest.raises(InputError, match="1000"):
        meaning_from_imagenet(MEANING, np.ones(10), TABLE)


def test_the_perceiver_asks_the_source_only_where_the_schema_has_a_meaning():
    probs = _probs(c587=0.9, c281=0.1)
    found = AttributePerceiver(SCHEMA).sources(imagenet_probs=probs)
    (posterior,) = found["meaning"]
    assert posterior.best == "handheld" and posterior.probabilities.max() == pytest.approx(CAP)
    assert "meaning" not in AttributePerceiver(default_schema()).sources(imagenet_probs=probs)
    assert AttributePerceiver(SCHEMA).sources(imagenet_probs=_probs(c281=1.0))["meaning"] == []
    assert AttributePerceiver(SCHEMA).sources()["meaning"] == []
