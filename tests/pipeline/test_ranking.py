"""The grasp ranking learnt from executed grasps: fit, order, file, and its use by the pipeline."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from affordgrasp.datasets.annotations import builtin_knowledge_base
from affordgrasp.errors import FitError, InputError, ModelError
from affordgrasp.pipeline.core import Pipeline
from affordgrasp.pipeline.ranking import (
    FEATURE_NAMES,
    RANKER_FORMAT,
    GraspRanker,
    load_grasp_ranker,
    region_features,
)
from tests.geometry.tabletop import camera_view, standing_object

F = len(FEATURE_NAMES)
FEASIBLE = FEATURE_NAMES.index("feasible")
NORMAL = FEATURE_NAMES.index("approach_normal")


def synthetic(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Features in [0, 1] where a grasp holds when it is feasible and comes in along the normal."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 1.0, size=(n, F))
    x[:, FEASIBLE] = rng.integers(0, 2, size=n)
    logit = 4.0 * x[:, FEASIBLE] + 6.0 * (x[:, NORMAL] - 0.5) - 2.0
    held = rng.uniform(size=n) < 1.0 / (1.0 + np.exp(-logit))
    return x, held


@pytest.fixture(scope="module")
def fitted() -> GraspRanker:
    x, held = synthetic(400, 0)
    return GraspRanker(C=1.0, pool=4).fit(x, held, training={"source": "synthetic"})


def test_fit_learns_what_makes_a_grasp_hold(fitted: GraspRanker) -> None:
    assert fitted.C == 1.0 and fitted.pool == 4  # settings stay as given
    assert fitted.coef_.shape == (F,) and fitted.n_samples_ == 400
    assert fitted.coef_[FEASIBLE] > 0.5 and fitted.coef_[NORMAL] > 0.5
    others = np.delete(fitted.coef_, [FEASIBLE, NORMAL])
    assert np.abs(others).max() < min(fitted.coef_[FEASIBLE], fitted.coef_[NORMAL]) / 2
    x, held = synthetic(400, 1)  # fresh data: held grasps get the higher chance (AUC)
    chance = fitted.predict_proba(x)
    assert ((chance > 0) & (chance < 1)).all()
    pairs = chance[held][:, None] - chance[~held][None, :]
    assert (pairs > 0).mean() > 0.8


def test_order_reranks_the_pool_only_and_best_first(fitted: GraspRanker) -> None:
    x, _ = synthetic(7, 2)
    order = fitted.order(x)
    assert sorted(order.tolist()) == list(range(7))
    assert order[4:].tolist() == [4, 5, 6]  # beyond the pool: the policy's order
    chance = fitted.predict_proba(x[:4])
    assert np.all(np.diff(chance[order[:4]]) <= 0)
    assert fitted.order(np.zeros((0, F))).tolist() == []


@settings(max_examples=50, deadline=None)
@given(n=st.integers(0, 12), pool=st.integers(1, 8), seed=st.integers(0, 2**16))
def test_order_is_a_permutation_whatever_the_features(fitted: GraspRanker, n: int, pool: int, seed: int) -> None:
    ranker = GraspRanker.from_dict({**fitted.to_dict(), "settings": {"C": 1.0, "pool": pool}})
    x = np.random.default_rng(seed).normal(size=(n, F))
    order = ranker.order(x)
    assert sorted(order.tolist()) == list(range(n))
    assert order[min(pool, n):].tolist() == list(range(min(pool, n), n))


def test_bad_settings_and_data_are_refused() -> None:
    x, held = synthetic(50, 3)
    with pytest.raises(InputError, match="pool"):
        GraspRanker(pool=0).fit(x, held)
    with pytest.raises(InputError, match="C"):
        GraspRanker(C=-1.0).fit(x, held)
    with pytest.raises(InputError, match="features"):
        GraspRanker().fit(x[:, :3], held)
    bad = x.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="finite"):
        GraspRanker().fit(bad, held)
    with pytest.raises(InputError, match="held"):
        GraspRanker().fit(x, held[:10])
    with pytest.raises(FitError, match="both held and failed"):
        GraspRanker().fit(x, np.zeros(len(x), dtype=bool))
    with pytest.raises(InputError, match="never fitted"):
        GraspRanker().predict_proba(x)


def test_save_and_load_give_the_same_ranker(fitted: GraspRanker, tmp_path: Path) -> None:
    path = fitted.save(tmp_path / "ranker.json")
    payload = json.loads(path.read_text())
    assert payload["format"] == RANKER_FORMAT and payload["features"] == list(FEATURE_NAMES)
    loaded = load_grasp_ranker(path)
    x, _ = synthetic(30, 4)
    np.testing.assert_allclose(loaded.predict_proba(x), fitted.predict_proba(x), rtol=1e-12)
    assert loaded.pool == fitted.pool and loaded.training_ == {"source": "synthetic"}
    assert loaded.to_dict() == fitted.to_dict()


@pytest.mark.parametrize("change, message", [
    (lambda p: {**p, "format": "something-else"}, r"expected a grasp ranker file \(affordgrasp-grasp-ranker\)"),
    (lambda p: {**p, "version": 99}, "version"),
    (lambda p: {**p, "features": p["features"][:-1]}, "features"),
    (lambda p: {**p, "coef": p["coef"][:-1]}, "coef"),
    (lambda p: {**p, "mean": [None] * len(p["mean"])}, "mean"),
    (lambda p: {k: v for k, v in p.items() if k != "intercept"}, "intercept"),
    (lambda p: {**p, "settings": {"C": 1.0, "pool": 0}}, "pool"),
    (lambda p: [1, 2, 3], "list"),
])
def test_a_wrong_file_is_a_model_error(fitted: GraspRanker, tmp_path: Path, change, message: str) -> None:
    path = tmp_path / "ranker.json"
    path.write_text(json.dumps(change(fitted.to_dict())))
    with pytest.raises(ModelError, match=message):
        load_grasp_ranker(path)


def test_a_missing_or_unreadable_file_is_a_model_error(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="no such file"):
        load_grasp_ranker(tmp_path / "absent.json")
    with pytest.raises(ModelError, match="folder"):
        load_grasp_ranker(tmp_path)
    (tmp_path / "bad.json").write_bytes(b"\x00\x01 not json")
    with pytest.raises(ModelError, match="JSON"):
        load_grasp_ranker(tmp_path / "bad.json")


# -- in the pipeline ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def box():
    truth, plane = standing_object([0.03, 0.05, 0.08], [0.2, 0.2])
    return camera_view(truth), plane


def _ranker_preferring(feature: str, pool: int) -> GraspRanker:
    """A ranker whose chance grows with one feature alone."""
    x, _ = synthetic(40, 5)
    ranker = GraspRanker(pool=pool).fit(x, np.arange(40) % 2 == 0)
    ranker.coef_ = np.where(np.array(FEATURE_NAMES) == feature, 1.0, 0.0)
    ranker.mean_, ranker.scale_ = np.zeros(F), np.ones(F)
    return ranker


def test_the_pipeline_reranks_its_regions_with_a_ranker_and_not_without(box) -> None:
    points, plane = box
    kb = builtin_knowledge_base()
    plain = Pipeline(kb).predict(points, support_plane=plane)
    policy = plain.grasps.after
    assert len(policy) >= 3, "the box has several regions to re-rank"
    assert [r.score for r in policy] == sorted((r.score for r in policy), reverse=True)
    ranker = _ranker_preferring("height_share", pool=3)
    ranked = Pipeline(kb, grasp_ranker=ranker).predict(points, support_plane=plane)
    after = ranked.grasps.after
    assert len(after) == len(policy)
    features = region_features(policy, superquadric=plain.fitted.superquadric, hand=Pipeline(kb).hand,
                               vertical=plain.grasps.vertical, candidates_m=plain.candidates.points_m)
    expected = np.argsort(-features[:3, FEATURE_NAMES.index("height_share")], kind="stable")
    assert [r.score for r in after[:3]] == [policy[i].score for i in expected]
    assert [r.score for r in after[3:]] == [r.score for r in policy[3:]]
    assert "re-ranked" in ranked.grasps.reason and "re-ranked" not in plain.grasps.reason
    again = ranker.rerank(ranked.grasps, superquadric=ranked.fitted.superquadric, hand=Pipeline(kb).hand,
                          candidates_m=ranked.candidates.points_m)
    assert [r.score for r in again.after] == [r.score for r in after]  # idempotent


def test_region_features_are_finite_and_in_their_ranges(box) -> None:
    points, plane = box
    result = Pipeline(builtin_knowledge_base()).predict(points, support_plane=plane)
    x = region_features(result.grasps.after, superquadric=result.fitted.superquadric,
                        hand=Pipeline(builtin_knowledge_base()).hand, vertical=result.grasps.vertical,
                        candidates_m=result.candidates.points_m)
    assert x.shape == (len(result.grasps.after), F) and np.isfinite(x).all()
    col = {name: x[:, k] for k, name in enumerate(FEATURE_NAMES)}
    for name in ("density", "density_share", "affordance_fit", "clearance", "height_share", "off_centre",
                 "closing_vertical", "region_share"):
        assert ((col[name] >= 0) & (col[name] <= 1 + 1e-9)).all(), name
    assert col["density_share"].max() == pytest.approx(1.0)
    for name in ("approach_normal", "approach_down"):
        assert ((col[name] >= -1 - 1e-9) & (col[name] <= 1 + 1e-9)).all(), name
    assert set(np.unique(col["feasible"])) <= {0.0, 1.0}


def test_an_unfitted_ranker_is_refused_by_the_pipeline() -> None:
    with pytest.raises(InputError, match="never fitted"):
        Pipeline(builtin_knowledge_base(), grasp_ranker=GraspRanker())
