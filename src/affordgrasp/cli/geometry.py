"""``affordgrasp fit`` and ``affordgrasp grasp``: object modelling from one cloud file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.table import Table

from affordgrasp.cli._app import app
from affordgrasp.cli._common import (
    check_output_file,
    console,
    load_cloud,
    print_json,
    refuse_overwriting_inputs,
    reported_errors,
)
from affordgrasp.cli._options import (
    FRAME,
    HAND,
    JSON_NOT_TABLES,
    UNITS,
    VIEWPOINT,
    Units,
    output_file_option,
    seed_option,
)
from affordgrasp.errors import InputError
from affordgrasp.io.files import atomic_write_bytes
from affordgrasp.pipeline.core import FittedCloud, fit_cloud, plan_grasps

_CLOUD = typer.Argument(..., exists=True, dir_okay=False, readable=True, help="Cloud file: .pcd, .ply, .npy, .npz, .xyz or .txt.")
_COMPLETE = typer.Option(False, "--complete", help="The cloud covers the whole object (fused views, a scan): no unseen side.")
_RAW = typer.Option(False, "--raw", help="Skip pre-processing (plane, outliers, budget); coordinates must then be in --units, not auto.")
_SEED = seed_option("Seed of every random choice (RANSAC, subsampling).")


@app.command("fit")
def fit_command(
    cloud: Path = _CLOUD,
    units: Units = UNITS,
    viewpoint: str | None = VIEWPOINT,
    complete: bool = _COMPLETE,
    raw: bool = _RAW,
    seed: int = _SEED,
    mesh_out: Path | None = output_file_option(None, "--mesh-out", help="Write the superquadric as a PLY mesh."),
    json_output: bool = JSON_NOT_TABLES,
) -> None:
    """Fit a superquadric to one object's point cloud."""
    with reported_errors():
        if mesh_out is not None and mesh_out.suffix.lower() != ".ply":
            raise InputError(f"expected --mesh-out to end in .ply, got {mesh_out.name}")
        refuse_overwriting_inputs({"CLOUD": cloud}, {"--mesh-out": mesh_out})
        check_output_file(mesh_out)
        data, camera, options = load_cloud(cloud, units, viewpoint, raw)
        fitted = fit_cloud(
            data.points_m, colors_rgb=data.colors_rgb, viewpoint=camera, complete=complete,
            preprocess_options=options, rng=np.random.default_rng(seed),
        )
        if mesh_out is not None:
            atomic_write_bytes(mesh_out, fitted.superquadric.to_mesh().export(file_type="ply"))
    payload = {"cloud": str(cloud), **fitted.to_dict()}
    if json_output:
        print_json(payload)
        return
    _print_fit(fitted, payload)
    if mesh_out is not None:
        console.print(f"mesh written to {mesh_out}")


@app.command("grasp")
def grasp_command(
    cloud: Path = _CLOUD,
    units: Units = UNITS,
    viewpoint: str | None = VIEWPOINT,
    complete: bool = _COMPLETE,
    raw: bool = _RAW,
    seed: int = _SEED,
    hand: str = HAND,
    frame: str = FRAME,
    top: int = typer.Option(5, "--top", min=1, help="How many regions to show (JSON holds all)."),
    json_output: bool = JSON_NOT_TABLES,
) -> None:
    """Fit, then rank grasp regions and give each a 6-D hand pose (position m, quaternion x y z w)."""
    with reported_errors():
        data, camera, options = load_cloud(cloud, units, viewpoint, raw)
        plan = plan_grasps(
            data.points_m, colors_rgb=data.colors_rgb, viewpoint=camera, complete=complete,
            hand=hand, frame_id=frame, preprocess_options=options, rng=np.random.default_rng(seed),
        )
    payload = {"cloud": str(cloud), **plan.to_dict()}
    if json_output:
        print_json(payload)
        return
    _print_fit(plan.fitted, payload)
    table = Table(title=f"grasp regions ({len(plan.regions)} found, hand {plan.hand.name}, frame {frame})")
    for column in ("rank", "score", "points", "position m", "quaternion x y z w", "width mm", "feasible"):
        table.add_column(column, justify="right")
    for region in payload["regions"][:top]:
        pose = region["pose"]
        table.add_row(
            str(region["rank"]),
            f"{region['score']:.3f}",
            str(region["n_points"]),
            _fmt(pose["position_m"], 4),
            _fmt(pose["quaternion_xyzw"], 3),
            f"{1e3 * pose['width_m']:.1f}",
            "yes" if pose["feasible"] else "no",
        )
    console.print(table)
    console.print(_timings(payload["timings_s"]))


def _fmt(values: list[float], digits: int) -> str:
    return " ".join(f"{v:+.{digits}f}" for v in values)


def _timings(timings: dict[str, float]) -> str:
    parts = ", ".join(f"{name} {1e3 * seconds:.1f} ms" for name, seconds in timings.items())
    return f"time: {parts}"


def _print_fit(fitted: FittedCloud, payload: dict[str, Any]) -> None:
    if fitted.preprocessed is not None:
        steps = Table(title="pre-processing")
        for column in ("step", "points in", "points out", "detail"):
            steps.add_column(column)
        for step in payload["preprocessing"]:
            steps.add_row(step["step"], str(step["points_in"]), str(step["points_out"]), step["detail"])
        console.print(steps)
    sq = payload["superquadric"]
    fit = payload["fit"]
    table = Table(title="superquadric (cloud frame)", show_header=False)
    table.add_column("field")
    table.add_column("value")
    table.add_row("scale a1 a2 a3 (m)", _fmt(sq["scale_m"], 4))
    table.add_row("exponents e1 e2", _fmt(sq["exponents"], 3))
    table.add_row("translation (m)", _fmt(sq["translation_m"], 4))
    table.add_row("euler ZYX (rad)", _fmt(sq["euler_zyx_rad"], 4))
    table.add_row("quaternion x y z w", _fmt(sq["quaternion_xyzw"], 4))
    table.add_row("volume (cm^3)", f"{1e6 * sq['volume_m3']:.1f}")
    table.add_row("fit residual (mm RMS)", f"{1e3 * fit['residual_m']:.2f}")
    table.add_row("inliers", f"{100 * fit['inlier_fraction']:.1f} % of {payload['points']} points")
    table.add_row("iterations", str(fit["iterations"]))
    table.add_row("view", "complete cloud" if payload["viewpoint_m"] is None else f"single view from {_fmt(payload['viewpoint_m'], 3)} m")
    console.print(table)
    console.print(_timings(payload["timings_s"]))
