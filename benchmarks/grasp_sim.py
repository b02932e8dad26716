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

``--learn``: the ranking learnt from the simulated grasps (:mod:`affordgrasp.evaluation.sim.learn`),
leave one object out: the first ``--top-k`` regions after the affordance constraint of every
selected view (``--split all`` for every object) executed once, then per object success@1 of the
thesis's policy and of the ranker learnt without that object, on the same grasps. Writes the
outcomes (``grasp_outcomes.json``; ``--outcomes FILE`` refits from such a file without simulating)
and the scores (``grasp_ranker_loo.json``).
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

import json  # noqa: E402

import numpy as np  # noqa: E402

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
    parser.add_argument("--learn", action="store_true", help="Learn the region ranking, leave one object out.")
    parser.add_argument("--outcomes", type=Path, default=None, help="With --learn: outcomes of an earlier run.")
    parser.add_argument("--ranker-c", type=float, default=1.0, help="With --learn: the ranker's C.")
    parser.add_argument("--grasp-ranker", type=Path, default=None,
                        help="With --learn: also score this ranker (e.g. from train grasps) on the held-out objects.")
    args = parser.parse_args()
    if args.learn:
        _learn(args)
        return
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


def _learn(args: argparse.Namespace) -> None:
    from affordgrasp.evaluation.sim.learn import (
        GraspOutcomes,
        LearnOptions,
        collect_outcomes,
        leave_one_object_out,
        ranker_success,
    )
    from affordgrasp.pipeline.ranking import load_grasp_ranker
    from affordgrasp.io.files import atomic_write_bytes, make_dirs

    calibration_ms = 1e3 * min(timeit.repeat("sum(range(1000000))", number=1, repeat=5))
    options = LearnOptions(pool=args.top_k, seed=args.seed, C=args.ranker_c,
                           sim=SimOptions(collision_tolerance_m=args.tolerance_mm / 1e3))
    out = make_dirs(args.out)
    start = time.perf_counter()
    if args.outcomes is not None:
        outcomes = GraspOutcomes.from_dict(json.loads(args.outcomes.read_text()))
        n_views = len(set(outcomes.view.tolist()))
    else:
        dataset = load_builtin(args.data)
        views = select_views(dataset, split=None if args.split == "all" else args.split, every=args.every)
        n_views = len(views)
        outcomes = collect_outcomes(dataset, views, Pipeline(hand="franka_hand"), options=options, progress=_report)
        atomic_write_bytes(out / "grasp_outcomes.json", json.dumps(outcomes.to_dict()).encode())
    wall = time.perf_counter() - start
    scores = leave_one_object_out(outcomes, options=options)
    built = load_builtin(args.data) if args.outcomes is not None else dataset
    held_out = {v.object_name for v in built.views_in_split("test")}
    atomic_write_bytes(out / "grasp_ranker_loo.json", json.dumps(scores, indent=1).encode())
    print("| object | views | policy success@1 | learnt success@1 | any of the pool held |")
    print("|---|---|---|---|---|")
    for name, s in scores["per_object"].items():
        mark = " (test)" if name in held_out else ""
        print(f"| {name}{mark} | {s['views']} | {100 * s['policy_success_at_1']:.1f} % | "
              f"{100 * s['learnt_success_at_1']:.1f} % | {100 * s['pool_any_held']:.1f} % |")
    print(f"| all | {scores['views']} | {100 * scores['policy_success_at_1']:.1f} % | "
          f"{100 * scores['learnt_success_at_1']:.1f} % | {100 * scores['pool_any_held']:.1f} % |")
    if held_out:
        rows = [s for o, s in scores["per_object"].items() if o in held_out]
        views = sum(s["views"] for s in rows)
        for key in ("policy_success_at_1", "learnt_success_at_1"):
            value = sum(s[key] * s["views"] for s in rows) / max(views, 1)
            print(f"test objects, {views} views: {key} {100 * value:.1f} %")
    if args.grasp_ranker is not None and held_out:
        given = ranker_success(outcomes.subset(np.isin(outcomes.obj, sorted(held_out))),
                               load_grasp_ranker(args.grasp_ranker))
        print(f"test objects, {given['views']} views, the ranker {args.grasp_ranker}: success@1 "
              f"{100 * given['policy_success_at_1']:.1f} % by the policy, {100 * given['learnt_success_at_1']:.1f} % "
              f"re-ranked (any of the pool held: {100 * given['pool_any_held']:.1f} %)")
    source = f"from {args.outcomes}" if args.outcomes is not None else f"split {args.split}, every {args.every}"
    print(f"{n_views} views ({source}), {len(outcomes.status)} grasps executed "
          f"({int(outcomes.held.sum())} held), pool {args.top_k}, C {args.ranker_c:g}, seed {args.seed}: {wall:.0f} s; "
          f"calibration {calibration_ms:.0f} ms; written to {out}")


if __name__ == "__main__":
    main()
