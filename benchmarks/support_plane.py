"""Support-plane benchmark: is a plane reported only when the object stands on it?

Two kinds of single views, each as a scene (the object and the table around it) and object only
(the same view masked to the object, as a segmentation front-end gives it):

- *Built-in*: every view of the built-in data set (``affordgrasp data build``: real object
  meshes, elevations 30, 45 and 60 degrees, every azimuth, Kinect depth noise). The scene is the
  view's crop (:meth:`BuiltinView.load_scene_cloud`: every pixel with a depth reading, the
  object's mask plus a margin of 8 pixels of table), the object-only cloud its masked points
  (:meth:`BuiltinView.load_cloud`); the true table is :meth:`BuiltinView.table_plane`.
- *Synthetic*: boxes, upright cylinders and trays (whose largest plane, object only, is a face:
  the box's top, the cylinder's cap, the tray's floor) and spheres, ray-cast by
  ``tests/preprocess/views.py`` with Kinect depth noise, at elevations 30-60 degrees, random
  azimuths, sizes of 8-20 cm and distances of 0.6-1.0 m.

Every cloud goes through :func:`affordgrasp.preprocess.preprocess` with the default options
(those of ``affordgrasp fit``; ``--options predict``: the whole pipeline's, which first thin the
cloud to 6000 points), camera at the origin. A reported plane is the true table when its
normal is within 3 degrees of the table's and it passes within 5 mm of the object's centre on the
table (the point under the object's centroid), the point a fit, slabs and clearance depend on.
The check's time is that of :func:`affordgrasp.preprocess.plane.support_evidence` on the cloud
and its true table (best of three runs); the plane step's time is the whole search
(:func:`~affordgrasp.preprocess.plane.find_support_plane`: RANSAC, refinement and check). Both
single-threaded.

Run from the repository root: ``python benchmarks/support_plane.py [--data DIR] [--every N]
[--synthetic N] [--seed S] [--options fit|predict]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the synthetic views live with the tests

from affordgrasp.datasets.builtin import load_builtin  # noqa: E402
from affordgrasp.geometry.plane import SupportPlane  # noqa: E402
from affordgrasp.pipeline.core import PipelineOptions  # noqa: E402
from affordgrasp.preprocess import PreprocessOptions, preprocess  # noqa: E402
from affordgrasp.preprocess.plane import find_support_plane, support_evidence  # noqa: E402
from tests.preprocess.views import SHAPES, object_view  # noqa: E402

MAX_ANGLE_DEG = 3.0
MAX_OFFSET_M = 0.005
OPTIONS = {
    "fit": PreprocessOptions(),  # `affordgrasp fit` and `grasp`
    "predict": PipelineOptions().preprocess,  # the whole pipeline: presampled to 6000 points first
}


@dataclass
class Case:
    """One cloud with its truth: the table, and the object's centre on it."""

    name: str
    points_m: np.ndarray
    table: SupportPlane
    contact_m: np.ndarray


@dataclass
class Tally:
    views: int = 0
    reported: int = 0
    true: int = 0
    angles_deg: list[float] = field(default_factory=list)
    offsets_m: list[float] = field(default_factory=list)
    check_s: list[float] = field(default_factory=list)
    step_s: list[float] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def builtin_cases(root: Path, every: int) -> Iterator[tuple[str, Case]]:
    dataset = load_builtin(root)
    for view in dataset.views[::every]:
        name = f"{view.object_name} e{view.elevation_deg:.0f} #{view.view_index}"
        table = view.table_plane()
        obj = view.load_cloud().points_m
        centroid = obj.mean(axis=0)
        contact = centroid - table.signed_distance(centroid[None])[0] * table.normal
        yield "built-in", Case(name, view.load_scene_cloud().points_m, table, contact)
        yield "built-in", Case(name, obj, table, contact)


def synthetic_cases(per_cell: int, seed: int) -> Iterator[tuple[str, Case]]:
    rng = np.random.default_rng(seed)
    for shape in SHAPES:
        for elevation in (30.0, 45.0, 60.0):
            for k in range(per_cell):
                view = object_view(rng, shape=shape, elevation_deg=elevation, azimuth_rad=rng.uniform(0, 2 * np.pi),
                                   distance_m=rng.uniform(0.6, 1.0), size_m=rng.uniform(0.08, 0.2))
                table = SupportPlane(view.normal, view.offset_m)
                name = f"{shape} e{elevation:.0f} #{k}"
                yield "synthetic", Case(name, view.points_m, table, view.contact_m)
                yield "synthetic", Case(name, view.object_only(), table, view.contact_m)


