"""The shipped model's builder on a tiny fixture: deterministic files, out-of-fold knowledge, the manifest."""

from __future__ import annotations

import json

import numpy as np
import pytest

from affordgrasp.errors import DatasetError, InputError
from affordgrasp.evaluation.shipped import (
    ShippedOptions,
    ShippedView,
    differing_files,
    train_shipped,
    write_shipped,
)
from affordgrasp.knowledge.evidence import observation_from_labels
from affordgrasp.knowledge.schema import Attribute, Schema
from affordgrasp.knowledge.store import load_kb, schema_digest
from affordgrasp.perception.heads import AttributeModel

SCHEMA = Schema("tiny", (Attribute("texture", "hasTexture", ("glass", "fabric")),
                         Attribute("category", "hasCategory", ("container", "personal")),
                         Attribute("size", "hasSize", ("small", "large"))),  # no labels: no head, never observed
                "hasAffordance", ("to_contain", "to_wear"))
OBJECTS = {"jar": ("glass", "container", ("to_contain",)), "vase": ("glass", "container", ("to_contain",)),
           "bottle": ("glass", "container", ("to_contain",)), "sock": ("fabric", "personal", ("to_wear",)),
           "hat": ("fabric", "personal", ("to_wear",)), "scarf": ("fabric", "personal", ("to_wear",))}


def _views(seed: int = 0) -> list[ShippedView]:
    """Three views per object; features near one corner per texture, so heads can learn them."""
    rng = np.random.default_rng(seed)
    views = []
    for name, (texture, category, affordances) in OBJECTS.items():
        centre = np.r_[np.eye(2)[SCHEMA.attribute("texture").index(texture)] * 3.0, np.zeros(4)]
        for k in range(3):
            views.append(ShippedView(f"{name}_{k}", name, {"texture": texture, "category": category}, affordances,
                                     centre + rng.normal(scale=0.5, size=6)))
    return views


def _build(out, views):
    model, kb = train_shipped(SCHEMA, views, backbone_name="test-backbone/v1", options=ShippedOptions(folds=3),
                              training={"format": "test"})
    return model, kb, write_shipped(model, kb, out, data={"format": "test", "digest": "0" * 64})


def test_regenerating_gives_byte_identical_files(tmp_path):
    _, _, first = _build(tmp_path / "a", _views())
    _, _, second = _build(tmp_path / "b", _views())
    assert {p.name for p in first.values()} == {"attributes.npz", "kb.ttl", "manifest.json"}
    assert differing_files(tmp_path / "a", tmp_path / "b") == []
    # Other data give other files, and a missing file is told apart.
    _build(tmp_path / "c", _views(seed=1))
    assert set(differing_files(tmp_path / "a", tmp_path / "c")) >= {"attributes.npz", "kb.ttl"}
    (tmp_path / "b" / "kb.ttl").unlink()
    assert differing_files(tmp_path / "a", tmp_path / "b") == ["kb.ttl"]


def test_the_written_files_are_what_was_trained_and_the_manifest_records_them(tmp_path):
    model, kb, paths = _build(tmp_path, _views())
    loaded = AttributeModel.load(paths["model"], backbone="test-backbone/v1", schema=SCHEMA)
    assert set(loaded.heads) == {"texture", "category"}  # size has no labels
    features = _views()[0].features
    np.testing.assert_array_equal(loaded.posterior("texture", features).probabilities,
                                  model.posterior("texture", features).probabilities)
    observation = observation_from_labels(SCHEMA, {"texture": "glass"})
    assert load_kb(paths["kb"]).predict(observation).to_dict() == kb.predict(observation).to_dict()
    manifest = json.loads(paths["manifest"].read_text())
    assert manifest["schema"] == {"name": "tiny", "digest": schema_digest(SCHEMA)}
    assert manifest["backbone"]["name"] == "test-backbone/v1"
    assert manifest["knowledge_base"] == {"observations": 18, "evidence": {"texture": 18, "category": 18, "size": 0}}
    for name in ("attributes.npz", "kb.ttl"):
        assert manifest["files"][name]["bytes"] == (tmp_path / name).stat().st_size
    assert {"numpy", "scikit-learn", "affordgrasp"} <= set(manifest["packages"])


def test_the_knowledge_base_learns_from_heads_that_never_saw_the_object(tmp_path):
    views = _views()
    model, kb, _ = _build(tmp_path, views)
    sources = {item.observation.posteriors["texture"].source for item in kb.training_}
    assert sources == {"head"}
    assert "size" not in kb.training_[0].observation.posteriors  # no head, no label-free source
    # Out of fold: what the heads trained on every object say of a view is not what was learnt from.
    texture = np.array([item.observation.posteriors["texture"].probabilities for item in kb.training_])
    everything = np.array([model.posterior("texture", v.features).probabilities for v in views])
    assert np.abs(texture - everything).max() > 0.01
    # Stored probabilities are whole ten-thousandths summing to one.
    np.testing.assert_allclose(texture * 1e4, np.round(texture * 1e4), atol=1e-6)
    np.testing.assert_allclose(texture.sum(axis=1), 1.0, atol=1e-12)


def test_the_builder_refuses_what_it_cannot_learn_from():
    one_object = [v for v in _views() if v.group == "jar"]
    with pytest.raises(DatasetError, match="at least two objects"):
        train_shipped(SCHEMA, one_object, backbone_name="b")
    with pytest.raises(DatasetError, match="got none"):
        train_shipped(SCHEMA, [], backbone_name="b")
    with pytest.raises(InputError, match="folds >= 2"):
        ShippedOptions(folds=1)
    with pytest.raises(InputError, match="seed"):
        ShippedOptions(seed=-1)


def test_augmented_copies_train_only_the_heads_of_their_own_views(monkeypatch):
    from affordgrasp.evaluation import shipped

    views = _views()
    sources = np.repeat(np.arange(len(views)), 2)
    copies = np.vstack([views[i].features for i in sources]) + 0.01
    fits = []
    real = shipped.train_attribute_model

    def recording(schema, images, features, **kwargs):
        fits.append((len(images), [image.group for image in images]))
        return real(schema, images, features, **kwargs)

    monkeypatch.setattr(shipped, "train_attribute_model", recording)
    model, _ = train_shipped(SCHEMA, views, backbone_name="test-backbone/v1", options=ShippedOptions(folds=3),
                             augmented=(copies, sources))
    every = {v.group for v in views}
    *folds, final = fits
    assert final[0] == 3 * len(views) and set(final[1]) == every
    for n, groups in folds:
        # A fold's heads learn from its own objects' views and their two copies each, nothing else.
        own = set(groups)
        assert own < every and n == 3 * sum(v.group in own for v in views)
    with pytest.raises(DatasetError, match="augmented features"):
        train_shipped(SCHEMA, views, backbone_name="b", augmented=(copies[:, :3], sources))
    with pytest.raises(InputError, match="augment"):
        ShippedOptions(augment=-1)
