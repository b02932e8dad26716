"""Label-free sources: superquadric shape, ImageNet category and rooms, named rooms; fusion."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from affordgrasp.errors import InputError, UnknownLabelError
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.knowledge.evidence import AttributePosterior
from affordgrasp.knowledge.schema import builtin_schema, default_schema
from affordgrasp.perception.fusion import FusionOptions, fuse
from affordgrasp.perception.imagenet import imagenet_table
from affordgrasp.perception.sources import (
    category_from_imagenet,
    environment_from_imagenet,
    environment_from_room,
    shape_from_superquadric,
)

SCHEMA = default_schema()
SHAPE = SCHEMA.attribute("shape")
CATEGORY = SCHEMA.attribute("category")
ENVIRONMENT = SCHEMA.attribute("environment")


def _sq(scale_cm, exponents):
    return Superquadric(scale=np.array(scale_cm) / 100.0, exponents=np.array(exponents))


@pytest.mark.parametrize("scale_cm, exponents, residual, expected", [
    ((5, 4, 3), (0.1, 0.1), 0.002, "box"),
    ((3, 3, 6), (0.1, 1.0), 0.002, "cylinder"),
    ((4, 4, 4), (1.0, 1.0), 0.001, "round"),
    ((1, 1.2, 6), (0.1, 0.1), 0.002, "long"),
    ((3, 3, 20), (0.1, 1.0), 0.002, "long"),
    ((4, 4, 4), (1.0, 1.0), 0.008, "irregular"),
])
def test_shape_rules_name_textbook_shapes(scale_cm, exponents, residual, expected):
    posterior = shape_from_superquadric(SHAPE, _sq(scale_cm, exponents), residual_m=residual)
    assert posterior.best == expected
    assert posterior.source == "superquadric" and "e1=" in posterior.reason


@given(st.tuples(*[st.floats(1.0, 15.0)] * 3), st.tuples(*[st.floats(0.1, 2.0)] * 2),
       st.one_of(st.none(), st.floats(0.0, 0.05)))
def test_shape_posterior_is_always_a_distribution(scale_cm, exponents, residual):
    posterior = shape_from_superquadric(SHAPE, _sq(scale_cm, exponents), residual_m=residual)
    assert np.all(posterior.probabilities > 0.0)  # the floor: no rule vetoes a shape
    assert posterior.probabilities.sum() == pytest.approx(1.0)


def test_shape_source_speaks_only_of_shapes_it_knows():
    extended = builtin_schema("extended").attribute("shape")
    posterior = shape_from_superquadric(extended, _sq((5, 4, 3), (0.1, 0.1)))
    assert posterior.best == "box"
    flat = posterior.probabilities[extended.index("flat")]
    assert flat == pytest.approx(posterior.probabilities[extended.index("conical")])  # floor only


def _one_hot(index: int, mass: float = 1.0) -> np.ndarray:
    p = np.full(1000, (1.0 - mass) / 999)
    p[index] = mass
    return p


def test_category_from_imagenet_classes():
    table = imagenet_table()
    mug = category_from_imagenet(CATEGORY, _one_hot(504), table)
    assert mug.best == "container" and "coffee mug" in mug.reason
    teddy = category_from_imagenet(CATEGORY, _one_hot(850, 0.6), table)
    assert teddy.best == "miscellaneous"
    assert teddy.probabilities.max() < mug.probabilities.max()  # less mass, less certainty
    assert category_from_imagenet(CATEGORY, _one_hot(0), table) is None  # a tench: no category
    with pytest.raises(InputError, match="1000"):
        category_from_imagenet(CATEGORY, np.ones(10), table)


def test_environment_from_scene_objects_and_named_rooms():
    table = imagenet_table()
    scene = 0.5 * _one_hot(435) + 0.5 * _one_hot(504, 0.0)
    assert environment_from_imagenet(ENVIRONMENT, scene, table).best == "bathroom"
    room = environment_from_room(ENVIRONMENT, "Living Room")
    assert room.best == "livingroom" and room.probabilities.max() == pytest.approx(0.9)
    assert environment_from_room(ENVIRONMENT, "playroom").best == "play-room"
    with pytest.raises(UnknownLabelError, match="garage"):
        environment_from_room(ENVIRONMENT, "garage")


def _post(p, source="head"):
    return AttributePosterior("shape", SHAPE.entities, np.array(p, float), source)


def test_fusion_pools_agreement_and_survives_a_zero():
    a = _post([0.6, 0.4, 0, 0, 0])
    b = _post([0.7, 0.0, 0.1, 0.1, 0.1], source="superquadric")
    fused = fuse([a, b], options=FusionOptions(weights={"head": 1.0, "superquadric": 1.0}))
    assert fused.best == "box" and fused.probabilities[0] > 0.7
    assert fused.probabilities[1] > 0.0  # b's zero on cylinder is not a veto
    assert "head" in fused.reason and "superquadric" in fused.reason
    # a heavier weight pulls the result towards its source
    c = _post([0.0, 1.0, 0, 0, 0], source="room")
    assert fuse([a, c], options=FusionOptions(weights={"head": 1.0, "room": 3.0})).best == "cylinder"
    assert fuse([a]) is a
    with pytest.raises(InputError, match="at least one"):
        fuse([])
    other = AttributePosterior("category", CATEGORY.entities, np.full(5, 0.2), "head")
    with pytest.raises(InputError, match="same"):
        fuse([a, other])
