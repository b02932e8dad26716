"""Tracking one object over frames: the warm path, the cold fallback, the carried stages."""

from __future__ import annotations

import json
from importlib import resources

import jsonschema
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from affordgrasp.datasets.annotations import builtin_knowledge_base
from affordgrasp.errors import InputError
from affordgrasp.evaluation.synthetic import volumetric_iou
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.perception.backbone import BackboneOutput
from affordgrasp.pipeline import Pipeline, TrackOptions, Tracker
from affordgrasp.pipeline.result import jsonable
from affordgrasp.pipeline.tracking import _moved_grasps
from tests.geometry.tabletop import camera_view, standing_object

# The tracker's plane-following settings, as it passes them.
_FOLLOW = {"search_m": TrackOptions().plane_search_m, "max_turn_rad": TrackOptions().max_plane_turn_rad,
           "max_share_drop": TrackOptions().max_plane_share_drop}

SCHEMA_JSON = json.loads(resources.files("affordgrasp").joinpath("data", "prediction.schema.json").read_text())


class CountingBackbone:
    """Features from the crop's mean colour; counts its calls."""

    name = "counting-test-backbone"
    feature_dim = 3
    has_imagenet_head = False

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, images):
        self.calls += 1
        return BackboneOutput(np.array([np.asarray(im, dtype=np.float32).mean(axis=(0, 1)) for im in images]))


def _moved(truth: Superquadric, plane: SupportPlane, angle_deg: float, shift_m, axis=(0.3, 1.0, 0.2)):
    """The object and table after a camera move: a rotation about the camera's centre and a shift."""
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    rotation = Rotation.from_rotvec(np.deg2rad(angle_deg) * axis).as_matrix()
    shift = np.asarray(shift_m, dtype=np.float64)
    moved = Superquadric(truth.scale, truth.exponents, rotation @ truth.rotation, rotation @ truth.translation + shift)
    normal = rotation @ plane.normal
    # A point p on the old plane (n.p + d = 0) moves to R p + s.
    offset = plane.offset_m - float(normal @ shift)
    return moved, SupportPlane(normal=normal, offset_m=offset)


@pytest.fixture(scope="module")
def cup_frames():
    """Five frames of a cup on a table, the camera moving 2 mm and 1 degree a frame, fresh noise each."""
    truth, plane = standing_object([0.04, 0.04, 0.06], [0.1, 1.0])
    frames = []
    for k in range(5):
        moved, moved_plane = _moved(truth, plane, 1.0 * k, [0.002 * k, 0.0, 0.001 * k])
        frames.append((camera_view(moved, seed=k), moved_plane, moved))
    return frames


@pytest.fixture(scope="module")
def pipeline():
    return Pipeline(builtin_knowledge_base(), backbone=CountingBackbone())


def _run(tracker: Tracker, frames, **kwargs):
    return [tracker.update(points, viewpoint=np.zeros(3), support_plane=plane, room="kitchen", frame_id="camera",
                           **kwargs) for points, plane, _ in frames]


def test_small_moves_take_the_warm_path_and_carry_the_grasps(pipeline, cup_frames):
    results = _run(pipeline.tracker(), cup_frames)
    assert [r.tracking.path for r in results] == ["cold"] + ["warm"] * (len(results) - 1)
    assert [r.tracking.frame for r in results] == list(range(len(results)))
    assert results[0].tracking.reused == ()
    assert any({"candidates", "cues", "regions"} <= set(r.tracking.reused) for r in results[1:])
    for result, (_, _, truth) in zip(results, cup_frames):
        assert volumetric_iou(result.fitted.superquadric, truth, np.random.default_rng(0)) > 0.8
        assert result.grasps.after, "every frame has grasps"


