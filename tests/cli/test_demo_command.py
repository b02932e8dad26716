"""``affordgrasp demo`` through typer's CliRunner, on a small built-in data set."""

from __future__ import annotations

import json
import shutil
from concurrent.futures import ThreadPoolExecutor

import pytest
from typer.testing import CliRunner

from affordgrasp.cli import app
from tests.report.browser import check_report, find_chromium

runner = CliRunner()


def test_demo_trains_predicts_and_writes_the_report(small_builtin, tmp_path):
    out, models, cache = tmp_path / "report", tmp_path / "models", tmp_path / "cache"
    args = ["demo", "--data", str(small_builtin), "--out", str(out), "--models", str(models), "--cache", str(cache)]
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["trained"] is True
    assert (models / "attributes.npz").is_file() and (models / "kb.ttl").is_file()
    assert {o["name"] for o in summary["objects"]} == {"lemon", "domino"}  # the held-out objects
    index = out / "index.html"
    assert index.is_file() and "lemon" in index.read_text() and (out / "plotly.min.js").is_file()
    for o in summary["objects"]:
        assert o["best_with_room"] and o["timings_s"]["total"] > 0
    with ThreadPoolExecutor(max_workers=1) as browser:
        # Chromium renders a copy of this report (the run below writes the folder again) while
        # the run below computes: the two overlap instead of adding up.
        checked = None
        if find_chromium() is not None:
            shutil.copytree(out, tmp_path / "checked")
            checked = browser.submit(check_report, tmp_path / "checked" / "index.html")
        again = runner.invoke(app, args)  # models reused, summary printed
        assert again.exit_code == 0, again.output
        assert "models reused" in again.stdout and "report:" in again.stdout
        if checked is None:
            pytest.skip("Debian's chromium is not installed (make test installs it when run as root)")
        check = checked.result()
    assert check.console_errors == ()
    assert check.rendered_views == 2  # one 3-D view per held-out object at 45 degrees


def test_demo_reports_a_broken_data_folder(tmp_path):
    (tmp_path / "index.json").write_text("{not json")
    result = runner.invoke(app, ["demo", "--data", str(tmp_path), "--out", str(tmp_path / "r")])
    assert result.exit_code == 3 and result.stderr.startswith("error: ")
