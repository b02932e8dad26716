"""The last line of defence: whatever goes wrong inside a command ends in one ``error:`` line.

An exception no command expected exits with code 4 and no traceback (unless ``--debug`` or
``AFFORDGRASP_DEBUG=1``); a library error with a message over several lines is one line; an
interrupt is one line and 128 + the signal's number.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import affordgrasp.batch.jobs
import affordgrasp.cli.data
import affordgrasp.cli.demo
import affordgrasp.cli.geometry
import affordgrasp.datasets.cornell
import affordgrasp.datasets.labelled
import affordgrasp.knowledge.store
from affordgrasp.cli import app
from affordgrasp.errors import InputError
from affordgrasp.io.clouds import write_cloud
from tests.cli.test_knowledge_commands import TRAIN_DB

runner = CliRunner()


class Surprise(RuntimeError):
    """What a command does not expect."""


def _boom(*args, **kwargs):
    raise Surprise("the unforeseen\n  over two lines")


@pytest.fixture()
def cloud(tmp_path: Path) -> Path:
    points = np.random.default_rng(0).normal(size=(300, 3)) * [0.03, 0.04, 0.05] + [0.0, 0.0, 0.5]
    return write_cloud(tmp_path / "c.ply", points)


def _one_error_line(result, code: int) -> str:
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


# (command line, module attribute to break) for every command group.
def _cases(cloud: Path, tmp: Path, small_builtin: Path) -> dict[str, tuple[list[str], object, str]]:
    (tmp / "train.db").write_text(TRAIN_DB)
    return {
        "fit": (["fit", str(cloud), "--complete"], affordgrasp.cli.geometry, "fit_cloud"),
        "grasp": (["grasp", str(cloud), "--complete"], affordgrasp.cli.geometry, "plan_grasps"),
        "predict --batch": (["predict", "--batch", str(small_builtin), "--executor", "local"],
                            affordgrasp.batch.jobs, "predict_views"),
        "kb fit": (["kb", "fit", "--evidence", str(tmp / "train.db"), "--out", str(tmp / "kb.ttl")],
                   affordgrasp.knowledge.store, "save_kb"),
        "kb query": (["kb", "query", "SELECT ?s WHERE { ?s ?p ?o }", "--kb", str(tmp / "train.db")],
                     affordgrasp.knowledge.store, "query"),
        "data inspect": (["data", "inspect", "builtin", str(small_builtin)], affordgrasp.cli.data, "_inspector"),
        "train attributes": (["train", "attributes", "--data", "builtin", str(small_builtin), "--out",
                              str(tmp / "m.npz"), "--cache", str(tmp / "cache")],
                             affordgrasp.datasets.labelled, "labelled_images"),
        "demo": (["demo", "--data", str(small_builtin), "--out", str(tmp / "report")], affordgrasp.cli.demo,
                 "built_dataset"),
        "evaluate grasps": (["evaluate", "grasps", "--data", "cornell", str(tmp), "--out", str(tmp / "res")],
                            affordgrasp.datasets.cornell, "read_cornell"),
    }


CASES = ["fit", "grasp", "predict --batch", "kb fit", "kb query", "data inspect", "train attributes", "demo",
         "evaluate grasps"]


@pytest.mark.parametrize("case", CASES)
def test_an_unexpected_error_is_one_line_and_exit_4(case, cloud, tmp_path, small_builtin, monkeypatch):
    args, module, name = _cases(cloud, tmp_path, small_builtin)[case]
    monkeypatch.setattr(module, name, _boom)
    line = _one_error_line(runner.invoke(app, args), 4)
    assert line == ("error: unexpected Surprise: the unforeseen; over two lines "
                    "(run 'affordgrasp --debug ...' for the traceback)")
    assert not (tmp_path / "report").exists() and not (tmp_path / "res").exists()  # folders made for it go again


@pytest.mark.parametrize("how", ["flag", "variable"])
def test_debug_shows_the_traceback(how, cloud, monkeypatch):
    monkeypatch.setattr(affordgrasp.cli.geometry, "fit_cloud", _boom)
    if how == "variable":
        monkeypatch.setenv("AFFORDGRASP_DEBUG", "1")
    result = runner.invoke(app, [*(["--debug"] if how == "flag" else []), "fit", str(cloud), "--complete"])
    assert result.exit_code == 4
    assert "Traceback (most recent call last)" in result.stderr and "_boom" in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith("error: unexpected Surprise: the unforeseen")


def test_debug_is_for_one_run_only(cloud, monkeypatch):
    monkeypatch.delenv("AFFORDGRASP_DEBUG", raising=False)
    monkeypatch.setattr(affordgrasp.cli.geometry, "fit_cloud", _boom)
    assert "Traceback" in runner.invoke(app, ["--debug", "fit", str(cloud), "--complete"]).stderr
    _one_error_line(runner.invoke(app, ["fit", str(cloud), "--complete"]), 4)


def test_debug_shows_the_traceback_of_a_library_error(cloud, monkeypatch):
    def refuse(*args, **kwargs):
        raise InputError("expected a cloud, got\nsomething else")

    monkeypatch.setattr(affordgrasp.cli.geometry, "fit_cloud", refuse)
    assert _one_error_line(runner.invoke(app, ["fit", str(cloud), "--complete"]), 3) == \
        "error: expected a cloud, got; something else"
    debug = runner.invoke(app, ["--debug", "fit", str(cloud), "--complete"])
    assert debug.exit_code == 3 and "Traceback" in debug.stderr and "refuse" in debug.stderr


def test_ctrl_c_in_a_command_is_one_line(cloud, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(affordgrasp.cli.geometry, "fit_cloud", interrupted)
    assert _one_error_line(runner.invoke(app, ["fit", str(cloud), "--complete"]), 130) == "error: interrupted (SIGINT)"


def test_the_help_documents_debug_and_the_exit_codes():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    text = " ".join(result.stdout.split())
    assert "--debug" in text and "AFFORDGRASP_DEBUG=1" in text
    assert "4 the computation failed (or an unexpected error" in text and "130 and 143" in text


def test_rdf_xml_given_as_a_knowledge_base(tmp_path):
    kb = tmp_path / "kb.rdf"
    kb.write_text('<?xml version="1.0"?>\n<rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#" '
                  'xmlns:ag="urn:affordgrasp:">\n  <rdf:Description rdf:about="urn:affordgrasp:mug">'
                  '<ag:name>mug</ag:name></rdf:Description>\n</rdf:RDF>\n')
    line = _one_error_line(runner.invoke(app, ["kb", "query", "SELECT ?s WHERE { ?s ?p ?o }", "--kb", str(kb)]), 3)
    assert str(kb.name) in line


def test_a_broken_ros2_metadata_file(tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: [\n  : x\n")
    (bag / "bag_0.db3").write_bytes(b"")
    line = _one_error_line(runner.invoke(app, ["predict", "--bag", str(bag), "--cloud-topic", "/points"]), 3)
    assert "metadata.yaml" in line
