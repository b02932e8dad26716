"""End-to-end latency of ``Pipeline.predict`` on one 20k-point cloud with its RGB crop.

The cloud is the whole depth crop of a built-in-style view of the coffee mug, the mug and the
table around it, rendered at 1.4 times the camera resolution (about 20,000 points), as a robot's
camera sees the object's box: the pipeline finds the table and removes it. The crop goes
through EfficientNet-Lite0; the room is named.
Everything runs on one CPU thread (torch and BLAS). After ``--warmup`` runs, ``--runs`` runs
are timed; the table gives the median time per stage and in total.

Baseline, measured in the same run: the same pipeline with the library's general-purpose
pre-processing (a 20,000-point budget and 10,000 RANSAC scoring points) instead of the
pipeline's (4,000 points, 2,000 scorers).

Both are also timed with ``concurrent_features=False`` (the crop's features after the fit,
not beside it): on one core the two orders cost the same; a second core runs the backbone
beside the pre-processing and fit.

``--scaling``: time and peak memory of ``Pipeline.predict`` against the cloud's size, from 1,000
to 2,000,000 points. Each size runs in a fresh process (its peak resident memory is that of the
whole process: interpreter, models and run); clouds smaller than the crop are random subsets of
it, larger ones are copies of it with 0.5 mm Gaussian jitter, so the object and the table keep
their shapes at every size. The stages after the point budget (fit, candidates, cues,
perception, regions) should not grow with the input; the pre-processing should grow linearly.
The CPU column is the process's CPU time per run (the backbone thread's included), which a
loaded machine inflates less than wall time. "models MB" is the peak before the timed runs.

Run: ``python benchmarks/predict.py [--runs 30] [--warmup 3]``, or
``python benchmarks/predict.py --scaling [--runs 5]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

# One thread for numpy's BLAS too; set before numpy loads.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from affordgrasp.datasets.annotations import builtin_knowledge_base  # noqa: E402
from affordgrasp.datasets.builtin import build_builtin  # noqa: E402
from affordgrasp.preprocess import PreprocessOptions  # noqa: E402
from affordgrasp.perception.backbone import EfficientNetLite0  # noqa: E402
from affordgrasp.pipeline.core import Pipeline, PipelineOptions  # noqa: E402


SIZES = (1_000, 2_000, 5_000, 10_000, 20_000, 50_000, 100_000, 200_000, 500_000, 1_000_000, 2_000_000)


def _median_timings(pipeline: Pipeline, view, runs: int, warmup: int) -> dict[str, float]:
    cloud = view.load_scene_cloud()
    return _timings(pipeline, cloud.points_m, cloud.colors_rgb, view.load_rgb(), runs, warmup)


def _timings(pipeline: Pipeline, points: np.ndarray, colors: np.ndarray, rgb: np.ndarray, runs: int,
             warmup: int) -> dict[str, float]:
    samples = []
    for k in range(warmup + runs):
        result = pipeline.predict(points, colors_rgb=colors, image=rgb, room="kitchen",
                                  viewpoint=np.zeros(3), frame_id="camera", rng=np.random.default_rng(k))
        if k >= warmup:
            samples.append(result.timings_s)
    return {key: float(np.median([s[key] for s in samples])) for key in samples[0]}


def _resized(points: np.ndarray, colors: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points of the crop: a random subset, or copies jittered by 0.5 mm."""
    if n <= len(points):
        keep = rng.choice(len(points), n, replace=False)
        return points[keep], colors[keep]
    index = np.resize(np.arange(len(points)), n)
    return points[index] + rng.normal(scale=0.0005, size=(n, 3)), colors[index]


