"""Every route of the in-process app: the answers, their schema, and that they are the command line's."""

from __future__ import annotations

import json
import re

import jsonschema
import numpy as np
import pytest
from typer.testing import CliRunner

from affordgrasp.cli import app as cli
from affordgrasp.service.app import API_HEADER

from tests.service.helpers import SCHEMA

TYPES = {"pcd": "application/x-pcd", "ply": "application/x-ply", "npy": "application/x-npy"}


def _without_times(payload):
    """The payload without wall times (the only values two identical runs may differ in)."""
    if isinstance(payload, dict):
        return {k: _without_times(v) for k, v in payload.items() if k not in ("timings_s", "time_s")}
    if isinstance(payload, list):
        return [_without_times(v) for v in payload]
    return payload


def test_health_ready_and_docs(app_client):
    health = app_client.get("/healthz", headers={"Authorization": ""})  # probes need no token
    assert health.status_code == 200 and health.json()["status"] == "alive" and health.json()["api_version"] == 1
    ready = app_client.get("/readyz", headers={"Authorization": ""})
    assert ready.status_code == 200 and ready.json()["status"] == "ready"
    docs = app_client.get("/docs")
    assert docs.status_code == 200 and "swagger" in docs.text.lower()
    # Every script and style sheet the pages load is served here: they work offline.
    for page in ("/docs", "/redoc"):
        text = app_client.get(page).text
        assert "https://" not in text and "http://" not in text, page
        assets = re.findall(r'(?:src|href)="([^"]+\.(?:js|css))"', text)
        assert assets and all(a.startswith("/") and not a.startswith("//") for a in assets), assets
        for asset in assets:
            answer = app_client.get(asset)
            assert answer.status_code == 200 and len(answer.content) > 10_000, asset
    spec = app_client.get("/openapi.json").json()
    names = {p["name"] for p in spec["paths"]["/v1/predict"]["post"]["parameters"]}
    assert {"room", "frame", "viewpoint", "plane", "hand", "format"} <= names
    assert "application/x-pcd" in spec["paths"]["/v1/fit"]["post"]["requestBody"]["content"]


@pytest.mark.parametrize("fmt", ["pcd", "ply", "npy"])
def test_predict_a_cloud_file_body_is_the_command_lines_json(app_client, cloud_files, fmt):
    path = cloud_files[fmt]
    answer = app_client.post("/v1/predict", params={"room": "kitchen", "frame": "head_camera", "name": path.stem},
                             content=path.read_bytes(), headers={"Content-Type": TYPES[fmt]})
    assert answer.status_code == 200, answer.text
    assert answer.headers[API_HEADER] == "1"
    payload = answer.json()
    jsonschema.validate(payload, SCHEMA)
    assert all(r["pose"]["frame_id"] == "head_camera" for r in payload["grasps"]["after"])
    assert payload["attributes"]["environment"]["best"] == "kitchen"
    if fmt == "pcd":  # one format against `predict --json` on the same file (loads the models once more)
        run = CliRunner().invoke(cli, ["predict", "--cloud", str(path), "--room", "kitchen", "--frame", "head_camera",
                                       "--json"])
        assert run.exit_code == 0, run.output
        assert _without_times(payload) == _without_times(json.loads(run.stdout))


def test_predict_octet_stream_needs_cloud_format(app_client, cloud_files):
    body = cloud_files["ply"].read_bytes()
    given = app_client.post("/v1/predict", params={"cloud_format": "ply"}, content=body,
                            headers={"Content-Type": "application/octet-stream"})
    assert given.status_code == 200, given.text
    missing = app_client.post("/v1/predict", content=body, headers={"Content-Type": "application/octet-stream"})
    assert missing.status_code == 415 and missing.json()["error"]["code"] == "unsupported_media_type"


def test_predict_json_points_equals_the_file(app_client, cloud_files, points):
    from_file = app_client.post("/v1/predict", content=cloud_files["npy"].read_bytes(),
                                headers={"Content-Type": TYPES["npy"]}, params={"seed": "5"})
    from_json = app_client.post("/v1/predict", json={"points": points.tolist(), "seed": 5})
    assert from_json.status_code == 200, from_json.text
    jsonschema.validate(from_json.json(), SCHEMA)
    assert _without_times(from_json.json()) == _without_times(from_file.json())


def test_predict_multipart_with_a_crop_and_a_known_plane(app_client, cloud_files, crop_png):
    files = {"cloud": ("mug.pcd", cloud_files["pcd"].read_bytes(), "application/x-pcd"),
             "image": ("crop.png", crop_png, "image/png")}
    answer = app_client.post("/v1/predict", files=files,
                             data={"room": "office", "plane": "0,-1,0,0.1", "viewpoint": "0,0,0"})
    assert answer.status_code == 200, answer.text
    payload = answer.json()
    jsonschema.validate(payload, SCHEMA)
    assert payload["attributes"]["environment"]["best"] == "office"
    np.testing.assert_allclose(payload["grasps"]["vertical"], [0.0, -1.0, 0.0], atol=1e-9)


