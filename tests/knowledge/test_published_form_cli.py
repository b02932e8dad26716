"""``kb fit``, ``kb predict`` (our reasoners and a pracmln network) and ``evaluate kb --data pracmln``
on evidence in the RA-L 2019 release's form."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from affordgrasp.cli import app
from tests.knowledge.published_form import mln_text, published_records, published_text, write_published

runner = CliRunner()


@pytest.fixture()
def published(tmp_path: Path) -> Path:
    return write_published(tmp_path / "data.txt", 150, seed=7)


def test_fit_and_predict_on_the_file_as_published(tmp_path: Path, published: Path) -> None:
    kb = tmp_path / "kb.ttl"
    result = runner.invoke(app, ["kb", "fit", "--evidence", str(published), "--out", str(kb), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["attributes"] == ["shape", "material", "texture", "category", "environment"]
    assert set(summary["regions"]) == {"1", "2", "3", "3-2", "-1"}
    assert summary["unlabelled_records"] == 0 and len(summary["source_sha256"]) == 64
    result = runner.invoke(app, ["kb", "predict", "--kb", str(kb), "--evidence", str(published), "--json"])
    assert result.exit_code == 0, result.output
    predictions = json.loads(result.stdout)
    assert len(predictions) == 150
    first = predictions[0]
    assert first["regions"] and first["explanation"]["regions"]["for_affordance"] == first["affordances"][0]["name"]
    assert sum(r["probability"] for r in first["regions"]) == pytest.approx(1.0, abs=1e-5)
    shown = runner.invoke(app, ["kb", "predict", "--kb", str(kb), "--evidence", str(published)])
    assert shown.exit_code == 0 and "region" in shown.stdout
    rows = runner.invoke(app, ["kb", "query", "--kb", str(kb), "--json",
                               "SELECT ?region ?p WHERE { ?r a ag:RegionRelation ; ag:from ag:affordance_to_pour ; "
                               "ag:to ?g ; ag:weight ?p . ?g rdfs:label ?region } ORDER BY DESC(?p)"])
    assert rows.exit_code == 0, rows.output
    assert json.loads(rows.stdout)[0]["region"] == "2"


def test_a_mapping_file_and_the_shipped_mapping(tmp_path: Path, published: Path) -> None:
    mapping = tmp_path / "mine.json"
    mapping.write_text(json.dumps({"format": "affordgrasp-schema", "version": 1, "name": "mine",
                                   "attributes": [{"name": "kind", "predicate": "isA"},
                                                  {"name": "form", "predicate": "hasShape"}],
                                   "affordance": {"predicate": "hasAffordance"}}))
    for schema, attributes in ((str(mapping), ["kind", "form", "material", "texture", "canBeFound"]),
                               ("ardon2019", ["shape", "material", "texture", "category", "environment"])):
        result = runner.invoke(app, ["kb", "fit", "--evidence", str(published), "--schema", schema,
                                     "--out", str(tmp_path / "kb.ttl"), "--json"])
        assert result.exit_code == 0, result.output
        assert json.loads(result.stdout)["attributes"] == attributes


def test_unlabelled_records_are_reported(tmp_path: Path) -> None:
    records = published_records(20)
    del records[4]["hasAffordance"]
    path = tmp_path / "data.txt"
    path.write_text(published_text(records))
    result = runner.invoke(app, ["kb", "fit", "--evidence", str(path), "--out", str(tmp_path / "kb.ttl"), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["unlabelled_records"] == 1
    assert f"1 record(s) state no hasAffordance and were not learnt from: {path} database 4" in result.stderr


def test_predict_with_a_network(tmp_path: Path, published: Path) -> None:
    network = tmp_path / "learnt.mln"
    network.write_text(mln_text(published_records(150, seed=7)))
    for reading in ("functional", "declared"):
        result = runner.invoke(app, ["kb", "predict", "--reasoner", "mln", "--mln", str(network), "--reading", reading,
                                     "--evidence", str(published), "--json"])
        assert result.exit_code == 0, result.output
        predictions = json.loads(result.stdout)
        assert len(predictions) == 150 and predictions[0]["reasoner"] == f"mln-{reading}"
        assert predictions[0]["regions"]
    for args, message in ((["--reasoner", "mln"], "--mln"), (["--reasoner", "bayes"], "--kb"),
                          (["--reasoner", "mln", "--mln", str(published)], "line 9")):
        result = runner.invoke(app, ["kb", "predict", "--evidence", str(published), *args])
        assert result.exit_code != 0 and message in result.stderr, result.output
        assert len(result.stderr.strip().splitlines()) == 1


def test_evaluate_kb_on_a_pracmln_file(tmp_path: Path, published: Path) -> None:
    network = tmp_path / "learnt.mln"
    network.write_text(mln_text(published_records(150, seed=7)))
    out = tmp_path / "cv"
    result = runner.invoke(app, ["evaluate", "kb", "--data", "pracmln", str(published), "--folds", "3",
                                 "--mln", str(network), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["protocol"] == "3-fold" and summary["records"] == 150
    methods = {s["method"]: s for s in summary["scores"]}
    assert set(methods) == {"bayes", "tree", "frequency", "mln-functional", "mln-declared"}
    assert methods["mln-functional"]["saw_test_records"] is True
    assert (out / "pracmln_cv.md").is_file() and json.loads((out / "evaluation.json").read_text())["folds"] == 3
    held = runner.invoke(app, ["evaluate", "kb", "--data", "pracmln", str(published), "--holdout", "0.3",
                               "--out", str(out)])
    assert held.exit_code == 0, held.output
    assert "held-out 0.3" in held.stdout.replace("\n", " ")
    for args, message in ((["--protocol", "split"], "--protocol"), ([], "")):
        bad = runner.invoke(app, ["evaluate", "kb", "--data", "pracmln", *args, "--out", str(out)]
                            + ([str(published)] if args else []))
        assert bad.exit_code != 0 and message in bad.stderr
    wrong = runner.invoke(app, ["evaluate", "kb", "--data", "builtin", str(published), "--out", str(out)])
    assert wrong.exit_code != 0 and "folder" in wrong.stderr
