"""Our reasoners against a frequency table and a pracmln MLN, on the records of an evidence file.

The records (one object each: attribute facts, its affordances, its grasp regions) are split
with a seeded shuffle, into ``k`` folds (:func:`cross_validate`, 10 by default) or into one
held-out fraction (:func:`holdout`). In each fold the knowledge base learns from the other
records and ranks the held-out ones; beside it:

``frequency``
    The affordances of the training records with exactly the held-out record's attribute
    pattern, by count (ties in order of first appearance; the whole training set's counts when
    the pattern was never seen). Regions: the most frequent with the best affordance among the
    same records, then among all records with that affordance.
``mln-functional`` / ``mln-declared``
    A given ``.mln`` network (:mod:`affordgrasp.knowledge.mln`) read both ways. It is not
    learnt per fold: a network learnt from the whole file (as the RA-L 2019 release's is)
    has seen every held-out record, which the table says.

Measures, per method, over the held-out records that state an affordance:

* ``top1`` / ``top3``: the best affordance (one of the three best) is one the record states.
* ``pattern_top1`` (the multi-label figure): the best affordance is one that some record of
  the whole file with the same attribute pattern states. Records with the same evidence and
  different affordances are the norm in such data, so top-1 has a ceiling well below 1:
  ``ceiling_top1`` is the top-1 of always answering the pattern's most frequent affordance,
  counted on the whole file.
* ``log_loss``: mean of -log p(stated affordance), with the method's probabilities scaled to
  sum to 1 over its candidates and clipped at 1e-15.
* ``region_top1``: among records that state a region, the best region for the best
  affordance is one the record states.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from affordgrasp._checks import check_count
from affordgrasp.datasets.pracmln import EvidenceRecord, observations_from_evidence
from affordgrasp.errors import DatasetError, InputError
from affordgrasp.knowledge.kb import REASONERS, KnowledgeBase
from affordgrasp.knowledge.mln import READINGS, MarkovLogicNetwork
from affordgrasp.knowledge.schema import Schema
from affordgrasp.report.model import ReportTable

__all__ = ["CVResult", "MethodScore", "cross_validate", "holdout", "score_table"]

_CLIP = 1e-15
FREQUENCY = "frequency"


@dataclass(frozen=True)
class MethodScore:
    """One method's figures (fractions; ``log_loss`` in nats); counts of records scored."""

    method: str
    top1: float
    top3: float
    pattern_top1: float
    log_loss: float
    region_top1: float | None
    n: int
    n_regions: int
    saw_test_records: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {"method": self.method, "top1": round(self.top1, 4), "top3": round(self.top3, 4),
                "pattern_top1": round(self.pattern_top1, 4), "log_loss": round(self.log_loss, 4),
                "region_top1": None if self.region_top1 is None else round(self.region_top1, 4),
                "n": self.n, "n_regions": self.n_regions, "saw_test_records": self.saw_test_records}


@dataclass(frozen=True)
class CVResult:
    """What :func:`cross_validate` or :func:`holdout` measured."""

    protocol: str
    folds: int
    seed: int
    n_records: int
    ceiling_top1: float
    scores: tuple[MethodScore, ...]
    schema: Schema = field(repr=False)
    unlabelled: int = 0

    def score(self, method: str) -> MethodScore:
        return next(s for s in self.scores if s.method == method)

    def to_dict(self) -> dict[str, Any]:
        return {"protocol": self.protocol, "folds": self.folds, "seed": self.seed, "records": self.n_records,
                "unlabelled_records": self.unlabelled, "ceiling_top1": round(self.ceiling_top1, 4),
                "schema": self.schema.name, "scores": [s.to_dict() for s in self.scores]}


def _pattern(schema: Schema, record: EvidenceRecord) -> tuple:
    return tuple(tuple(sorted(record.facts.get(a.predicate, ()))) for a in schema.attributes)


def _stated(record: EvidenceRecord, predicate: str | None) -> set[str]:
    return set(record.facts.get(predicate, ())) if predicate else set()


