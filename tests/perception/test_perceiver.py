"""The perceiver joins heads and label-free sources; training makes one head per labelled attribute."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from affordgrasp.datasets.labelled import LabelledImage
from affordgrasp.errors import DatasetError, InputError
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.knowledge.schema import default_schema
from affordgrasp.perception.backbone import BackboneOutput
from affordgrasp.perception.perceiver import AttributePerceiver, scene_tiles
from affordgrasp.perception.training import extract_features, train_attribute_model

SCHEMA = default_schema()


class ColorBackbone:
    """A stand-in backbone: features are the mean color; ImageNet says 'coffee mug' for red."""

    name = "color/1"
    feature_dim = 3
    has_imagenet_head = True

    def __init__(self):
        self.calls = 0

    def __call__(self, images):
        self.calls += 1
        features = np.array([im.reshape(-1, 3).mean(axis=0) / 255.0 for im in images], np.float32)
        probs = np.full((len(images), 1000), 1e-4, np.float32)
        probs[:, 504] = np.where(features[:, 0] > 0.5, 0.9, 0.0)
        probs[:, 435] += 0.5  # a bathtub in every scene tile
        return BackboneOutput(features, probs / probs.sum(axis=1, keepdims=True))


def _image(rgb, size=(20, 30)):
    return np.broadcast_to(np.array(rgb, np.uint8), (*size, 3)).copy()




def _labelled(tmp_path: Path):
    from PIL import Image

    items = []
    for k in range(12):
        red = k % 2 == 0
        color = (200 + k, 30, 30) if red else (30, 30, 200 + k)
        path = tmp_path / f"{k}.png"
        Image.fromarray(_image(color)).save(path)
        labels = {"shape": "cylinder" if red else "box", "category": "container" if red else "food",
                  "texture": "smooth"}
        items.append(LabelledImage(image_path=path, labels=labels, group=f"object{k // 2 + 6 * (k % 2)}", split="train"))
    return items


def test_training_and_perception(tmp_path):
    items = _labelled(tmp_path)
    backbone = ColorBackbone()
    features, probs = extract_features(backbone, items, batch_size=5)
    assert features.shape == (12, 3) and probs.shape == (12, 1000) and backbone.calls == 3
    model = train_attribute_model(SCHEMA, items, features, backbone_name=backbone.name)
    assert set(model.heads) == {"shape", "category"}  # texture has one class only: no head
    assert model.training["counts"]["shape"]["groups"] == 12

    perceiver = AttributePerceiver(SCHEMA, model=model, backbone=backbone)
    cylinder = Superquadric(scale=np.array([0.03, 0.03, 0.06]), exponents=np.array([0.1, 1.0]))
    obs = perceiver.perceive(image=_image((220, 30, 30)), superquadric=cylinder, residual_m=0.001, room="kitchen",
                             name="red thing")
    assert obs.name == "red thing"
    assert obs.posteriors["shape"].best == "cylinder" and obs.posteriors["shape"].source == "fused"
    assert "superquadric" in obs.posteriors["shape"].reason and "head" in obs.posteriors["shape"].reason
    assert obs.posteriors["category"].best == "container" and "imagenet" in obs.posteriors["category"].reason
    assert obs.posteriors["environment"].best == "kitchen" and obs.posteriors["environment"].source == "room"
    assert "texture" not in obs.posteriors  # nothing speaks of it: missing, not guessed

    scene = perceiver.perceive(scene=_image((90, 90, 90), size=(64, 64)))
    assert set(scene.posteriors) == {"environment"} and scene.posteriors["environment"].best == "bathroom"
    assert perceiver.perceive().posteriors == {}


def test_perceiver_refuses_inconsistent_use(tmp_path):
    items = _labelled(tmp_path)
    backbone = ColorBackbone()
    features, _ = extract_features(backbone, items)
    model = train_attribute_model(SCHEMA, items, features, backbone_name="other/2")
    with pytest.raises(InputError, match="trained on"):
        AttributePerceiver(SCHEMA, model=model, backbone=backbone)
    with pytest.raises(InputError, match="backbone"):
        AttributePerceiver(SCHEMA).perceive(image=_image((1, 2, 3)))
    with pytest.raises(InputError, match="both"):
        AttributePerceiver(SCHEMA, backbone=backbone).perceive(scene=_image((1, 2, 3)), room="kitchen")
    with pytest.raises(DatasetError, match="one feature row"):
        train_attribute_model(SCHEMA, items, features[:3], backbone_name="x")


def test_scene_tiles_cover_the_image():
    image = np.arange(6 * 8 * 3, dtype=np.uint8).reshape(6, 8, 3)
    tiles = scene_tiles(image, 2)
    assert len(tiles) == 5 and tiles[0] is image
    assert sum(t.shape[0] * t.shape[1] for t in tiles[1:]) == 6 * 8
