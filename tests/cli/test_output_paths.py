"""Outputs that name an input, read-only and linked outputs, unwritable outputs found before the
work, and a batch with bad items: one line, the input untouched, the rest of the batch kept."""

from __future__ import annotations

import json
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import affordgrasp.batch.jobs
from affordgrasp.cli import app
from affordgrasp.datasets.builtin import load_builtin
from affordgrasp.io.clouds import write_cloud
from affordgrasp.io.files import atomic_write_bytes, check_writable
from affordgrasp.errors import OutputError
from tests.cli.test_knowledge_commands import QUERY_DB, TRAIN_DB
from tests.cli.test_predict_bag import CLOUDS, _write_bag

runner = CliRunner()


def _refused(result, *names: str) -> str:
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: expected "), result.stderr
    assert "would destroy the input" in lines[0] and all(name in lines[0] for name in names), lines[0]
    assert "Traceback" not in result.output
    return lines[0]


@pytest.fixture()
def cloud(tmp_path: Path) -> Path:
    points = np.random.default_rng(0).normal(size=(300, 3)) * [0.03, 0.04, 0.05] + [0.0, 0.0, 0.5]
    return write_cloud(tmp_path / "x.ply", points)


# -- an output naming an input -------------------------------------------------------------------
@pytest.mark.parametrize("through", ["same path", "symlink", "relative path"])
def test_fit_mesh_out_on_its_cloud(cloud, tmp_path, monkeypatch, through):
    before = cloud.read_bytes()
    if through == "symlink":
        target = tmp_path / "link.ply"
        target.symlink_to(cloud)
    elif through == "relative path":
        monkeypatch.chdir(tmp_path)
        (tmp_path / "sub").mkdir()
        target = Path("sub") / ".." / "x.ply"
    else:
        target = cloud
    _refused(runner.invoke(app, ["fit", str(cloud), "--complete", "--mesh-out", str(target)]), "--mesh-out", "CLOUD")
    assert cloud.read_bytes() == before


def test_kb_fit_out_on_its_evidence(tmp_path):
    evidence = tmp_path / "e.db"
    evidence.write_text(TRAIN_DB)
    _refused(runner.invoke(app, ["kb", "fit", "--evidence", str(evidence), "--out", str(evidence)]), "--evidence")
    assert evidence.read_text() == TRAIN_DB


@pytest.mark.parametrize("ros, name", [(1, "objects.bag"), (2, "objects")])
def test_out_bag_on_its_input_bag(small_builtin, tmp_path, ros, name):
    bag = _write_bag(small_builtin, tmp_path / name, ros, "sqlite3" if ros == 2 else None, images=False, broken=False)
    files = sorted(p.name for p in bag.rglob("*")) if bag.is_dir() else [bag.name]
    given = [bag, *(sorted(bag.glob("*.db3")) if ros == 2 else [])]  # a ROS 2 bag: its folder or its .db3 file
    for source in given:
        result = runner.invoke(app, ["predict", "--bag", str(source), "--cloud-topic", CLOUDS, "--out-bag", str(bag)])
        _refused(result, "--out-bag", "--bag")
    assert (sorted(p.name for p in bag.rglob("*")) if bag.is_dir() else [bag.name]) == files
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_predict_out_on_its_cloud(cloud):
    before = cloud.read_bytes()
    result = runner.invoke(app, ["predict", "--cloud", str(cloud), "--format", "transforms", "--out", str(cloud)])
    _refused(result, "--out", "--cloud")
    assert cloud.read_bytes() == before


def test_demo_out_on_its_data(small_builtin):
    _refused(runner.invoke(app, ["demo", "--data", str(small_builtin), "--out", str(small_builtin)]), "--data")


def test_evaluate_grasps_out_on_its_data(tmp_path):
    (tmp_path / "scenes").mkdir()
    result = runner.invoke(app, ["evaluate", "grasps", "--data", "cornell", str(tmp_path / "scenes"), "--out",
                                 str(tmp_path / "scenes")])
    _refused(result, "--out", "PATH")


def test_train_cache_in_its_data(small_builtin, tmp_path):
    result = runner.invoke(app, ["train", "attributes", "--data", "builtin", str(small_builtin), "--cache",
                                 str(small_builtin), "--out", str(tmp_path / "m.npz")])
    _refused(result, "--cache", "PATH")
    assert not (tmp_path / "m.npz").exists()


# -- read-only and linked outputs ----------------------------------------------------------------
@pytest.fixture()
def kb(tmp_path: Path) -> dict[str, Path]:
    (tmp_path / "train.db").write_text(TRAIN_DB)
    (tmp_path / "query.db").write_text(QUERY_DB)
    result = runner.invoke(app, ["kb", "fit", "--evidence", str(tmp_path / "train.db"), "--out",
                                 str(tmp_path / "kb.ttl")])
    assert result.exit_code == 0, result.output
    return {"kb": tmp_path / "kb.ttl", "query": tmp_path / "query.db"}


