"""``affordgrasp predict``: one observation (or a whole data set) through the pipeline."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.table import Table
from rich.text import Text

from affordgrasp.cli._app import app
from affordgrasp.cli._common import console, err_console, print_json, progress_bar, reported_errors
from affordgrasp.cli.geometry import _UNITS, _VIEWPOINT, Units, _load, _parse_point
from affordgrasp.cli.knowledge import ReasonerName
from affordgrasp.errors import AffordGraspError, DatasetError, InputError
from affordgrasp.io.files import atomic_write


def _pipeline(kb_path: Path | None, model_path: Path | None, reasoner: ReasonerName, hand: str, units: Units,
              find_plane: bool) -> Any:
    from affordgrasp.knowledge.kb import builtin_knowledge_base
    from affordgrasp.knowledge.store import load_kb
    from affordgrasp.perception.heads import AttributeModel
    from affordgrasp.pipeline import Pipeline, PipelineOptions

    kb = builtin_knowledge_base() if kb_path is None else load_kb(kb_path)
    model = None if model_path is None else AttributeModel.load(model_path)
    backbone = None
    if model is not None:
        from affordgrasp.perception.backbone import EfficientNetLite0

        backbone = EfficientNetLite0()
        if model.backbone != backbone.name:
            raise InputError(f"expected heads trained on {backbone.name}, got heads of {model.backbone}")
    defaults = PipelineOptions()
    options = dataclasses.replace(defaults, reasoner=reasoner.value,
                                  preprocess=dataclasses.replace(defaults.preprocess, units=units.value,
                                                                 remove_plane=find_plane))
    return Pipeline(kb, model=model, backbone=backbone, hand=hand, options=options)


def _image(path: Path | None) -> np.ndarray | None:
    from affordgrasp.datasets._inspect import load_image_array

    return None if path is None else load_image_array(path, mode="RGB")


@app.command("predict")
def predict_command(
    cloud: Path = typer.Option(None, "--cloud", exists=True, dir_okay=False, help="The object's cloud: .pcd, .ply, .npy, .npz, .xyz or .txt."),
    image: Path = typer.Option(None, "--image", exists=True, dir_okay=False, help="RGB crop of the object."),
    scene: Path = typer.Option(None, "--scene", exists=True, dir_okay=False, help="An image of the scene around it."),
    room: str = typer.Option(None, "--room", help="The room the robot is in (kitchen, office, ...)."),
    batch: Path = typer.Option(None, "--batch", exists=True, file_okay=False, help="Run every view of a built-in-format data set instead."),
    out: Path = typer.Option(None, "--out", dir_okay=False, help="With --batch: write one JSON line per view here."),
    frame: str = typer.Option("camera", "--frame", help="Name of the cloud's frame, reported with every pose."),
    plane: str = typer.Option(None, "--plane", metavar="NX,NY,NZ,D",
                              help="The support plane n . p + d = 0 (metres, n towards the object), when known."),
    no_plane: bool = typer.Option(False, "--no-plane", help="The cloud holds no support surface: do not look for one."),
    up: str = typer.Option(None, "--up", metavar="X,Y,Z", help="Which way is up in the cloud's frame, when no plane is known."),
    kb_path: Path = typer.Option(None, "--kb", exists=True, dir_okay=False, help="Knowledge base (default: learnt from the built-in annotations)."),
    model_path: Path = typer.Option(None, "--model", exists=True, dir_okay=False, help="Attribute heads (from train attributes)."),
    reasoner: ReasonerName = typer.Option(ReasonerName.bayes, "--reasoner", help="bayes (calibrated) or tree (thesis)."),
    hand: str = typer.Option("icub", "--hand", help="Hand profile: a shipped name (icub, franka_hand) or a JSON file."),
    units: Units = _UNITS,
    viewpoint: str | None = _VIEWPOINT,
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice."),
    json_output: bool = typer.Option(False, "--json", help="Print JSON (schema: affordgrasp/data/prediction.schema.json)."),
) -> None:
    """Attributes, ranked affordances with their explanation, and affordance-constrained grasp poses."""
    with reported_errors():
        if (cloud is None) == (batch is None):
            raise InputError("expected exactly one of --cloud FILE or --batch DIR, got " + ("both" if cloud else "neither"))
        if scene is not None and room is not None:
            raise InputError("expected --scene or --room, got both")
        if out is not None and batch is None:
            raise InputError("expected --out only with --batch")
        if plane is not None and no_plane:
            raise InputError("expected --plane or --no-plane, got both")
        if batch is not None:
            given = [name for name, value in (("--image", image), ("--scene", scene), ("--viewpoint", viewpoint),
                                              ("--plane", plane), ("--up", up)) if value is not None]
            given += [name for name, on in (("--frame", frame != "camera"), ("--units", units is not Units.auto),
                                            ("--no-plane", no_plane)) if on]
            if given:
                raise InputError(f"expected no {', '.join(given)} with --batch (each view brings its own), got them")
        pipeline = _pipeline(kb_path, model_path, reasoner, hand, units, find_plane=not no_plane)
        if batch is not None:
            _batch(pipeline, batch, out, room, seed, json_output)
            return
        data, camera, _ = _load(cloud, units, viewpoint, raw=False)
        result = pipeline.predict(data.points_m, colors_rgb=data.colors_rgb, image=_image(image), scene=_image(scene),
                                  room=room, viewpoint=camera, support_plane=_plane(plane),
                                  up=None if up is None else _parse_point(up, option="--up"), frame_id=frame, name=cloud.stem,
                                  rng=np.random.default_rng(seed))
    payload = result.to_dict()
    if json_output:
        print_json(payload)
        return
    _print(payload)


def _plane(text: str | None) -> Any:
    from affordgrasp.io.preprocess import SupportPlane

    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4:
        raise InputError(f"expected --plane as NX,NY,NZ,D (four numbers), got {text!r}")
    return SupportPlane(normal=np.array(values[:3]), offset_m=values[3])


def _print(payload: dict[str, Any]) -> None:
    table = Table(title=Text(f"{payload['name']}: attributes"))
    for column in ("attribute", "best", "p", "source", "reason"):
        table.add_column(column)
    for name, attribute in payload["attributes"].items():
        table.add_row(name, attribute["best"], f"{attribute['probability']:.2f}", attribute["source"], Text(attribute["reason"]))
    for name in payload["missing_attributes"]:
        table.add_row(name, "-", "-", "missing", "")
    console.print(table)
    explanation = payload["explanation"]
    ranked = ", ".join(f"{a['name']} {a['probability']:.2f}" for a in payload["affordances"][:3])
    console.print(Text(f"affordances: {ranked} (decided by {explanation['decided_by'] or '-'})"))
    grasps = payload["grasps"]
    table = Table(title=Text(f"grasp regions after the affordance constraint ({grasps['reason']})"))
    for column in ("rank", "score", "slabs", "position m", "quaternion x y z w", "width mm", "feasible"):
        table.add_column(column, justify="right")
    for region in grasps["after"][:5]:
        pose = region["pose"]
        table.add_row(str(region["rank"]), f"{region['score']:.3f}", f"{min(region['slabs'])}-{max(region['slabs'])}",
                      " ".join(f"{v:.4f}" for v in pose["position_m"]), " ".join(f"{v:.3f}" for v in pose["quaternion_xyzw"]),
                      f"{1e3 * pose['width_m']:.1f}", "yes" if pose["feasible"] else "no")
    console.print(table)
    console.print(f"{len(grasps['before'])} regions before the constraint, {len(grasps['after'])} after; "
                  + ", ".join(f"{k} {1e3 * v:.0f} ms" for k, v in payload["timings_s"].items()))


def _batch(pipeline: Any, root: Path, out: Path | None, room: str | None, seed: int, json_output: bool) -> None:
    from affordgrasp.datasets.builtin import load_builtin

    dataset = load_builtin(root)
    if room is not None and "environment" in pipeline.kb.schema.attribute_names:
        from affordgrasp.perception.sources import environment_from_room

        environment_from_room(pipeline.kb.schema.attribute("environment"), room)  # fail once, not per view
    lines, failed = [], []
    with progress_bar() as progress:
        task = progress.add_task("predicting", total=len(dataset.views))
        for view in dataset.views:
            try:
                cloud = view.load_cloud(frame="camera")
                result = pipeline.predict(cloud.points_m, colors_rgb=cloud.colors_rgb, image=view.load_rgb(), room=room,
                                          viewpoint=np.zeros(3), support_plane=view.table_plane(), frame_id="camera",
                                          name=view.rgb_path.name, rng=np.random.default_rng(seed))
                lines.append(json.dumps({"view": view.rgb_path.name, "object": view.object_name, **result.to_dict()},
                                        allow_nan=False))
            except AffordGraspError as exc:
                failed.append({"view": view.rgb_path.name, "error": str(exc)})
                err_console.print(f"warning: {view.rgb_path.name}: {exc}", markup=False, soft_wrap=True)
            progress.advance(task)
    if not lines:
        raise DatasetError(f"expected at least one view of {root} to be predicted, got none ({len(failed)} failed)")
    if out is not None:
        text = "".join(line + "\n" for line in lines).encode()
        atomic_write(out, lambda stream: stream.write(text))
    summary = {"views": len(dataset.views), "predicted": len(lines), "failed": failed,
               "out": None if out is None else str(out)}
    if json_output:
        print_json(summary)
    else:
        console.print(f"{len(lines)} of {len(dataset.views)} views predicted" + (f" -> {out}" if out else ""))
