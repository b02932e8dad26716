"""``affordgrasp train shipped`` on a small built-in set: the files, their manifest, the byte-for-byte check."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from affordgrasp.cli import app
from affordgrasp.knowledge.store import load_kb
from affordgrasp.perception.backbone import EfficientNetLite0
from affordgrasp.perception.heads import AttributeModel

runner = CliRunner()


def test_train_shipped_writes_the_model_and_checks_that_it_regenerates_the_same(small_builtin, tmp_path):
    out, cache = tmp_path / "model", tmp_path / "cache"
    args = ["train", "shipped", "--data", str(small_builtin), "--out", str(out), "--cache", str(cache),
            "--executor", "local", "--json"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert set(summary["files"]) == {"attributes.npz", "kb.ttl", "manifest.json"}
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["data"]["objects"] == 5 and manifest["data"]["views"] == 10
    assert manifest["schema"]["name"] == "affordgrasp" and manifest["seed"] == 0
    model = AttributeModel.load(out / "attributes.npz", backbone=EfficientNetLite0().name)
    kb = load_kb(out / "kb.ttl")
    assert model.schema == kb.schema and len(kb.training_) == 10
    assert any(cache.iterdir())  # the features were cached

    checked = runner.invoke(app, [*args, "--check"])
    assert checked.exit_code == 0, checked.output
    assert json.loads(checked.stdout)["identical"] is True

    (out / "kb.ttl").write_bytes((out / "kb.ttl").read_bytes() + b"\n")
    changed = runner.invoke(app, [*args, "--check"])
    assert changed.exit_code == 4
    assert changed.stderr.strip().splitlines()[-1].startswith("error: expected the regenerated files to equal")
    assert "kb.ttl" in changed.stderr and json.loads(changed.stdout)["differ"] == ["kb.ttl"]