def test_carried_grasps_keep_their_place_on_the_object(pipeline, cup_frames):
    results = _run(pipeline.tracker(), cup_frames)
    carried = [r for r in results if "regions" in r.tracking.reused]
    assert carried
    for result in carried:
        model = result.fitted.superquadric
        # The best grasp stays on the model's surface, where the reference put it on its own.
        anchor_obj = model.rotation.T @ (result.grasps.after[0].region.anchor_m - model.translation)
        assert abs(float(model.inside_outside(model.translation + model.rotation @ anchor_obj)) - 1.0) < 0.5
        assert result.grasps.after[0].pose.frame_id == "camera"


def test_a_warm_frame_writes_the_published_schema(pipeline, cup_frames):
    tracked = _run(pipeline.tracker(), cup_frames[:2])[-1]
    single = pipeline.predict(cup_frames[1][0], viewpoint=np.zeros(3), support_plane=cup_frames[1][1], room="kitchen",
                              frame_id="camera")
    payload = jsonable(tracked.to_dict())
    jsonschema.validate(payload, SCHEMA_JSON)
    jsonschema.validate(jsonable(single.to_dict()), SCHEMA_JSON)
    assert set(payload) == set(single.to_dict())
    assert payload["tracking"]["path"] == "warm" and single.to_dict()["tracking"] is None
    assert set(payload["timings_s"]) == set(single.timings_s)


def test_another_object_in_the_same_place_falls_back_to_a_cold_fit(pipeline, cup_frames):
    points, plane, _ = cup_frames[0]
    # A box as tall as the cup, longer and thinner, where the cup stood.
    box, _ = standing_object([0.08, 0.02, 0.06], [0.1, 0.1])
    tracker = pipeline.tracker()
    first = tracker.update(points, viewpoint=np.zeros(3), support_plane=plane, room="kitchen")
    second = tracker.update(camera_view(box, seed=7), viewpoint=np.zeros(3), support_plane=plane, room="kitchen")
    assert first.tracking.path == "cold" and second.tracking.path == "cold"
    assert second.tracking.reused == ()
    assert second.tracking.reason != "first frame"
    assert volumetric_iou(second.fitted.superquadric, box, np.random.default_rng(0)) > 0.7


def test_a_big_jump_falls_back_to_a_cold_fit(pipeline, cup_frames):
    truth, plane = standing_object([0.04, 0.04, 0.06], [0.1, 1.0])
    far, far_plane = _moved(truth, plane, 0.0, [0.12, 0.0, 0.0])
    tracker = pipeline.tracker()
    tracker.update(cup_frames[0][0], viewpoint=np.zeros(3), support_plane=cup_frames[0][1])
    jumped = tracker.update(camera_view(far, seed=3), viewpoint=np.zeros(3), support_plane=far_plane)
    assert jumped.tracking.path == "cold" and "jumped" in jumped.tracking.reason
    assert volumetric_iou(jumped.fitted.superquadric, far, np.random.default_rng(0)) > 0.8


def test_a_sequence_is_deterministic_for_a_seed(pipeline, cup_frames):
    def strip(payload):
        payload = dict(payload)
        payload.pop("timings_s")
        payload["fit"] = {k: v for k, v in payload["fit"].items() if k != "time_s"}
        return payload

    first = [strip(r.to_dict()) for r in _run(pipeline.tracker(seed=3), cup_frames[:3])]
    again = [strip(r.to_dict()) for r in _run(pipeline.tracker(seed=3), cup_frames[:3])]
    assert json.dumps(jsonable(first)) == json.dumps(jsonable(again))


def test_reset_starts_the_sequence_again(pipeline, cup_frames):
    tracker = pipeline.tracker()
    _run(tracker, cup_frames[:2])
    tracker.reset()
    again = _run(tracker, cup_frames[:1])[0]
    assert again.tracking.path == "cold" and again.tracking.frame == 0


