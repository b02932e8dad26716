"""``affordgrasp train grasps --sim`` on a small built data set, and ``predict --grasp-ranker``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from affordgrasp.cli import app
from affordgrasp.pipeline.ranking import FEATURE_NAMES, load_grasp_ranker

runner = CliRunner()


@pytest.fixture(scope="module")
def trained(small_builtin: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    pytest.importorskip("pybullet")
    out = tmp_path_factory.mktemp("ranker") / "ranker.json"
    result = runner.invoke(app, ["train", "grasps", "--sim", "--data", str(small_builtin), "--out", str(out),
                                 "--split", "all", "--every", "2", "--pool", "2", "--json"])
    assert result.exit_code == 0, result.output
    return out, json.loads(result.stdout)


def test_train_grasps_writes_a_ranker_and_scores_it_leaving_objects_out(trained: tuple[Path, dict]) -> None:
    out, summary = trained
    assert summary["views"] == 5 and summary["pool"] == 2
    assert 0 < summary["held"] < summary["grasps"] <= 10
    assert list(summary["weights"]) == list(FEATURE_NAMES)
    ranker = load_grasp_ranker(out)
    assert ranker.pool == 2 and ranker.n_samples_ == summary["grasps"] and ranker.n_held_ == summary["held"]
    assert ranker.training_["objects"] == ["domino", "jenga_block", "lemon", "mug", "soccer_ball"]
    loo = summary["leave_one_object_out"]
    assert loo["objects"] == 5 and loo["views"] == 5
    for name, scores in loo["per_object"].items():
        assert scores["views"] == 1
        # The policy's first grasp and the ranker's pick are both among the executed ones.
        assert scores["policy_success_at_1"] <= scores["pool_any_held"]
        assert scores["learnt_success_at_1"] <= scores["pool_any_held"]
    assert loo["policy_success_at_1"] == pytest.approx(
        np.mean([s["policy_success_at_1"] for s in loo["per_object"].values()]))


def test_predict_uses_the_ranker_it_is_given(trained: tuple[Path, dict], small_builtin: Path, tmp_path: Path) -> None:
    out, _ = trained
    from affordgrasp.datasets.builtin import load_builtin

    view = load_builtin(small_builtin).views[0]
    cloud = tmp_path / "view.npy"
    np.save(cloud, view.load_cloud(frame="camera").points_m)
    base = ["predict", "--cloud", str(cloud), "--hand", "franka_hand", "--model", "none", "--json"]
    plain = runner.invoke(app, base)
    ranked = runner.invoke(app, [*base, "--grasp-ranker", str(out)])
    assert plain.exit_code == 0 and ranked.exit_code == 0, ranked.output
    before, after = json.loads(plain.stdout)["grasps"], json.loads(ranked.stdout)["grasps"]
    assert "re-ranked" in after["reason"] and "re-ranked" not in before["reason"]
    # The same regions, the first two possibly swapped.
    assert sorted(r["score"] for r in after["after"]) == pytest.approx(sorted(r["score"] for r in before["after"]))
    assert [r["score"] for r in after["after"][2:]] == pytest.approx([r["score"] for r in before["after"][2:]])


@pytest.mark.parametrize("args, message", [
    (["train", "grasps", "--data", "{data}", "--out", "{tmp}/r.json"], "--sim"),
    (["train", "grasps", "--sim", "--data", "{data}", "--out", "{tmp}/r.json", "--object", "teapot"], "teapot"),
    (["predict", "--cloud", "{tmp}/c.npy", "--grasp-ranker", "{tmp}/bad.json"], "grasp ranker"),
    (["predict", "--batch", "{data}", "--grasp-ranker", "{tmp}/bad.json"], "--batch"),
])
def test_errors_are_one_line(small_builtin: Path, tmp_path: Path, args: list[str], message: str) -> None:
    np.save(tmp_path / "c.npy", np.random.default_rng(0).normal(size=(500, 3)) * 0.03 + [0, 0, 0.5])
    (tmp_path / "bad.json").write_text('{"format": "something-else"}')
    result = runner.invoke(app, [a.format(data=small_builtin, tmp=tmp_path) for a in args])
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
    assert not (tmp_path / "r.json").exists()
