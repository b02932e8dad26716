"""``affordgrasp predict`` through CliRunner: one cloud, a batch, errors."""

from __future__ import annotations

import json
from importlib import resources

import jsonschema
import numpy as np
import pytest
from typer.testing import CliRunner

from affordgrasp.cli import app

runner = CliRunner()
SCHEMA_JSON = json.loads(resources.files("affordgrasp").joinpath("data", "prediction.schema.json").read_text())


def _view(root, name):
    folder = root / name
    return folder / f"{name}_e45_00_cloud.ply", folder / f"{name}_e45_00_crop.png"


def test_predict_one_cloud_with_its_crop(small_builtin):
    cloud, crop = _view(small_builtin, "mug")
    result = runner.invoke(app, ["predict", "--cloud", str(cloud), "--image", str(crop), "--room", "kitchen",
                                 "--frame", "head_camera", "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    jsonschema.validate(payload, SCHEMA_JSON)
    assert payload["attributes"]["environment"]["best"] == "kitchen"
    assert payload["attributes"]["category"]["source"] == "imagenet"  # no heads given: label-free category
    assert all(r["pose"]["frame_id"] == "head_camera" for r in payload["grasps"]["after"])
    result = runner.invoke(app, ["predict", "--cloud", str(cloud), "--reasoner", "tree"])
    assert result.exit_code == 0, result.output
    assert "affordances:" in result.stdout and "grasp regions after" in result.stdout


def test_predict_with_a_known_table_and_up(small_builtin):
    cloud, _ = _view(small_builtin, "mug")
    # The object-only cloud with the table given (the view's own) and with no table at all.
    from affordgrasp.datasets.builtin import load_builtin

    view = next(v for v in load_builtin(small_builtin).views if v.cloud_path == cloud)
    plane = view.table_plane()
    given = runner.invoke(app, ["predict", "--cloud", str(cloud), "--json", "--plane",
                                ",".join(f"{v:.9f}" for v in (*plane.normal, plane.offset_m))])
    assert given.exit_code == 0, given.output
    payload = json.loads(given.stdout)
    np.testing.assert_allclose(payload["grasps"]["vertical"], plane.normal, atol=1e-6)
    up = ",".join(f"{v:.6f}" for v in plane.normal)
    free = runner.invoke(app, ["predict", "--cloud", str(cloud), "--json", "--no-plane", "--up", up])
    assert free.exit_code == 0, free.output
    payload = json.loads(free.stdout)
    assert payload["support_plane"] is None
    assert abs(np.dot(payload["grasps"]["vertical"], plane.normal)) > 0.7  # the model axis nearest "up"


def test_predict_a_batch_writes_json_lines(small_builtin, tmp_path):
    out = tmp_path / "results.jsonl"
    result = runner.invoke(app, ["predict", "--batch", str(small_builtin), "--out", str(out), "--room", "kitchen", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["views"] == 10 and summary["predicted"] == 10 and summary["failed"] == []
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(lines) == 10 and {line["object"] for line in lines} == {"mug", "soccer_ball", "jenga_block", "lemon", "domino"}
    for line in lines:
        jsonschema.validate({k: v for k, v in line.items() if k not in ("view", "object")}, SCHEMA_JSON)


@pytest.mark.parametrize("args, message", [
    (["predict"], "exactly one of"),
    (["predict", "--cloud", "CLOUD", "--room", "garage"], "garage"),
    (["predict", "--cloud", "CLOUD", "--room", "kitchen", "--scene", "CROP"], "both"),
    (["predict", "--cloud", "CLOUD", "--out", "OUT"], "--batch"),
    (["predict", "--cloud", "CROP"], "CROP"),
    (["predict", "--batch", "DATA", "--image", "CROP"], "--image"),
    (["predict", "--batch", "DATA", "--room", "garage"], "garage"),
    (["predict", "--cloud", "CLOUD", "--plane", "0,0,1"], "four numbers"),
    (["predict", "--cloud", "CLOUD", "--up", "0,0"], "--up as X,Y,Z"),
    (["predict", "--cloud", "CLOUD", "--plane", "0,0,1,0", "--no-plane"], "both"),
])
def test_predict_errors_are_one_line(small_builtin, tmp_path, args, message):
    cloud, crop = _view(small_builtin, "lemon")
    names = {"CLOUD": str(cloud), "CROP": str(crop), "OUT": str(tmp_path / "o.jsonl"), "DATA": str(small_builtin)}
    result = runner.invoke(app, [names.get(a, a) for a in args])
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:")
    assert message.replace("CROP", crop.name) in lines[0]
