"""``affordgrasp predict``: one observation, a whole data set, or every cloud of a ROS bag through the pipeline."""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import json
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.table import Table
from rich.text import Text

from affordgrasp.cli._app import app
from affordgrasp.cli._common import (
    EXIT_PARTIAL,
    check_output_file,
    console,
    err_console,
    executor,
    jsonable,
    load_cloud,
    parse_plane,
    parse_point,
    print_json,
    progress_bar,
    refuse_overwriting_inputs,
    reported_errors,
    staged_progress,
    warn,
    writing,
)
from affordgrasp.cli._options import (
    FRAME,
    HAND,
    RAY_ADDRESS,
    REASONER,
    ROOM,
    UNITS,
    VIEWPOINT,
    WORKERS,
    ExecutorName,
    ReasonerName,
    Units,
    input_file_option,
    json_option,
    output_file_option,
    seed_option,
)
from affordgrasp.errors import AffordGraspError, CloudFormatError, DatasetError, InputError
from affordgrasp.io.files import atomic_write_bytes


class RosVersion(str, enum.Enum):
    """ROS version of an output bag."""

    ros1 = "1"
    ros2 = "2"


class Storage(str, enum.Enum):
    """Storage plugin of a ROS 2 output bag."""

    sqlite3 = "sqlite3"
    mcap = "mcap"


class GraspFormatName(str, enum.Enum):
    """--format: the values of :class:`affordgrasp.ros.grasp_formats.GraspFormat` (named here so
    that the command line starts without loading the ROS modules)."""

    json = "json"
    moveit = "moveit"
    graspnet = "graspnet"
    transforms = "transforms"


# The three ways to run; every flag not in ONLY_WITH suits all three.
MODES = ("--cloud", "--batch", "--bag")
ONLY_WITH: dict[str, tuple[str, ...]] = {
    **dict.fromkeys(("--image", "--scene", "--frame"), ("--cloud",)),  # a view or a message brings its own
    **dict.fromkeys(("--viewpoint", "--plane", "--no-plane", "--up", "--units"), ("--cloud", "--bag")),
    "--out": ("--batch", "--cloud"),
    **dict.fromkeys(("--workers", "--ray-address"), ("--batch",)),
    **dict.fromkeys(("--cloud-topic", "--image-topic", "--out-bag", "--ros", "--storage"), ("--bag",)),
}
EITHER = (("--scene", "--room"), ("--plane", "--no-plane"))  # one or the other, never both
NEEDS = {"--bag": "--cloud-topic", "--ros": "--out-bag", "--storage": "--out-bag"}


def _mode(ctx: typer.Context) -> str:
    """The mode the given flags ask for (a flag is given when its value is not its default)."""
    given = [p.opts[0] for p in ctx.command.params if ctx.params.get(p.name, p.default) != p.default]
    modes = [m for m in MODES if m in given]
    if len(modes) != 1:
        raise InputError("expected exactly one of --cloud FILE, --batch DIR or --bag BAG, got "
                         + (" and ".join(modes) or "none"))
    mode = modes[0]
    for flag in given:
        if mode not in ONLY_WITH.get(flag, MODES):
            raise InputError(f"expected {flag} only with {' or '.join(ONLY_WITH[flag])}, got it with {mode}")
    for first, second in EITHER:
        if first in given and second in given:
            raise InputError(f"expected {first} or {second}, got both")
    for flag, needed in NEEDS.items():
        if flag in given and needed not in given:
            raise InputError(f"expected {needed} with {flag}, got none")
    return mode


# --model's two names; anything else is a model file.
SHIPPED, NO_MODEL = "shipped", "none"


def _model_file(model: str) -> Path | None:
    """--model as a file (None for ``shipped`` and ``none``); a missing file is an input error."""
    if model in (SHIPPED, NO_MODEL):
        return None
    path = Path(model)
    if not path.is_file():
        raise InputError(f"expected --model as '{SHIPPED}', '{NO_MODEL}' or a model file, got {model!r} "
                         f"({'a folder' if path.is_dir() else 'no such file'})")
    return path


def _shipped_heads_for(kb_schema: Any) -> Any:
    """The shipped heads if they are in the knowledge base's schema (else None, with a warning)."""
    from affordgrasp.perception.heads import load_shipped_model

    heads = load_shipped_model()
    if heads.schema != kb_schema:
        warn(f"the shipped heads are for schema {heads.schema.name!r}, the knowledge base (--kb) is for "
             f"{kb_schema.name!r}: no heads (give --model FILE for heads of that schema)")
        return None
    return heads


