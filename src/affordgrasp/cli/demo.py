"""``affordgrasp demo``: the object-modelling pipeline on the built-in data set's held-out objects."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.table import Table

from affordgrasp.cli._app import app
from affordgrasp.cli._common import console, err_console, print_json, progress_bar, reported_errors
from affordgrasp.datasets.builtin import DEFAULT_DIR, BuiltinDataset, BuiltinView, build_builtin, is_built, load_builtin
from affordgrasp.errors import DatasetError
from affordgrasp.pipeline import GraspPlan, plan_grasps


@app.command("demo")
def demo_command(
    data: Path = typer.Option(Path(DEFAULT_DIR), "--data", file_okay=False, help="Built-in data set folder (built when absent)."),
    elevation: float = typer.Option(45.0, "--elevation", help="Camera elevation of the views to run, degrees (30, 45 or 60)."),
    split: str = typer.Option("test", "--split", help="Which objects: the annotation table's split."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice."),
    json_output: bool = typer.Option(False, "--json", help="Print one JSON object instead of tables."),
) -> None:
    """Fit and plan grasps on the built-in data set's held-out views; print a summary."""
    with reported_errors():
        dataset = built_dataset(data, seed)
        views = [v for v in dataset.views_in_split(split) if v.view_index == 0 and v.elevation_deg == elevation]
        if not views:
            raise DatasetError(f"expected views of split {split!r} at {elevation:g} degrees in {data}, found none")
        rows = []
        with progress_bar() as progress:
            task = progress.add_task("planning grasps", total=len(views))
            for view in views:
                rows.append(_run(view, seed))
                progress.advance(task)
    if json_output:
        print_json({"data": str(data), "split": split, "elevation_deg": elevation, "objects": rows})
        return
    table = Table(title=f"built-in {split} objects, {elevation:g} degree views (camera frame)")
    for column in ("object", "points", "a1 a2 a3 mm", "e1 e2", "residual mm", "regions", "best width mm", "feasible", "ms"):
        table.add_column(column, justify="left" if column == "object" else "right")
    for row in rows:
        best = row["regions"][0]["pose"] if row["regions"] else None
        table.add_row(
            row["object"],
            str(row["points"]),
            " ".join(f"{1e3 * v:.0f}" for v in row["superquadric"]["scale_m"]),
            " ".join(f"{v:.2f}" for v in row["superquadric"]["exponents"]),
            f"{1e3 * row['fit']['residual_m']:.1f}",
            str(len(row["regions"])),
            "-" if best is None else f"{1e3 * best['width_m']:.0f}",
            "-" if best is None else ("yes" if best["feasible"] else "no"),
            f"{1e3 * sum(row['timings_s'].values()):.0f}",
        )
    console.print(table)
    residuals = np.array([row["fit"]["residual_m"] for row in rows])
    totals = np.array([sum(row["timings_s"].values()) for row in rows])
    console.print(
        f"{len(rows)} objects: median fit residual {1e3 * np.median(residuals):.1f} mm, "
        f"median time {1e3 * np.median(totals):.0f} ms per object, "
        f"{sum(1 for r in rows if r['regions'] and r['regions'][0]['pose']['feasible'])} with a feasible best grasp"
    )


def built_dataset(root: Path, seed: int) -> BuiltinDataset:
    """The built-in data set at ``root``, built first (with a progress bar) when absent."""
    if is_built(root):
        return load_builtin(root)
    err_console.print(f"building the built-in data set in {root} (once)")
    with progress_bar() as progress:
        task = progress.add_task("rendering views", total=None)
        return build_builtin(root, seed=seed, progress=lambda done, total: progress.update(task, completed=done, total=total))


def _run(view: BuiltinView, seed: int) -> dict[str, Any]:
    cloud = view.load_cloud(frame="camera")
    plan: GraspPlan = plan_grasps(
        cloud.points_m, colors_rgb=cloud.colors_rgb, viewpoint=np.zeros(3), support_plane=view.table_plane(),
        frame_id="camera", rng=np.random.default_rng(seed),
    )
    return {"object": view.object_name, "view": view.rgb_path.name, **plan.to_dict()}
