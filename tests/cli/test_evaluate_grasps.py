"""``affordgrasp evaluate grasps`` through CliRunner, on rendered Cornell-format scenes."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from affordgrasp.cli import app
from tests.evaluation.test_grasps import BOX, PIT, grasp_label, render, table_label, write_scene

runner = CliRunner()


@pytest.fixture(scope="module")
def cornell(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three images: 0100 labelled on the box, 0102 labelled on the bare table, 0104 a pit
    in the table with nothing standing on it."""
    root = tmp_path_factory.mktemp("cornell")
    rng = np.random.default_rng(0)
    box = render((BOX,), rng=rng)
    write_scene(root, 100, box, [grasp_label(BOX)])
    write_scene(root, 102, box, [table_label((-150.0, 60.0))])
    write_scene(root, 104, render((), pit=PIT, rng=rng), [grasp_label(BOX)])
    return root


def test_writes_the_tables_and_reports_every_image(cornell: Path, tmp_path: Path) -> None:
    out = tmp_path / "results"
    result = runner.invoke(app, ["evaluate", "grasps", "--data", "cornell", str(cornell), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert (payload["data"], payload["images"], payload["scored"]) == ("cornell", 3, 2)
    assert payload["failures"] == {"segmentation": 1}
    assert payload["point"]["thesis"] == 0.88
    by_image = {p["image"]: p for p in payload["per_image"]}
    assert by_image["pcd0104"]["stage"] == "segmentation" and by_image["pcd0104"]["reason"]
    assert by_image["pcd0100"]["rectangle"] is not None
    assert not by_image["pcd0102"]["point_hit"] and not by_image["pcd0102"]["rectangle_hit"]
    assert sorted(p.name for p in out.iterdir()) == ["section_5_4_grasps.csv", "section_5_4_grasps.md",
                                                     "section_5_4_per_image.csv"]
    markdown = (out / "section_5_4_grasps.md").read_text()
    assert "Grasps on 3 Cornell images" in markdown and "88.0 %" in markdown
    with open(out / "section_5_4_per_image.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["image"] for r in rows] == ["pcd0100", "pcd0102", "pcd0104"]
    assert rows[2]["stage"] == "segmentation" and rows[1]["point_hit"] == "0"
    with open(out / "section_5_4_grasps.csv", newline="") as f:
        header, *table = list(csv.reader(f))
    assert header == ["metric", "ours", "thesis"] and len(table) == 3


def test_limit_and_the_table_on_the_terminal(cornell: Path, tmp_path: Path) -> None:
    out = tmp_path / "quick"
    result = runner.invoke(app, ["evaluate", "grasps", "--data", "cornell", str(cornell), "--out", str(out),
                                 "--limit", "1"])
    assert result.exit_code == 0, result.output
    assert "88.0 %" in result.stdout and str(out) in result.stdout
    assert "images without a grasp" not in result.stderr
    assert "Grasps on 1 Cornell images" in (out / "section_5_4_grasps.md").read_text()


@pytest.mark.parametrize("args, code, message", [
    (["--data", "cornell", "{empty}"], 3, "pcdNNNNr.png"),
    (["--data", "washington", "{cornell}"], 2, "--data"),
    (["--data", "cornell", "{cornell}", "--limit", "0"], 2, "--limit"),
])
def test_errors_are_one_line(cornell: Path, tmp_path: Path, args: list[str], code: int, message: str) -> None:
    (tmp_path / "empty").mkdir()
    args = [a.format(empty=tmp_path / "empty", cornell=cornell) for a in args]
    result = runner.invoke(app, ["evaluate", "grasps", *args, "--out", str(tmp_path / "out")])
    assert result.exit_code == code, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
    assert not (tmp_path / "out").exists()


# -- evaluate grasps --data builtin --sim -----------------------------------------------------------
@pytest.fixture(scope="module")
def builtin_small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from affordgrasp.datasets.builtin import build_builtin

    root = tmp_path_factory.mktemp("builtin")
    build_builtin(root, views=1, elevations_deg=(45.0,), objects=["lemon"], seed=0)
    return root


def test_sim_executes_the_grasps_and_writes_the_scores(builtin_small: Path, tmp_path: Path) -> None:
    pytest.importorskip("pybullet")
    out = tmp_path / "sim"
    result = runner.invoke(app, ["evaluate", "grasps", "--data", "builtin", str(builtin_small), "--sim",
                                 "--split", "all", "--top-k", "1", "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["sim"] is True and payload["views"] == 1 and payload["top_k"] == 1
    assert set(payload["overall"]) >= {"after", "before", "random", "density_camera", "antipodal"}
    (view,) = payload["per_view"]
    assert view["object"] == "lemon" and view["grasps"]
    assert {g["status"] for g in view["grasps"]} <= {"held", "dropped", "infeasible", "error"}
    assert (out / "sim_success_by_rank.png").is_file() and (out / "sim_grasps.md").is_file()


@pytest.mark.parametrize("args, message", [
    (["--data", "builtin", "{builtin}"], "--sim"),
    (["--data", "cornell", "{builtin}", "--sim"], "--data builtin"),
    (["--data", "builtin", "{builtin}", "--sim", "--object", "teapot"], "teapot"),
])
def test_sim_errors_are_one_line(builtin_small: Path, tmp_path: Path, args: list[str], message: str) -> None:
    args = [a.format(builtin=builtin_small) for a in args]
    result = runner.invoke(app, ["evaluate", "grasps", *args, "--out", str(tmp_path / "out")])
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
    assert not (tmp_path / "out").exists()
