"""Physics-checked grasps on a small built data set (two objects, one view each, few grasps)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from affordgrasp.datasets.annotations import builtin_knowledge_base
from affordgrasp.datasets.builtin import BuiltinDataset, BuiltinObject, build_builtin
from affordgrasp.errors import DatasetError, InputError
from affordgrasp.evaluation.sim import run as sim_run
from affordgrasp.evaluation.sim.baselines import METHODS
from affordgrasp.evaluation.sim.execute import STATUSES, SimGrasp, SimOptions
from affordgrasp.evaluation.sim.results import SIM_FIGURE, SIM_JSON, SIM_TABLES, summary, write_sim_outputs
from affordgrasp.evaluation.sim.run import SimEvaluationOptions, evaluate_views, select_views
from affordgrasp.pipeline.core import Pipeline

pytest.importorskip("pybullet")

QUICK = SimEvaluationOptions(top_k=2, sim=SimOptions(settle_s=0.1, close_s=0.4, lift_s=0.5, hold_s=0.2, shake_s=0.5))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> BuiltinDataset:
    return build_builtin(tmp_path_factory.mktemp("sim"), views=1, elevations_deg=(45.0,), objects=["lemon", "mug"],
                         seed=0)


@pytest.fixture(scope="module")
def pipeline() -> Pipeline:
    return Pipeline(builtin_knowledge_base(), hand="franka_hand")


@pytest.fixture(scope="module")
def records(dataset: BuiltinDataset, pipeline: Pipeline) -> list[sim_run.ViewRecord]:
    return evaluate_views(dataset, select_views(dataset, split=None), pipeline, options=QUICK)


def test_every_method_is_executed_on_every_view_and_scored(records: list[sim_run.ViewRecord]) -> None:
    assert sorted(r.object_name for r in records) == ["lemon", "mug"]
    for record in records:
        assert not record.error
        for method in METHODS:
            grasps = record.of(method)
            assert len(grasps) <= QUICK.top_k and [g.rank for g in grasps] == list(range(1, len(grasps) + 1))
            assert all(g.outcome.status in STATUSES and g.outcome.status != "error" for g in grasps)
        assert record.of("after"), "the product proposes a grasp on every view"
    result = summary(records, METHODS, QUICK.top_k)
    for method, scores in result["overall"].items():
        held_at = [any(g.outcome.held for g in r.of(method)[:1]) for r in records]
        assert scores["success_at_1"] == pytest.approx(np.mean(held_at))
        assert scores["success_at_1"] <= scores["success_at_2"]
    by_name = {r.object_name: r for r in records}
    mug = [g for g in by_name["mug"].grasps if g.outcome.status in ("held", "dropped")]
    assert all(g.check is not None and g.check.part == "opening" for g in mug)


def test_the_same_seed_gives_the_same_outcomes(dataset: BuiltinDataset, pipeline: Pipeline,
                                               records: list[sim_run.ViewRecord]) -> None:
    again = evaluate_views(dataset, select_views(dataset, split=None, objects=["lemon"]), pipeline, options=QUICK)
    assert [(g.method, g.rank, g.outcome.status, g.outcome.lifted_m) for g in again[0].grasps] == \
        [(g.method, g.rank, g.outcome.status, g.outcome.lifted_m)
         for g in next(r for r in records if r.object_name == "lemon").grasps]


def test_an_unreadable_mesh_and_a_bad_quaternion_are_reported_and_the_rest_goes_on(
        dataset: BuiltinDataset, pipeline: Pipeline, monkeypatch: pytest.MonkeyPatch) -> None:
    real_mesh = BuiltinObject.mesh

    def mesh(self: BuiltinObject) -> object:
        if self.name == "mug":
            raise DatasetError("mug.obj: expected a readable OBJ or STL mesh, got a truncated file")
        return real_mesh(self)

    real_grasps = sim_run.view_grasps

    def grasps(*args: object, **kwargs: object) -> dict[str, list[SimGrasp]]:
        out = real_grasps(*args, **kwargs)
        first = out["after"][0]
        out["after"][0] = SimGrasp(first.position_m, 2.0 * first.quaternion_xyzw, "after", 1, first.feasible)
        return out

    monkeypatch.setattr(BuiltinObject, "mesh", mesh)
    monkeypatch.setattr(sim_run, "view_grasps", grasps)
    found = evaluate_views(dataset, select_views(dataset, split=None), pipeline, options=QUICK)
    lemon, mug = (next(r for r in found if r.object_name == name) for name in ("lemon", "mug"))
    assert lemon.of("after")[0].outcome.status == "error"
    assert "unit quaternion" in lemon.of("after")[0].outcome.reason
    assert any(g.outcome.status != "error" for g in lemon.grasps)
    assert mug.grasps and all(g.outcome.status == "error" and "truncated" in g.outcome.reason for g in mug.grasps)
    result = summary(found, METHODS, QUICK.top_k)
    assert len(result["grasp_errors"]) == 1 + len(mug.grasps)


def test_the_outputs_are_written(records: list[sim_run.ViewRecord], tmp_path: Path) -> None:
    result = summary(records, METHODS, QUICK.top_k)
    written = write_sim_outputs(result, records, tmp_path / "out")
    names = {f"{t}.{ext}" for t in SIM_TABLES for ext in ("md", "csv")} | {SIM_FIGURE, SIM_JSON}
    assert set(written) == names and all((tmp_path / "out" / n).is_file() for n in names)
    payload = json.loads((tmp_path / "out" / SIM_JSON).read_text())
    assert payload["views"] == 2 and len(payload["per_view"]) == 2
    assert (tmp_path / "out" / SIM_FIGURE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_views_are_chosen_by_split_object_and_stride(dataset: BuiltinDataset) -> None:
    assert [v.object_name for _, v in select_views(dataset, split=None, objects=["mug"])] == ["mug"]
    with pytest.raises(InputError, match="objects of the data set"):
        select_views(dataset, objects=["teapot"])
    with pytest.raises(InputError, match="every"):
        select_views(dataset, every=0)
    with pytest.raises(InputError, match="methods"):
        SimEvaluationOptions(methods=("telepathy",))
