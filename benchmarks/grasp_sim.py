"""Grasp success in PyBullet on the built-in data set's views (Franka hand, DIRECT mode, CPU).

For every view of the held-out objects (``--split test``; ``--every N`` keeps every N-th view
of each object, a seeded subset when the whole set takes too long): the pipeline's top-k
grasps after and before the affordance constraint, the random, density-along-the-camera and
antipodal baselines and the centred diagnostic, each executed in PyBullet
(:mod:`affordgrasp.evaluation.sim`). Prints the tables and the time per view and per grasp
with the machine's calibration (``sum(range(1000000))``), and writes the tables, the figure and
the JSON to ``--out``.

Run: ``nice -n 10 python benchmarks/grasp_sim.py [--every 1] [--top-k 5] [--seed 0] [--out DIR]``;
``--methods`` and ``--tolerance-mm`` (the approach's allowed penetration) for sensitivity runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import timeit
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from affordgrasp.datasets.builtin import DEFAULT_DIR, load_builtin  # noqa: E402
from affordgrasp.evaluation.sim.baselines import METHODS  # noqa: E402
from affordgrasp.evaluation.sim.execute import SimOptions  # noqa: E402
from affordgrasp.evaluation.sim.results import (  # noqa: E402
    container_table,
    feasibility_table,
    group_table,
    part_table,
    scores_table,
    summary,
    write_sim_outputs,
)
from affordgrasp.evaluation.sim.run import SimEvaluationOptions, evaluate_views, select_views  # noqa: E402
from affordgrasp.evaluation.tables import to_markdown  # noqa: E402
from affordgrasp.pipeline.core import Pipeline  # noqa: E402


def _report(stage: str, done: int, total: int) -> None:
    print(f"{stage}: {done}/{total} views", file=sys.stderr, flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path(DEFAULT_DIR))
    parser.add_argument("--split", choices=("test", "train", "all"), default="test")
    parser.add_argument("--every", type=int, default=1)
    parser.add_argument("--top-k", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--tolerance-mm", type=float, default=SimOptions().collision_tolerance_m * 1e3,
                        help="Penetration of the approach that makes a grasp infeasible, as PyBullet reports it.")
    parser.add_argument("--out", type=Path, default=Path("evaluation-results") / "grasp-sim")
    args = parser.parse_args()
    calibration_ms = 1e3 * min(timeit.repeat("sum(range(1000000))", number=1, repeat=5))
    dataset = load_builtin(args.data)
    views = select_views(dataset, split=None if args.split == "all" else args.split, every=args.every)
    options = SimEvaluationOptions(top_k=args.top_k, seed=args.seed, methods=tuple(args.methods),
                                   sim=SimOptions(collision_tolerance_m=args.tolerance_mm / 1e3))
    pipeline = Pipeline(hand="franka_hand")
    start = time.perf_counter()
    records = evaluate_views(dataset, views, pipeline, options=options, progress=_report)
    wall = time.perf_counter() - start
    result = summary(records, options.methods, args.top_k, max_tilt_deg=options.checks.max_tilt_deg,
                     settings=options)
    write_sim_outputs(result, records, args.out)
    for table in (scores_table(result), group_table(result, "per_object"), group_table(result, "per_affordance"),
                  container_table(result), part_table(result), feasibility_table(result)):
        print(to_markdown(table))
        print()
    n_grasps = sum(len(r.grasps) for r in records)
    print(f"{len(views)} views (split {args.split}, every {args.every}), {n_grasps} grasps, seed {args.seed}, "
          f"tolerance {args.tolerance_mm:g} mm: "
          f"{wall:.0f} s, {wall / max(len(views), 1):.2f} s per view, {wall / max(n_grasps, 1):.3f} s per grasp "
          f"(pipeline included); calibration {calibration_ms:.0f} ms")
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