class _Tally:
    def __init__(self) -> None:
        self.top1: list[bool] = []
        self.top3: list[bool] = []
        self.pattern: list[bool] = []
        self.loss: list[float] = []
        self.region: list[bool] = []

    def add(self, ranked: Sequence[tuple[str, float]], truth: set[str], pattern_truth: set[str],
            regions: Sequence[tuple[str, float]], region_truth: set[str]) -> None:
        names = [a for a, _ in ranked]
        p = np.array([max(q, 0.0) for _, q in ranked])
        p = p / p.sum() if p.sum() > 0 else np.full(len(p), 1.0 / len(p))
        lookup = dict(zip(names, p))
        self.top1.append(names[0] in truth)
        self.top3.append(bool(truth & set(names[:3])))
        self.pattern.append(names[0] in pattern_truth)
        self.loss.append(float(np.mean([-math.log(max(lookup.get(z, 0.0), _CLIP)) for z in truth])))
        if region_truth and regions:
            self.region.append(regions[0][0] in region_truth)

    def score(self, method: str, *, saw: bool = False) -> MethodScore:
        return MethodScore(method, float(np.mean(self.top1)), float(np.mean(self.top3)), float(np.mean(self.pattern)),
                           float(np.mean(self.loss)), float(np.mean(self.region)) if self.region else None,
                           len(self.top1), len(self.region), saw)


def _frequency(schema: Schema, train: Sequence[EvidenceRecord], record: EvidenceRecord
               ) -> tuple[list[tuple[str, float]], list[tuple[str, float]]]:
    pattern = _pattern(schema, record)
    same = [r for r in train if _pattern(schema, r) == pattern] or list(train)
    counts = Counter(z for r in same for z in r.facts.get(schema.affordance_predicate, ()))
    total = sum(counts.values())
    ranked = [(z, counts.get(z, 0) / total) for z in schema.affordances]
    ranked.sort(key=lambda item: -item[1])  # stable: schema order (first appearance) breaks ties
    if schema.region is None:
        return ranked, []
    best = ranked[0][0]
    region_predicate = schema.region.predicate
    with_best = [r for r in same if best in r.facts.get(schema.affordance_predicate, ())] or \
        [r for r in train if best in r.facts.get(schema.affordance_predicate, ())] or list(train)
    g_counts = Counter(g for r in with_best for g in r.facts.get(region_predicate, ()))
    g_total = max(sum(g_counts.values()), 1)
    regions = sorted(((g, g_counts.get(g, 0) / g_total) for g in schema.regions), key=lambda item: -item[1])
    return ranked, regions


def _labelled_count(schema: Schema, records: Sequence[EvidenceRecord]) -> int:
    n = sum(1 for r in records if r.facts.get(schema.affordance_predicate))
    if n < 2:
        raise DatasetError(f"expected at least 2 records with {schema.affordance_predicate} facts, got {n}")
    return n


def _folds(n: int, folds: int, seed: int) -> list[np.ndarray]:
    order = np.random.default_rng(seed).permutation(n)
    return [np.sort(part) for part in np.array_split(order, folds)]


def _evaluate(schema: Schema, records: Sequence[EvidenceRecord], test_sets: Sequence[np.ndarray], *,
              protocol: str, seed: int, mln: MarkovLogicNetwork | None, readings: Sequence[str]) -> CVResult:
    for reading in readings:
        if reading not in READINGS:
            raise InputError(f"expected readings in {', '.join(READINGS)}, got {reading!r}")
    labelled = [r for r in records if r.facts.get(schema.affordance_predicate)]
    if len(labelled) < 2:
        raise DatasetError(f"expected at least 2 records with {schema.affordance_predicate} facts, got {len(labelled)}")
    observations = observations_from_evidence(schema, labelled)
    patterns = [_pattern(schema, r) for r in labelled]
    by_pattern: dict[tuple, Counter] = {}
    for pattern, record in zip(patterns, labelled):
        by_pattern.setdefault(pattern, Counter()).update(record.facts[schema.affordance_predicate])
    ceiling = float(np.mean([by_pattern[p].most_common(1)[0][0] in r.facts[schema.affordance_predicate]
                             for p, r in zip(patterns, labelled)]))
    region_predicate = schema.region.predicate if schema.region is not None else None
    methods = [*REASONERS, FREQUENCY] + ([f"mln-{r}" for r in readings] if mln is not None else [])
    tallies = {m: _Tally() for m in methods}
    reasoners = {}
    if mln is not None:
        for reading in readings:
            reasoners[reading] = mln.reasoner(affordance_predicate=schema.affordance_predicate,
                                              region_predicate=region_predicate, reading=reading,
                                              affordances=schema.affordances, regions=schema.regions)
    for test in test_sets:
        held = set(test.tolist())
        train_idx = [i for i in range(len(labelled)) if i not in held]
        kb = KnowledgeBase(schema).fit([observations[i] for i in train_idx])
        train_records = [labelled[i] for i in train_idx]
        predictions = {reasoner: kb.predict_many([observations[i].observation for i in test], reasoner=reasoner)
                       for reasoner in REASONERS}
        for k, i in enumerate(test):
            record = labelled[i]
            truth = _stated(record, schema.affordance_predicate)
            pattern_truth = set(by_pattern[patterns[i]])
            region_truth = _stated(record, region_predicate)
            for reasoner in REASONERS:
                prediction = predictions[reasoner][k]
                regions = prediction.regions.regions if prediction.regions is not None else ()
                tallies[reasoner].add(prediction.affordances, truth, pattern_truth, regions, region_truth)
            ranked, regions = _frequency(schema, train_records, record)
            tallies[FREQUENCY].add(ranked, truth, pattern_truth, regions, region_truth)
            for reading, reasoner in reasoners.items():
                answer = reasoner.answer({k: v for k, v in record.truth.items()
                                          if k[0] not in (schema.affordance_predicate, region_predicate)})
                tallies[f"mln-{reading}"].add(answer.affordances, truth, pattern_truth, answer.regions, region_truth)
    scores = tuple(tallies[m].score(m, saw=m.startswith("mln-")) for m in methods)
    return CVResult(protocol, len(test_sets), seed, len(labelled), ceiling, scores, schema,
                    unlabelled=len(records) - len(labelled))