def run_case(case: Case, tally: Tally, options: PreprocessOptions, *, object_only: bool) -> None:
    tally.views += 1
    # The check's time is the best of three runs: on a shared machine, one run mostly measures the load.
    seconds = []
    for _ in range(3):
        start = time.perf_counter()
        support_evidence(case.points_m, case.table, np.zeros(3), options)
        seconds.append(time.perf_counter() - start)
    tally.check_s.append(min(seconds))
    start = time.perf_counter()
    find_support_plane(case.points_m, np.zeros(3), options, np.random.default_rng(0))
    tally.step_s.append(time.perf_counter() - start)
    result = preprocess(case.points_m, options=options, rng=np.random.default_rng(0))
    step = next(s for s in result.steps if s.name == "support_plane")
    plane = result.support_plane
    if plane is None:
        if not object_only:
            tally.notes.append(f"{case.name}: {step.detail}")
        return
    tally.reported += 1
    angle = float(np.degrees(np.arccos(np.clip(plane.normal @ case.table.normal, -1.0, 1.0))))
    offset = float(abs(plane.signed_distance(case.contact_m[None])[0]))
    tally.angles_deg.append(angle)
    tally.offsets_m.append(offset)
    true = angle <= MAX_ANGLE_DEG and offset <= MAX_OFFSET_M
    tally.true += true
    if object_only or not true:
        tally.notes.append(f"{case.name}: plane {angle:.1f} deg and {offset * 1e3:.1f} mm off the table "
                           f"({step.detail})")


def _fmt(values: list[float], scale: float, digits: int = 2) -> str:
    if not values:
        return "-"
    return f"{np.median(values) * scale:.{digits}f} / {np.max(values) * scale:.{digits}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=Path("affordgrasp-data/builtin"), help="built-in data set")
    parser.add_argument("--every", type=int, default=1, help="every N-th built-in view (1 = all)")
    parser.add_argument("--synthetic", type=int, default=10, help="synthetic views per shape and elevation")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--show", type=int, default=10, help="misses and false planes listed per row")
    parser.add_argument("--options", choices=sorted(OPTIONS), default="fit",
                        help="pre-processing options: those of `fit` (default) or of `predict`")
    args = parser.parse_args()

    tallies: dict[tuple[str, str], Tally] = {}
    sources = [synthetic_cases(args.synthetic, args.seed)]
    if args.data.exists():
        sources.insert(0, builtin_cases(args.data, args.every))
    else:
        Console(stderr=True).print(f"no built-in data set at {args.data}: synthetic views only")
    for source in sources:
        for index, (kind, case) in enumerate(source):
            cloud = "scene" if index % 2 == 0 else "object only"
            run_case(case, tallies.setdefault((kind, cloud), Tally()), OPTIONS[args.options],
                     object_only=index % 2 == 1)

    table = Table(title=f"support plane, the options of `{args.options}` (true: within {MAX_ANGLE_DEG:g} deg and "
                        f"{MAX_OFFSET_M * 1e3:g} mm at the object)")
    for column in ("views", "cloud", "n", "plane reported", "true table", "angle deg med / max",
                   "offset mm med / max", "check ms med", "plane step ms med"):
        table.add_column(column, justify="right")
    for (kind, cloud), tally in tallies.items():
        table.add_row(kind, cloud, str(tally.views), f"{100 * tally.reported / tally.views:.1f} %",
                      f"{100 * tally.true / tally.views:.1f} %", _fmt(tally.angles_deg, 1.0),
                      _fmt(tally.offsets_m, 1e3, 1), f"{1e3 * np.median(tally.check_s):.2f}",
                      f"{1e3 * np.median(tally.step_s):.1f}")
    console = Console(width=160)
    console.print(table)
    for (kind, cloud), tally in tallies.items():
        if tally.notes:
            what = "planes reported" if cloud == "object only" else "tables missed or wrong"
            console.print(f"[bold]{kind}, {cloud}[/]: {len(tally.notes)} {what}")
            for note in tally.notes[: args.show]:
                console.print(f"  {note}")

if __name__ == "__main__":
    main()