def _pipeline(kb_path: Path | None, model: str, reasoner: ReasonerName, hand: str, units: Units,
              find_plane: bool) -> Any:
    """The pipeline of --kb and --model: by default the shipped heads and knowledge base; with
    ``--model none`` the label-free sources alone and the knowledge base learnt from the built-in
    annotations; with a model file, its heads and the annotations' knowledge base in its schema."""
    from affordgrasp.datasets.annotations import builtin_knowledge_base
    from affordgrasp.knowledge.store import load_kb, load_shipped_kb
    from affordgrasp.perception.heads import AttributeModel, load_shipped_model
    from affordgrasp.pipeline.core import Pipeline, PipelineOptions

    path = _model_file(model)
    if path is not None:
        heads = AttributeModel.load(path)
        kb = builtin_knowledge_base(heads.schema) if kb_path is None else load_kb(kb_path)
    elif model == NO_MODEL:
        heads, kb = None, builtin_knowledge_base() if kb_path is None else load_kb(kb_path)
    elif kb_path is None:
        heads, kb = load_shipped_model(), load_shipped_kb()
    else:
        kb = load_kb(kb_path)
        heads = _shipped_heads_for(kb.schema)
    defaults = PipelineOptions()
    options = dataclasses.replace(defaults, reasoner=reasoner.value,
                                  preprocess=dataclasses.replace(defaults.preprocess, units=units.value,
                                                                 remove_plane=find_plane))
    return Pipeline(kb, model=heads, hand=hand, options=options)


@contextlib.contextmanager
def _batch_spec(kb_path: Path | None, model: str, reasoner: ReasonerName, hand: str) -> Iterator[Any]:
    """The workers' pipeline spec for --kb and --model, as :func:`_pipeline` builds it (the
    shipped files as paths while the batch runs)."""
    from importlib import resources

    from affordgrasp.batch.jobs import PipelineSpec
    from affordgrasp.knowledge.store import load_schema
    from affordgrasp.perception.heads import load_shipped_model, shipped_file

    path = _model_file(model)
    with contextlib.ExitStack() as stack:
        if path is not None and kb_path is None:  # the annotations' knowledge base in the model's schema
            from affordgrasp.datasets.annotations import builtin_knowledge_base
            from affordgrasp.knowledge.store import save_kb
            from affordgrasp.perception.heads import AttributeModel

            folder = Path(stack.enter_context(tempfile.TemporaryDirectory()))
            kb_path = save_kb(builtin_knowledge_base(AttributeModel.load(path).schema), folder / "kb.ttl")
        if model == SHIPPED:
            if kb_path is None:
                kb_path = stack.enter_context(resources.as_file(shipped_file("kb")))
                path = stack.enter_context(resources.as_file(shipped_file("model")))
            elif _shipped_heads_for(load_schema(kb_path)) is not None:
                path = stack.enter_context(resources.as_file(shipped_file("model")))
            load_shipped_model()  # a damaged shipped model fails here, once, not in every worker
        yield PipelineSpec(kb_path=kb_path, model_path=path, reasoner=reasoner.value, hand=hand)


def _image(path: Path | None) -> np.ndarray | None:
    from affordgrasp.io.images import load_image_array

    return None if path is None else load_image_array(path, mode="RGB")