def _one_size(crop_file: str, n: int, runs: int) -> None:
    """Child process of ``--scaling``: one size, a JSON line on stdout."""
    data = np.load(crop_file)
    points, colors = _resized(data["points"], data["colors"], n, np.random.default_rng(n))
    del data
    pipeline = Pipeline(builtin_knowledge_base(), backbone=EfficientNetLite0(num_threads=1))
    _timings(pipeline, points[:2000], colors[:2000], np.ascontiguousarray(np.load(crop_file)["rgb"]), 1, 0)
    before_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rgb = np.load(crop_file)["rgb"]
    start, cpu = time.perf_counter(), time.process_time()
    timings = _timings(pipeline, points, colors, rgb, runs, 0)
    wall, cpu = (time.perf_counter() - start) / runs, (time.process_time() - cpu) / runs
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"n": n, "timings_s": timings, "wall_s": wall, "cpu_s": cpu, "peak_mb": peak_mb,
                      "before_mb": before_mb}))


def _scaling(runs: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        dataset = build_builtin(tmp, views=1, elevations_deg=(45.0,), objects=["coffee_mug"], resolution_scale=1.4,
                                seed=0)
        view = dataset.views[0]
        cloud = view.load_scene_cloud()
        crop_file = os.path.join(tmp, "crop.npz")
        np.savez(crop_file, points=cloud.points_m, colors=cloud.colors_rgb, rgb=view.load_rgb())
        print(f"predict against cloud size (the mug's {len(cloud.points_m)}-point crop resized), one thread, "
              f"median of {runs} runs per size, each size in a fresh process")
        print(f"{'points':>10} {'total ms':>9} {'preproc ms':>10} {'after ms':>9} {'CPU ms':>8} {'peak MB':>8} "
              f"{'models MB':>9}")
        for n in SIZES:
            out = subprocess.run([sys.executable, __file__, "--one-size", str(n), "--crop", crop_file,
                                  "--runs", str(runs)], capture_output=True, text=True, check=True)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            t = row["timings_s"]
            after = t["total"] - t["preprocess"]
            print(f"{n:>10} {1e3 * t['total']:9.1f} {1e3 * t['preprocess']:10.1f} {1e3 * after:9.1f} "
                  f"{1e3 * row['cpu_s']:8.1f} {row['peak_mb']:8.0f} {row['before_mb']:9.0f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--scaling", action="store_true", help="time and peak memory against the cloud's size")
    parser.add_argument("--one-size", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--crop", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one_size is not None:
        _one_size(args.crop, args.one_size, args.runs)
        return
    if args.scaling:
        _scaling(args.runs)
        return

    with tempfile.TemporaryDirectory() as tmp:
        dataset = build_builtin(tmp, views=1, elevations_deg=(45.0,), objects=["coffee_mug"], resolution_scale=1.4,
                                seed=0)
        view = dataset.views[0]
        kb = builtin_knowledge_base()
        backbone = EfficientNetLite0(num_threads=1)
        ours = _median_timings(Pipeline(kb, backbone=backbone), view, args.runs, args.warmup)
        baseline_options = dataclasses.replace(PipelineOptions(), preprocess=PreprocessOptions())
        base = _median_timings(Pipeline(kb, backbone=backbone, options=baseline_options), view, args.runs, args.warmup)
        serial_options = dataclasses.replace(PipelineOptions(), concurrent_features=False)
        serial = _median_timings(Pipeline(kb, backbone=backbone, options=serial_options), view, args.runs, args.warmup)
        n_points = len(view.load_scene_cloud().points_m)

    print(f"predict on {n_points} points + a {view.intrinsics.width}x{view.intrinsics.height} crop, one thread, "
          f"median of {args.runs} runs after {args.warmup} warm-up runs")
    print(f"{'stage':<12} {'ours ms':>9} {'baseline ms':>12} {'ratio':>7} {'serial ms':>10}")
    for key in ours:
        ratio = base[key] / ours[key] if ours[key] > 0 else float("nan")
        print(f"{key:<12} {1e3 * ours[key]:9.1f} {1e3 * base[key]:12.1f} {ratio:7.2f} {1e3 * serial[key]:10.1f}")


if __name__ == "__main__":
    main()
