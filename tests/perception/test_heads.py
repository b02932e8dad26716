"""Attribute heads: scikit-learn behaviour, calibration, the versioned model file."""

from __future__ import annotations

import numpy as np
import pytest

from affordgrasp.errors import DatasetError, InputError, UnknownLabelError
from affordgrasp.knowledge.schema import default_schema
from affordgrasp.perception.heads import AttributeHead, AttributeModel

SCHEMA = default_schema()
SHAPES = SCHEMA.attribute("shape").entities


def _blobs(rng: np.random.Generator, n_groups: int, per_group: int, separation: float, dim: int = 16):
    """Objects (groups) of 5 shape classes; each object's views scatter about its own centre."""
    centres = rng.normal(size=(5, dim)) * separation
    X, y, groups = [], [], []
    for g in range(n_groups):
        label = g % 5
        centre = centres[label] + rng.normal(size=dim) * 0.7
        X.append(centre + rng.normal(size=(per_group, dim)) * 0.3)
        y += [SHAPES[label]] * per_group
        groups += [f"object{g}"] * per_group
    return np.vstack(X), np.array(y), np.array(groups)


def _ece(proba: np.ndarray, y_codes: np.ndarray, bins: int = 8) -> float:
    confidence, predicted = proba.max(axis=1), proba.argmax(axis=1)
    edges = np.linspace(0, 1, bins + 1)
    which = np.clip(np.digitize(confidence, edges) - 1, 0, bins - 1)
    return float(sum(np.mean(which == b) * abs(confidence[which == b].mean() - (predicted == y_codes)[which == b].mean())
                     for b in range(bins) if np.any(which == b)))


def test_head_learns_and_follows_scikit_learn_conventions():
    X, y, groups = _blobs(np.random.default_rng(0), 30, 10, 2.0)
    head = AttributeHead()
    assert head.fit(X, y, groups=groups) is head
    assert head.classes_.tolist() == sorted(SHAPES)
    Xt, yt, _ = _blobs(np.random.default_rng(0), 30, 10, 2.0)  # same centres (drawn first)
    proba = head.predict_proba(Xt)
    assert proba.shape == (len(Xt), 5) and np.allclose(proba.sum(axis=1), 1.0)
    assert np.mean(head.predict(Xt) == yt) > 0.9
    assert head.get_params()["random_state"] == 0


@pytest.mark.parametrize("dim", [64, 256])
def test_grouped_temperature_calibrates_unseen_objects(dim):
    # Views of one object are near duplicates: raw scores are miscalibrated on objects never
    # seen (over-confident with 64 features, under-confident -- regularised -- with 256).
    X, y, groups = _blobs(np.random.default_rng(1), 80, 10, 0.2, dim=dim)
    n_train = 10 * 30
    head = AttributeHead().fit(X[:n_train], y[:n_train], groups=groups[:n_train])
    codes = np.searchsorted(head.classes_, y[n_train:])
    calibrated = head.predict_proba(X[n_train:])
    logits = head.decision_function(X[n_train:])
    raw = np.exp(logits - logits.max(axis=1, keepdims=True))
    raw /= raw.sum(axis=1, keepdims=True)

    def log_loss(p):
        return float(-np.mean(np.log(p[np.arange(len(codes)), codes])))

    assert log_loss(calibrated) < log_loss(raw)
    assert _ece(calibrated, codes) < 0.6 * _ece(raw, codes)


def test_bad_training_input():
    X, y, groups = _blobs(np.random.default_rng(2), 10, 3, 2.0)
    with pytest.raises(InputError, match="two classes"):
        AttributeHead().fit(X, ["box"] * len(X))
    with pytest.raises(InputError, match="one label per"):
        AttributeHead().fit(X, y[:-1])
    bad = X.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="finite"):
        AttributeHead().fit(bad, y)
    head = AttributeHead().fit(X, y, groups=groups)
    with pytest.raises(InputError, match="16 features"):
        head.predict_proba(X[:, :3])


def test_model_file_round_trip_and_damage(tmp_path):
    X, y, groups = _blobs(np.random.default_rng(3), 15, 4, 2.0)
    head = AttributeHead().fit(X, y, groups=groups)
    model = AttributeModel(SCHEMA, "fake-backbone/1", 16, {"shape": head}, {"format": "test"})
    path = model.save(tmp_path / "model.npz")
    again = AttributeModel.load(path)
    assert again.backbone == "fake-backbone/1" and again.schema == SCHEMA
    np.testing.assert_array_equal(again.heads["shape"].predict_proba(X), head.predict_proba(X))
    posterior = again.posterior("shape", X[0])
    assert posterior.entities == SHAPES and posterior.source == "head"
    with pytest.raises(UnknownLabelError, match="texture"):
        again.posterior("texture", X[0])

    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(path.read_bytes()[:200])
    with pytest.raises(DatasetError, match="attribute model"):
        AttributeModel.load(truncated)
    with pytest.raises(DatasetError, match="no such file"):
        AttributeModel.load(tmp_path / "missing.npz")
    with np.load(path) as data:
        arrays = dict(data)
    arrays["header"] = np.array(str(arrays["header"]).replace('"version": 1', '"version": 7'))
    np.savez(tmp_path / "future.npz", **arrays)
    with pytest.raises(DatasetError, match="version 7"):
        AttributeModel.load(tmp_path / "future.npz")