@app.command("predict")
def predict_command(
    ctx: typer.Context,
    cloud: Path = input_file_option(None, "--cloud", help="The object's cloud: .pcd, .ply, .npy, .npz, .xyz or .txt."),
    image: Path = input_file_option(None, "--image", help="RGB crop of the object."),
    scene: Path = input_file_option(None, "--scene", help="An image of the scene around it."),
    room: str = ROOM,
    batch: Path = typer.Option(None, "--batch", exists=True, file_okay=False, help="Run every view of a built-in-format data set instead."),
    out: Path = output_file_option(None, "--out", help="With --batch: write one JSON line per view here. With --cloud: "
                                                        "write the grasps in --format here (.npy for graspnet and transforms)."),
    bag: Path = typer.Option(None, "--bag", exists=True,
                             help="Run every cloud message of a ROS bag instead: a ROS 1 .bag file, or a ROS 2 bag directory (or its .db3 / .mcap file)."),
    cloud_topic: str = typer.Option(None, "--cloud-topic", help="With --bag: the sensor_msgs/PointCloud2 topic (points in metres, in the message's frame)."),
    image_topic: str = typer.Option(None, "--image-topic",
                                    help="With --bag: a sensor_msgs/Image topic; each cloud gets the image stamped nearest it, within 0.1 s."),
    out_bag: Path = typer.Option(None, "--out-bag",
                                 help="With --bag: write a bag of the grasp poses (PoseStamped on /affordgrasp/grasps) and RViz markers (MarkerArray on /affordgrasp/markers)."),
    ros: RosVersion = typer.Option(None, "--ros", help="ROS version of --out-bag (default: 1 if it ends in .bag, else 2)."),
    storage: Storage = typer.Option(None, "--storage", help="Storage of a ROS 2 --out-bag (default sqlite3)."),
    frame: str = FRAME,
    plane: str = typer.Option(None, "--plane", metavar="NX,NY,NZ,D",
                              help="The support plane n . p + d = 0 (metres, n towards the object), when known."),
    no_plane: bool = typer.Option(False, "--no-plane", help="The cloud holds no support surface: do not look for one."),
    up: str = typer.Option(None, "--up", metavar="X,Y,Z", help="Which way is up in the cloud's frame, when no plane is known."),
    kb_path: Path = input_file_option(None, "--kb",
                                      help="Knowledge base (default: the shipped one; with --model none or a model "
                                           "file, learnt from the built-in annotations)."),
    model: str = typer.Option(SHIPPED, "--model", metavar="shipped|none|FILE",
                              help="Attribute heads: 'shipped' (in the package), 'none' (the label-free sources "
                                   "alone) or a model file (from train attributes)."),
    reasoner: ReasonerName = REASONER,
    hand: str = HAND,
    grasp_ranker: Path = input_file_option(None, "--grasp-ranker",
                                           help="Re-rank the first grasp regions by a ranking learnt from executed "
                                                "grasps (from train grasps; with --cloud or --bag)."),
    units: Units = UNITS,
    viewpoint: str | None = VIEWPOINT,
    seed: int = seed_option(),
    executor_name: ExecutorName = typer.Option(ExecutorName.process, "--executor",
                                               help="With --batch: run the views in this process, a process pool (default, one "
                                                    "worker per CPU), or on Ray."),
    workers: int = WORKERS,
    ray_address: str = RAY_ADDRESS,
    json_output: bool = json_option("Print JSON (schema: affordgrasp/data/prediction.schema.json); with --bag one line per message."),
    grasp_format: GraspFormatName = typer.Option(
        GraspFormatName.json, "--format",
        help="Grasps as: json (the prediction), moveit (moveit_msgs/Grasp dicts; with --bag, also Grasp messages on "
             "/affordgrasp/moveit_grasps of --out-bag), graspnet (graspnetAPI's 17-number rows, .npy) or transforms "
             "(N x 4 x 4 hand-to-cloud, .npy); graspnet and transforms need --out."),
) -> None:
    """Attributes, ranked affordances with their explanation, and affordance-constrained grasp poses."""
    with reported_errors():
        mode = _mode(ctx)
        _check_format(grasp_format, mode, out=out, out_bag=out_bag)
        _check_paths(cloud=cloud, image=image, scene=scene, batch=batch, bag=bag, kb_path=kb_path, model=model,
                     out=out, out_bag=out_bag, grasp_ranker=grasp_ranker)
        if mode == "--batch" and grasp_ranker is not None:
            raise InputError("expected --grasp-ranker with --cloud or --bag, got it with --batch")
        if mode == "--batch":
            with _batch_spec(kb_path, model, reasoner, hand) as spec:
                _batch(spec, executor(executor_name, workers, ray_address), batch, out, room, seed, json_output)
            return
        ros_version = None if out_bag is None else _out_bag_version(out_bag, ros, storage)
        # Bad values and images fail before the models load.
        support_plane, up_m = parse_plane(plane), None if up is None else parse_point(up, option="--up")
        given_viewpoint = None if viewpoint is None else parse_point(viewpoint)
        crop, scene_image = _image(image), _image(scene)
        ranker = None if grasp_ranker is None else _grasp_ranker(grasp_ranker)
        pipeline = _pipeline(kb_path, model, reasoner, hand, units, find_plane=not no_plane)
        pipeline.grasp_ranker = ranker
        if mode == "--bag":
            _bag(pipeline, bag, cloud_topic=cloud_topic, image_topic=image_topic, out_bag=out_bag,
                 ros_version=ros_version, storage=(storage or Storage.sqlite3).value, room=room,
                 viewpoint=np.zeros(3) if given_viewpoint is None else given_viewpoint, plane=support_plane,
                 up=up_m, seed=seed, json_output=json_output, moveit=grasp_format is GraspFormatName.moveit)
            return
        data, camera, _ = load_cloud(cloud, units, viewpoint, raw=False)
        result = pipeline.predict(data.points_m, colors_rgb=data.colors_rgb, image=crop, scene=scene_image,
                                  room=room, viewpoint=camera, support_plane=support_plane, up=up_m, frame_id=frame,
                                  name=cloud.stem, rng=np.random.default_rng(seed))
        if grasp_format is not GraspFormatName.json:
            _write_grasps(result, grasp_format, pipeline.hand, out, json_output)
            return
    payload = result.to_dict()
    if json_output:
        print_json(payload)
        return
    _print(payload)


