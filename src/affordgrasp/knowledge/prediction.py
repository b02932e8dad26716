"""What the knowledge base says of one observation: ranked affordances, the ranked path, the
attributes that decided, and whether the evidence separates the best affordances.

Saying "unsure"
---------------
Every prediction carries the *margin* between its two best affordance probabilities, the
*normalised entropy* of its affordances (their probabilities scaled to sum to 1, entropy over
log of their number: 0 when one affordance takes everything, 1 when all are equal) and an
``unsure`` flag, true when the margin is below :attr:`UncertaintyOptions.margin`. Its
explanation names the *missing evidence* (schema attributes the observation has no posterior
for) and the *conflicting evidence*: each observed attribute's most likely entity e *votes* for
the affordance z it supports most, the one with the largest Bayes factor
P(a_k = e | z) / P(a_k = e | not z) in the bayes tables (both reasoners alike), if that factor
reaches :attr:`UncertaintyOptions.vote_bayes_factor`; when the votes name more than one
affordance every vote is listed ("shape (cylinder) says to_contain, meaning (edible) says
to_eat"). An attribute the knowledge base learnt nothing about (no training observation had
it) casts no vote.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from affordgrasp.errors import InputError
from affordgrasp.knowledge.regions import RegionRanking

__all__ = ["Contribution", "PathStep", "Prediction", "UncertaintyOptions", "Vote", "margin_and_entropy"]


@dataclass(frozen=True)
class UncertaintyOptions:
    """When a prediction says it is unsure.

    Attributes
    ----------
    margin : float
        Probability (dimensionless, in [0, 1]) by which the best affordance must lead the
        second best for the prediction to be sure; below it the prediction is ``unsure``.
        The default, 0.1, is set a priori, from how much the knowledge base can know: its
        probabilities are frequencies over a few dozen annotated objects, and a frequency over
        n = 25 objects has a standard error of up to 0.5 / sqrt(25) = 0.1, so two affordances
        closer than that are not told apart by what was learnt. It was not tuned on any
        outcome. 0 never says unsure, 1 always does.
    vote_bayes_factor : float
        Bayes factor (dimensionless, >= 1) an attribute's most likely entity must give an
        affordance to count as pointing to it when conflicting evidence is named. The default,
        3, is where Kass and Raftery's scale (1995) starts calling evidence positive (below it,
        "not worth more than a bare mention"), so weak evidence is not reported as a conflict.
    """

    margin: float = 0.1
    vote_bayes_factor: float = 3.0

    def __post_init__(self) -> None:
        if isinstance(self.margin, bool) or not isinstance(self.margin, (int, float)) \
                or not 0.0 <= float(self.margin) <= 1.0:
            raise InputError(f"expected margin as a number in [0, 1], got {self.margin!r}")
        factor = self.vote_bayes_factor
        if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not 1.0 <= float(factor) < math.inf:
            raise InputError(f"expected vote_bayes_factor as a finite number >= 1, got {factor!r}")
        object.__setattr__(self, "margin", float(self.margin))
        object.__setattr__(self, "vote_bayes_factor", float(factor))


@dataclass(frozen=True)
class Vote:
    """What one observed attribute says on its own: its most likely ``entity`` supports
    ``affordance`` most, by the Bayes factor ``bayes_factor``
    P(attribute = entity | affordance) / P(attribute = entity | not affordance)."""

    attribute: str
    entity: str
    affordance: str
    bayes_factor: float

    def to_dict(self) -> dict[str, Any]:
        return {"attribute": self.attribute, "entity": self.entity, "affordance": self.affordance,
                "bayes_factor": round(self.bayes_factor, 6)}

    def __str__(self) -> str:
        return f"{self.attribute} ({self.entity}) says {self.affordance}"


@dataclass(frozen=True)
class PathStep:
    """One attribute on the ranked path.

    ``entities`` are the chosen value(s) (several for multi-context attributes), ``weights``
    the normalised Psi-weighted scores of every entity of the attribute (schema order), and
    ``observed`` False when the attribute had no evidence and the step follows Psi alone.
    """

    attribute: str
    entities: tuple[str, ...]
    weights: Mapping[str, float]
    observed: bool

    def to_dict(self) -> dict[str, Any]:
        return {"attribute": self.attribute, "entities": list(self.entities), "observed": self.observed,
                "weights": {k: round(v, 6) for k, v in self.weights.items()}}


@dataclass(frozen=True)
class Contribution:
    """How much one attribute moved the prediction: the change it made to the best
    affordance's log-odds (bayes), or the impurity its tests removed on the decision path,
    over all affordances together (tree)."""

    attribute: str
    value: float
    evidence: str

    def to_dict(self) -> dict[str, Any]:
        return {"attribute": self.attribute, "value": round(self.value, 6), "evidence": self.evidence}


@dataclass(frozen=True)
class Prediction:
    """Ranked affordances for one observation, with their explanation.

    Attributes
    ----------
    affordances : tuple of (str, float)
        Every affordance of the schema with its probability of holding, best first.
    holds : tuple of str
        Those at or above the knowledge base's threshold (at least the best one).
    path : tuple of PathStep
        The ranked path through the hierarchy.
    contributions : tuple of Contribution
        Attributes ordered by how much they moved the best affordance, strongest first.
    reasoner : str
    missing : tuple of str
        Attributes that had no evidence (the missing evidence), schema order.
    margin : float
        Probability of the best affordance minus that of the second (the best's own
        probability for a schema of one affordance), in [0, 1].
    entropy : float
        Normalised entropy of the affordances, in [0, 1] (0 for a schema of one affordance).
    unsure : bool
        True when ``margin`` is below the knowledge base's :attr:`UncertaintyOptions.margin`.
    conflicts : tuple of Vote
        The conflicting evidence: every observed attribute's vote when the votes name more than
        one affordance, schema order; empty when they agree.
    unsure_margin : float
        The threshold ``unsure`` was decided with.
    regions : RegionRanking or None
        The grasp regions for the best affordance, ranked, and the factors that decided them
        (None when the knowledge base learnt no regions).
    """

    name: str
    affordances: tuple[tuple[str, float], ...]
    holds: tuple[str, ...]
    path: tuple[PathStep, ...]
    contributions: tuple[Contribution, ...]
    reasoner: str
    missing: tuple[str, ...]
    margin: float = 0.0
    entropy: float = 0.0
    unsure: bool = False
    conflicts: tuple[Vote, ...] = ()
    unsure_margin: float = UncertaintyOptions().margin
    regions: RegionRanking | None = None

    @property
    def best(self) -> str:
        return self.affordances[0][0]

    @property
    def decided_by(self) -> str | None:
        """The attribute that moved the best affordance most (None without evidence)."""
        return self.contributions[0].attribute if self.contributions else None

    @property
    def summary(self) -> str:
        """One line: sure or unsure between the two best, then the missing and conflicting evidence."""
        (first, p1), *rest = self.affordances
        if rest:
            second, p2 = rest[0]
            text = (f"unsure: {first} {p1:.2f} vs {second} {p2:.2f} (margin {self.margin:.2f} < "
                    f"{self.unsure_margin:.2f})" if self.unsure
                    else f"{first} {p1:.2f}, ahead of {second} {p2:.2f} by {self.margin:.2f}")
        else:
            text = f"{'unsure: ' if self.unsure else ''}{first} {p1:.2f}"
        if self.missing:
            text += f"; missing evidence: {', '.join(self.missing)}"
        if self.conflicts:
            text += f"; conflicting evidence: {', '.join(map(str, self.conflicts))}"
        return text

    def explanation(self) -> dict[str, Any]:
        """The explanation as plain JSON (the ``explanation`` of :meth:`to_dict`); with regions,
        ``regions`` says which factor (an attribute, or ``"affordance"``) decided the best region
        over the second by how much (log-ratios, strongest first)."""
        out = {"path": [s.to_dict() for s in self.path],
               "decided_by": self.decided_by,
               "contributions": [c.to_dict() for c in self.contributions],
               "summary": self.summary,
               "missing_evidence": list(self.missing),
               "conflicting_evidence": [v.to_dict() for v in self.conflicts]}
        if self.regions is not None:
            out["regions"] = {"for_affordance": self.regions.affordance, "decided_by": self.regions.decided_by,
                              "contributions": [{"factor": f, "log_ratio": round(v, 6)}
                                                for f, v in self.regions.contributions]}
        return out

    def to_dict(self) -> dict[str, Any]:
        out = {"name": self.name, "reasoner": self.reasoner,
               "affordances": [{"name": a, "probability": round(p, 6)} for a, p in self.affordances],
               "holds": list(self.holds), "missing": list(self.missing),
               "margin": round(self.margin, 6), "entropy": round(self.entropy, 6), "unsure": self.unsure}
        if self.regions is not None:
            out["regions"] = [{"name": g, "probability": round(p, 6)} for g, p in self.regions.regions]
        return {**out, "explanation": self.explanation()}


def margin_and_entropy(probabilities: Sequence[float]) -> tuple[float, float]:
    """Best minus second best probability, and the normalised entropy of the probabilities
    scaled to sum to 1 (all equal when they are all 0)."""
    p = np.sort(np.asarray(probabilities, dtype=np.float64))[::-1]
    margin = float(p[0] - (p[1] if len(p) > 1 else 0.0))
    if len(p) < 2:
        return margin, 0.0
    total = p.sum()
    q = p / total if total > 0.0 else np.full(len(p), 1.0 / len(p))
    q = q[q > 0.0]
    entropy = float(-(q * np.log(q)).sum() / math.log(len(p)))
    return min(max(margin, 0.0), 1.0), min(max(entropy, 0.0), 1.0)
