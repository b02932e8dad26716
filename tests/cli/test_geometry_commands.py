"""``affordgrasp fit`` and ``affordgrasp grasp`` through typer's CliRunner."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from affordgrasp.cli import app
from affordgrasp.evaluation.synthetic import view_cloud, volumetric_iou
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.io.clouds import write_cloud

runner = CliRunner()

TRUTH = Superquadric(
    scale=[0.03, 0.04, 0.06],
    exponents=[0.3, 1.0],
    rotation=Rotation.from_euler("ZYX", [0.3, -0.2, 0.4]).as_matrix(),
    translation=[0.05, -0.02, 0.6],
)


@pytest.fixture(scope="module")
def clouds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("clouds")
    rng = np.random.default_rng(0)
    partial = view_cloud(TRUTH, rng, partial=True, noise=0.003).points_m
    full = view_cloud(TRUTH, rng, n_points=2000, noise=0.003).points_m
    return {
        "partial_pcd": write_cloud(root / "partial.pcd", partial),
        "partial_mm": write_cloud(root / "partial_mm.ply", partial * 1000.0),
        "full": write_cloud(root / "full.ply", full),
        "flat": write_cloud(root / "flat.ply", np.column_stack([rng.random((200, 2)) * 0.1, np.full(200, 0.6)])),
        "broken": _write_text(root / "broken.pcd", "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\n"),
    }


def _write_text(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _invoke(*args: str):
    return runner.invoke(app, list(args))


def test_fit_json_reports_the_model(clouds):
    result = _invoke("fit", str(clouds["partial_pcd"]), "--json")
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    sq = payload["superquadric"]
    model = Superquadric(sq["scale_m"], sq["exponents"], np.array(sq["rotation"]), sq["translation_m"])
    assert volumetric_iou(TRUTH, model, np.random.default_rng(0)) > 0.85
    np.testing.assert_allclose(Rotation.from_quat(sq["quaternion_xyzw"]).as_matrix(), model.rotation, atol=1e-6)
    assert payload["viewpoint_m"] == [0.0, 0.0, 0.0]
    assert payload["fit"]["residual_m"] < 0.005 and payload["fit"]["time_s"] > 0
    assert [s["step"] for s in payload["preprocessing"]] == ["finite", "units", "support_plane", "outliers", "voxel"]


def test_millimetres_are_detected_or_refused(clouds):
    auto = json.loads(_invoke("fit", str(clouds["partial_mm"]), "--json").stdout)
    metres = json.loads(_invoke("fit", str(clouds["partial_pcd"]), "--json").stdout)
    np.testing.assert_allclose(auto["superquadric"]["scale_m"], metres["superquadric"]["scale_m"], rtol=0.05)
    refused = _invoke("fit", str(clouds["partial_mm"]), "--units", "m")
    assert refused.exit_code == 3
    assert refused.stderr.count("\n") == 1 and "millimetres" in refused.stderr


def test_complete_clouds_and_mesh_output(clouds, tmp_path):
    mesh_path = tmp_path / "sq.ply"
    result = _invoke("fit", str(clouds["full"]), "--complete", "--mesh-out", str(mesh_path))
    assert result.exit_code == 0, result.output
    assert "complete cloud" in result.stdout
    mesh = trimesh.load(mesh_path)
    assert mesh.is_watertight
    assert abs(mesh.volume / TRUTH.volume - 1) < 0.1
    assert not list(tmp_path.glob(".*.tmp"))


def test_grasp_lists_ranked_poses_in_the_named_frame(clouds):
    result = _invoke("grasp", str(clouds["partial_pcd"]), "--frame", "camera_optical", "--json")
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    regions = payload["regions"]
    assert regions, "a mug-sized object has grasp regions"
    scores = [r["score"] for r in regions]
    assert scores == sorted(scores, reverse=True)
    sq = payload["superquadric"]
    model = Superquadric(sq["scale_m"], sq["exponents"], np.array(sq["rotation"]), sq["translation_m"])
    for region in regions:
        pose = region["pose"]
        assert pose["frame_id"] == "camera_optical"
        assert np.isclose(np.linalg.norm(pose["quaternion_xyzw"]), 1.0)
        rotation = Rotation.from_quat(pose["quaternion_xyzw"]).as_matrix()
        np.testing.assert_allclose(rotation[:, 2], pose["approach"], atol=1e-6)  # hand z = approach
        # The palm is outside the object and the approach heads into it.
        palm = np.asarray(pose["position_m"])
        assert not model.contains(palm[None])[0]
        assert model.contains((palm + 0.2 * np.asarray(pose["approach"]))[None])[0] or np.dot(
            model.translation - palm, pose["approach"]
        ) > 0
    table = _invoke("grasp", str(clouds["partial_pcd"]), "--top", "2", "--hand", "franka_hand")
    assert table.exit_code == 0 and "franka" in table.stdout


@pytest.mark.parametrize(
    ("args", "code", "needle"),
    [
        (["fit", "missing.pcd"], 2, "does not exist"),
        (["fit", "{broken}"], 3, "broken.pcd"),
        (["fit", "{flat}"], 3, "coplanar"),
        (["fit", "{partial_pcd}", "--viewpoint", "1,2"], 3, "X,Y,Z"),
        (["fit", "{partial_pcd}", "--raw"], 3, "--units"),
        (["fit", "{partial_pcd}", "--units", "km"], 2, "km"),
        (["fit", "{partial_pcd}", "--mesh-out", "out.obj"], 3, ".ply"),
        (["grasp", "{partial_pcd}", "--hand", "octopus"], 3, "octopus"),
    ],
)
def test_errors_are_one_line_with_exit_codes(clouds, args, code, needle):
    result = _invoke(*[a.format(**{k: str(v) for k, v in clouds.items()}) for a in args])
    assert result.exit_code == code
    assert result.stderr.startswith("error: ") and result.stderr.count("\n") == 1
    assert needle in result.stderr
    assert "Traceback" not in result.output


def test_the_cli_and_the_geometry_commands_start_without_torch_or_scikit_learn(clouds):
    # Each costs about a second to import; only commands that use them should pay it.
    code = ("import sys\n"
            "from typer.testing import CliRunner\n"
            "from affordgrasp.cli import app\n"
            f"result = CliRunner().invoke(app, ['fit', {str(clouds['full'])!r}, '--json'])\n"
            "assert result.exit_code == 0, result.output\n"
            "late = sorted({'sklearn', 'torch'} & set(sys.modules))\n"
            "assert not late, f'imported at start-up: {late}'\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stderr


def test_a_viewpoint_inside_the_cloud_says_what_to_give(clouds):
    """A cloud in a table or base frame has the origin inside or behind it: the error teaches the fix."""
    full = np.asarray(trimesh.load(clouds["full"]).vertices)
    centre = ",".join(f"{v:.4f}" for v in full.mean(axis=0))
    result = _invoke("fit", str(clouds["full"]), "--viewpoint", centre)
    assert result.exit_code == 3 and result.stderr.count("\n") == 1, result.output
    assert "--viewpoint X,Y,Z" in result.stderr and "in the cloud's frame" in result.stderr
    assert "--complete" in result.stderr


def test_fit_presamples_a_large_cloud_as_predict_does(tmp_path):
    from affordgrasp.cli._common import PRESAMPLE_FACTOR
    from affordgrasp.preprocess import PreprocessOptions

    budget = PRESAMPLE_FACTOR * PreprocessOptions().max_points
    points = view_cloud(TRUTH, np.random.default_rng(3), n_points=budget + 5000, noise=0.002).points_m
    result = _invoke("fit", str(write_cloud(tmp_path / "large.ply", points)), "--complete", "--json")
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    steps = {s["step"]: s for s in payload["preprocessing"]}
    assert (steps["presample"]["points_in"], steps["presample"]["points_out"]) == (budget + 5000, budget)
    assert np.allclose(sorted(payload["superquadric"]["scale_m"]), sorted(TRUTH.scale), atol=0.004)
