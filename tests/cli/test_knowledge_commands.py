"""``affordgrasp train attributes``, ``kb fit|predict|explain|query`` and ``evaluate kb`` through CliRunner."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from affordgrasp.cli import app
from affordgrasp.datasets._assets import catalogue
from tests.datasets.fixtures import write_washington

runner = CliRunner()

TRAIN_DB = """
// two kitchen containers, a toy, a fruit
hasShape(cup,cylinder)
hasMaterial(cup,ceramic)
hasEnvironment(cup,kitchen)
hasAffordance(cup,to_contain)
hasAffordance(cup,to_pour)
---
hasShape(jug,cylinder)
hasMaterial(jug,glass)
hasEnvironment(jug,kitchen)
hasAffordance(jug,to_pour)
hasAffordance(jug,to_contain)
---
hasShape(block,box)
hasMaterial(block,wood)
hasEnvironment(block,playroom)
hasAffordance(block,to_stack)
---
hasShape(apple,round)
hasMaterial(apple,organic)
hasEnvironment(apple,kitchen)
hasAffordance(apple,to_eat)
"""

QUERY_DB = """
hasShape(thing1,cylinder)
hasMaterial(thing1,glass)
hasGraspRegion(thing1,top)
---
hasEnvironment(thing2,playroom)
---
hasShape(thing3,round)
"""


@pytest.fixture()
def evidence(tmp_path: Path) -> dict[str, Path]:
    (tmp_path / "train.db").write_text(TRAIN_DB)
    (tmp_path / "query.db").write_text(QUERY_DB)
    (tmp_path / "unknown.db").write_text("hasShape(x,hexagon)\n")
    return {"train": tmp_path / "train.db", "query": tmp_path / "query.db", "unknown": tmp_path / "unknown.db",
            "kb": tmp_path / "kb.ttl"}


def _fit(evidence):
    result = runner.invoke(app, ["kb", "fit", "--evidence", str(evidence["train"]), "--out", str(evidence["kb"]), "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_fit_takes_the_vocabulary_from_the_evidence(evidence):
    summary = _fit(evidence)
    assert summary["attributes"] == ["shape", "material", "environment"]
    assert summary["affordances"] == ["to_contain", "to_pour", "to_stack", "to_eat"]
    assert summary["observations"] == 4 and evidence["kb"].is_file()


def test_predict_json_one_object_per_record_best_first(evidence):
    _fit(evidence)
    result = runner.invoke(app, ["kb", "predict", "--kb", str(evidence["kb"]), "--evidence", str(evidence["query"]), "--json"])
    assert result.exit_code == 0, result.output
    records = json.loads(result.stdout)
    assert [r["name"] for r in records] == ["thing1", "thing2", "thing3"]
    for record in records:
        probabilities = [a["probability"] for a in record["affordances"]]
        assert probabilities == sorted(probabilities, reverse=True)
        assert {a["name"] for a in record["affordances"]} == {"to_contain", "to_pour", "to_stack", "to_eat"}
    assert records[0]["affordances"][0]["name"] in ("to_contain", "to_pour")
    assert {"to_contain", "to_pour"} <= set(records[0]["holds"])  # several at once
    assert records[1]["affordances"][0]["name"] == "to_stack"
    assert records[1]["missing"] == ["shape", "material"]
    assert records[2]["affordances"][0]["name"] == "to_eat"
    # the unknown grasp-region predicate: one warning, not an error
    assert result.stderr.count("warning:") == 1 and "hasGraspRegion" in result.stderr


def test_predict_tree_table_explain_and_query(evidence):
    _fit(evidence)
    kb = str(evidence["kb"])
    result = runner.invoke(app, ["kb", "predict", "--kb", kb, "--evidence", str(evidence["query"]), "--reasoner", "tree",
                                 "--record"])
    assert result.exit_code == 0, result.output
    assert "thing1" in result.stdout and "to_stack" in result.stdout
    result = runner.invoke(app, ["kb", "explain", "--kb", kb, "--evidence", str(evidence["query"]), "--entity", "thing2",
                                 "--json"])
    assert result.exit_code == 0, result.output
    (explained,) = json.loads(result.stdout)
    assert explained["name"] == "thing2" and explained["decided_by"] == "environment"
    assert [step["attribute"] for step in explained["path"]] == ["shape", "material", "environment"]
    result = runner.invoke(app, ["kb", "explain", "--kb", kb, "--evidence", str(evidence["query"])])
    assert result.exit_code == 0 and "thing3: to_eat" in result.stdout
    result = runner.invoke(app, ["kb", "query", "--kb", kb, "--json",
                                 "SELECT ?name WHERE { ?o a ag:Object ; rdfs:label ?name ; "
                                 "ag:hasEnvironment ag:environment_kitchen ; ag:hasAffordance ag:affordance_to_contain } "
                                 "ORDER BY ?name"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == [{"name": "cup"}, {"name": "jug"}]
    result = runner.invoke(app, ["kb", "query", "--kb", kb,
                                 "SELECT ?name ?attr WHERE { ?p a ag:Prediction ; rdfs:label ?name ; ag:decidedBy ?a . "
                                 "?a rdfs:label ?attr } ORDER BY ?name"])
    assert result.exit_code == 0 and "thing2" in result.stdout


def test_fit_from_builtin_annotations_with_a_schema(tmp_path):
    out = tmp_path / "builtin.ttl"
    result = runner.invoke(app, ["kb", "fit", "--builtin", "--schema", "ardon2018", "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    train = [asset for asset in catalogue() if asset.annotation.split == "train"]
    assert len(train) >= 18 and json.loads(result.stdout)["observations"] == len(train)


@pytest.mark.parametrize("args, message", [
    (["kb", "fit", "--out", "X"], "exactly one of"),
    (["kb", "fit", "--builtin", "--schema", "nonsense", "--out", "X"], "schema"),
    (["kb", "query", "--kb", "KB", "SELEC"], "SPARQL"),
    (["kb", "predict", "--kb", "KB", "--evidence", "UNKNOWN", "--json"], "'hexagon'"),
    (["kb", "predict", "--kb", "TRAIN", "--evidence", "QUERY"], "Turtle"),
])
def test_errors_are_one_line_with_exit_code_3(evidence, args, message):
    _fit(evidence)
    names = {"KB": evidence["kb"], "UNKNOWN": evidence["unknown"], "TRAIN": evidence["train"], "QUERY": evidence["query"],
             "X": evidence["kb"].with_name("x.ttl")}
    result = runner.invoke(app, [str(names.get(a, a)) for a in args])
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
    assert not evidence["kb"].with_name("x.ttl").exists()


def test_train_attributes_and_evaluate_kb(small_builtin, tmp_path):
    model = tmp_path / "model.npz"
    cache = tmp_path / "cache"
    result = runner.invoke(app, ["train", "attributes", "--data", "builtin", str(small_builtin), "--out", str(model),
                                 "--cache", str(cache), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["images"] == 6  # 3 training objects x 2 views
    assert set(summary["heads"]) == {"shape", "texture", "category", "environment"}
    assert model.is_file() and any(cache.iterdir())

    out = tmp_path / "results"
    result = runner.invoke(app, ["evaluate", "kb", "--data", "builtin", str(small_builtin), "--cache", str(cache), "--out", str(out),
                                 "--protocol", "split", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["test_views"] == 4 and report["objects"] == {"train": 3, "test": 2}
    assert report["held_out"] == ["domino", "lemon"]
    conditions = {(r["environment"], r["reasoner"]) for r in report["affordance"]}
    assert conditions == {(c, r) for c in ("none", "head", "room") for r in ("bayes", "tree")}
    assert all(0.0 <= r["top1"] <= r["top3"] <= 1.0 for r in report["affordance"])
    assert set(report["attribute_accuracy"]["shape"]) >= {"head", "superquadric", "fused"}
    for name in ("table_4_2_attributes.md", "table_4_2_attributes.csv", "figure_4_8_confusion.png",
                 "figure_4_7_posteriors.png", "figure_4_9_affordance_posteriors.png",
                 "figure_4_10_parallel_coordinates.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 100
    assert "| shape |" in (out / "table_4_2_attributes.md").read_text()
    zero_shot = (out / "table_5_2_zero_shot.md").read_text()
    assert "| lemon |" in zero_shot and "| domino |" in zero_shot and "81.3 %" in zero_shot
    assert json.loads((out / "evaluation.json").read_text())["protocol"] == "split"
    result = runner.invoke(app, ["evaluate", "kb", "--data", "builtin", str(small_builtin), "--cache", str(cache),
                                 "--out", str(out), "--protocol", "split"])
    assert result.exit_code == 0 and "room named" in result.stdout


def test_evaluate_kb_on_washington_holds_out_instance_1_of_every_category(tmp_path):
    # Three categories that differ in every attribute, so that every fold's heads see two classes.
    categories = ("apple", "cap", "marker")
    write_washington(tmp_path, rng=np.random.default_rng(0), categories=categories, instances=2, videos=(1,),
                     frames=3, shape=(24, 24), with_pcd=False)
    out = tmp_path / "results"
    result = runner.invoke(app, ["evaluate", "kb", "--data", "washington", str(tmp_path), "--cache",
                                 str(tmp_path / "cache"), "--out", str(out), "--executor", "local", "--protocol", "split",
                                 "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["held_out"] == ["apple_1", "cap_1", "marker_1"]
    assert report["objects"] == {"train": 3, "test": 3} and report["test_views"] == 9
    assert set(report["attribute_accuracy"]) == {"shape", "texture", "category", "environment"}
    assert "superquadric" not in report["attribute_accuracy"]["shape"]
    assert {(r["environment"], r["reasoner"]) for r in report["affordance"]} == {
        (c, r) for c in ("none", "head", "room") for r in ("bayes", "tree")}
    assert all(r["n"] == 9 and 0.0 <= r["top1"] <= r["top3"] <= 1.0 for r in report["affordance"])
    # The held-out cap's annotated affordance (to_wear) is the row of all its views in the confusion.
    confusion = np.array(report["confusion"]["room/bayes"])
    assert confusion.sum() == 9 and confusion[report["affordances"].index("to_wear")].sum() == 3
    zero_shot = (out / "table_5_2_zero_shot.md").read_text()
    assert "| cap_1 |" in zero_shot and "| apple_2 |" not in zero_shot


def test_evaluate_kb_leaves_every_object_out_by_default(small_builtin, tmp_path):
    cache, out = tmp_path / "cache", tmp_path / "results"
    result = runner.invoke(app, ["evaluate", "kb", "--data", "builtin", str(small_builtin), "--cache", str(cache),
                                 "--out", str(out), "--executor", "local", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["protocol"] == "loo" and report["objects"] == 5 and report["views"] == 10
    assert [f["held_out"] for f in report["folds"]] == ["domino", "jenga_block", "lemon", "mug", "soccer_ball"]
    assert all(f["train_objects"] == 4 and f["test_views"] == 2 for f in report["folds"])
    headline = report["headline"]
    assert (headline["setting"], headline["reasoner"]) == ("head", "bayes")
    for metric in ("balanced_top1", "top1_primary", "top1", "top3", "mean_ap"):
        assert headline[metric]["low"] <= headline[metric]["value"] <= headline[metric]["high"]
    assert {o["object"] for o in report["per_object"]} == {"domino", "jenga_block", "lemon", "mug", "soccer_ball"}
    assert {"head", "superquadric"} <= set(report["perceived_sources"])
    ablation = {a["setting"] for a in report["ablation"]}
    assert {"only:head", "without:head", "only:superquadric", "all+room", "prior"} <= ablation
    assert np.array(report["confusion"]["counts"]).sum() == 10
    for name in ("loo_headline", "loo_per_object", "loo_ablation", "loo_confusion", "loo_folds"):
        assert (out / f"{name}.md").is_file() and (out / f"{name}.csv").is_file()
    assert "| lemon |" in (out / "loo_per_object.md").read_text()
    assert json.loads((out / "evaluation.json").read_text())["folds"] == report["folds"]
    assert (out / "figure_4_8_confusion.png").stat().st_size > 100

    # The schema with cloud cues and meanings: their sources join the ablation under their own names.
    result = runner.invoke(app, ["evaluate", "kb", "--data", "builtin", str(small_builtin), "--cache", str(cache),
                                 "--out", str(out), "--executor", "local", "--schema", "affordgrasp"])
    assert result.exit_code == 0, result.output
    assert "balanced top-1" in result.stdout and "leave-one-object-out over 5 objects" in result.stdout
    assert "lemon" in result.stdout and "ablation" in result.stdout.lower()
    assert json.loads((out / "evaluation.json").read_text())["schema"] == "affordgrasp"


def test_evaluate_kb_split_with_a_schema_of_unannotated_attributes(small_builtin, tmp_path):
    result = runner.invoke(app, ["evaluate", "kb", "--data", "builtin", str(small_builtin), "--cache",
                                 str(tmp_path / "cache"), "--out", str(tmp_path / "results"), "--executor", "local",
                                 "--protocol", "split", "--schema", "affordgrasp", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["protocol"] == "split" and report["test_views"] == 4
    # Accuracy only where the annotation names the attribute.
    assert set(report["attribute_accuracy"]) <= {"shape", "texture", "category", "environment"}


def test_evaluate_kb_rejects_an_unknown_protocol(tmp_path):
    result = runner.invoke(app, ["evaluate", "kb", "--protocol", "kfold", "--out", str(tmp_path / "results")])
    assert result.exit_code != 0 and not (tmp_path / "results").exists()


def test_evaluate_kb_on_washington_needs_a_folder(tmp_path):
    result = runner.invoke(app, ["evaluate", "kb", "--data", "washington", "--out", str(tmp_path / "results")])
    assert result.exit_code == 3 and "Washington" in result.stderr
    assert not (tmp_path / "results").exists()


def test_train_rejects_a_folder_without_images(tmp_path):
    result = runner.invoke(app, ["train", "attributes", "--data", "builtin", str(tmp_path), "--out", str(tmp_path / "m.npz")])
    assert result.exit_code == 3 and result.stderr.startswith("error:")
    assert not (tmp_path / "m.npz").exists()
