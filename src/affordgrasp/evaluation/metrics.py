"""Affordance metrics of held-out predictions, per view, per object and overall, with intervals.

Conventions
-----------
A prediction ranks every affordance of the schema, best first. An object's annotation lists
its *acceptable* affordances, most likely first; the first is its *primary* affordance. Per
view (:func:`view_hits`):

``top1_primary``
    the best affordance is the primary one;
``top1``
    the best affordance is acceptable (one of the object's);
``top3``
    an acceptable affordance is among the three best;
``ap``
    average precision of the ranking with the acceptable affordances relevant: the mean, over
    the acceptable affordances, of the share of acceptable ones at or above its rank (1 when
    they are ranked first, whatever their order).

Per object: the mean over its views. Overall: the mean over objects, each object counted
once whatever its number of views (``mean_ap`` is the mean over objects of their mean AP),
and ``balanced_top1``: the mean, over the primary affordances of the objects scored (the
*classes*), of the mean primary top-1 of the objects with that primary affordance, so a
constant answer scores 1 / classes.

Intervals are percentile bootstrap intervals over objects: ``n_resamples`` times, the objects
of each class are resampled with replacement (a bootstrap stratified by primary affordance, so
that every resample has every class, as many objects of each as the estimate, and its balanced
top-1 balances over the same classes), from a generator seeded with ``seed`` (the same numbers
on every run). A class of one object is the same object in every resample: its share of the
uncertainty is not seen.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp._checks import check_count
from affordgrasp.errors import InputError

__all__ = ["METRICS", "METRIC_LABELS", "AffordanceMetrics", "AffordanceScorer", "Interval", "ObjectScore", "RankedView",
           "average_precision", "balanced_top1", "view_hits"]

#: The overall metrics, in the order tables show them.
METRICS = ("balanced_top1", "top1_primary", "top1", "top3", "mean_ap")
#: Words for each metric, for tables.
METRIC_LABELS = {"balanced_top1": "balanced top-1", "top1_primary": "primary top-1", "top1": "top-1 (acceptable)",
                 "top3": "top-3", "mean_ap": "mAP"}
_PER_OBJECT = ("top1_primary", "top1", "top3", "ap")  # columns of the per-object matrix


@dataclass(frozen=True)
class RankedView:
    """One held-out view's ranking.

    Attributes
    ----------
    view : str
        The view's name.
    object_name : str
        The object it shows (views are aggregated per object).
    affordances : tuple of str
        The object's acceptable affordances, primary first.
    ranked : tuple of str
        Every affordance of the schema, best first.
    """

    view: str
    object_name: str
    affordances: tuple[str, ...]
    ranked: tuple[str, ...]

    def __post_init__(self) -> None:
        if not self.affordances:
            raise InputError(f"{self.view}: expected at least one annotated affordance, got none")
        if not self.ranked:
            raise InputError(f"{self.view}: expected a ranking of the affordances, got an empty one")


@dataclass(frozen=True)
class Interval:
    """A point estimate and its bootstrap interval (fractions in [0, 1])."""

    value: float
    low: float
    high: float

    def to_dict(self) -> dict[str, float]:
        return {"value": round(self.value, 4), "low": round(self.low, 4), "high": round(self.high, 4)}


@dataclass(frozen=True)
class ObjectScore:
    """One object's metrics: the means over its ``views`` of the per-view hits.

    ``predicted`` is its views' most frequent best affordance (ties: the one ranked best first).
    """

    name: str
    affordances: tuple[str, ...]
    views: int
    predicted: str
    top1_primary: float
    top1: float
    top3: float
    ap: float

    @property
    def primary(self) -> str:
        return self.affordances[0]

    def to_dict(self) -> dict[str, Any]:
        return {"object": self.name, "affordances": list(self.affordances), "views": self.views,
                "predicted": self.predicted, "top1_primary": round(self.top1_primary, 4),
                "top1": round(self.top1, 4), "top3": round(self.top3, 4), "ap": round(self.ap, 4)}


@dataclass(frozen=True)
class AffordanceMetrics:
    """The metrics of one set of held-out rankings.

    Attributes
    ----------
    objects : tuple of ObjectScore
        One per object, by name.
    classes : tuple of str
        The primary affordances of the objects (schema order): what ``balanced_top1`` balances.
    balanced_top1, top1_primary, top1, top3, mean_ap : Interval
        The overall metrics (see the module docstring).
    confusion : (n_affordances, n_affordances) int
        View counts; rows: the primary affordance, columns: the best predicted one (schema order).
    affordances : tuple of str
        The schema's affordances, the confusion's order.
    n_views : int
    """

    objects: tuple[ObjectScore, ...]
    classes: tuple[str, ...]
    balanced_top1: Interval
    top1_primary: Interval
    top1: Interval
    top3: Interval
    mean_ap: Interval
    confusion: NDArray[np.int64]
    affordances: tuple[str, ...]
    n_views: int

    def metric(self, name: str) -> Interval:
        if name not in METRICS:
            raise InputError(f"expected a metric in {', '.join(METRICS)}, got {name!r}")
        return getattr(self, name)

    def to_dict(self, *, objects: bool = True) -> dict[str, Any]:
        out: dict[str, Any] = {name: self.metric(name).to_dict() for name in METRICS}
        out.update({"classes": list(self.classes), "n_objects": len(self.objects), "n_views": self.n_views})
        if objects:
            out["objects"] = [o.to_dict() for o in self.objects]
            out["confusion"] = self.confusion.tolist()
        return out


def average_precision(ranked: Sequence[str], relevant: Sequence[str]) -> float:
    """Average precision of ``ranked`` (best first) with ``relevant`` the items that count:
    the mean over relevant items of (relevant items at or above its rank) / its rank. A
    relevant item missing from the ranking counts as precision 0."""
    wanted = set(relevant)
    if not wanted:
        raise InputError("expected at least one relevant item, got none")
    found, total = 0, 0.0
    for rank, item in enumerate(ranked, start=1):
        if item in wanted:
            found += 1
            total += found / rank
    return total / len(wanted)


def view_hits(affordances: Sequence[str], ranked: Sequence[str]) -> tuple[float, float, float, float]:
    """(primary top-1, top-1, top-3, AP) of one view, each 0/1 but AP (see the module docstring)."""
    acceptable = set(affordances)
    best = ranked[0]
    return (float(best == affordances[0]), float(best in acceptable), float(bool(acceptable & set(ranked[:3]))),
            average_precision(ranked, affordances))


def balanced_top1(primary: Sequence[str], hits: ArrayLike) -> float:
    """The mean over classes (the distinct ``primary`` labels) of the mean of ``hits`` over the
    items of that class: per-object primary top-1 in, balanced top-1 out."""
    hits = np.asarray(hits, dtype=np.float64)
    if hits.shape != (len(primary),) or not len(primary):
        raise InputError(f"expected one hit per label (at least one), got {hits.shape} for {len(primary)}")
    labels = np.asarray(primary)
    return float(np.mean([hits[labels == c].mean() for c in dict.fromkeys(primary)]))


def _interval(value: float, low: float, high: float) -> Interval:
    """The interval, bounds that differ from the value by rounding alone (sums in another order)
    snapped to it."""
    tolerance = 1e-12
    return Interval(value, value if 0.0 < low - value <= tolerance else low,
                    value if 0.0 < value - high <= tolerance else high)


class AffordanceScorer:
    """Scores held-out rankings (see the module docstring).

    Parameters
    ----------
    n_resamples : int
        Bootstrap resamples of the objects.
    confidence : float
        Coverage of the intervals, in (0, 1).
    seed : int
        Seed of the resampling.
    """

    def __init__(self, *, n_resamples: int = 2000, confidence: float = 0.95, seed: int = 0) -> None:
        check_count(n_resamples, "n_resamples")
        if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not 0.0 < confidence < 1.0:
            raise InputError(f"expected confidence in (0, 1), got {confidence!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise InputError(f"expected a non-negative integer seed, got {seed!r}")
        self.n_resamples = n_resamples
        self.confidence = float(confidence)
        self.seed = seed

    def score(self, views: Sequence[RankedView], affordances: Sequence[str]) -> AffordanceMetrics:
        """The metrics of ``views`` (at least one), the schema's ``affordances`` giving the
        confusion's order; every name in the views must be one of them."""
        if not views:
            raise InputError("expected at least one ranked view, got none")
        order = {a: k for k, a in enumerate(affordances)}
        for view in views:
            unknown = [a for a in (*view.affordances, *view.ranked) if a not in order]
            if unknown:
                raise InputError(f"{view.view}: expected affordances of the schema, got {unknown[0]!r}")
        by_object: dict[str, list[RankedView]] = {}
        for view in views:
            by_object.setdefault(view.object_name, []).append(view)
        objects = tuple(self._object(name, by_object[name]) for name in sorted(by_object))
        matrix = np.array([[getattr(o, k) for k in _PER_OBJECT] for o in objects])
        primary = [o.primary for o in objects]
        classes = tuple(sorted(set(primary), key=order.__getitem__))
        confusion = np.zeros((len(affordances), len(affordances)), dtype=np.int64)
        for view in views:
            confusion[order[view.affordances[0]], order[view.ranked[0]]] += 1
        points = {"balanced_top1": balanced_top1(primary, matrix[:, 0]), "top1_primary": matrix[:, 0].mean(),
                  "top1": matrix[:, 1].mean(), "top3": matrix[:, 2].mean(), "mean_ap": matrix[:, 3].mean()}
        bounds = self._bootstrap(matrix, np.array([classes.index(c) for c in primary]), len(classes))
        intervals = {k: _interval(float(points[k]), *bounds[k]) for k in METRICS}
        return AffordanceMetrics(objects, classes, confusion=confusion, affordances=tuple(affordances),
                                 n_views=len(views), **intervals)

    @staticmethod
    def _object(name: str, views: Sequence[RankedView]) -> ObjectScore:
        annotated = {v.affordances for v in views}
        if len(annotated) != 1:
            raise InputError(f"{name}: expected one annotation for all the object's views, got {len(annotated)}")
        hits = np.array([view_hits(v.affordances, v.ranked) for v in views]).mean(axis=0)
        counts = Counter(v.ranked[0] for v in views)
        predicted = max(counts, key=lambda a: (counts[a], -[v.ranked[0] for v in views].index(a)))
        return ObjectScore(name, views[0].affordances, len(views), predicted, *(float(h) for h in hits))

    def _bootstrap(self, matrix: NDArray[np.float64], codes: NDArray[np.int64],
                   n_classes: int) -> Mapping[str, tuple[float, float]]:
        """metric -> (low, high) percentile interval over stratified object resamples."""
        rng = np.random.default_rng(self.seed)
        members = [np.flatnonzero(codes == c) for c in range(n_classes)]
        picks = [m[rng.integers(0, len(m), size=(self.n_resamples, len(m)))] for m in members]  # (R, n_c) each
        per_class = np.column_stack([matrix[p, 0].mean(axis=1) for p in picks])  # (R, classes)
        means = matrix[np.concatenate(picks, axis=1)].mean(axis=1)  # (R, 4)
        tail = 100.0 * (1.0 - self.confidence) / 2.0
        values = {"balanced_top1": per_class.mean(axis=1), "top1_primary": means[:, 0], "top1": means[:, 1],
                  "top3": means[:, 2], "mean_ap": means[:, 3]}
        return {k: tuple(float(b) for b in np.percentile(v, [tail, 100.0 - tail])) for k, v in values.items()}
