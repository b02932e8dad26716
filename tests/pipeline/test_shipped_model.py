"""The model shipped in the package: its files, its manifest, the pipeline's default, and the refusals."""

from __future__ import annotations

import hashlib
import json
from importlib import resources

import jsonschema
import numpy as np
import pytest

from affordgrasp.datasets.annotations import builtin_knowledge_base
from affordgrasp.errors import DatasetError, ModelError, ModelMismatchError
from affordgrasp.knowledge.schema import builtin_schema, default_schema
from affordgrasp.knowledge.store import load_kb, load_shipped_kb, schema_digest
from affordgrasp.perception.backbone import EfficientNetLite0
from affordgrasp.perception.heads import AttributeHead, AttributeModel, load_shipped_model, shipped_manifest
from affordgrasp.pipeline.core import Pipeline
from tests.geometry.tabletop import camera_view, standing_object

SCHEMA_JSON = json.loads(resources.files("affordgrasp").joinpath("data", "prediction.schema.json").read_text())
SHIPPED = resources.files("affordgrasp").joinpath("data", "model")


def _crop() -> np.ndarray:
    """A 96 x 96 RGB crop: a light grey cylinder's silhouette on a dark table."""
    image = np.full((96, 96, 3), 40, dtype=np.uint8)
    image[16:84, 28:68] = (200, 200, 210)
    return image


def _tiny_model(schema, backbone: str) -> AttributeModel:
    rng = np.random.default_rng(0)
    features = rng.normal(size=(6, EfficientNetLite0.feature_dim))
    shape = schema.attribute("shape").entities[:2]
    head = AttributeHead().fit(features, [shape[0], shape[1]] * 3)
    return AttributeModel(schema, backbone, features.shape[1], {"shape": head}, {})


def test_the_installed_package_holds_the_model_its_manifest_describes():
    manifest = json.loads(SHIPPED.joinpath("manifest.json").read_text(encoding="utf-8"))
    assert manifest == dict(shipped_manifest())
    assert manifest["backbone"]["name"] == EfficientNetLite0().name
    assert manifest["backbone"]["feature_dim"] == EfficientNetLite0.feature_dim
    assert manifest["schema"] == {"name": "affordgrasp", "digest": schema_digest(builtin_schema("affordgrasp"))}
    for name, record in manifest["files"].items():
        content = SHIPPED.joinpath(name).read_bytes()
        assert (len(content), hashlib.sha256(content).hexdigest()) == (record["bytes"], record["sha256"]), name
    with resources.as_file(SHIPPED.joinpath("attributes.npz")) as path:
        model = AttributeModel.load(path, backbone=EfficientNetLite0().name, schema=builtin_schema("affordgrasp"))
    assert model.training["data_digest"] == manifest["data"]["digest"]
    assert set(model.heads) == set(manifest["heads"])
    with resources.as_file(SHIPPED.joinpath("kb.ttl")) as path:
        kb = load_kb(path)
    assert kb.schema == builtin_schema("affordgrasp")
    assert len(kb.training_) == manifest["knowledge_base"]["observations"]
    for size in (SHIPPED.joinpath(n).read_bytes() for n in ("attributes.npz", "kb.ttl")):
        assert len(size) < 2_000_000  # small files


def test_the_pipeline_uses_the_shipped_model_by_default():
    truth, plane = standing_object([0.04, 0.04, 0.06], [0.1, 1.0])
    pipeline = Pipeline()
    assert pipeline.model is load_shipped_model() and pipeline.kb is load_shipped_kb()
    assert pipeline.kb.schema.name == "affordgrasp"
    result = pipeline.predict(camera_view(truth), image=_crop(), support_plane=plane, name="cup")
    payload = json.loads(json.dumps(result.to_dict()))
    jsonschema.validate(payload, SCHEMA_JSON)
    assert payload["attributes"]["texture"]["source"] == "head"  # only the heads speak of texture
    assert payload["attributes"]["shape"]["source"] == "fused"  # heads and the superquadric
    assert 0.0 <= payload["margin"] <= 1.0 and 0.0 <= payload["entropy"] <= 1.0
    assert payload["unsure"] == (payload["margin"] < pipeline.kb.uncertainty.margin)
    explanation = payload["explanation"]
    assert explanation["missing_evidence"] == payload["missing_attributes"]
    assert isinstance(explanation["summary"], str) and isinstance(explanation["conflicting_evidence"], list)


