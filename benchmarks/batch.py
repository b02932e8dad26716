"""Throughput of batch prediction on the local, process-pool and Ray executors.

A small built-in data set (``--objects`` objects x ``--views`` azimuths at 45 degrees of
elevation, full camera resolution) is rendered in a temporary folder, then every view goes
through :func:`affordgrasp.batch.predict_view` as :func:`~affordgrasp.batch.predict_views`
sends it (a :class:`~affordgrasp.batch.PipelineSpec` built once per worker, the built-in
knowledge base, the room named) on the local executor (the baseline, one thread) and on the
process and Ray executors with 1 and 2 workers (one thread each). Each run starts its own
workers, so its wall time includes starting them and building one pipeline per worker (torch
import, knowledge base). A local Ray instance with 2 CPUs is started once beforehand and is
not timed.

Columns: ``used`` = the worker processes that ran views; ``wall s`` for the whole batch;
``views/s`` = views / wall time; ``steady/s`` = the rate once every worker has finished its
first view (``(n - w) / (t_n - t_w)``, with ``t_k`` the time the ``k``-th view finished and
``w`` the workers), which leaves out start-up; ratios are against the same executor with 1
worker; ``peak MB`` = the largest peak resident set over the workers (``VmHWM`` read from
``/proc/self/status`` inside each worker after each view). The runs' results are compared
with the timings removed.

Run: ``python benchmarks/batch.py [--objects 6] [--views 4] [--no-ray]``.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

# One thread for BLAS and torch in this process (the local baseline); workers limit their own.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

from affordgrasp.batch.jobs import PipelineSpec, ViewItem, predict_view, predict_views  # noqa: E402
from affordgrasp.datasets.builtin import build_builtin, load_builtin  # noqa: E402
from affordgrasp.batch.executors import Executor, LocalExecutor, ProcessExecutor, RayExecutor  # noqa: E402
from affordgrasp.pipeline.core import Pipeline  # noqa: E402

OBJECTS = ("coffee_mug", "soccer_ball", "jenga_block", "lemon", "ketchup_bottle", "cereal_box", "rubber_duck",
           "soda_can", "book", "bread")
ROOM = "kitchen"
TIMING_KEYS = ("timings_s", "time_s")


def _without_timings(value: object) -> object:
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def _peak_rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("expected VmHWM in /proc/self/status, got none")


def render(root: Path, objects: list[str], views: int) -> int:
    """Build the data set (in a child process, so that this one's peak memory is the pipeline's)."""
    return len(build_builtin(root, views=views, elevations_deg=(45.0,), objects=objects, seed=0).views)


def measured_view(pipeline: Pipeline, item: ViewItem) -> tuple[int, float, str]:
    """The worker's pid, its peak memory after the view, and a digest of the view's result."""
    value = predict_view(pipeline, item, room=ROOM, seed=0)
    digest = hashlib.sha256(json.dumps(_without_timings(value), sort_keys=True).encode()).hexdigest()
    return os.getpid(), _peak_rss_mb(), digest


@dataclass(frozen=True)
class Run:
    wall_s: float
    rate: float
    steady: float
    peak_mb: float
    processes: int
    digests: tuple[str, ...]


def _measure(executor: Executor, root: Path, spec: PipelineSpec, workers: int) -> Run:
    items = [ViewItem(i, v) for i, v in enumerate(load_builtin(root).views)]
    finished: list[float] = []
    start = time.perf_counter()
    results = executor.map(measured_view, items, setup=spec,
                           progress=lambda stage, done, total: finished.append(time.perf_counter() - start))
    wall = time.perf_counter() - start
    failed = [r.error for r in results if not r.ok]
    if failed:
        raise RuntimeError(f"expected every view predicted, got {len(failed)} failures: {failed[0]}")
    n = len(items)
    steady = (n - workers) / (finished[-1] - finished[workers - 1])
    peaks: dict[int, float] = {}
    for pid, peak, _ in (r.value for r in results):
        peaks[pid] = max(peak, peaks.get(pid, 0.0))
    return Run(wall, n / wall, steady, max(peaks.values()), len(peaks), tuple(r.value[2] for r in results))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=6, help=f"objects to render (at most {len(OBJECTS)})")
    parser.add_argument("--views", type=int, default=4, help="azimuths per object")
    parser.add_argument("--no-ray", action="store_true", help="skip the Ray executor")
    args = parser.parse_args()

    runs: list[tuple[str, int, Executor]] = [("local", 1, LocalExecutor())]
    runs += [("process", w, ProcessExecutor(w)) for w in (1, 2)]
    if not args.no_ray:
        import ray

        ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", _node_ip_address="127.0.0.1")
        runs += [("ray", w, RayExecutor(num_cpus=w)) for w in (1, 2)]

    spec = PipelineSpec()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "builtin"
        objects = list(OBJECTS[:args.objects])
        (rendered,) = ProcessExecutor(1).map(functools.partial(render, objects=objects, views=args.views), [root])
        if not rendered.ok:
            raise RuntimeError(f"expected the data set rendered, got {rendered.error}")
        dataset = load_builtin(root)
        n_points = sum(v.n_points for v in dataset.views) / len(dataset.views)
        # A warm-up in a child process: the first run would otherwise also pay for a cold disk cache.
        predict_views(root, spec, executor=ProcessExecutor(1), room=ROOM)
        measured = {(name, w): _measure(executor, root, spec, w) for name, w, executor in runs}

    print(f"batch predict over {len(dataset.views)} views ({args.objects} objects x {args.views}), "
          f"{n_points:.0f} points per cloud on average, room named, {os.cpu_count()} CPUs")
    print(f"{'executor':<9} {'workers':>7} {'used':>5} {'wall s':>7} {'views/s':>8} {'ratio':>6} {'steady/s':>9} "
          f"{'ratio':>6} {'peak MB':>8}")
    for (name, w), m in measured.items():
        one = measured[(name, 1)]
        print(f"{name:<9} {w:>7} {m.processes:>5} {m.wall_s:7.2f} {m.rate:8.2f} {m.rate / one.rate:6.2f} "
              f"{m.steady:9.2f} {m.steady / one.steady:6.2f} {m.peak_mb:8.0f}")
    digests = {m.digests for m in measured.values()}
    print("results identical across runs (timings removed):", "yes" if len(digests) == 1 else "NO")


if __name__ == "__main__":
    main()
