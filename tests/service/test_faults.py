"""Malformed, oversized and unauthorised requests: each a 4xx with a one-line JSON error and a
stable code, and the service answering a good request correctly after every one."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.service.helpers import MAX_BODY, TOKEN

NPY = {"Content-Type": "application/x-npy"}


@pytest.fixture(scope="module")
def reference(app_client, points):
    """A good request and its answer (wall times aside): a raw fit of a few hundred points, as
    cheap as a request through the same admission, pool and worker can be."""
    body = _npy(points[::10])

    def good() -> dict:
        answer = app_client.post("/v1/fit", content=body, headers=NPY, params={"raw": "true", "units": "m"})
        assert answer.status_code == 200, answer.text
        payload = answer.json()
        del payload["timings_s"], payload["fit"]["time_s"]
        return payload

    return good, good()


def _one_line_error(answer, status: int, code: str) -> None:
    assert answer.status_code == status, answer.text
    assert answer.headers["content-type"].startswith("application/json")
    text = answer.text
    assert text.count("\n") <= 1 and text.endswith("\n") and "Traceback" not in text
    body = json.loads(text)
    assert set(body) == {"error"} and body["error"]["code"] == code and body["error"]["message"]


def _npy(array: np.ndarray) -> bytes:
    import io

    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def _cases(cloud_files, points, crop_png):
    pcd, ply, npy = (cloud_files[k].read_bytes() for k in ("pcd", "ply", "npy"))
    flipped = bytearray(ply)
    flipped[20:40] = b"\xff" * 20  # inside the header: not PLY any more
    json_points = json.dumps({"points": points[:50].tolist()})
    return {
        "truncated pcd": (dict(content=pcd[: len(pcd) // 2], headers={"Content-Type": "application/x-pcd"}),
                          400, "malformed_file"),
        "corrupted ply": (dict(content=bytes(flipped), headers={"Content-Type": "application/x-ply"}),
                          400, "malformed_file"),
        "truncated npy": (dict(content=npy[:100], headers=NPY), 400, "malformed_file"),
        "npy of text": (dict(content=_npy(np.array(["a", "b", "c"])), headers=NPY), 400, "malformed_file"),
        "all-NaN npy": (dict(content=_npy(np.full((100, 3), np.nan)), headers=NPY), 422, "degenerate_cloud"),
        "NaN in JSON": (dict(content=b'{"points": [[NaN, 0, 0]]}', headers={"Content-Type": "application/json"}),
                        400, "bad_json"),
        "bad JSON": (dict(content=b'{"points": [[0, 0', headers={"Content-Type": "application/json"}),
                     400, "bad_json"),
        "JSON not an object": (dict(content=b"[1, 2, 3]", headers={"Content-Type": "application/json"}),
                               400, "bad_json"),
        "JSON without points": (dict(json={"room": "kitchen"}), 422, "invalid_input"),
        "ragged points": (dict(json={"points": [[0, 0, 0], [1, 2]]}), 422, "invalid_input"),
        "points of strings": (dict(json={"points": [["a", "b", "c"]]}), 422, "invalid_input"),
        "empty body": (dict(content=b"", headers=NPY), 400, "empty_body"),
        "empty JSON body": (dict(content=b"", headers={"Content-Type": "application/json"}), 400, "empty_body"),
        "wrong content type": (dict(content=npy, headers={"Content-Type": "text/html"}), 415, "unsupported_media_type"),
        "no content type": (dict(content=npy, headers={"Content-Type": ""}), 415, "unsupported_media_type"),
        "type and format disagree": (dict(content=npy, headers=NPY, params={"cloud_format": "pcd"}),
                                     415, "unsupported_media_type"),
        "oversized, declared": (dict(content=b"0" * (MAX_BODY + 1), headers=NPY), 413, "body_too_large"),
        "oversized, streamed": (dict(content=iter([b"0" * 2**16] * (MAX_BODY // 2**16 + 2)), headers=NPY),
                                413, "body_too_large"),
        "unknown room": (dict(content=npy, headers=NPY, params={"room": "moon"}), 422, "unknown_label"),
        "unknown parameter": (dict(content=npy, headers=NPY, params={"kb": "/etc/passwd"}), 422, "unknown_parameter"),
        "a parameter twice": (dict(content=json_points.replace("{", '{"room": "office", ', 1).encode(),
                                   headers={"Content-Type": "application/json"}, params={"room": "kitchen"}),
                              422, "duplicate_parameter"),
        "a hand by path": (dict(content=npy, headers=NPY, params={"hand": "/etc/passwd"}), 422, "unknown_hand"),
        "bad viewpoint": (dict(content=npy, headers=NPY, params={"viewpoint": "0,nan,0"}), 422, "invalid_parameter"),
        "bad seed": (dict(content=npy, headers=NPY, params={"seed": "-1"}), 422, "invalid_parameter"),
        "plane and no plane": (dict(content=npy, headers=NPY, params={"plane": "0,0,1,0", "no_plane": "true"}),
                               422, "invalid_parameter"),
        "unknown grasp format": (dict(content=npy, headers=NPY, params={"format": "urdf"}), 422, "invalid_parameter"),
        "bad base64 image": (dict(json={"points": points[:50].tolist(), "image": "***"}), 400, "bad_base64"),
        "image not PNG or JPEG": (dict(json={"points": points[:50].tolist(),
                                             "image": base64.b64encode(b"GIF89a....").decode()}),
                                  415, "unsupported_image"),
        "truncated PNG": (dict(files={"cloud": ("c.npy", npy, "application/x-npy"),
                                      "image": ("i.png", crop_png[:60], "image/png")}), 400, "malformed_file"),
        "form without a cloud": (dict(files={"image": ("i.png", crop_png, "image/png")}), 422, "invalid_input"),
        "broken form": (dict(content=b"--x\r\nnonsense", headers={"Content-Type": "multipart/form-data; boundary=x"}),
                        422, "invalid_input"),
        "no token": (dict(content=npy, headers={**NPY, "Authorization": ""}), 401, "unauthorized"),
        "wrong token": (dict(content=npy, headers={**NPY, "Authorization": f"Bearer {TOKEN}x"}), 401, "unauthorized"),
        "wrong scheme": (dict(content=npy, headers={**NPY, "Authorization": f"Basic {TOKEN}"}), 401, "unauthorized"),
    }


NAMES = ["truncated pcd", "corrupted ply", "truncated npy", "npy of text", "all-NaN npy", "NaN in JSON", "bad JSON",
         "JSON not an object", "JSON without points", "ragged points", "points of strings", "empty body",
         "empty JSON body", "wrong content type", "no content type", "type and format disagree", "oversized, declared",
         "oversized, streamed", "unknown room", "unknown parameter", "a parameter twice", "a hand by path",
         "bad viewpoint", "bad seed", "plane and no plane", "unknown grasp format", "bad base64 image",
         "image not PNG or JPEG", "truncated PNG", "form without a cloud", "broken form", "no token", "wrong token",
         "wrong scheme"]


@pytest.mark.parametrize("name", NAMES)
def test_a_malformed_request_is_a_4xx_and_the_next_good_one_is_answered(app_client, cloud_files, points, crop_png,
                                                                        reference, name):
    request, status, code = _cases(cloud_files, points, crop_png)[name]
    _one_line_error(app_client.post("/v1/predict", **request), status, code)
    good, expected = reference
    assert good() == expected


def test_every_case_is_tested(cloud_files, points, crop_png):
    assert sorted(_cases(cloud_files, points, crop_png)) == sorted(NAMES)


def test_unknown_routes_and_methods_are_one_line_json(app_client):
    _one_line_error(app_client.get("/v2/predict"), 404, "not_found")
    _one_line_error(app_client.get("/v1/predict"), 405, "method_not_allowed")


@given(body=st.binary(max_size=600), media=st.sampled_from(["application/x-pcd", "application/x-ply",
                                                             "application/x-npy", "application/json"]))
@settings(max_examples=40)
def test_random_bytes_never_break_the_service(app_client, body, media):
    answer = app_client.post("/v1/fit", content=body, headers={"Content-Type": media})
    assert 400 <= answer.status_code < 500, answer.text
    assert "\n" not in answer.text.rstrip("\n") and json.loads(answer.text)["error"]["code"]
