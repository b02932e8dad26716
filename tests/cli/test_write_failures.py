"""Every command that writes fails on an unwritable path with one ``error:`` line and exit code 3.

The tests run as root, where permissions do not stop a write, so a path is made unwritable by
placing it under ``/proc`` (which refuses new entries) or under a regular file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from affordgrasp.cli import app
from affordgrasp.evaluation.synthetic import view_cloud
from affordgrasp.io.clouds import write_cloud
from tests.cli.test_knowledge_commands import TRAIN_DB
from tests.cli.test_predict_bag import CLOUDS, _write_bag
from tests.cli.test_geometry_commands import TRUTH

runner = CliRunner()
KINDS = ["under-proc", "under-a-file"]


def _unwritable(tmp_path: Path, kind: str, name: str) -> Path:
    if kind == "under-proc":
        return Path("/proc/affordgrasp-nowhere") / name
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder\n")
    return blocker / name


def _fails_to_write(result, path: Path) -> None:
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ") and "cannot" in lines[0] and str(path.parent) in lines[0]
    assert "Traceback" not in result.output
    assert result.stdout == ""


@pytest.fixture(scope="module")
def cloud(tmp_path_factory: pytest.TempPathFactory) -> Path:
    points = view_cloud(TRUTH, np.random.default_rng(0), n_points=2000, noise=0.003).points_m
    return write_cloud(tmp_path_factory.mktemp("cloud") / "full.ply", points)


@pytest.mark.parametrize("kind", KINDS)
def test_fit_mesh_out(cloud, tmp_path, kind):
    out = _unwritable(tmp_path, kind, "sq.ply")
    _fails_to_write(runner.invoke(app, ["fit", str(cloud), "--complete", "--mesh-out", str(out)]), out)


@pytest.mark.parametrize("kind", KINDS)
def test_kb_fit_out(tmp_path, kind):
    (tmp_path / "train.db").write_text(TRAIN_DB)
    out = _unwritable(tmp_path, kind, "kb.ttl")
    _fails_to_write(runner.invoke(app, ["kb", "fit", "--evidence", str(tmp_path / "train.db"), "--out", str(out)]), out)


@pytest.mark.parametrize("kind", KINDS)
def test_train_attributes_out(small_builtin, tmp_path, kind):
    out = _unwritable(tmp_path, kind, "attributes.npz")
    result = runner.invoke(app, ["train", "attributes", "--data", "builtin", str(small_builtin), "--out", str(out),
                                 "--cache", str(tmp_path / "cache")])
    _fails_to_write(result, out)
    assert not (tmp_path / "cache").exists()  # made for the run, removed when it failed


def test_train_attributes_cache(small_builtin, tmp_path):
    cache = _unwritable(tmp_path, "under-a-file", "cache")
    result = runner.invoke(app, ["train", "attributes", "--data", "builtin", str(small_builtin), "--cache", str(cache),
                                 "--out", str(tmp_path / "models" / "m.npz")])
    _fails_to_write(result, cache)
    assert not (tmp_path / "models").exists()


@pytest.mark.parametrize("kind", KINDS)
def test_data_build_out(tmp_path, kind):
    out = _unwritable(tmp_path, kind, "builtin")
    _fails_to_write(runner.invoke(app, ["data", "build", "--out", str(out), "--views", "1", "--objects", "lemon"]), out)


@pytest.mark.parametrize("option", ["--out", "--models", "--cache"])
def test_demo_folders(small_builtin, tmp_path, option):
    folder = _unwritable(tmp_path, "under-proc" if option == "--out" else "under-a-file", "demo")
    places = {"--out": tmp_path / "report", "--models": tmp_path / "models", "--cache": tmp_path / "cache",
              option: folder}
    args = [a for name, place in places.items() for a in (name, str(place))]
    _fails_to_write(runner.invoke(app, ["demo", "--data", str(small_builtin), *args]), folder)
    assert sorted(p.name for p in tmp_path.iterdir()) == (["a-file"] if option != "--out" else [])


@pytest.mark.parametrize("kind", KINDS)
def test_evaluate_kb_out(small_builtin, tmp_path, kind):
    out = _unwritable(tmp_path, kind, "kb-results")
    result = runner.invoke(app, ["evaluate", "kb", "--data", "builtin", str(small_builtin), "--out", str(out),
                                 "--cache", str(tmp_path / "cache")])
    _fails_to_write(result, out)
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize("kind", KINDS)
def test_evaluate_grasps_out(tmp_path, kind):
    out = _unwritable(tmp_path, kind, "grasp-results")
    _fails_to_write(runner.invoke(app, ["evaluate", "grasps", "--data", "cornell", str(tmp_path), "--out", str(out)]), out)


def test_a_failed_command_removes_the_folders_it_made(tmp_path):
    (tmp_path / "empty").mkdir()
    out = tmp_path / "new" / "deeper" / "results"
    result = runner.invoke(app, ["evaluate", "grasps", "--data", "cornell", str(tmp_path / "empty"), "--out", str(out)])
    assert result.exit_code == 3 and "pcdNNNNr.png" in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


def test_predict_batch_out(small_builtin, tmp_path):
    out = _unwritable(tmp_path, "under-a-file", "results.jsonl")
    _fails_to_write(runner.invoke(app, ["predict", "--batch", str(small_builtin), "--out", str(out), "--json"]), out)


@pytest.mark.parametrize("kind, name", [("under-proc", "grasps.bag"), ("under-a-file", "grasps")])
def test_predict_bag_out_bag(small_builtin, tmp_path, kind, name):
    bag = _write_bag(small_builtin, tmp_path / "objects.bag", 1, None, images=False, broken=False)
    out = _unwritable(tmp_path, kind, name)
    result = runner.invoke(app, ["predict", "--bag", str(bag), "--cloud-topic", CLOUDS, "--out-bag", str(out), "--json"])
    _fails_to_write(result, out)