def test_image_features_are_reused_while_the_crop_barely_changes(cup_frames):
    backbone = CountingBackbone()
    tracker = Pipeline(builtin_knowledge_base(), backbone=backbone).tracker()
    rng = np.random.default_rng(0)
    crop = rng.integers(0, 256, size=(60, 40, 3), dtype=np.uint8)
    nudged = np.clip(crop.astype(np.int16) + 2, 0, 255).astype(np.uint8)
    other = rng.integers(0, 256, size=(60, 40, 3), dtype=np.uint8)
    results = [tracker.update(points, image=image, viewpoint=np.zeros(3), support_plane=plane)
               for (points, plane, _), image in zip(cup_frames[:3], (crop, nudged, other))]
    assert backbone.calls == 2
    assert ["features" in r.tracking.reused for r in results] == [False, True, False]


def test_the_tracker_checks_its_inputs(pipeline):
    with pytest.raises(InputError, match="min_overlap"):
        TrackOptions(min_overlap=1.5)
    with pytest.raises(InputError, match="max_carried_frames"):
        TrackOptions(max_carried_frames=0)
    with pytest.raises(InputError, match="max_view_change_rad"):
        TrackOptions(max_view_change_rad=float("nan"))
    with pytest.raises(InputError, match="Pipeline"):
        Tracker("pipeline")
    with pytest.raises(InputError, match="scene image or a room"):
        pipeline.tracker().update(np.zeros((100, 3)), scene=np.zeros((8, 8, 3), np.uint8), room="kitchen")


@given(angle=st.floats(-3.0, 3.0), axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda a: np.linalg.norm(a) > 0.1),
       shift=st.tuples(*[st.floats(-0.05, 0.05)] * 3))
def test_moved_grasps_are_the_same_grasps_in_the_object_frame(cup_grasps, angle, axis, shift):
    grasps, model = cup_grasps
    rotation = Rotation.from_rotvec(angle * np.asarray(axis) / np.linalg.norm(axis)).as_matrix()
    translation = np.asarray(shift)
    moved = _moved_grasps(grasps, rotation, translation, "other")
    assert len(moved.before) == len(grasps.before) and len(moved.after) == len(grasps.after)
    for old, new in zip(grasps.before + grasps.after, moved.before + moved.after):
        np.testing.assert_allclose(new.pose.position_m, rotation @ old.pose.position_m + translation, atol=1e-12)
        np.testing.assert_allclose(new.pose.rotation, rotation @ old.pose.rotation, atol=1e-12)
        np.testing.assert_allclose(Rotation.from_quat(new.pose.quaternion_xyzw).as_matrix(), new.pose.rotation,
                                   atol=1e-9)
        np.testing.assert_allclose(new.region.anchor_m, rotation @ old.region.anchor_m + translation, atol=1e-12)
        assert new.pose.frame_id == "other" and new.score == old.score
    np.testing.assert_allclose(moved.vertical, rotation @ grasps.vertical, atol=1e-12)


@pytest.fixture(scope="module")
def cup_grasps(pipeline, cup_frames):
    points, plane, _ = cup_frames[0]
    result = pipeline.predict(points, viewpoint=np.zeros(3), support_plane=plane, room="kitchen")
    assert result.grasps.before
    return result.grasps, result.fitted.superquadric


def _table_scene(tilt_deg: float, roll_rad: float = 0.3, seed: int = 0):
    from tests.preprocess.scenes import object_on_table

    return object_on_table(np.random.default_rng(seed), tilt_rad=np.radians(tilt_deg), roll_rad=roll_rad)


def _plane_step(result):
    return next(step for step in result.fitted.preprocessed.steps if step.name == "support_plane")


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.asarray(a) @ np.asarray(b), -1.0, 1.0))))


def test_the_support_plane_is_followed_from_the_frame_before(pipeline):
    tracker = pipeline.tracker()
    scenes = [_table_scene(45.0, 0.30, seed=0), _table_scene(46.5, 0.32, seed=1)]
    results = [tracker.update(scene.points_m, viewpoint=np.zeros(3), room="kitchen") for scene in scenes]
    assert "followed" not in _plane_step(results[0]).detail  # the first frame searches
    assert "plane followed" in _plane_step(results[1]).detail
    for result, scene in zip(results, scenes):
        plane = result.fitted.support_plane
        assert _angle_deg(plane.normal, scene.normal) < 1.0
        assert abs(plane.offset_m - scene.offset_m) < 0.003