def test_record_into_a_read_only_kb_is_refused(kb):
    kb["kb"].chmod(0o444)
    before = kb["kb"].read_bytes()
    result = runner.invoke(app, ["kb", "predict", "--kb", str(kb["kb"]), "--evidence", str(kb["query"]), "--record"])
    assert result.exit_code == 3, result.output
    assert result.stderr.strip() == f"error: cannot write {kb['kb']}: the file is read-only"
    assert result.stdout == ""  # refused before any prediction
    assert kb["kb"].read_bytes() == before and kb["kb"].stat().st_mode & 0o777 == 0o444


def test_record_through_a_symlink_updates_its_target(kb, tmp_path):
    link = tmp_path / "current.ttl"
    link.symlink_to(kb["kb"].name)
    kb["kb"].chmod(0o640)
    before = kb["kb"].read_bytes()
    result = runner.invoke(app, ["kb", "predict", "--kb", str(link), "--evidence", str(kb["query"]), "--record"])
    assert result.exit_code == 0, result.output
    assert link.is_symlink() and link.resolve() == kb["kb"].resolve()
    assert kb["kb"].read_bytes() != before and b"thing1" in kb["kb"].read_bytes()
    assert kb["kb"].stat().st_mode & 0o777 == 0o640  # the replaced file keeps its permissions
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_atomic_write_refuses_read_only_and_folders(tmp_path):
    locked = tmp_path / "locked.txt"
    locked.write_text("keep\n")
    locked.chmod(0o444)
    for path, reason in ((locked, "the file is read-only"), (tmp_path, "it is a folder")):
        with pytest.raises(OutputError, match=reason):
            atomic_write_bytes(path, b"new\n")
        with pytest.raises(OutputError, match=reason):
            check_writable(path)
    assert locked.read_text() == "keep\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["locked.txt"]


def test_check_writable_leaves_nothing(tmp_path):
    check_writable(tmp_path / "new.txt")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(OutputError, match="No such file or directory"):
        check_writable(tmp_path / "missing" / "new.txt")


# -- unwritable outputs found before the work ----------------------------------------------------
def _no_work(*args, **kwargs):
    raise AssertionError("the work started although its output cannot be written")


@pytest.mark.parametrize("where", ["missing folder", "parent is a file", "read-only file"])
def test_batch_out_is_checked_before_any_view(small_builtin, tmp_path, monkeypatch, where):
    monkeypatch.setattr(affordgrasp.batch.jobs, "predict_views", _no_work)
    if where == "missing folder":
        out = tmp_path / "missing" / "r.jsonl"
    elif where == "parent is a file":
        (tmp_path / "file").write_text("")
        out = tmp_path / "file" / "r.jsonl"
    else:
        out = tmp_path / "r.jsonl"
        out.write_text("old\n")
        out.chmod(0o444)
    result = runner.invoke(app, ["predict", "--batch", str(small_builtin), "--out", str(out), "--executor", "local"])
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: cannot write {out}"), result.stderr


def test_kb_fit_out_is_checked_before_learning(tmp_path, monkeypatch):
    import affordgrasp.knowledge.kb

    (tmp_path / "train.db").write_text(TRAIN_DB)
    monkeypatch.setattr(affordgrasp.knowledge.kb.KnowledgeBase, "fit", _no_work)
    out = tmp_path / "missing" / "kb.ttl"
    result = runner.invoke(app, ["kb", "fit", "--evidence", str(tmp_path / "train.db"), "--out", str(out)])
    assert result.exit_code == 3 and result.stderr.startswith(f"error: cannot write {out}"), result.output


# -- a batch with bad items ----------------------------------------------------------------------
def test_batch_with_a_missing_file_predicts_the_rest(small_builtin, tmp_path):
    root = tmp_path / "set"
    shutil.copytree(small_builtin, root)
    views = load_builtin(root).views
    views[1].cloud_path.unlink()
    views[3].rgb_path.write_bytes(b"not an image")
    out = tmp_path / "results.jsonl"
    result = runner.invoke(app, ["predict", "--batch", str(root), "--out", str(out), "--executor", "local",
                                 "--model", "none", "--json"])
    assert result.exit_code == 5, result.output
    summary = json.loads(result.stdout)
    assert summary["views"] == len(views) and summary["predicted"] == len(views) - 2
    assert [f["view"] for f in summary["failed"]] == [views[1].rgb_path.name, views[3].rgb_path.name]
    assert all(f["error"] for f in summary["failed"])
    warned = [line for line in result.stderr.splitlines() if line.startswith("warning: ")]
    assert len(warned) == 2 and views[1].rgb_path.name in warned[0] and views[3].rgb_path.name in warned[1]
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [line["view"] for line in lines] == [v.rgb_path.name for k, v in enumerate(views) if k not in (1, 3)]


@pytest.mark.parametrize("link", [False, True])
def test_a_write_stopped_half_way_leaves_the_old_file(tmp_path, link):
    from affordgrasp.cli._app import Stopped
    from affordgrasp.io.files import atomic_write

    target = tmp_path / "kb.ttl"
    target.write_text("old\n")
    path = tmp_path / "link.ttl" if link else target
    if link:
        path.symlink_to(target.name)

    def half(stream):
        stream.write(b"new, but only ha")
        raise Stopped(signal.SIGTERM)

    with pytest.raises(Stopped):
        atomic_write(path, half)
    assert target.read_text() == "old\n"
    assert path.is_symlink() == link
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted({target.name, path.name})
