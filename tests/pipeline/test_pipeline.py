"""The whole pipeline: its checks, the result and its published JSON schema."""

from __future__ import annotations

import json
from importlib import resources

import jsonschema
import numpy as np
import pytest

from affordgrasp.datasets.annotations import builtin_knowledge_base, observations_from_annotations
from affordgrasp.errors import DegenerateCloudError, InputError, UnknownLabelError
from affordgrasp.geometry import scoring
from affordgrasp.geometry.scoring import ScoringOptions
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.knowledge.evidence import AttributePosterior, LabelledObservation, Observation
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.schema import builtin_schema, default_schema
from affordgrasp.perception.perceiver import PerceptionOptions
from affordgrasp.pipeline.core import Pipeline, PipelineOptions
from affordgrasp.pipeline.result import PredictionResult
from tests.geometry.tabletop import camera_view, standing_object
from tests.geometry.test_cues import camera as camera_at, open_cup, seen_from

SCHEMA_JSON = json.loads(resources.files("affordgrasp").joinpath("data", "prediction.schema.json").read_text())


@pytest.fixture(scope="module")
def cup():
    """A cup-sized cylinder standing on a table, seen from one side."""
    truth, plane = standing_object([0.04, 0.04, 0.06], [0.1, 1.0])
    return camera_view(truth), plane


def test_pipeline_result_follows_the_published_schema(cup):
    points, plane = cup
    pipeline = Pipeline(builtin_knowledge_base())
    result = pipeline.predict(points, viewpoint=np.zeros(3), support_plane=plane, room="kitchen",
                              frame_id="camera_color_optical_frame", name="cup")
    assert isinstance(result, PredictionResult)
    payload = json.loads(json.dumps(result.to_dict()))
    jsonschema.validate(payload, SCHEMA_JSON)
    assert payload["frame_id"] == "camera_color_optical_frame"
    assert set(payload["attributes"]) == {"shape", "environment"}  # no image: texture and category are missing
    assert payload["missing_attributes"] == ["texture", "category"]
    assert payload["attributes"]["shape"]["best"] == "cylinder"
    probabilities = [a["probability"] for a in payload["affordances"]]
    assert probabilities == sorted(probabilities, reverse=True)
    for region in payload["grasps"]["after"]:
        assert region["pose"]["frame_id"] == "camera_color_optical_frame"
        assert np.linalg.norm(region["pose"]["quaternion_xyzw"]) == pytest.approx(1.0)
    if payload["grasps"]["contain"]:
        assert set(payload["grasps"]["after"][0]["slabs"]) <= {3, 4, 5, 6}
    assert payload["timings_s"]["total"] >= payload["timings_s"]["fit"]


def test_a_tampered_result_fails_the_schema(cup):
    points, plane = cup
    payload = Pipeline(builtin_knowledge_base()).predict(points, support_plane=plane).to_dict()
    payload["affordances"][0]["probability"] = 1.5
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(json.loads(json.dumps(payload)), SCHEMA_JSON)


def test_pipeline_rejects_bad_input():
    with pytest.raises(InputError, match="never fitted"):
        Pipeline(KnowledgeBase(default_schema()))
    pipeline = Pipeline(builtin_knowledge_base())
    with pytest.raises(DegenerateCloudError):
        pipeline.predict(np.zeros((1, 3)))
    with pytest.raises(InputError):
        pipeline.predict(np.full((100, 3), np.nan))
    with pytest.raises(InputError, match="room"):
        pipeline.predict(np.random.default_rng(0).normal(size=(500, 3)) * 0.03 + [0, 0, 0.6], room="garage")


def test_the_pipeline_reports_the_perceivers_heads_and_backbone():
    from affordgrasp.perception.backbone import EfficientNetLite0

    default = Pipeline(builtin_knowledge_base())
    assert isinstance(default.backbone, EfficientNetLite0) and default.model is None
    assert default.backbone is default.perceiver.backbone
    given = EfficientNetLite0(batch_size=2)
    assert Pipeline(builtin_knowledge_base(), backbone=given).backbone is given


def test_reconsidering_a_result_in_another_room_equals_predicting_there(cup):
    points, plane = cup
    pipeline = Pipeline(builtin_knowledge_base())
    in_office = pipeline.predict(points, support_plane=plane, room="office")
    in_kitchen = pipeline.predict(points, support_plane=plane, room="kitchen")
    again = pipeline.reconsider(in_office, room="kitchen")
    assert again.fitted is in_office.fitted and again.candidates is in_office.candidates  # not refitted
    assert in_office.prediction.affordances != in_kitchen.prediction.affordances  # the room matters here
    assert again.prediction.affordances == in_kitchen.prediction.affordances
    assert [r.pose.to_dict() for r in again.grasps.after] == [r.pose.to_dict() for r in in_kitchen.grasps.after]
    assert again.timings_s["fit"] == in_office.timings_s["fit"]
    with pytest.raises(InputError, match="room"):
        pipeline.reconsider(in_office, room="garage")


