"""What each leave-one-object-out fold tunes, from which grid, and how it chooses.

Perception settings that were set by hand while looking at the built-in data set are chosen
again in every fold, from the fold's training objects only:

``label_free_weight``
    The fusion weight of every label-free source relative to the trained image head (the
    pooled product's exponents, :class:`~affordgrasp.perception.fusion.FusionOptions`): each
    label-free source's default weight (superquadric 0.5 and ImageNet 0.7, set from how often
    they named the built-in views' annotated entities; 1 for a source not listed) is
    multiplied by it. The head and a named room keep theirs. Grid: 0.25, 0.5, 1, 2.
``irregular_residual``
    The superquadric fit residual (over the mean semi-axis) above which the superquadric's
    shape source says ``irregular`` (:class:`~affordgrasp.perception.sources.ShapeRules`, set
    from the built-in views' residuals). Grid: 0.08, 0.12, 0.16, about the default.

``class_prior``
    The knowledge base's class prior (:class:`~affordgrasp.knowledge.kb.KnowledgeBase`):
    ``balanced`` (every affordance alike before the evidence, the default) or ``training`` (the
    training views' frequencies). Grid: both.

Each of the 24 candidates is scored by an inner cross-validation over the fold's training
objects (:class:`~sklearn.model_selection.GroupKFold`, an object's views never split): the
knowledge base learns from the other inner folds' views and ranks the held-out ones with the
``bayes`` reasoner, and the candidate's score is the balanced top-1 over the inner held-out
objects (:func:`~affordgrasp.evaluation.metrics.balanced_top1`). The best score wins; ties go
to the balanced prior, then to the candidate nearest the defaults (``label_free_weight`` 1,
the options' own residual), then to the grid order. The training views' posteriors come from
heads that saw neither the fold's held-out object nor the view's object, but may have seen
another inner fold's object: the inner scores can be a little optimistic, alike for every
candidate.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp._checks import check_count
from affordgrasp.errors import InputError
from affordgrasp.evaluation.evidence_settings import HEAD, ROOM
from affordgrasp.evaluation.metrics import balanced_top1
from affordgrasp.knowledge.evidence import LabelledObservation, Observation
from affordgrasp.knowledge.kb import CLASS_PRIORS, KnowledgeBase
from affordgrasp.knowledge.schema import Schema
from affordgrasp.perception.fusion import FusionOptions
from affordgrasp.perception.perceiver import PerceptionOptions

__all__ = ["Candidate", "TuningGrid", "TuningResult", "bayes_ranking", "cross_validated_balanced_top1", "tune"]


@dataclass(frozen=True)
class Candidate:
    """One point of the grid (see the module docstring; the numbers dimensionless)."""

    label_free_weight: float
    irregular_residual: float
    class_prior: str = "balanced"

    def __post_init__(self) -> None:
        if self.class_prior not in CLASS_PRIORS:
            raise InputError(f"expected class_prior in {', '.join(CLASS_PRIORS)}, got {self.class_prior!r}")

    @property
    def perceptual(self) -> Candidate:
        """This candidate's perception settings alone (the views it shows do not depend on the
        class prior, so they are computed once for both)."""
        return Candidate(self.label_free_weight, self.irregular_residual)

    def perception(self, options: PerceptionOptions) -> PerceptionOptions:
        """``options`` with this candidate's shape rules."""
        rules = dataclasses.replace(options.shape_rules, irregular_residual=self.irregular_residual)
        return dataclasses.replace(options, shape_rules=rules)

    def fusion(self, options: FusionOptions, sources: Iterable[str]) -> FusionOptions:
        """``options`` with the weight of every label-free source among ``sources`` scaled."""
        weights = dict(options.weights)
        for source in sources:
            if source not in (HEAD, ROOM):
                weights[source] = float(options.weights.get(source, 1.0)) * self.label_free_weight
        return dataclasses.replace(options, weights=weights)

    def to_dict(self) -> dict[str, float | str]:
        return {"label_free_weight": self.label_free_weight, "irregular_residual": self.irregular_residual,
                "class_prior": self.class_prior}


def _values(values: Any, name: str) -> tuple[float, ...]:
    out = tuple(values)
    if not out or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0
                      for v in out) or len(set(out)) != len(out):
        raise InputError(f"expected {name} as distinct positive numbers (at least one), got {values!r}")
    return tuple(float(v) for v in out)