def test_the_new_fields_are_in_the_published_schema():
    properties = SCHEMA_JSON["properties"]
    assert {"margin", "entropy", "unsure"} <= set(properties)
    assert {"summary", "missing_evidence", "conflicting_evidence"} <= set(properties["explanation"]["properties"])
    truth, plane = standing_object([0.04, 0.04, 0.06], [0.1, 1.0])
    payload = json.loads(json.dumps(Pipeline(builtin_knowledge_base()).predict(camera_view(truth),
                                                                             support_plane=plane).to_dict()))
    jsonschema.validate(payload, SCHEMA_JSON)
    payload["unsure"] = "maybe"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(payload, SCHEMA_JSON)


def test_heads_for_another_schema_or_backbone_are_refused(tmp_path):
    backbone = EfficientNetLite0().name
    other_schema = _tiny_model(default_schema(), backbone)
    with pytest.raises(ModelMismatchError, match="expected heads for schema 'affordgrasp', got heads trained on "
                                                 "schema 'ardon2018'"):
        Pipeline(model=other_schema)  # the shipped knowledge base, someone else's heads
    other_backbone = _tiny_model(builtin_schema("affordgrasp"), "resnet50-imagenet-v1")
    with pytest.raises(ModelMismatchError, match=f"expected heads for backbone {backbone}, got heads trained on "
                                                 "resnet50-imagenet-v1"):
        Pipeline(model=other_backbone)
    path = other_backbone.save(tmp_path / "resnet.npz")
    with pytest.raises(ModelMismatchError, match="resnet.npz: expected heads for backbone"):
        AttributeModel.load(path, backbone=backbone)
    with pytest.raises(ModelMismatchError, match="schema 'ardon2018'"):
        AttributeModel.load(path, schema=default_schema())
    assert issubclass(ModelMismatchError, DatasetError)  # exit 3 on the command line


def test_another_version_of_a_schema_is_told_apart():
    schema = builtin_schema("affordgrasp")
    changed = type(schema)(schema.name, schema.attributes[:-1], schema.affordance_predicate, schema.affordances)
    model = _tiny_model(changed, EfficientNetLite0().name)
    with pytest.raises(ModelMismatchError, match="another version of it"):
        model.check_compatible(schema=schema)


@pytest.mark.parametrize("content", [b"", b"not a model at all", b"PK\x03\x04 truncated zip"])
def test_a_corrupt_model_file_is_a_model_error(tmp_path, content):
    path = tmp_path / "broken.npz"
    path.write_bytes(content)
    with pytest.raises(ModelError, match="broken.npz: expected an attribute model"):
        AttributeModel.load(path)


def test_a_model_file_with_a_damaged_header_or_arrays_is_a_model_error(tmp_path):
    good = _tiny_model(default_schema(), "b").save(tmp_path / "good.npz")
    with np.load(good) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays["header"]))
    cases = {"no_header": {k: v for k, v in arrays.items() if k != "header"},
             "header_list": {**arrays, "header": np.array("[1, 2]")},
             "no_schema": {**arrays, "header": np.array(json.dumps({k: v for k, v in header.items() if k != "schema"}))},
             "no_coef": {k: v for k, v in arrays.items() if k != "shape/coef"},
             "other_format": {**arrays, "header": np.array(json.dumps({**header, "format": "something-else"}))}}
    for name, content in cases.items():
        path = tmp_path / f"{name}.npz"
        np.savez(path, **content)
        with pytest.raises(ModelError, match=f"{name}.npz: expected"):
            AttributeModel.load(path)
    with pytest.raises(ModelError, match="no such file"):
        AttributeModel.load(tmp_path / "missing.npz")


def test_model_files_are_byte_identical_for_the_same_heads(tmp_path):
    model = _tiny_model(default_schema(), "b")
    first, second = model.save(tmp_path / "a.npz"), model.save(tmp_path / "b.npz")
    assert first.read_bytes() == second.read_bytes()
    loaded = AttributeModel.load(first)
    np.testing.assert_array_equal(loaded.heads["shape"].coef_, model.heads["shape"].coef_)