def test_inputs_the_perceiver_cannot_use_fail_before_the_fit(monkeypatch, cup):
    points, _ = cup
    monkeypatch.setattr("affordgrasp.pipeline.core.fit_cloud", lambda *a, **k: pytest.fail("the fit ran"))
    scene = np.zeros((64, 64, 3), dtype=np.uint8)
    options = PipelineOptions(perception=PerceptionOptions(use_label_free=False))
    with pytest.raises(InputError, match="use_label_free=True to read a scene image"):
        Pipeline(builtin_knowledge_base(), options=options).predict(points, scene=scene)
    with pytest.raises(InputError, match="scene image or a room name, got both"):
        Pipeline(builtin_knowledge_base()).predict(points, scene=scene, room="kitchen")


def test_the_contain_affordance_is_checked_against_the_schema():
    with pytest.raises(UnknownLabelError, match="to_contian"):
        Pipeline(builtin_knowledge_base(), options=PipelineOptions(scoring=ScoringOptions(contain_affordance="to_contian")))


def test_the_package_exports_the_scoring_names():
    import affordgrasp.pipeline

    for name in scoring.__all__:
        assert getattr(affordgrasp.pipeline, name) is getattr(scoring, name)


# -- the cloud's cues -------------------------------------------------------------------------
TABLE = SupportPlane(normal=np.array([0.0, 0.0, 1.0]), offset_m=0.0)


@pytest.fixture(scope="module")
def open_cup_view():
    """An open cup on a table (table frame, z up) seen from 45 degrees above: points, camera."""
    centre = camera_at(45.0)
    return seen_from(open_cup(), centre), centre


@pytest.fixture(scope="module")
def geometric_kb():
    """A knowledge base on the affordgrasp schema that has learnt the cavity of the built-in
    objects: open for those that contain, none for the others (the other cues missing)."""
    schema = builtin_schema("affordgrasp")
    cavity = schema.attribute("cavity")
    labelled = []
    for item in observations_from_annotations(schema):
        entity = "open" if item.affordances.get("to_contain", 0.0) > 0.0 else "none"
        posteriors = {**item.observation.posteriors, "cavity": AttributePosterior.one_hot(cavity, [entity])}
        labelled.append(LabelledObservation(Observation(posteriors, item.observation.name), item.affordances))
    return KnowledgeBase(schema).fit(labelled)


def _no_cues(monkeypatch):
    monkeypatch.setattr("affordgrasp.pipeline.core.cloud_cues", lambda *args, **kwargs: None)


def _probability(result, affordance):
    return dict(result.prediction.affordances)[affordance]


def test_with_the_affordgrasp_schema_the_pipeline_reports_the_cloud_cues(open_cup_view, geometric_kb, monkeypatch):
    points, centre = open_cup_view
    pipeline = Pipeline(geometric_kb)
    result = pipeline.predict(points, viewpoint=centre, support_plane=TABLE, name="open cup")
    payload = json.loads(json.dumps(result.to_dict()))
    jsonschema.validate(payload, SCHEMA_JSON)
    assert {"cavity", "proportion", "size"} <= set(payload["attributes"])
    for name, best in (("cavity", "open"), ("proportion", "compact"), ("size", "hand_sized")):
        attribute = payload["attributes"][name]
        assert attribute["best"] == best and attribute["source"] == "cloud" and attribute["probability"] <= 0.9
    cues = payload["cues"]
    assert cues["cavity"] > 0.08 and cues["height_m"] == pytest.approx(0.09, abs=0.01)
    assert cues["extent_m"] == pytest.approx(0.09, abs=0.01) and np.allclose(cues["vertical"], [0, 0, 1])
    assert "cues" in payload["timings_s"]
    again = pipeline.reconsider(result, room="kitchen")
    assert again.cues is result.cues and "cavity" in again.observation.posteriors
    # The knowledge base weighs the cavity: without the cues, containing is less likely.
    _no_cues(monkeypatch)
    blind = pipeline.predict(points, viewpoint=centre, support_plane=TABLE, name="open cup")
    assert blind.to_dict()["cues"] is None and "cavity" in blind.prediction.missing
    assert _probability(result, "to_contain") > _probability(blind, "to_contain")


def test_a_closed_cup_has_no_open_cavity(cup, geometric_kb):
    points, plane = cup
    result = Pipeline(geometric_kb).predict(points, viewpoint=np.zeros(3), support_plane=plane)
    assert result.observation.posteriors["cavity"].best == "none"
    assert result.cues.cavity < 0.02


def test_with_the_thesis_schema_the_cues_change_nothing_but_their_report(cup, monkeypatch):
    points, plane = cup
    pipeline = Pipeline(builtin_knowledge_base())
    assert pipeline.kb.schema.name == "ardon2018"
    with_cues = pipeline.predict(points, viewpoint=np.zeros(3), support_plane=plane, room="kitchen").to_dict()
    _no_cues(monkeypatch)
    without = pipeline.predict(points, viewpoint=np.zeros(3), support_plane=plane, room="kitchen").to_dict()
    assert with_cues["cues"] is not None and without["cues"] is None
    for key in ("points", "superquadric", "attributes", "missing_attributes", "affordances", "holds", "explanation",
                "grasps"):
        assert with_cues[key] == without[key], key
