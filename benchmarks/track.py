"""Tracking one object through a camera sequence: time per frame, agreement with a cold fit, and
re-detection when the object changes.

The sequence is rendered with the built-in data set's renderer (PyBullet, the Kinect v1
intrinsics at 1.4 times the resolution, as ``benchmarks/predict.py``; its depth-noise model)
from a camera that starts on the data set's 45-degree view of a built-in object and then moves,
each frame, by a random 1-5 mm translation and a random 0.5-2 degree rotation (about a random
axis, or back towards the object once it is more than 5 degrees off the optical axis). Each
frame's input is what ``benchmarks/predict.py`` gives ``Pipeline.predict``: the whole crop
around the object (the object and the table), its RGB crop and the room.

Figures:

* the median (and 90th percentile) time per frame of ``Tracker.update``, one thread, against
  ``Pipeline.predict`` on the same frames (every ``--cold-every``-th frame, the baseline);
* the volumetric IoU of the tracked model with a cold fit of the same frame (same pre-processed
  cloud) on every ``--iou-every``-th frame, and, for scale, the IoU of two cold fits of that
  frame with different seeds (every ``--cold-every``-th frame). A cold fit draws random
  subsets (of the points, of the free space), so two cold fits of one cloud differ by a few
  percent of IoU, and so does any model compared with one of them. Hence also a *reference*
  on every ``--ref-every``-th frame: the medoid of ``--ref-fits`` cold fits with other seeds
  (the one with the highest summed IoU with the others), against which both the tracked model
  and a plain cold fit of the frame are scored. More iterations, EM rounds or points per cold
  fit do not make it more repeatable: the fits then spread further along the unseen depth of
  a single view;
* a calibration measured in the run (``python -m timeit "sum(range(1000000))"``'s best of 5,
  before, half-way and after the sequence) and the median time scaled to the 28 ms the
  benchmarks' machine reads when quiet; the same in CPU time (the process's, all threads:
  what one core has to do), scaled by the calibration loop's own CPU time;
* a second sequence that shows one object, then another from the same camera path
  (``--switch-object``): the frames after the switch until a cold fit re-detects it.

Run: ``python benchmarks/track.py [--object coffee_mug] [--frames 300] [--switch-object ceramic_bowl]``
(``--cache DIR`` keeps the rendered frames for the next run with the same settings).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import pickle  # noqa: E402
import time  # noqa: E402
import timeit  # noqa: E402
from pathlib import Path  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from affordgrasp.datasets._assets import catalogue  # noqa: E402
from affordgrasp.datasets._render import KINECT_V1, DepthNoiseModel, TabletopScene, viewing_distance_m  # noqa: E402
from affordgrasp.datasets.annotations import builtin_knowledge_base  # noqa: E402
from affordgrasp.evaluation.synthetic import volumetric_iou  # noqa: E402
from affordgrasp.geometry.camera import backproject, look_at_cam2table  # noqa: E402
from affordgrasp.geometry.fitting import fit_superquadric  # noqa: E402
from affordgrasp.perception.backbone import EfficientNetLite0  # noqa: E402
from affordgrasp.pipeline.core import Pipeline  # noqa: E402


@dataclass(frozen=True)
class Frame:
    points_m: NDArray[np.float64]  # camera frame, the whole crop (object and table)
    colors_rgb: NDArray[np.uint8]
    rgb: NDArray[np.uint8]  # the crop
    object_name: str


def camera_path(start: NDArray[np.float64], target_table: NDArray[np.float64], frames: int,
                rng: np.random.Generator) -> list[NDArray[np.float64]]:
    """``frames`` cam2table poses (OpenCV axes): random 1-5 mm, 0.5-2 degree steps that keep the
    object near the optical axis and the camera near its starting distance."""
    poses = [start.copy()]
    distance0 = float(np.linalg.norm(target_table - start[:3, 3]))
    for _ in range(frames - 1):
        pose = poses[-1]
        towards = pose[:3, :3].T @ (target_table - pose[:3, 3])  # the object, camera frame
        towards /= np.linalg.norm(towards)
        off_axis = math.acos(float(np.clip(towards[2], -1.0, 1.0)))
        angle = math.radians(rng.uniform(0.5, 2.0))
        if off_axis > math.radians(5.0):  # turn back towards the object
            axis = np.cross([0.0, 0.0, 1.0], towards)
        else:
            axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        step_rotation = Rotation.from_rotvec(angle * axis).as_matrix()
        direction = rng.normal(size=3)
        distance = float(np.linalg.norm(target_table - pose[:3, 3]))
        if abs(distance - distance0) > 0.05:  # back towards the starting distance
            direction = np.sign(distance - distance0) * towards
        direction /= np.linalg.norm(direction)
        step = np.eye(4)
        step[:3, :3] = step_rotation
        step[:3, 3] = rng.uniform(0.001, 0.005) * direction
        poses.append(pose @ step)
    return poses


def render_sequence(names: list[str], frames_each: list[int], seed: int, scale: float = 1.4) -> list[Frame]:
    """Frames of each named object in turn, along one continuous camera path."""
    rng = np.random.default_rng(seed)
    intrinsics = KINECT_V1.scaled(scale)
    noise = DepthNoiseModel()
    assets = {a.name: a for a in catalogue()}
    out: list[Frame] = []
    with TabletopScene() as scene:
        settings = scene.settings
        path = None
        for name, count in zip(names, frames_each, strict=True):
            placed = scene.place(assets[name])
            try:
                if path is None:
                    distance = viewing_distance_m(placed.radius_m, KINECT_V1, settings=settings)
                    start = look_at_cam2table(placed.centre_table, distance, math.radians(45.0), math.radians(30.0))
                    path = camera_path(start, placed.centre_table, sum(frames_each), rng)
                for cam2table in path[len(out): len(out) + count]:
                    image = scene.render(placed, cam2table, intrinsics)
                    rows, cols = np.nonzero(image.object_mask)
                    margin = settings.crop_margin_px
                    u0, v0 = max(int(cols.min()) - margin, 0), max(int(rows.min()) - margin, 0)
                    u1 = min(int(cols.max()) + margin + 1, intrinsics.width)
                    v1 = min(int(rows.max()) + margin + 1, intrinsics.height)
                    crop = intrinsics.cropped(u0, v0, u1 - u0, v1 - v0)
                    depth = noise.measure(image.depth_m[v0:v1, u0:u1], crop, rng=rng)
                    rgb = np.ascontiguousarray(image.rgb[v0:v1, u0:u1])
                    points = backproject(depth, np.ones(depth.shape, dtype=bool), crop)
                    out.append(Frame(points, np.ascontiguousarray(rgb[depth > 0]), rgb, name))
            finally:
                scene.remove(placed)
    return out


QUIET_CALIBRATION_MS = 28.0  # benchmarks/README.md, machine B: 27-29 ms


def calibration_ms() -> tuple[float, float]:
    """``python -m timeit "sum(range(1000000))"``'s figure (best of 5 runs of 10 loops, ms per
    loop) and the median CPU time of one loop, ms."""
    wall = 1e3 * min(timeit.repeat("sum(range(1000000))", number=10, repeat=5)) / 10
    cpu = []
    for _ in range(10):
        start = time.process_time()
        sum(range(1000000))
        cpu.append(time.process_time() - start)
    return wall, 1e3 * float(np.median(cpu))


def reference_fit(fitted, options, seed: int, n_fits: int):
    """The medoid of ``n_fits`` cold fits of the frame's pre-processed cloud (other seeds)."""
    fits = [fit_superquadric(fitted.points_m, fitted.viewpoint_m, fitted.support_plane, options=options,
                             rng=np.random.default_rng(seed + 100_000 * (j + 1))) for j in range(n_fits)]
    agreement = [sum(volumetric_iou(a, b, np.random.default_rng(0)) for b in fits if b is not a) for a in fits]
    return fits[int(np.argmax(agreement))]


