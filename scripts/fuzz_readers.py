"""Fuzz every file reader of affordgrasp with mutated valid files and print a table per reader.

Each case is a valid seed file changed by the seeded mutator of ``tests/fuzz/mutator.py``
(truncation, flipped bytes, wrong counts and sizes, huge dimensions, NaN and inf, 1e300 values,
wrong types, duplicated fields, non-ASCII names), read by the library's public loader in a worker
process under a time limit and a memory cap (``tests/fuzz/runner.py``). The contract: the
library's own error or a valid result. Columns: cases run, clean errors, valid results, crashes
(another exception, a warning, or a dead worker), invalid results (NaN, absurd values), hangs
(past ``--timeout``) and memory kills (past ``--memory-mib`` above the worker's size).

Usage, from the project root::

    nice -n 10 .venv/bin/python scripts/fuzz_readers.py --cases 10000 --seed 1 --jobs 2
    .venv/bin/python scripts/fuzz_readers.py --targets pcd_ascii ply_binary --cases 500 --show 5

Ctrl-C (or SIGTERM) stops the run after the cases under way and prints the table of the cases
run. Exit code 0 when every case ended cleanly, 1 otherwise; ``--save DIR`` writes the input of each
failing case there (named ``<reader>-<case>``), so it can be read again by hand.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# One thread per worker: the workers are the parallelism.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")
sys.path.insert(0, str(ROOT))

from tests.fuzz.runner import OUTCOMES, run_cases  # noqa: E402
from tests.fuzz.targets import TARGETS  # noqa: E402

_HEADINGS = {"clean_error": "clean errors", "valid": "valid", "crash": "crashes", "invalid": "invalid",
             "hang": "hangs", "memory": "memory kills"}


def _arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=10_000, help="cases per reader (default 10000)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the mutations (default 1)")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds a case may take (default 10)")
    parser.add_argument("--memory-mib", type=int, default=1024,
                        help="memory a worker may allocate above its size at start, MiB (default 1024)")
    parser.add_argument("--targets", nargs="+", choices=sorted(TARGETS), default=list(TARGETS),
                        help="readers to fuzz (default all)")
    parser.add_argument("--show", type=int, default=3, help="failures listed per reader and outcome (default 3)")
    parser.add_argument("--save", type=Path, help="directory to write the input of each failing case to")
    args = parser.parse_args(argv)
    if args.cases < 1 or args.jobs < 1 or args.timeout <= 0 or args.memory_mib < 64:
        parser.error("expected --cases >= 1, --jobs >= 1, --timeout > 0 and --memory-mib >= 64")
    return args


def _table(counts, names: list[str]) -> str:
    widths = [max(len(n) for n in [*names, "reader", "total"])] + [max(5, len(_HEADINGS[o])) for o in OUTCOMES]
    head = ["reader", *(_HEADINGS[o] for o in OUTCOMES)]
    lines = [" | ".join(h.ljust(w) for h, w in zip(["reader", "cases", *head[1:]], [widths[0], 5, *widths[1:]]))]
    lines.append("-+-".join("-" * w for w in [widths[0], 5, *widths[1:]]))
    totals = dict.fromkeys(OUTCOMES, 0)
    for name in names:
        row = counts.get(name, {})
        for outcome in OUTCOMES:
            totals[outcome] += row.get(outcome, 0)
        cells = [name.ljust(widths[0]), str(sum(row.values())).rjust(5),
                 *(str(row.get(o, 0)).rjust(w) for o, w in zip(OUTCOMES, widths[1:]))]
        lines.append(" | ".join(cells))
    lines.append("-+-".join("-" * w for w in [widths[0], 5, *widths[1:]]))
    lines.append(" | ".join(["total".ljust(widths[0]), str(sum(totals.values())).rjust(5),
                             *(str(totals[o]).rjust(w) for o, w in zip(OUTCOMES, widths[1:]))]))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = _arguments(argv)
    names = list(dict.fromkeys(args.targets))
    done = [0]
    total = args.cases * len(names)
    started = time.monotonic()

    def progress(name: str, outcome: str) -> None:
        done[0] += 1
        if done[0] % 500 == 0 or done[0] == total:
            print(f"  {done[0]}/{total} cases, {time.monotonic() - started:.0f} s", file=sys.stderr, flush=True)

    # Interleave the readers so a partial run (Ctrl-C) still covers each one.
    jobs = [(name, k) for k in range(args.cases) for name in names]
    counts, failures = run_cases(jobs, seed=args.seed, jobs=args.jobs, timeout_s=args.timeout,
                                 memory_bytes=args.memory_mib << 20, on_result=progress)
    print(f"seed {args.seed}, {args.cases} cases per reader, {args.jobs} jobs, timeout {args.timeout:g} s, "
          f"memory cap {args.memory_mib} MiB, {time.monotonic() - started:.0f} s")
    if done[0] < total:
        print(f"stopped after {done[0]} of {total} cases")
    print(_table(counts, names))
    shown: dict[tuple[str, str], int] = {}
    for failure in failures:
        key = (failure.target, failure.outcome)
        shown[key] = shown.get(key, 0) + 1
        if shown[key] <= args.show:
            print(f"  {failure}")
        if args.save is not None:
            args.save.mkdir(parents=True, exist_ok=True)
            target = TARGETS[failure.target]
            data, _ = target.case(args.seed, failure.index)
            path = target.write(data, args.save / f"{failure.target}-{failure.index}")
            print(f"    input: {path}")
    return 0 if not failures else 1


if __name__ == "__main__":
    raise SystemExit(main())
