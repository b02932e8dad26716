"""``affordgrasp predict`` through CliRunner: one cloud, a batch, errors."""

from __future__ import annotations

import json
from importlib import resources

import jsonschema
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
])
def test_predict_errors_are_one_line(small_builtin, tmp_path, args, message):
    cloud, crop = _view(small_builtin, "lemon")
    names = {"CLOUD": str(cloud), "CROP": str(crop), "OUT": str(tmp_path / "o.jsonl")}
    result = runner.invoke(app, [names.get(a, a) for a in args])
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:")
    assert message.replace("CROP", crop.name) in lines[0]
