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
                                 "--frame", "head_camera", "--model", "none", "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    jsonschema.validate(payload, SCHEMA_JSON)
    assert payload["attributes"]["environment"]["best"] == "kitchen"
    assert payload["attributes"]["category"]["source"] == "imagenet"  # --model none: label-free category
    assert "texture" in payload["missing_attributes"]  # only heads speak of texture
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


def test_predict_uses_the_shipped_model_by_default(small_builtin):
    cloud, crop = _view(small_builtin, "mug")
    result = runner.invoke(app, ["predict", "--cloud", str(cloud), "--image", str(crop), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    jsonschema.validate(payload, SCHEMA_JSON)
    assert payload["attributes"]["texture"]["source"] == "head"
    assert payload["attributes"]["category"]["source"] == "fused"  # the head and the ImageNet classes
    assert set(payload["explanation"]["missing_evidence"]) == set(payload["missing_attributes"])
    assert isinstance(payload["unsure"], bool) and 0.0 <= payload["margin"] <= 1.0
    assert 0.0 <= payload["entropy"] <= 1.0


def _unsure_kb(path):
    from affordgrasp.datasets.annotations import builtin_knowledge_base
    from affordgrasp.knowledge.kb import KnowledgeBase
    from affordgrasp.knowledge.prediction import UncertaintyOptions
    from affordgrasp.knowledge.store import save_kb

    kb = builtin_knowledge_base()
    always = KnowledgeBase(kb.schema, uncertainty=UncertaintyOptions(margin=1.0)).fit(kb.training_)
    return save_kb(always, path)


def test_an_unsure_prediction_says_so_in_a_line_and_in_the_json(small_builtin, tmp_path):
    cloud, _ = _view(small_builtin, "lemon")
    kb = _unsure_kb(tmp_path / "unsure.ttl")
    result = runner.invoke(app, ["predict", "--cloud", str(cloud), "--kb", str(kb), "--model", "none"])
    assert result.exit_code == 0, result.output
    lines = [line for line in result.stdout.splitlines() if line.startswith("unsure: ")]
    assert len(lines) == 1 and "margin" in lines[0] and "missing evidence: texture, category" in lines[0]
    result = runner.invoke(app, ["predict", "--cloud", str(cloud), "--kb", str(kb), "--model", "none", "--json"])
    payload = json.loads(result.stdout)
    jsonschema.validate(payload, SCHEMA_JSON)
    assert payload["unsure"] is True and payload["explanation"]["summary"] == lines[0]
    # The line is there exactly when the prediction is unsure.
    for args in ([], ["--model", "none"]):
        unsure = json.loads(runner.invoke(app, ["predict", "--cloud", str(cloud), *args, "--json"]).stdout)["unsure"]
        shown = runner.invoke(app, ["predict", "--cloud", str(cloud), *args]).stdout
        assert any(line.startswith("unsure: ") for line in shown.splitlines()) == unsure


def test_a_knowledge_base_of_another_schema_drops_the_shipped_heads_with_a_warning(small_builtin, tmp_path):
    from affordgrasp.datasets.annotations import builtin_knowledge_base
    from affordgrasp.knowledge.store import save_kb

    cloud, crop = _view(small_builtin, "mug")
    kb = save_kb(builtin_knowledge_base(), tmp_path / "ardon.ttl")
    result = runner.invoke(app, ["predict", "--cloud", str(cloud), "--image", str(crop), "--kb", str(kb), "--json"])
    assert result.exit_code == 0, result.output
    warnings = [w for w in result.stderr.splitlines() if w.startswith("warning: the shipped heads")]
    assert len(warnings) == 1 and "'affordgrasp'" in warnings[0] and "'ardon2018'" in warnings[0]
    assert json.loads(result.stdout)["attributes"]["category"]["source"] == "imagenet"


@pytest.fixture(scope="module")
def model_files(tmp_path_factory):
    """A model for another backbone, one for another schema, and damaged files."""
    from affordgrasp.datasets.annotations import builtin_knowledge_base
    from affordgrasp.knowledge.schema import builtin_schema, default_schema
    from affordgrasp.knowledge.store import save_kb
    from affordgrasp.perception.backbone import EfficientNetLite0
    from affordgrasp.perception.heads import AttributeHead, AttributeModel

    folder = tmp_path_factory.mktemp("models")
    features = np.random.default_rng(0).normal(size=(6, EfficientNetLite0.feature_dim))
    head = AttributeHead().fit(features, ["box", "round"] * 3)
    for name, schema, backbone in (("resnet", builtin_schema("affordgrasp"), "resnet50-imagenet-v1"),
                                   ("ardon", default_schema(), EfficientNetLite0().name)):
        AttributeModel(schema, backbone, features.shape[1], {"shape": head}, {}).save(folder / f"{name}.npz")
    (folder / "broken.npz").write_bytes(b"PK\x03\x04 not really a zip")
    (folder / "not_an_image.png").write_text("a text file, not a picture")
    (folder / "empty.png").write_bytes(b"")
    save_kb(builtin_knowledge_base(builtin_schema("affordgrasp")), folder / "affordgrasp.ttl")
    return folder


@pytest.mark.parametrize("model", ["M/ardon.npz", "none"])
def test_a_batch_takes_a_model_file_or_none(small_builtin, model_files, tmp_path, model):
    out = tmp_path / "results.jsonl"
    result = runner.invoke(app, ["predict", "--batch", str(small_builtin), "--out", str(out), "--executor", "local",
                                 "--model", model.replace("M/", f"{model_files}/"), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["predicted"] == 10
    line = json.loads(out.read_text().splitlines()[0])
    jsonschema.validate({k: v for k, v in line.items() if k not in ("view", "object")}, SCHEMA_JSON)
    assert line["attributes"]["shape"]["source"] == ("fused" if model != "none" else "superquadric")
    assert "texture" in line["missing_attributes"]  # neither model has a texture head


@pytest.mark.parametrize("args, message", [
    (["--image", "M/not_an_image.png"], "not_an_image.png: expected"),
    (["--image", "M/empty.png"], "empty.png: expected"),
    (["--model", "M/resnet.npz"], "expected heads for backbone efficientnet-lite0"),
    (["--model", "M/ardon.npz", "--kb", "M/affordgrasp.ttl"], "expected heads for schema 'affordgrasp'"),
    (["--model", "M/broken.npz"], "broken.npz: expected an attribute model"),
    (["--model", "M/missing.npz"], "expected --model as 'shipped', 'none' or a model file"),
])
def test_bad_models_and_images_fail_in_one_line(small_builtin, model_files, args, message):
    cloud, _ = _view(small_builtin, "lemon")
    result = runner.invoke(app, ["predict", "--cloud", str(cloud),
                                 *(a.replace("M/", f"{model_files}/") for a in args)])
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], lines
    assert "Traceback" not in result.output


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