def rendered(names: list[str], frames_each: list[int], seed: int, cache: Path | None) -> list[Frame]:
    """:func:`render_sequence`, kept in ``cache`` (a folder) when one is given."""
    if cache is None:
        return render_sequence(names, frames_each, seed)
    path = cache / f"track-{'-'.join(names)}-{'-'.join(map(str, frames_each))}-{seed}.pkl"
    if path.exists():
        with path.open("rb") as stream:
            return pickle.load(stream)
    frames = render_sequence(names, frames_each, seed)
    cache.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as stream:
        pickle.dump(frames, stream)
    return frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--object", default="coffee_mug")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--switch-object", default="ceramic_bowl")
    parser.add_argument("--switch-frames", type=int, default=40, help="frames of the switching sequence")
    parser.add_argument("--cold-every", type=int, default=10, help="time Pipeline.predict on every k-th frame")
    parser.add_argument("--iou-every", type=int, default=3, help="compare with a cold fit on every k-th frame")
    parser.add_argument("--ref-every", type=int, default=6, help="compare with a reference fit on every k-th frame")
    parser.add_argument("--ref-fits", type=int, default=5, help="cold fits whose medoid is the reference")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache", type=Path, default=None, help="folder keeping the rendered frames")
    args = parser.parse_args()

    clock = time.perf_counter()
    frames = rendered([args.object], [args.frames], args.seed, args.cache)
    half = args.switch_frames // 2
    switching = rendered([args.object, args.switch_object], [half, args.switch_frames - half], args.seed + 1,
                         args.cache)
    print(f"rendered {len(frames) + len(switching)} frames in {time.perf_counter() - clock:.0f} s; "
          f"median {int(np.median([len(f.points_m) for f in frames]))} points per frame")

    pipeline = Pipeline(builtin_knowledge_base(), backbone=EfficientNetLite0(num_threads=1))
    common = {"room": "kitchen", "viewpoint": np.zeros(3), "frame_id": "camera"}
    tracker = pipeline.tracker(seed=args.seed)
    for frame in frames[:3]:  # warm-up: the runtime graph, the caches
        pipeline.predict(frame.points_m, colors_rgb=frame.colors_rgb, image=frame.rgb, **common)
        tracker.update(frame.points_m, colors_rgb=frame.colors_rgb, image=frame.rgb, **common)
    tracker.reset()

    calibrations = [calibration_ms()]
    track_s, track_cpu_s, paths, reused, ious, floor, followed = [], [], [], [], [], [], []
    ref_tracked, ref_cold = [], []
    predict_s, predict_cpu_s = [], []
    stages: dict[str, list[float]] = {}
    for k, frame in enumerate(frames):
        start, cpu = time.perf_counter(), time.process_time()
        result = tracker.update(frame.points_m, colors_rgb=frame.colors_rgb, image=frame.rgb, **common)
        track_s.append(time.perf_counter() - start)
        track_cpu_s.append(time.process_time() - cpu)
        for stage, seconds in result.timings_s.items():
            stages.setdefault(stage, []).append(seconds)
        paths.append(result.tracking.path)
        reused.append(result.tracking.reused)
        plane_step = [s for s in result.fitted.preprocessed.steps if s.name == "support_plane"]
        followed.append(bool(plane_step) and "plane followed" in plane_step[0].detail)
        if k == len(frames) // 2:
            calibrations.append(calibration_ms())
        if k % args.cold_every == 0:
            start, cpu = time.perf_counter(), time.process_time()
            pipeline.predict(frame.points_m, colors_rgb=frame.colors_rgb, image=frame.rgb,
                             rng=np.random.default_rng(k), **common)
            predict_s.append(time.perf_counter() - start)
            predict_cpu_s.append(time.process_time() - cpu)
        fitted = result.fitted
        options = pipeline.options.fit
        if k % args.ref_every == 0 and k > 0:  # frame 0 is a cold fit itself
            reference = reference_fit(fitted, options, k, args.ref_fits)
            ref_tracked.append(volumetric_iou(fitted.superquadric, reference, np.random.default_rng(0)))
            plain = fit_superquadric(fitted.points_m, fitted.viewpoint_m, fitted.support_plane, options=options,
                                     rng=np.random.default_rng(k + 20_000))
            ref_cold.append(volumetric_iou(plain, reference, np.random.default_rng(0)))
        if k % args.iou_every:
            continue
        cold = fit_superquadric(fitted.points_m, fitted.viewpoint_m, fitted.support_plane, options=options,
                                rng=np.random.default_rng(k))
        ious.append(volumetric_iou(fitted.superquadric, cold, np.random.default_rng(0)))
        if k % args.cold_every == 0:
            other = fit_superquadric(fitted.points_m, fitted.viewpoint_m, fitted.support_plane, options=options,
                                     rng=np.random.default_rng(k + 10_000))
            floor.append(volumetric_iou(other, cold, np.random.default_rng(0)))

    calibrations.append(calibration_ms())
    calibration, calibration_cpu = (float(np.median(c)) for c in zip(*calibrations, strict=True))
    track_ms = 1e3 * np.array(track_s)
    warm = np.array([p == "warm" for p in paths])
    carried = np.array(["regions" in r for r in reused])
    print(f"\n{args.object}, {len(frames)} frames, one thread")
    print(f"calibration         {', '.join(f'{c[0]:.1f}' for c in calibrations)} ms (timeit, before, half-way, after); "
          f"CPU {calibration_cpu:.1f} ms a loop")
    print(f"Tracker.update      median {np.median(track_ms):6.1f} ms, 90th percentile {np.percentile(track_ms, 90):6.1f} ms")
    print(f"  scaled to a {QUIET_CALIBRATION_MS:g} ms calibration: wall {np.median(track_ms) * QUIET_CALIBRATION_MS / calibration:.1f} ms, "
          f"CPU {1e3 * np.median(track_cpu_s) * QUIET_CALIBRATION_MS / calibration_cpu:.1f} ms")
    print(f"  support plane followed from the frame before on {int(np.sum(followed))} frames, searched on "
          f"{len(followed) - int(np.sum(followed))}")
    print(f"  warm frames       {warm.sum()} (median {np.median(track_ms[warm]):.1f} ms); "
          f"grasps carried on {carried.sum()} (median {np.median(track_ms[carried]):.1f} ms)"
          if carried.any() else f"  warm frames       {warm.sum()}")
    print(f"  CPU time          median {1e3 * np.median(track_cpu_s):6.1f} ms")
    print("  stages (median ms): " + ", ".join(f"{k} {1e3 * np.median(v):.1f}" for k, v in stages.items()))
    print(f"Pipeline.predict    median {1e3 * np.median(predict_s):6.1f} ms, CPU {1e3 * np.median(predict_cpu_s):.1f} ms "
          f"(every {args.cold_every}th frame)")
    print(f"IoU tracked vs cold fit of the frame ({len(ious)} frames): median {np.median(ious):.3f}, 10th percentile "
          f"{np.percentile(ious, 10):.3f}; two cold fits (other seeds, {len(floor)} frames): median "
          f"{np.median(floor):.3f}")
    if ref_tracked:
        print(f"IoU with the reference (medoid of {args.ref_fits} cold fits, {len(ref_tracked)} frames): tracked median "
              f"{np.median(ref_tracked):.3f} (10th percentile {np.percentile(ref_tracked, 10):.3f}); a cold fit of the "
              f"frame median {np.median(ref_cold):.3f} (10th percentile {np.percentile(ref_cold, 10):.3f})")
    print(f"  Tracker.update / Pipeline.predict: wall {np.median(track_ms) / (1e3 * np.median(predict_s)):.3f}, "
          f"CPU {np.median(track_cpu_s) / np.median(predict_cpu_s):.3f}")

    tracker.reset()
    switch_at = half
    redetected = None
    for k, frame in enumerate(switching):
        result = tracker.update(frame.points_m, colors_rgb=frame.colors_rgb, image=frame.rgb, **common)
        if k >= switch_at and redetected is None and result.tracking.path == "cold":
            redetected = k - switch_at
            print(f"\nswitch {args.object} -> {args.switch_object} at frame {switch_at}: cold fit on frame {k} "
                  f"({redetected} frames after the switch): {result.tracking.reason}")
    if redetected is None:
        print(f"\nswitch {args.object} -> {args.switch_object}: never re-detected")


if __name__ == "__main__":
    main()
