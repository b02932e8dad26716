"""In-process time of ``kb predict`` on 1,000 evidence records, the knowledge base's reasoners
beside a pracmln network's.

The records are those of ``--evidence`` (a pracmln file, e.g. the RA-L 2019 release's
``data.txt`` from the user's own copy), repeated in order up to ``--records``; without it, a
seeded made-up set in the same form (seven predicates, one record per ``---`` block). The
knowledge base is learnt from the file's records once (not timed), saved and loaded back
(timed apart: ``load kb``). The network is ``--mln`` (e.g. the release's ``learnt_mln.mln``);
without it, one in the learnt file's form weighted by log-counts of the records.

Stages timed (median of ``--repeats`` runs, seconds for all the records):

* ``read``: parsing the evidence text into records;
* ``observations``: records to the knowledge base's observations;
* ``bayes`` / ``tree``: ``KnowledgeBase.predict_many``, affordances, ranked path, explanation and
  grasp regions;
* ``mln functional`` / ``mln declared``: the network's exact answers as predictions;
* ``kb predict (bayes)``: read + observations + bayes, what ``kb predict`` does once the
  knowledge base is loaded; and the same with the network (``kb predict --reasoner mln``).

The calibration ``python -m timeit "sum(range(1000000))"`` runs before and after, in the same
run (see benchmarks/README.md for how to compare figures across machines).

Run: ``python benchmarks/kb_predict.py [--evidence data.txt --mln learnt_mln.mln] [--records 1000] [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from affordgrasp.datasets.pracmln import observations_from_evidence, parse_evidence  # noqa: E402
from affordgrasp.knowledge.kb import KnowledgeBase  # noqa: E402
from affordgrasp.knowledge.mln import mln_prediction, parse_mln, read_mln  # noqa: E402
from affordgrasp.knowledge.schema import Schema  # noqa: E402
from affordgrasp.knowledge.store import load_kb, save_kb  # noqa: E402

_PREDICATES = ("hasShape", "hasMaterial", "hasTexture", "isA", "hasAffordance", "graspRegion", "canBeFound")


def _made_up_blocks(n: int, seed: int = 0) -> list[list[str]]:
    """``n`` records of random values drawn from small made-up vocabularies."""
    rng = np.random.default_rng(seed)
    vocabulary = {"hasShape": 5, "hasMaterial": 6, "hasTexture": 5, "isA": 5, "hasAffordance": 13,
                  "graspRegion": 6, "canBeFound": 7}
    blocks = []
    for _ in range(n):
        kind = rng.integers(8)
        values = {p: (kind + rng.integers(2)) % size for p, size in vocabulary.items()}
        blocks.append([f"{p}(x,{p.lower()}{values[p]})" for p in _PREDICATES])
    return blocks


def _blocks_of(text: str) -> list[list[str]]:
    blocks, block = [], []
    for line in text.splitlines():
        line = line.strip()
        if line == "---":
            if block:
                blocks.append(block)
            block = []
        elif line and not line.startswith("//"):
            block.append(line)
    if block:
        blocks.append(block)
    return blocks


def _network_text(blocks: list[list[str]]) -> str:
    def value(block: list[str], predicate: str) -> str:
        return next(line[len(predicate) + 3:-1] for line in block if line.startswith(predicate + "("))

    first = Counter(tuple(value(b, p) for p in ("hasShape", "hasMaterial", "hasTexture", "hasAffordance",
                                               "graspRegion")) for b in blocks)
    second = Counter(tuple(value(b, p) for p in ("isA", "canBeFound", "hasAffordance", "graspRegion")) for b in blocks)
    lines = [f"{p}(cluster,{p.lower()})" for p in _PREDICATES]
    lines += [f"{np.log(n):.6f} hasShape(?c,{s}) ^ hasMaterial(?c,{m}) ^ hasTexture(?c,{t}) ^ hasAffordance(?c,{a}) ^ "
              f"graspRegion(?c,{g})" for (s, m, t, a, g), n in first.items()]
    lines += [f"{np.log(n):.6f} isA(?c,{c}) ^ canBeFound(?c,{e}) ^ hasAffordance(?c,{a}) ^ graspRegion(?c,{g})"
              for (c, e, a, g), n in second.items()]
    return "\n".join(lines) + "\n"


def _calibration() -> str:
    result = subprocess.run([sys.executable, "-m", "timeit", "sum(range(1000000))"], capture_output=True, text=True,
                            check=True)
    return result.stdout.strip()


def _median(fn, repeats: int) -> tuple[float, object]:
    samples, value = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        value = fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples), value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evidence", type=Path, help="pracmln evidence file (default: a made-up set)")
    parser.add_argument("--mln", type=Path, help="pracmln .mln network (default: log-count weights of the records)")
    parser.add_argument("--records", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    print(f"calibration before: {_calibration()}")
    source = _blocks_of(args.evidence.read_text(encoding="utf-8")) if args.evidence else _made_up_blocks(703)
    blocks = [source[k % len(source)] for k in range(args.records)]
    text = "\n---\n".join("\n".join(b) for b in blocks) + "\n"
    learn = parse_evidence("\n---\n".join("\n".join(b) for b in source), source="learn")
    facts = [(p, v) for r in learn.records for (p, v), t in r.truth.items() if t > 0]
    schema = Schema.from_evidence(facts, name="benchmark")
    kb = KnowledgeBase(schema).fit(observations_from_evidence(schema, learn.records))
    with tempfile.TemporaryDirectory() as folder:
        path = save_kb(kb, Path(folder) / "kb.ttl")
        load_s, kb = _median(lambda: load_kb(path), 1)
    network_s, network = _median(lambda: read_mln(args.mln) if args.mln else parse_mln(_network_text(source)), 1)
    compile_s, reasoners = _median(lambda: {r: network.reasoner(reading=r, affordances=schema.affordances,
                                                                regions=schema.regions)
                                            for r in ("functional", "declared")}, 1)

    read_s, database = _median(lambda: parse_evidence(text, source="bench"), args.repeats)
    records = database.records
    obs_s, labelled = _median(lambda: observations_from_evidence(kb.schema, records), args.repeats)
    observations = [item.observation for item in labelled]
    times = {"read": read_s, "observations": obs_s}
    for reasoner in ("bayes", "tree"):
        times[reasoner], _ = _median(lambda: kb.predict_many(observations, reasoner=reasoner), args.repeats)
    query = {"hasAffordance", "graspRegion"}
    evidence = [{k: v for k, v in r.truth.items() if k[0] not in query} for r in records]
    for reading, reasoner in reasoners.items():
        times[f"mln {reading}"], _ = _median(lambda: [mln_prediction(reasoner, r.entity, e)
                                                      for r, e in zip(records, evidence)], args.repeats)
    times["kb predict (bayes)"] = read_s + obs_s + times["bayes"]
    times["kb predict --reasoner mln"] = read_s + times["mln functional"]

    print(f"{len(records)} records ({'from ' + str(args.evidence) if args.evidence else 'made up'}), "
          f"network of {len(network.formulas)} formulas, median of {args.repeats} runs")
    for name, seconds in times.items():
        print(f"  {name:28s} {seconds:7.3f} s")
    print(f"  {'ratio mln / kb predict':28s} {times['kb predict --reasoner mln'] / times['kb predict (bayes)']:7.2f}")
    print(f"  once: load kb {load_s:.3f} s, read network {network_s:.3f} s, compile both readings {compile_s:.3f} s")
    print(f"calibration after: {_calibration()}")


if __name__ == "__main__":
    main()
