"""Option values that used to give tracebacks, endless reads or endless retries: one line each."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from affordgrasp.cli import app
from affordgrasp.cli._common import MAX_COORDINATE, parse_plane, parse_point
from affordgrasp.errors import InputError
from affordgrasp.io.clouds import write_cloud

runner = CliRunner()


@pytest.fixture()
def cloud(tmp_path: Path) -> Path:
    points = np.random.default_rng(0).normal(size=(300, 3)) * [0.03, 0.04, 0.05] + [0.0, 0.0, 0.5]
    return write_cloud(tmp_path / "c.ply", points)


def _one_line(result, code: int) -> str:
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


@pytest.mark.parametrize("command", [["fit", "{cloud}"], ["grasp", "{cloud}"], ["predict", "--cloud", "{cloud}"],
                                     ["demo"], ["evaluate", "kb"], ["train", "shipped"], ["data", "build"]])
def test_a_negative_seed(command, cloud):
    args = [a.format(cloud=cloud) for a in command]
    line = _one_line(runner.invoke(app, [*args, "--seed", "-1"]), 2)
    assert "--seed" in line and "greater than or equal to 0" in line


@pytest.mark.parametrize("option, value", [
    ("--viewpoint", "1e308,0,0"), ("--viewpoint", "nan,0,0"), ("--viewpoint", "0,0"), ("--viewpoint", "2e6,0,0"),
])
def test_fit_viewpoint(option, value, cloud):
    line = _one_line(runner.invoke(app, ["fit", str(cloud), option, value]), 3)
    assert option in line and repr(value) in line


@pytest.mark.parametrize("option, value", [
    ("--plane", "0,0,1,1e308"), ("--plane", "0,0,1,inf"), ("--plane", "0,0,0,0.5"), ("--plane", "0,0,1"),
    ("--up", "0,0,1e300"), ("--viewpoint", "-1e308,0,0"),
])
def test_predict_values_fail_before_the_models_load(option, value, cloud, monkeypatch):
    import affordgrasp.cli.predict

    def no_models(*args, **kwargs):
        raise AssertionError("the models loaded before the values were checked")

    monkeypatch.setattr(affordgrasp.cli.predict, "_pipeline", no_models)
    line = _one_line(runner.invoke(app, ["predict", "--cloud", str(cloud), option, value]), 3)
    assert option in line and repr(value) in line


def test_parsed_values_within_the_bound():
    assert parse_point(f"{MAX_COORDINATE},-{MAX_COORDINATE},0").tolist() == [MAX_COORDINATE, -MAX_COORDINATE, 0.0]
    plane = parse_plane("0,0,2,-1")
    assert plane.normal.tolist() == [0.0, 0.0, 1.0] and plane.offset_m == -0.5
    assert parse_plane(None) is None
    with pytest.raises(InputError, match="within"):
        parse_point(f"{2 * MAX_COORDINATE},0,0")


def test_a_hand_profile_that_never_ends(cloud):
    line = _one_line(runner.invoke(app, ["grasp", str(cloud), "--complete", "--hand", "/dev/zero"]), 3)
    assert "/dev/zero" in line


def test_a_ray_address_nothing_answers_at(small_builtin):
    pytest.importorskip("ray")
    result = runner.invoke(app, ["predict", "--batch", str(small_builtin), "--executor", "ray",
                                 "--ray-address", "127.0.0.1:1", "--model", "none"])
    line = _one_line(result, 3)
    assert "127.0.0.1:1" in line and "refused" in line