def cross_validate(schema: Schema, records: Sequence[EvidenceRecord], *, folds: int = 10, seed: int = 0,
                   mln: MarkovLogicNetwork | None = None, readings: Sequence[str] = READINGS) -> CVResult:
    """Seeded ``folds``-fold cross-validation (module docstring); records without an affordance
    are left out and counted (``CVResult.unlabelled``).

    Raises
    ------
    InputError
        ``folds`` below 2 or above the number of labelled records.
    """
    check_count(folds, "folds")
    n = _labelled_count(schema, records)
    if not 2 <= folds <= n:
        raise InputError(f"expected 2..{n} folds for {n} labelled records, got {folds}")
    return _evaluate(schema, records, _folds(n, folds, seed), protocol=f"{folds}-fold", seed=seed, mln=mln,
                     readings=readings)


def holdout(schema: Schema, records: Sequence[EvidenceRecord], *, test_fraction: float = 0.3, seed: int = 0,
            mln: MarkovLogicNetwork | None = None, readings: Sequence[str] = READINGS) -> CVResult:
    """One seeded split: ``test_fraction`` of the labelled records held out (rounded, at least one)."""
    if isinstance(test_fraction, bool) or not isinstance(test_fraction, (int, float)) \
            or not 0.0 < float(test_fraction) < 1.0:
        raise InputError(f"expected test_fraction in (0, 1), got {test_fraction!r}")
    n = _labelled_count(schema, records)
    n_test = min(max(1, round(test_fraction * n)), n - 1)
    order = np.random.default_rng(seed).permutation(n)
    return _evaluate(schema, records, [np.sort(order[:n_test])], protocol=f"held-out {test_fraction:g}", seed=seed,
                     mln=mln, readings=readings)


def score_table(result: CVResult) -> ReportTable:
    """The figures as a table (percentages; log-loss in nats); MLN rows marked when the
    network saw the held-out records."""
    rows = []
    for s in result.scores:
        name = s.method + (" *" if s.saw_test_records else "")
        rows.append((name, f"{100 * s.top1:.1f} %", f"{100 * s.top3:.1f} %", f"{100 * s.pattern_top1:.1f} %",
                     f"{s.log_loss:.3f}", "-" if s.region_top1 is None else f"{100 * s.region_top1:.1f} %", str(s.n)))
    title = (f"affordances on held-out records ({result.protocol}, seed {result.seed}, {result.n_records} records; "
             f"top-1 ceiling from the attributes alone {100 * result.ceiling_top1:.1f} %)")
    if any(s.saw_test_records for s in result.scores):
        title += "; * the network is not learnt per fold: learnt from this file, it saw every held-out record"
    return ReportTable(title, ("method", "top-1", "top-3", "pattern top-1", "log-loss", "region top-1", "records"),
                       tuple(rows))