def test_a_plane_that_moved_too_far_is_searched_for_again(pipeline):
    tracker = pipeline.tracker()
    tracker.update(_table_scene(45.0, seed=0).points_m, viewpoint=np.zeros(3), room="kitchen")
    moved = _table_scene(62.0, seed=1)  # the table tilted 17 degrees in one frame
    result = tracker.update(moved.points_m, viewpoint=np.zeros(3), room="kitchen")
    detail = _plane_step(result).detail
    assert "did not hold" in detail and "plane followed" not in detail
    assert _angle_deg(result.fitted.support_plane.normal, moved.normal) < 1.0


def test_without_a_table_the_search_runs_on_every_frame(pipeline):
    from tests.preprocess.scenes import object_on_table

    tracker = pipeline.tracker()
    for seed in range(2):
        scene = object_on_table(np.random.default_rng(seed), shape="sphere", with_table=False)
        result = tracker.update(scene.points_m, viewpoint=np.zeros(3), room="kitchen")
        assert result.fitted.support_plane is None
        assert "followed" not in _plane_step(result).detail and "did not hold" not in _plane_step(result).detail


@given(turn_deg=st.floats(0.0, 3.0), lift_m=st.floats(-0.01, 0.01), seed=st.integers(0, 3))
def test_following_a_nearby_plane_lands_on_the_table(turn_deg, lift_m, seed):
    from affordgrasp.preprocess.follow import follow_plane

    scene = _table_scene(45.0, seed=seed)
    preprocess_options = pipeline_options().preprocess
    axis = np.cross(scene.normal, [1.0, 0.0, 0.0])
    turn = Rotation.from_rotvec(np.radians(turn_deg) * axis / np.linalg.norm(axis)).as_matrix()
    start = SupportPlane(normal=turn @ scene.normal, offset_m=scene.offset_m + lift_m)
    share = float(np.mean(np.abs(scene.points_m @ scene.normal + scene.offset_m) < preprocess_options.plane_distance_m))
    plane, detail = follow_plane(scene.points_m, np.zeros(3), start, share, preprocess_options, **_FOLLOW)
    assert plane is not None, detail
    assert _angle_deg(plane.normal, scene.normal) < 0.5
    assert abs(plane.offset_m - scene.offset_m) < 0.002


@given(turn_deg=st.floats(12.0, 40.0), seed=st.integers(0, 3))
def test_following_a_plane_turned_too_far_gives_up(turn_deg, seed):
    from affordgrasp.preprocess.follow import follow_plane

    scene = _table_scene(45.0, seed=seed)
    preprocess_options = pipeline_options().preprocess
    axis = np.cross(scene.normal, [1.0, 0.0, 0.0])
    turn = Rotation.from_rotvec(np.radians(turn_deg) * axis / np.linalg.norm(axis)).as_matrix()
    # The last frame's plane, turned about the table's centre (where the object stands).
    centre = np.array([0.0, 0.0, 0.8])
    normal = turn @ scene.normal
    start = SupportPlane(normal=normal, offset_m=-float(normal @ centre))
    plane, detail = follow_plane(scene.points_m, np.zeros(3), start, 0.5, preprocess_options, **_FOLLOW)
    assert plane is None and detail


def test_plane_options_are_checked():
    with pytest.raises(InputError, match="plane_search_m"):
        TrackOptions(plane_search_m=0.0)
    with pytest.raises(InputError, match="max_plane_share_drop"):
        TrackOptions(max_plane_share_drop=1.5)


def pipeline_options():
    from affordgrasp.pipeline.core import PipelineOptions

    return PipelineOptions()
