"""``affordgrasp fit`` and ``affordgrasp grasp``: object modelling from one cloud file."""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.table import Table

from affordgrasp.cli._app import app
from affordgrasp.cli._common import console, print_json, reported_errors
from affordgrasp.errors import InputError
from affordgrasp.io.clouds import UNIT_TO_METRES, Cloud, read_cloud
from affordgrasp.io.files import atomic_write_bytes
from affordgrasp.preprocess import PreprocessOptions
from affordgrasp.pipeline.core import FittedCloud, fit_cloud, plan_grasps


class Units(str, enum.Enum):
    """Unit of the coordinates in the cloud file."""

    auto = "auto"
    m = "m"
    cm = "cm"
    mm = "mm"


_CLOUD = typer.Argument(..., exists=True, dir_okay=False, readable=True, help="Cloud file: .pcd, .ply, .npy, .npz, .xyz or .txt.")
_UNITS = typer.Option(Units.auto, "--units", help="Unit of the file's coordinates; 'auto' tells m, cm and mm apart by the object's size.")
_VIEWPOINT = typer.Option(
    None, "--viewpoint", metavar="X,Y,Z",
    help="Camera centre in the cloud's frame and unit. Default: the PCD VIEWPOINT, else the origin (a cloud in its sensor frame).",
)
_COMPLETE = typer.Option(False, "--complete", help="The cloud covers the whole object (fused views, a scan): no unseen side.")
_RAW = typer.Option(False, "--raw", help="Skip pre-processing (plane, outliers, budget); coordinates must then be in --units, not auto.")
_SEED = typer.Option(0, "--seed", help="Seed of every random choice (RANSAC, subsampling).")
_JSON = typer.Option(False, "--json", help="Print one JSON object instead of tables.")


@app.command("fit")
def fit_command(
    cloud: Path = _CLOUD,
    units: Units = _UNITS,
    viewpoint: str | None = _VIEWPOINT,
    complete: bool = _COMPLETE,
    raw: bool = _RAW,
    seed: int = _SEED,
    mesh_out: Path | None = typer.Option(None, "--mesh-out", dir_okay=False, help="Write the superquadric as a PLY mesh."),
    json_output: bool = _JSON,
) -> None:
    """Fit a superquadric to one object's point cloud."""
    with reported_errors():
        if mesh_out is not None and mesh_out.suffix.lower() != ".ply":
            raise InputError(f"expected --mesh-out to end in .ply, got {mesh_out.name}")
        data, camera, options = _load(cloud, units, viewpoint, raw)
        fitted = fit_cloud(
            data.points_m, colors_rgb=data.colors_rgb, viewpoint=camera, complete=complete,
            preprocess_options=options, rng=np.random.default_rng(seed),
        )
        if mesh_out is not None:
            mesh = fitted.superquadric.to_mesh()
            try:
                atomic_write_bytes(mesh_out, mesh.export(file_type="ply"))
            except OSError as exc:
                raise InputError(f"cannot write --mesh-out {mesh_out}: {exc.strerror or exc}") from None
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
    units: Units = _UNITS,
    viewpoint: str | None = _VIEWPOINT,
    complete: bool = _COMPLETE,
    raw: bool = _RAW,
    seed: int = _SEED,
    hand: str = typer.Option("icub", "--hand", help="Hand profile: a shipped name (icub, franka_hand) or a JSON file."),
    frame: str = typer.Option("camera", "--frame", help="Name of the cloud's frame, reported with every pose."),
    top: int = typer.Option(5, "--top", min=1, help="How many regions to show (JSON holds all)."),
    json_output: bool = _JSON,
) -> None:
    """Fit, then rank grasp regions and give each a 6-D hand pose (position m, quaternion x y z w)."""
    with reported_errors():
        data, camera, options = _load(cloud, units, viewpoint, raw)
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


def _load(cloud: Path, units: Units, viewpoint: str | None, raw: bool) -> tuple[Cloud, np.ndarray, PreprocessOptions | None]:
    """Read the file; return the cloud (in the file's unit unless --raw), camera, options."""
    if raw and units is Units.auto:
        raise InputError("expected an explicit --units with --raw (auto detection is a pre-processing step)")
    file_units = units.value if raw else "m"
    data = read_cloud(cloud, units=file_units)
    if viewpoint is not None:
        camera = _parse_point(viewpoint) * (UNIT_TO_METRES[units.value] if raw else 1.0)
    elif data.sensor2cloud is not None:
        camera = data.sensor2cloud[:3, 3]
    else:
        camera = np.zeros(3)
    if raw:
        return data, camera, None
    return data, camera, PreprocessOptions(units=units.value)


def _parse_point(text: str, *, option: str = "--viewpoint") -> np.ndarray:
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        values = np.empty(0)
    if values.shape != (3,) or not np.all(np.isfinite(values)):
        raise InputError(f"expected {option} as X,Y,Z (three numbers), got {text!r}")
    return values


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