@dataclass(frozen=True)
class TuningGrid:
    """The values each fold tries (see the module docstring)."""

    label_free_weight: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0)
    irregular_residual: tuple[float, ...] = (0.08, 0.12, 0.16)
    class_prior: tuple[str, ...] = CLASS_PRIORS

    def __post_init__(self) -> None:
        object.__setattr__(self, "label_free_weight", _values(self.label_free_weight, "label_free_weight"))
        object.__setattr__(self, "irregular_residual", _values(self.irregular_residual, "irregular_residual"))
        priors = tuple(self.class_prior) if not isinstance(self.class_prior, str) else (self.class_prior,)
        if not priors or len(set(priors)) != len(priors) or any(p not in CLASS_PRIORS for p in priors):
            raise InputError(f"expected class_prior as distinct names among {', '.join(CLASS_PRIORS)}, "
                             f"got {self.class_prior!r}")
        object.__setattr__(self, "class_prior", priors)

    def candidates(self, options: PerceptionOptions = PerceptionOptions()) -> tuple[Candidate, ...]:
        """Every combination, in order of preference on ties: the balanced prior first, then
        nearest the defaults (in log distance), then grid order."""
        default = options.shape_rules.irregular_residual
        grid = [Candidate(w, r, p) for p in self.class_prior for w in self.label_free_weight
                for r in self.irregular_residual]
        return tuple(sorted(grid, key=lambda c: (c.class_prior != "balanced", abs(np.log(c.label_free_weight))
                                                 + abs(np.log(c.irregular_residual / default)))))

    def to_dict(self) -> dict[str, list[float] | list[str]]:
        return {"label_free_weight": list(self.label_free_weight), "irregular_residual": list(self.irregular_residual),
                "class_prior": list(self.class_prior)}


@dataclass(frozen=True)
class TuningResult:
    """What one fold chose.

    Attributes
    ----------
    chosen : Candidate
    candidates : tuple of Candidate
        In preference order.
    scores : tuple of float
        Each candidate's inner cross-validated balanced top-1 (NaN: not scored, too few
        training objects for an inner split).
    groups : frozenset of str
        The objects whose views the tuning saw.
    """

    chosen: Candidate
    candidates: tuple[Candidate, ...]
    scores: tuple[float, ...]
    groups: frozenset[str]

    @property
    def score(self) -> float:
        return self.scores[self.candidates.index(self.chosen)]

    def to_dict(self) -> dict[str, Any]:
        return {**self.chosen.to_dict(), "inner_balanced_top1": None if np.isnan(self.score) else round(self.score, 4),
                "scores": [{**c.to_dict(), "inner_balanced_top1": None if np.isnan(s) else round(s, 4)}
                           for c, s in zip(self.candidates, self.scores)]}


def bayes_ranking(kb: KnowledgeBase, observation: Observation) -> tuple[str, ...]:
    """The affordances best first by the ``bayes`` reasoner: the order of
    :meth:`KnowledgeBase.predict`'s, from the log-odds alone (no explanation is built)."""
    log_odds, _ = kb.bayes_log_odds(observation)
    return tuple(kb.schema.affordances[i] for i in np.argsort(-log_odds, kind="stable"))


def cross_validated_balanced_top1(schema: Schema, labelled: Sequence[LabelledObservation], groups: Sequence[str],
                                  primary: Sequence[str], *, folds: int = 3, class_prior: str = "balanced") -> float:
    """Balanced top-1 of the ``bayes`` reasoner over grouped inner folds (NaN with fewer than
    two groups): ``labelled`` views, their ``groups`` (objects) and ``primary`` affordances,
    row for row; the knowledge bases with ``class_prior``."""
    from sklearn.model_selection import GroupKFold

    groups_arr = np.asarray(groups)
    n_splits = min(folds, len(set(groups)))
    if n_splits < 2:
        return float("nan")
    hits: NDArray[np.float64] = np.zeros(len(labelled))
    for train, test in GroupKFold(n_splits=n_splits).split(np.zeros(len(labelled)), groups=groups_arr):
        kb = KnowledgeBase(schema, class_prior=class_prior).fit([labelled[i] for i in train])
        for i in test:
            hits[i] = float(bayes_ranking(kb, labelled[i].observation)[0] == primary[i])
    names = sorted(set(groups))
    per_object = [hits[groups_arr == g].mean() for g in names]
    first = {g: p for g, p in zip(groups, primary)}
    return balanced_top1([first[g] for g in names], per_object)


def tune(schema: Schema, candidates: Sequence[Candidate], labelled: Sequence[Sequence[LabelledObservation]],
         groups: Sequence[str], primary: Sequence[str], *, folds: int = 3) -> TuningResult:
    """The candidate with the best inner balanced top-1 (see the module docstring).

    ``labelled[k]`` are the fold's training views as candidate ``k`` shows them, row for row
    with ``groups`` and ``primary``; ``candidates`` in preference order.
    """
    check_count(folds, "folds")
    if len(labelled) != len(candidates) or not candidates:
        raise InputError(f"expected one set of views per candidate ({len(candidates)}), got {len(labelled)}")
    scores = tuple(cross_validated_balanced_top1(schema, views, groups, primary, folds=folds,
                                                 class_prior=candidate.class_prior)
                   for candidate, views in zip(candidates, labelled))
    finite = [k for k, s in enumerate(scores) if np.isfinite(s)]
    best = max(finite, key=lambda k: (scores[k], -k)) if finite else 0
    return TuningResult(candidates[best], tuple(candidates), scores, frozenset(groups))
