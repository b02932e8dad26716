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

Run: ``python benchmarks/predict.py [--runs 30] [--warmup 3]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile

# One thread for numpy's BLAS too; set before numpy loads.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from affordgrasp.datasets.annotations import builtin_knowledge_base  # noqa: E402
from affordgrasp.datasets.builtin import build_builtin  # noqa: E402
from affordgrasp.preprocess import PreprocessOptions  # noqa: E402
from affordgrasp.perception.backbone import EfficientNetLite0  # noqa: E402
from affordgrasp.pipeline.core import Pipeline, PipelineOptions  # noqa: E402


def _median_timings(pipeline: Pipeline, view, runs: int, warmup: int) -> dict[str, float]:
    cloud = view.load_scene_cloud()
    rgb = view.load_rgb()
    samples = []
    for k in range(warmup + runs):
        result = pipeline.predict(cloud.points_m, colors_rgb=cloud.colors_rgb, image=rgb, room="kitchen",
                                  viewpoint=np.zeros(3), frame_id="camera", rng=np.random.default_rng(k))
        if k >= warmup:
            samples.append(result.timings_s)
    return {key: float(np.median([s[key] for s in samples])) for key in samples[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=3)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        dataset = build_builtin(tmp, views=1, elevations_deg=(45.0,), objects=["coffee_mug"], resolution_scale=1.4,
                                seed=0)
        view = dataset.views[0]
        kb = builtin_knowledge_base()
        backbone = EfficientNetLite0(num_threads=1)
        ours = _median_timings(Pipeline(kb, backbone=backbone), view, args.runs, args.warmup)
        baseline_options = dataclasses.replace(PipelineOptions(), preprocess=PreprocessOptions())
        base = _median_timings(Pipeline(kb, backbone=backbone, options=baseline_options), view, args.runs, args.warmup)
        n_points = len(view.load_scene_cloud().points_m)

    print(f"predict on {n_points} points + a {view.intrinsics.width}x{view.intrinsics.height} crop, one thread, "
          f"median of {args.runs} runs after {args.warmup} warm-up runs")
    print(f"{'stage':<12} {'ours ms':>9} {'baseline ms':>12} {'ratio':>7}")
    for key in ours:
        ratio = base[key] / ours[key] if ours[key] > 0 else float("nan")
        print(f"{key:<12} {1e3 * ours[key]:9.1f} {1e3 * base[key]:12.1f} {ratio:7.2f}")


if __name__ == "__main__":
    main()
