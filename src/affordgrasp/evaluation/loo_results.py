"""The results of the leave-one-object-out protocol (:mod:`affordgrasp.evaluation.protocol`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from affordgrasp.errors import InputError
from affordgrasp.evaluation.evidence_settings import EvidenceSetting
from affordgrasp.evaluation.knowledge import KBEvaluation
from affordgrasp.evaluation.metrics import METRICS, AffordanceMetrics
from affordgrasp.evaluation.tuning import TuningGrid, TuningResult
from affordgrasp.knowledge.schema import Schema

__all__ = ["FoldResult", "LOOEvaluation", "Timing"]


@dataclass(frozen=True)
class FoldResult:
    """One fold: the object held out, what was tuned without it, and what it cost.

    Attributes
    ----------
    held_out : str
    tuning : TuningResult
        The settings chosen by the inner cross-validation on the training objects.
    head_models : tuple of frozenset of str
        The head models whose posteriors the fold used, each named by the objects it was
        trained without (the held-out object is in every one).
    train_objects, train_views, test_views : int
    seconds : float
        Wall time of the fold (tuning, knowledge bases, predictions), the heads aside.
    """

    held_out: str
    tuning: TuningResult
    head_models: tuple[frozenset[str], ...]
    train_objects: int
    train_views: int
    test_views: int
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        return {"held_out": self.held_out, "train_objects": self.train_objects, "train_views": self.train_views,
                "test_views": self.test_views, "seconds": round(self.seconds, 3), "tuned": self.tuning.to_dict()}


@dataclass(frozen=True)
class Timing:
    """Wall times of a run, seconds.

    ``head_fits`` models were fitted in ``heads_s`` (with the executor's workers); the
    label-free sources took ``label_free_s`` (once per view and shape-rules setting); the folds
    took ``folds_s`` in all (the sum of :attr:`FoldResult.seconds`, whichever worker ran them)
    and ``folds_wall_s`` of wall time; ``total_s`` is the whole run, scoring included.
    """

    head_fits: int
    heads_s: float
    label_free_s: float
    folds_s: float
    folds_wall_s: float
    total_s: float

    def to_dict(self) -> dict[str, Any]:
        return {"head_fits": self.head_fits, "heads_s": round(self.heads_s, 2),
                "label_free_s": round(self.label_free_s, 2), "folds_s": round(self.folds_s, 2),
                "folds_wall_s": round(self.folds_wall_s, 2), "total_s": round(self.total_s, 2)}


@dataclass(frozen=True)
class LOOEvaluation:
    """Leave-one-object-out over every annotated object.

    Attributes
    ----------
    schema : Schema
    conditions : tuple of EvidenceSetting
        The environment conditions (``none``, ``head``, ``room``).
    ablation : tuple of EvidenceSetting
        The source ablation; its reference, every perceived source, is the ``head`` condition.
    perceived : tuple of str
        The sources the views' posteriors carry.
    source_attributes : Mapping[str, tuple[str, ...]]
        Each perceived source -> the attributes it speaks of (schema order).
    headline : (str, str)
        The setting and reasoner of the headline figures.
    metrics : Mapping[(str, str), AffordanceMetrics]
        (setting name, reasoner) -> the metrics over every object's held-out views.
    folds : tuple of FoldResult
        One per object, by name.
    attribute_accuracy : Mapping[str, Mapping[str, float]]
        attribute -> source (``fused``: under the headline setting) -> share of held-out views
        whose most likely entity is the annotated one (the environment: one of its two rooms).
    grid : TuningGrid
    timing : Timing
    thesis : KBEvaluation
        The three conditions over every held-out view, in the layout of the split protocol,
        for its tables and figures.
    """

    schema: Schema
    conditions: tuple[EvidenceSetting, ...]
    ablation: tuple[EvidenceSetting, ...]
    perceived: tuple[str, ...]
    headline: tuple[str, str]
    metrics: Mapping[tuple[str, str], AffordanceMetrics]
    folds: tuple[FoldResult, ...]
    attribute_accuracy: Mapping[str, Mapping[str, float]]
    grid: TuningGrid
    timing: Timing
    thesis: KBEvaluation = field(repr=False)
    source_attributes: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    @property
    def n_objects(self) -> int:
        return len(self.folds)

    @property
    def n_views(self) -> int:
        return sum(f.test_views for f in self.folds)

    def scores(self, setting: str | None = None, reasoner: str | None = None) -> AffordanceMetrics:
        """The metrics of ``setting`` and ``reasoner`` (default: the headline's)."""
        key = (setting or self.headline[0], reasoner or self.headline[1])
        if key not in self.metrics:
            known = ", ".join(f"{s}/{r}" for s, r in self.metrics)
            raise InputError(f"expected a setting and reasoner among {known}, got {key[0]}/{key[1]}")
        return self.metrics[key]

    def setting(self, name: str) -> EvidenceSetting:
        """The condition or ablation setting called ``name``."""
        for setting in (*self.conditions, *self.ablation):
            if setting.name == name:
                return setting
        known = ", ".join(s.name for s in (*self.conditions, *self.ablation))
        raise InputError(f"expected a setting among {known}, got {name!r}")

    def to_dict(self) -> dict[str, Any]:
        reasoners = sorted({r for _, r in self.metrics})
        headline = self.scores()

        def summary(setting: EvidenceSetting, reasoner: str) -> dict[str, Any]:
            return {"setting": setting.name, "label": setting.label, "reasoner": reasoner,
                    **self.metrics[(setting.name, reasoner)].to_dict(objects=False)}

        return {
            "protocol": "loo",
            "schema": self.schema.name,
            "objects": self.n_objects,
            "views": self.n_views,
            "perceived_sources": list(self.perceived),
            "source_attributes": {s: list(a) for s, a in self.source_attributes.items()},
            "headline": {"setting": self.headline[0], "reasoner": self.headline[1],
                         **{m: headline.metric(m).to_dict() for m in METRICS}},
            "per_object": [o.to_dict() for o in headline.objects],
            "confusion": {"affordances": list(headline.affordances), "rows": "primary", "columns": "predicted",
                          "counts": headline.confusion.tolist()},
            "conditions": [summary(s, r) for s in self.conditions for r in reasoners],
            "ablation": [summary(s, r) for s in self.ablation for r in reasoners],
            "attribute_accuracy": {a: {s: round(v, 4) for s, v in by.items()}
                                   for a, by in self.attribute_accuracy.items()},
            "tuning_grid": self.grid.to_dict(),
            "folds": [f.to_dict() for f in self.folds],
            "timing": self.timing.to_dict(),
            "affordances": list(self.schema.affordances),
        }
