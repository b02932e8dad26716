"""Leave-one-object-out scoring of the learnt region ranking, on outcomes made up here (no simulation)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from affordgrasp.errors import FitError, InputError
from affordgrasp.evaluation.sim.learn import (
    GraspOutcomes,
    LearnOptions,
    leave_one_object_out,
    ranker_success,
    train_ranker,
)
from affordgrasp.pipeline.ranking import FEATURE_NAMES

F = len(FEATURE_NAMES)
FEASIBLE = FEATURE_NAMES.index("feasible")


def outcomes(objects: list[str], *, views: int = 4, pool: int = 3, seed: int = 0) -> GraspOutcomes:
    """Each view's policy-first region is infeasible and fails; one later region is feasible and holds."""
    rng = np.random.default_rng(seed)
    x, status, view, obj, rank = [], [], [], [], []
    for name in objects:
        for v in range(views):
            good = int(rng.integers(1, pool))
            for r in range(pool):
                row = rng.uniform(size=F)
                row[FEASIBLE] = float(r == good)
                x.append(row)
                status.append("held" if r == good else "infeasible")
                view.append(f"{name}_{v}")
                obj.append(name)
                rank.append(r + 1)
    return GraspOutcomes(np.array(x), np.array(status), np.array(view), np.array(obj), np.array(rank))


def test_the_ranker_learnt_without_an_object_finds_its_held_grasps() -> None:
    data = outcomes(["a", "b", "c"])
    scores = leave_one_object_out(data, options=LearnOptions(pool=3))
    assert scores["objects"] == 3 and scores["views"] == 12
    assert scores["policy_success_at_1"] == 0.0
    assert scores["learnt_success_at_1"] == 1.0 == scores["pool_any_held"]
    assert all(s["fitted"] and s["views"] == 4 for s in scores["per_object"].values())


def test_a_fold_with_nothing_to_learn_keeps_the_policy() -> None:
    data = outcomes(["a", "b"], views=2)
    # Object b's grasps all fail: the fold that leaves out a learns from b alone, which cannot fit.
    failed = np.where(data.obj == "b", "dropped", data.status)
    data = GraspOutcomes(data.features, failed, data.view, data.obj, data.rank)
    scores = leave_one_object_out(data, options=LearnOptions(pool=3))
    assert scores["per_object"]["a"]["fitted"] is False
    assert scores["per_object"]["a"]["learnt_success_at_1"] == scores["per_object"]["a"]["policy_success_at_1"]
    assert scores["per_object"]["b"]["fitted"] is True and scores["per_object"]["b"]["pool_any_held"] == 0.0


def test_outcomes_round_trip_and_errors_are_not_learnt_from() -> None:
    data = outcomes(["a", "b"])
    again = GraspOutcomes.from_dict(json.loads(json.dumps(data.to_dict())))
    np.testing.assert_array_equal(again.features, data.features)
    assert again.status.tolist() == data.status.tolist() and again.rank.tolist() == data.rank.tolist()
    with_errors = GraspOutcomes(data.features, np.where(data.rank == 3, "error", data.status), data.view, data.obj,
                                data.rank)
    ranker = train_ranker(with_errors)
    assert ranker.n_samples_ == int((data.rank != 3).sum())
    assert ranker.training_["objects"] == ["a", "b"]


def test_bad_outcomes_are_refused() -> None:
    with pytest.raises(InputError, match="two objects"):
        leave_one_object_out(outcomes(["a"]))
    with pytest.raises(FitError, match="none"):
        train_ranker(GraspOutcomes(np.zeros((0, F)), np.array([], dtype=str), np.array([], dtype=str),
                                   np.array([], dtype=str), np.array([], dtype=np.int64)))
    with pytest.raises(InputError, match="features"):
        GraspOutcomes.from_dict({"features": ["density"], "rows": []})
    with pytest.raises(InputError, match="pool"):
        LearnOptions(pool=0)


def test_a_ranker_learnt_on_some_objects_is_scored_on_others() -> None:
    ranker = train_ranker(outcomes(["a", "b"], seed=1))
    scores = ranker_success(outcomes(["c", "d"], seed=2), ranker)
    assert scores["views"] == 8 and scores["policy_success_at_1"] == 0.0
    assert scores["learnt_success_at_1"] == 1.0 == scores["pool_any_held"]