def _check_format(grasp_format: GraspFormatName, mode: str, *, out: Path | None, out_bag: Path | None) -> None:
    """Refuse a --format the mode cannot give, before any model loads."""
    if grasp_format is GraspFormatName.json:
        if mode == "--cloud" and out is not None:  # the prediction's JSON is printed with --json
            raise InputError("expected --out only with --batch, or with --cloud and --format moveit, graspnet or "
                             "transforms, got it with --cloud and --format json")
        return
    if mode == "--batch":
        raise InputError(f"expected --format json with --batch, got {grasp_format.value}")
    if mode == "--bag" and (grasp_format is not GraspFormatName.moveit or out_bag is None):
        raise InputError(f"expected --format json, or moveit with --out-bag, with --bag, got {grasp_format.value}"
                         + ("" if out_bag is not None else " without --out-bag"))
    if mode == "--cloud" and grasp_format in (GraspFormatName.graspnet, GraspFormatName.transforms) and out is None:
        raise InputError(f"expected --out FILE.npy with --format {grasp_format.value}, got none")


def _write_grasps(result: Any, grasp_format: GraspFormatName, hand: Any, out: Path | None, json_output: bool) -> None:
    """The grasps of ``result`` in ``grasp_format``: into --out (with a one-line summary), else printed as JSON."""
    from affordgrasp.ros.grasp_formats import encode_grasps, export_grasps

    value = export_grasps(result, grasp_format.value, hand=hand)
    if out is None:
        print_json(value)
        return
    atomic_write_bytes(out, encode_grasps(value, grasp_format.value))
    count = len(value)
    summary = {"grasps": count, "format": grasp_format.value, "out": str(out)}
    if json_output:
        print_json(summary)
    else:
        console.print(f"{count} grasps ({grasp_format.value}) -> {out}", markup=False, soft_wrap=True)


def _grasp_ranker(path: Path) -> Any:
    from affordgrasp.pipeline.ranking import load_grasp_ranker

    return load_grasp_ranker(path)


def _check_paths(*, cloud: Path | None, image: Path | None, scene: Path | None, batch: Path | None,
                 bag: Path | None, kb_path: Path | None, model: str, out: Path | None, out_bag: Path | None,
                 grasp_ranker: Path | None = None) -> None:
    """Before any work: no output names an input, and --out can be written (the views are not
    computed only to find that out at the end)."""
    inputs = {"--cloud": cloud, "--image": image, "--scene": scene, "--batch": batch, "--bag": bag, "--kb": kb_path,
              "--model": None if model in (SHIPPED, NO_MODEL) else Path(model), "--grasp-ranker": grasp_ranker}
    refuse_overwriting_inputs(inputs, {"--out": out, "--out-bag": out_bag}, replaced_whole=("--out-bag",))
    check_output_file(out)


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
    if payload.get("unsure"):
        console.print(explanation["summary"], markup=False, soft_wrap=True)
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


def _batch(spec: Any, run_on: Any, root: Path, out: Path | None, room: str | None, seed: int,
           json_output: bool) -> None:
    from affordgrasp.batch.jobs import predict_views

    with progress_bar() as progress:
        results = predict_views(root, spec, executor=run_on, room=room, seed=seed, progress=staged_progress(progress))
    lines, failed = [], []
    for result in results:
        name = result.item.view.rgb_path.name
        if result.error is None:
            lines.append(json.dumps(result.value, allow_nan=False))
        else:
            failed.append({"view": name, "error": result.error})
            warn(f"{name}: {result.error}")
    if not lines:
        raise DatasetError(f"expected at least one view of {root} to be predicted, got none ({len(failed)} failed)")
    if out is not None:  # every view that was predicted, whatever happened to the others
        text = "".join(line + "\n" for line in lines).encode()
        atomic_write_bytes(out, text)
    summary = {"views": len(results), "predicted": len(lines), "failed": failed,
               "out": None if out is None else str(out)}
    if json_output:
        print_json(summary)
    else:
        console.print(f"{len(lines)} of {len(results)} views predicted" + (f" -> {out}" if out else "")
                      + (f"; {len(failed)} failed (listed above)" if failed else ""), markup=False, soft_wrap=True)
    if failed:
        raise typer.Exit(EXIT_PARTIAL)