def test_a_form_part_without_a_type_is_known_by_its_extension(app_client, cloud_files):
    files = {"cloud": ("mug.ply", cloud_files["ply"].read_bytes(), "application/octet-stream")}
    answer = app_client.post("/v1/fit", files=files)
    assert answer.status_code == 200, answer.text
    unknown = app_client.post("/v1/fit", files={"cloud": ("mug.bin", b"1234", "application/octet-stream")})
    assert unknown.status_code == 415 and unknown.json()["error"]["code"] == "unsupported_media_type"
    image = app_client.post("/v1/fit", json={"points": [[0, 0, 0]] * 10, "image": ""})
    assert image.status_code == 422 and image.json()["error"]["code"] == "unknown_parameter"


def test_predict_json_with_a_base64_crop_and_another_hand(app_client, points, crop_png):
    import base64

    answer = app_client.post("/v1/predict", json={"points": points.tolist(), "image": base64.b64encode(crop_png).decode(),
                                                  "hand": "franka_hand", "frame": "cam"})
    assert answer.status_code == 200, answer.text
    assert answer.json()["frame_id"] == "cam"


@pytest.mark.parametrize("fmt", ["moveit", "graspnet", "transforms"])
def test_predict_grasps_in_robot_formats(app_client, cloud_files, fmt):
    answer = app_client.post("/v1/predict", params={"format": fmt}, content=cloud_files["npy"].read_bytes(),
                             headers={"Content-Type": TYPES["npy"]})
    assert answer.status_code == 200, answer.text
    payload = answer.json()
    assert payload["format"] == "affordgrasp-grasps" and payload["grasp_format"] == fmt
    plain = app_client.post("/v1/predict", content=cloud_files["npy"].read_bytes(),
                            headers={"Content-Type": TYPES["npy"]}).json()
    assert len(payload["grasps"]) == len(plain["grasps"]["after"]) > 0  # every region after the constraint
    if fmt == "graspnet":
        assert all(len(row) == 17 for row in payload["grasps"]) and len(payload["columns"]) == 17
    if fmt == "transforms":  # the best one's rotation is the best pose's quaternion
        from scipy.spatial.transform import Rotation

        best = np.array(payload["grasps"][0])
        assert np.allclose(best[3], [0, 0, 0, 1])
        quaternion = plain["grasps"]["after"][0]["pose"]["quaternion_xyzw"]
        np.testing.assert_allclose(best[:3, :3], Rotation.from_quat(quaternion).as_matrix(), atol=1e-6)
    if fmt == "moveit":
        assert all(g["grasp_pose"]["header"]["frame_id"] == plain["frame_id"] for g in payload["grasps"])


def test_fit_is_the_command_lines_json(app_client, cloud_files):
    path = cloud_files["ply"]
    answer = app_client.post("/v1/fit", params={"name": str(path)}, content=path.read_bytes(),
                             headers={"Content-Type": TYPES["ply"]})
    assert answer.status_code == 200, answer.text
    run = CliRunner().invoke(cli, ["fit", str(path), "--json"])
    assert run.exit_code == 0, run.output
    assert _without_times(answer.json()) == _without_times(json.loads(run.stdout))
    raw = app_client.post("/v1/fit", json={"points": (np.asarray(answer.json()["superquadric"]["translation_m"])
                                                      + np.random.default_rng(0).normal(scale=0.03, size=(300, 3))
                                                      ).tolist(), "raw": True, "units": "m", "complete": True})
    assert raw.status_code == 200, raw.text
    assert raw.json()["preprocessing"] is None and raw.json()["viewpoint_m"] is None


def test_metrics_count_routes_statuses_latency_queue_and_errors(app_client, cloud_files):
    app_client.post("/v1/fit", content=cloud_files["npy"].read_bytes(), headers={"Content-Type": TYPES["npy"]})
    app_client.post("/v1/fit", content=b"", headers={"Content-Type": TYPES["npy"]})
    text = app_client.get("/metrics").text
    assert 'affordgrasp_requests_total{route="/v1/fit",status="200"}' in text
    assert 'affordgrasp_requests_total{route="/v1/fit",status="400"}' in text
    assert 'affordgrasp_errors_total{code="empty_body",route="/v1/fit"}' in text
    assert 'affordgrasp_request_duration_seconds_bucket{le="0.5",route="/v1/fit"}' in text
    assert "affordgrasp_queue_depth 0.0" in text and "affordgrasp_jobs_running 0.0" in text
    assert "affordgrasp_ready 1.0" in text
    unprotected = app_client.get("/metrics", headers={"Authorization": ""})
    assert unprotected.status_code == 401
