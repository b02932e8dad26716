"""Label-free sources: superquadric shape, ImageNet category and rooms, named rooms, the cloud's cues; fusion."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from affordgrasp.errors import InputError, UnknownLabelError
from affordgrasp.geometry.cues import CloudCues
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.knowledge.evidence import AttributePosterior
from affordgrasp.knowledge.schema import builtin_schema, default_schema
from affordgrasp.perception.fusion import FusionOptions, fuse
from affordgrasp.perception.cues import CueRules, cavity_from_cues, proportion_from_cues, size_from_cues
from affordgrasp.perception.imagenet import imagenet_table
from affordgrasp.perception.perceiver import AttributePerceiver, PerceptionOptions
from affordgrasp.perception.sources import (
    ShapeRules,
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
    sq = _sq(scale_cm, exponents)
    posterior = shape_from_superquadric(SHAPE, sq, residual_m=residual)
    assert np.all(posterior.probabilities > 0.0)  # the cap's share: no rule vetoes a shape
    assert posterior.probabilities.sum() == pytest.approx(1.0)
    relative = None if residual is None else residual / float(sq.scale.mean())
    assert posterior.probabilities.max() <= ShapeRules().confidence_cap(relative, 5) + 1e-12


def test_shape_confidence_is_capped_and_falls_with_the_fit_residual():
    rules = ShapeRules()
    sq = _sq((3, 3, 6), (0.1, 1.0))  # a textbook cylinder
    perfect = shape_from_superquadric(SHAPE, sq)
    assert perfect.best == "cylinder" and 0.7 < perfect.probabilities.max() <= rules.cap
    residuals = np.linspace(0.0, 0.04, 9)
    caps = [rules.confidence_cap(r / 0.04, 5) for r in residuals]  # over the mean semi-axis, 4 cm
    assert np.all(np.diff(caps) < 0.0)  # a worse fit may say less, never more
    posteriors = [shape_from_superquadric(SHAPE, sq, residual_m=r) for r in residuals]
    assert all(p.probabilities.max() <= cap + 1e-12 for p, cap in zip(posteriors, caps))
    cylinder = [p.probabilities[SHAPE.index("cylinder")] for p in posteriors]
    assert cylinder[0] > 0.7 and max(cylinder[2:]) < 0.25  # a fit 1 cm off: the model's shape is a guess
    assert rules.confidence_cap(0.2, 5) == pytest.approx(0.2 + (0.8 - 0.2) / 2)  # halfway at cap_residual
    # A model a fifth off the points (a bowl's blob, say) says irregular, but not loudly.
    poor = shape_from_superquadric(SHAPE, _sq((8, 8, 3), (1.0, 1.0)), residual_m=0.0107)
    assert poor.best == "irregular" and poor.probabilities.max() <= 0.55
    with pytest.raises(InputError, match="cap"):
        ShapeRules(cap=1.5)
    with pytest.raises(InputError, match="long_ratio"):
        ShapeRules(long_ratio=5.0, long_ratio_round=4.5)


def test_shape_source_speaks_only_of_shapes_it_knows():
    extended = builtin_schema("extended").attribute("shape")
    posterior = shape_from_superquadric(extended, _sq((5, 4, 3), (0.1, 0.1)))
    assert posterior.best == "box"
    flat = posterior.probabilities[extended.index("flat")]
    assert flat == pytest.approx(posterior.probabilities[extended.index("conical")])  # the cap's share only
    assert posterior.probabilities.max() <= ShapeRules().confidence_cap(None, len(extended.entities)) + 1e-12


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


# -- the cloud's cues -------------------------------------------------------------------------
GEOMETRIC = builtin_schema("affordgrasp")
CAVITY, PROPORTION, SIZE = (GEOMETRIC.attribute(a) for a in ("cavity", "proportion", "size"))


def _cues(extents_cm=(10, 8, 8), cavity=0.0) -> CloudCues:
    height, length, width = (e / 100.0 for e in extents_cm)
    length, width = max(length, width), min(length, width)
    return CloudCues(vertical=np.array([0.0, 0.0, 1.0]), height_m=height, length_m=length, width_m=width,
                     cavity=cavity, cavity_depth_m=None if not cavity else 0.04, view_elevation_rad=0.8,
                     n_points=3000)


@pytest.mark.parametrize("extents_cm, cavity, expected", [
    ((10, 8, 8), 0.3, ("open", "compact", "hand_sized")),  # a mug
    ((7, 17, 16), 0.6, ("open", "compact", "hand_sized")),  # a bowl
    ((2, 25, 25), 0.0, ("none", "flat", "large")),  # a plate
    ((3, 20, 14), 0.0, ("none", "flat", "hand_sized")),  # a book lying down
    ((1.5, 20, 2), 0.0, ("none", "elongated", "hand_sized")),  # a knife: elongated wins over flat
    ((30, 7.5, 7.5), 0.0, ("none", "elongated", "large")),  # a bottle
    ((3, 4, 3), 0.0, ("none", "compact", "small")),  # a toy brick
])
def test_cue_sources_name_textbook_objects(extents_cm, cavity, expected):
    cues = _cues(extents_cm, cavity)
    got = (cavity_from_cues(CAVITY, cues), proportion_from_cues(PROPORTION, cues), size_from_cues(SIZE, cues))
    assert tuple(p.best for p in got) == expected
    assert all(p.source == "cloud" and p.reason for p in got)


@given(st.tuples(*[st.floats(0.2, 80.0)] * 3), st.one_of(st.none(), st.floats(0.0, 1.0)))
def test_cue_posteriors_are_distributions_within_their_caps(extents_cm, cavity):
    rules = CueRules()
    cues = _cues(extents_cm, cavity)
    for source, attribute, cap in ((cavity_from_cues, CAVITY, rules.cavity_cap),
                                   (proportion_from_cues, PROPORTION, rules.proportion_cap),
                                   (size_from_cues, SIZE, rules.size_cap)):
        posterior = source(attribute, cues, rules=rules)
        if posterior is None:
            assert source is cavity_from_cues and cavity is None  # unknown: no posterior
            continue
        assert posterior.entities == attribute.entities
        assert posterior.probabilities.sum() == pytest.approx(1.0)
        assert np.all(posterior.probabilities > 0.0) and posterior.probabilities.max() <= cap + 1e-12


def test_memberships_are_soft_and_monotone():
    shares = np.linspace(0.0, 0.3, 31)
    p_open = [cavity_from_cues(CAVITY, _cues(cavity=c)).probabilities[CAVITY.index("open")] for c in shares]
    assert np.all(np.diff(p_open) >= -1e-12) and 0.3 < np.interp(CueRules().open_share, shares, p_open) < 0.7
    sizes = np.geomspace(2, 60, 40)
    large = [size_from_cues(SIZE, _cues((s, s / 2, s / 3))).probabilities[SIZE.index("large")] for s in sizes]
    assert np.all(np.diff(large) >= -1e-12) and large[0] < 0.1 < 0.85 < large[-1]


def test_cue_sources_speak_only_of_what_they_know():
    assert cavity_from_cues(CAVITY, _cues(cavity=None)) is None  # unknown: the KB treats it as missing
    other = builtin_schema("extended").attribute("shape")
    assert cavity_from_cues(other, _cues(cavity=0.3)) is None  # no entity it knows
    assert size_from_cues(other, _cues()) is None
    with pytest.raises(InputError, match="CloudCues"):
        size_from_cues(SIZE, {"extent_m": 0.1})
    for bad in ({"cavity_cap": 1.2}, {"open_share": 0.0}, {"elongated_ratio": 0.9},
                {"small_extent_m": 0.3, "large_extent_m": 0.2}, {"ratio_scale": float("nan")}):
        with pytest.raises(InputError):
            CueRules(**bad)


def test_the_perceiver_adds_cue_posteriors_for_the_schemas_attributes_only():
    cues = _cues((10, 8, 8), 0.3)
    found = AttributePerceiver(GEOMETRIC).sources(cues=cues)
    assert {a for a, ps in found.items() if ps} == {"cavity", "proportion", "size"}
    assert found["cavity"][0].best == "open"
    thesis = AttributePerceiver(SCHEMA).sources(cues=cues)
    assert not any(thesis.values()) and "cavity" not in thesis  # the thesis's schema has none of them
    assert AttributePerceiver(GEOMETRIC).sources(cues=_cues(cavity=None))["cavity"] == []  # unknown: missing
    observation = AttributePerceiver(GEOMETRIC).perceive(cues=cues)
    assert set(observation.posteriors) == {"cavity", "proportion", "size"}
    no_label_free = AttributePerceiver(GEOMETRIC, options=PerceptionOptions(use_label_free=False))
    assert not any(no_label_free.sources(cues=cues).values())