def _out_bag_version(out_bag: Path, ros: RosVersion | None, storage: Storage | None) -> int:
    """The ROS version of --out-bag: --ros, else told by its name (ROS 1 bags end in .bag)."""
    version = int(ros.value) if ros is not None else (1 if out_bag.suffix == ".bag" else 2)
    if version == 1 and storage is not None:
        raise InputError(f"expected --storage only for a ROS 2 --out-bag, got it with ROS 1 bag {out_bag.name}")
    return version


def _bag(pipeline: Any, bag: Path, *, cloud_topic: str, image_topic: str | None, out_bag: Path | None,
         ros_version: int | None, storage: str, room: str | None, viewpoint: np.ndarray, plane: Any,
         up: np.ndarray | None, seed: int, json_output: bool, moveit: bool = False) -> None:
    from affordgrasp.ros.bags import read_bag, write_result_bag
    from affordgrasp.perception.sources import check_room

    check_room(pipeline.kb.schema, room)  # once, before any message is read
    observations = read_bag(bag, cloud_topic=cloud_topic, image_topic=image_topic)
    tracker = pipeline.tracker(seed=seed)
    failed = []
    shown = 0

    def warn_skipped() -> None:
        nonlocal shown
        for skip in observations.skipped[shown:]:
            stamp = "" if skip.stamp_ns is None else f" (stamp {skip.stamp_ns} ns)"
            warn(f"skipped {skip.topic} message {skip.index}{stamp}: {skip.reason}")
        shown = len(observations.skipped)

    def predictions() -> Any:
        predicted = 0
        warn_skipped()
        for observation in observations:
            warn_skipped()
            try:
                # Consecutive messages show the same object: each starts from the previous result.
                result = tracker.update(observation.points_m, colors_rgb=observation.colors_rgb,
                                        image=observation.image, room=room, viewpoint=viewpoint,
                                        support_plane=plane, up=up, frame_id=observation.frame_id,
                                        name=f"{bag.name}:{observation.index}")
            except AffordGraspError as exc:
                failed.append(observation.index)
                warn(f"{cloud_topic} message {observation.index}: {exc}")
                continue
            predicted += 1
            _bag_line(observation, result, json_output)
            yield observation, result
        warn_skipped()
        if not predicted:
            raise CloudFormatError(f"{bag}: expected at least one message on {cloud_topic} to be predicted, got none "
                                   f"({observations.messages} messages, {len(failed)} failed, "
                                   f"{len(observations.skipped)} skipped)")

    if out_bag is None:
        predicted = sum(1 for _ in predictions())
    else:
        with writing(out_bag):
            predicted = write_result_bag(out_bag, predictions(), ros_version=ros_version, storage=storage,
                                         hand=pipeline.hand, moveit=moveit)
    cloud_skips = sum(s.topic == cloud_topic for s in observations.skipped)
    summary = (f"{predicted} of {observations.messages} messages predicted ({cloud_skips} skipped, {len(failed)} failed"
               + (f", {len(observations.skipped) - cloud_skips} images skipped" if image_topic else "") + ")"
               + (f" -> {out_bag}" if out_bag else "")
               + ("; each skipped or failed message is listed above" if observations.skipped or failed else ""))
    (err_console if json_output else console).print(summary, markup=False, soft_wrap=True)
    # As with --batch: the results of the other messages are written, and the exit code says that
    # some are missing (a skipped image leaves its cloud predicted without the image).
    if observations.skipped or failed:
        raise typer.Exit(EXIT_PARTIAL)


def _bag_line(observation: Any, result: Any, json_output: bool) -> None:
    """One line per predicted message: its JSON, or the best affordance and grasp."""
    if json_output:
        line = {"index": observation.index, "stamp_ns": observation.stamp_ns, "frame_id": observation.frame_id,
                "image_stamp_ns": observation.image_stamp_ns, **result.to_dict()}
        sys.stdout.write(json.dumps(jsonable(line), allow_nan=False) + "\n")
        sys.stdout.flush()
        return
    after = result.grasps.after
    best = result.prediction.affordances[0] if result.prediction.affordances else ("-", float("nan"))
    where = (" ".join(f"{v:.4f}" for v in after[0].pose.position_m) + " m") if after else "-"
    console.print(f"message {observation.index} (stamp {observation.stamp_ns} ns, frame {observation.frame_id}): "
                  f"{best[0]} {best[1]:.2f}{' (unsure)' if result.prediction.unsure else ''}, grasps {len(after)}, "
                  f"best at {where}", markup=False, soft_wrap=True)
