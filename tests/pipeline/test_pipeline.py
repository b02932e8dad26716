"""The whole pipeline: affordance-constrained grasps, the result and its published JSON schema."""

from __future__ import annotations

import json
from importlib import resources

import jsonschema
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from affordgrasp.errors import DegenerateCloudError, InputError
from affordgrasp.evaluation.synthetic import view_cloud
from affordgrasp.geometry.hand import load_hand
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.geometry.triangulation import grasp_candidates
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.knowledge.kb import KnowledgeBase, builtin_knowledge_base
from affordgrasp.knowledge.schema import default_schema
from affordgrasp.perception.perceiver import PerceptionOptions
from affordgrasp.pipeline.core import Pipeline, PipelineOptions, PredictionResult, constrained_grasps, fit_cloud

SCHEMA_JSON = json.loads(resources.files("affordgrasp").joinpath("data", "prediction.schema.json").read_text())
# A cup-sized cylinder standing on a table 0.6 m in front of an OpenCV camera looking down 45 degrees.
CAM2TABLE = np.eye(4)
CAM2TABLE[:3, :3] = Rotation.from_euler("x", -135, degrees=True).as_matrix()
CAM2TABLE[:3, 3] = [0.0, -0.42, 0.42]
TABLE2CAM = np.linalg.inv(CAM2TABLE)


def _object(scale, exponents):
    """A superquadric standing on the table (z up), in the camera frame, and the table plane."""
    obj2table = np.eye(4)
    obj2table[2, 3] = scale[2]
    obj2cam = TABLE2CAM @ obj2table
    truth = Superquadric(scale=np.array(scale), exponents=np.array(exponents), rotation=obj2cam[:3, :3],
                         translation=obj2cam[:3, 3])
    plane = SupportPlane(normal=CAM2TABLE[2, :3], offset_m=float(CAM2TABLE[2, 3]))
    return truth, plane


def _cloud(truth, seed=0):
    rng = np.random.default_rng(seed)
    points = view_cloud(truth, rng, n_points=6000, partial=True, noise=0.01).points_m
    return points


@pytest.fixture(scope="module")
def cup():
    truth, plane = _object([0.04, 0.04, 0.06], [0.1, 1.0])
    return _cloud(truth), plane


def test_containers_are_grasped_on_the_central_band(cup):
    points, plane = cup
    fitted = fit_cloud(points, viewpoint=np.zeros(3), support_plane=plane, rng=np.random.default_rng(0))
    candidates = grasp_candidates(fitted.superquadric, fitted.points_m)
    hand = load_hand("icub")
    grasps = constrained_grasps(candidates, fitted.superquadric, hand, contain=True, support_plane=fitted.support_plane)
    assert grasps.contain and grasps.band == (3, 4, 5, 6)
    assert grasps.before and grasps.after
    for region in grasps.after:
        assert set(region.slabs) <= {3, 4, 5, 6}
        assert region.affordance_fit == 1.0
    np.testing.assert_allclose(grasps.vertical, plane.normal)
    # each band region is one side of the cup: its centroid is well off the axis
    off_axis = [np.linalg.norm(np.cross(r.region.centroid_m - fitted.superquadric.translation, grasps.vertical))
                for r in grasps.after]
    assert min(off_axis) > 0.02
    assert [r.score for r in grasps.after] == sorted((r.score for r in grasps.after), reverse=True)
    others = constrained_grasps(candidates, fitted.superquadric, hand, contain=False, support_plane=fitted.support_plane)
    assert not others.contain and len(others.after) == len(others.before)


def test_regions_near_the_support_are_penalised():
    truth, plane = _object([0.05, 0.05, 0.012], [0.1, 1.0])  # a flat puck, like the candle of thesis table 5.3
    fitted = fit_cloud(_cloud(truth), viewpoint=np.zeros(3), support_plane=plane, rng=np.random.default_rng(0))
    candidates = grasp_candidates(fitted.superquadric, fitted.points_m)
    grasps = constrained_grasps(candidates, fitted.superquadric, load_hand("icub"), contain=False,
                                support_plane=fitted.support_plane)
    assert grasps.after
    for region in grasps.after:
        assert region.height_m < 0.025 and region.clearance < 1.0
        assert region.score == pytest.approx(region.density * region.affordance_fit * region.clearance * region.opening)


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


def test_complete_cloud_gets_a_stable_pose():
    """A closed ellipsoid is one region round the whole object; its pose must not depend on noise."""
    truth = Superquadric(scale=np.array([0.04, 0.03, 0.05]), exponents=np.array([1.0, 1.0]), translation=np.array([0, 0, 0.6]))
    points = view_cloud(truth, np.random.default_rng(1), n_points=3000, noise=0.005).points_m
    poses = []
    for seed in (0, 1):
        fitted = fit_cloud(points, complete=True, rng=np.random.default_rng(seed))
        candidates = grasp_candidates(fitted.superquadric, fitted.points_m)
        grasps = constrained_grasps(candidates, fitted.superquadric, load_hand("icub"), contain=False, up=[0, 0, 1])
        assert grasps.after
        poses.append(grasps.after[0].pose)
        # the hand goes to a candidate of the region, on the surface, not to its centroid near the centre
        region = grasps.after[0].region
        assert np.min(np.linalg.norm(candidates.points_m[region.point_indices] - poses[-1].grasp_point_m, axis=1)) < 0.06
    assert poses[0].approach @ poses[1].approach > 0.9


def test_sparse_clouds_still_get_regions_for_every_affordance():
    truth, plane = _object([0.1, 0.1, 0.1], [1.0, 1.0])  # a 20 cm ball seen by 60 points
    points = view_cloud(truth, np.random.default_rng(0), n_points=60, partial=True, noise=0.01).points_m
    fitted = fit_cloud(points, viewpoint=np.zeros(3), support_plane=plane, rng=np.random.default_rng(0))
    candidates = grasp_candidates(fitted.superquadric, fitted.points_m)
    for contain in (False, True):
        grasps = constrained_grasps(candidates, fitted.superquadric, load_hand("icub"), contain=contain,
                                    support_plane=fitted.support_plane)
        assert grasps.after, contain


def test_scoring_and_pipeline_settings_are_checked():
    from affordgrasp.errors import UnknownLabelError
    from affordgrasp.pipeline.core import PipelineOptions, ScoringOptions

    with pytest.raises(InputError, match="infeasible_factor"):
        ScoringOptions(infeasible_factor=1.5)
    with pytest.raises(InputError, match="clearance_m"):
        ScoringOptions(clearance_m=0.0)
    with pytest.raises(UnknownLabelError, match="to_contian"):
        Pipeline(builtin_knowledge_base(), options=PipelineOptions(scoring=ScoringOptions(contain_affordance="to_contian")))
