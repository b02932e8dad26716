"""The affordance knowledge base of thesis section 4.2, and two reasoners over it.

Entities are the schema's attribute values and affordances. Relations between entities of
consecutive attributes in the hierarchy (shape -> texture -> category -> environment ->
affordance, thesis figure 4.4) carry weights Psi: ``psi_[k][i, j]`` is how strongly entity
``i`` of attribute ``k`` leads to entity ``j`` of attribute ``k + 1``, estimated as the
smoothed conditional frequency P(j | i) of the two among the labelled observations, each
observation counted with its posteriors (soft counts, so posteriors from images and one-hot
facts from evidence files are learnt the same way). The *ranked path* walks the hierarchy:
the best entity of each attribute given the object's posterior and the Psi from the entity
chosen before it (thesis: "Psi offers a way to rank on the next best entity candidate").

Two reasoners turn an :class:`~affordgrasp.knowledge.evidence.Observation` into ranked
affordances:

``"tree"``
    The thesis's predictive model (eq. 4.2): a decision tree over the posterior vector
    y = (y_1 ... y_n), here one multi-output tree with one yes/no output per affordance.
    Attributes with several contexts (environment) enter as one block per context, the
    context's probability at its entity, as in thesis figure 4.10 (context_1, context_2).
    Missing evidence is imputed with the training mean: a tree has no principled answer to
    it, which is why the second reasoner exists.
``"bayes"``
    A probabilistic model that keeps its probabilities meaningful when evidence is missing:
    for each affordance z, a naive-Bayes model P(z) prod_k P(a_k | z) over the attributes,
    learnt from soft counts with Laplace smoothing. A posterior q_k is taken as virtual
    evidence (likelihood q_k(e) on each entity e), so P(z | y) is proportional to
    P(z) prod_k sum_e P(e | z) q_k(e); a missing attribute is marginalised out exactly by
    leaving its factor out. Affordances are separate yes/no variables, so several can hold at
    once. Each attribute's factor is a log-odds term: the explanation ranks attributes by it.

Training labels follow pracmln's closed world: an affordance a record does not state is false.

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
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from affordgrasp._checks import check_count
from affordgrasp.errors import InputError, UnknownLabelError
from affordgrasp.knowledge.evidence import LabelledObservation, Observation
from affordgrasp.knowledge.schema import Schema

__all__ = ["KnowledgeBase", "Prediction", "PathStep", "Contribution", "Vote", "UncertaintyOptions", "REASONERS"]

Reasoner = Literal["bayes", "tree"]
REASONERS: tuple[str, ...] = ("bayes", "tree")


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
        """The explanation as plain JSON (the ``explanation`` of :meth:`to_dict`)."""
        return {"path": [s.to_dict() for s in self.path],
                "decided_by": self.decided_by,
                "contributions": [c.to_dict() for c in self.contributions],
                "summary": self.summary,
                "missing_evidence": list(self.missing),
                "conflicting_evidence": [v.to_dict() for v in self.conflicts]}

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "reasoner": self.reasoner,
                "affordances": [{"name": a, "probability": round(p, 6)} for a, p in self.affordances],
                "holds": list(self.holds), "missing": list(self.missing),
                "margin": round(self.margin, 6), "entropy": round(self.entropy, 6), "unsure": self.unsure,
                "explanation": self.explanation()}


def _margin_and_entropy(probabilities: Sequence[float]) -> tuple[float, float]:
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


def _soft_counts(rows: NDArray[np.float64], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """(n_outputs, n_entities) sum over observations of weight x posterior."""
    return weights.T @ rows


class KnowledgeBase:
    """Entities, weighted relations Psi and the two reasoners, learnt from labelled observations.

    Parameters
    ----------
    schema : Schema
    smoothing : float
        Laplace pseudo-count added to every soft count (Psi, bayes likelihoods, priors).
    threshold : float
        Probability at or above which an affordance is said to hold.
    tree_min_samples_leaf : int
        Minimum observations in a leaf of the decision tree.
    random_state : int
        Seed of the decision tree's tie-breaking.
    uncertainty : UncertaintyOptions
        When a prediction says it is unsure.
    """

    def __init__(self, schema: Schema, *, smoothing: float = 1.0, threshold: float = 0.5,
                 tree_min_samples_leaf: int = 2, random_state: int = 0,
                 uncertainty: UncertaintyOptions = UncertaintyOptions()) -> None:
        if not 0.0 < threshold <= 1.0:
            raise InputError(f"expected threshold in (0, 1], got {threshold!r}")
        check_count(tree_min_samples_leaf, "tree_min_samples_leaf")
        if not isinstance(uncertainty, UncertaintyOptions):
            raise InputError(f"expected uncertainty as UncertaintyOptions, got {type(uncertainty).__name__}")
        self.uncertainty = uncertainty
        self.schema = schema
        self.smoothing = smoothing
        self.threshold = threshold
        self.tree_min_samples_leaf = tree_min_samples_leaf
        self.random_state = random_state

    # -- learning -----------------------------------------------------------------------------
    def fit(self, labelled: Sequence[LabelledObservation]) -> KnowledgeBase:
        """Learn Psi, the bayes tables and the tree; returns self."""
        from sklearn.tree import DecisionTreeClassifier

        if not labelled:
            raise InputError("expected labelled observations to learn from, got none")
        if self.smoothing <= 0.0:
            raise InputError(f"expected a positive smoothing, got {self.smoothing}")
        for item in labelled:
            item.observation.check(self.schema)
            self.schema.check_labels("affordance", item.affordances)
        schema = self.schema
        targets = np.array([[item.affordances.get(z, 0.0) for z in schema.affordances] for item in labelled])
        alpha = self.smoothing

        self.likelihood_pos_: dict[str, NDArray[np.float64]] = {}
        self.likelihood_neg_: dict[str, NDArray[np.float64]] = {}
        self.evidence_counts_: dict[str, int] = {}
        for attribute in schema.attributes:
            seen = np.array([attribute.name in item.observation.posteriors for item in labelled])
            self.evidence_counts_[attribute.name] = int(seen.sum())
            rows = np.array([item.observation.posteriors[attribute.name].probabilities
                             for item in labelled if attribute.name in item.observation.posteriors])
            rows = rows.reshape(-1, len(attribute.entities))
            pos = _soft_counts(rows, targets[seen]) + alpha
            neg = _soft_counts(rows, 1.0 - targets[seen]) + alpha
            self.likelihood_pos_[attribute.name] = pos / pos.sum(axis=1, keepdims=True)
            self.likelihood_neg_[attribute.name] = neg / neg.sum(axis=1, keepdims=True)
        self.prior_ = (targets.sum(axis=0) + alpha) / (len(labelled) + 2.0 * alpha)

        # Psi between consecutive attributes, then from the last attribute to the affordances.
        self.psi_: list[NDArray[np.float64]] = []
        names = schema.attribute_names
        for upper, lower in zip(names[:-1], names[1:]):
            both = [item.observation.posteriors for item in labelled
                    if upper in item.observation.posteriors and lower in item.observation.posteriors]
            counts = np.full((len(schema.attribute(upper).entities), len(schema.attribute(lower).entities)), alpha)
            if both:
                counts += np.einsum("ri,rj->ij", np.array([p[upper].probabilities for p in both]),
                                    np.array([p[lower].probabilities for p in both]))
            self.psi_.append(counts / counts.sum(axis=1, keepdims=True))
        last = names[-1]
        seen = np.array([last in item.observation.posteriors for item in labelled])
        rows = np.array([item.observation.posteriors[last].probabilities for item in labelled
                         if last in item.observation.posteriors]).reshape(-1, len(schema.attribute(last).entities))
        hits = rows.T @ targets[seen] + alpha
        totals = rows.sum(axis=0)[:, None] + 2.0 * alpha
        self.psi_.append(hits / totals)  # P(affordance holds | entity of the last attribute)

        features = np.array([self._tree_row(item.observation, impute=False) for item in labelled])
        observed = ~np.isnan(features)
        self.feature_mean_ = np.where(observed.any(axis=0),
                                      np.nansum(np.where(observed, features, 0.0), axis=0)
                                      / np.maximum(observed.sum(axis=0), 1), 0.0)
        features = np.where(observed, features, self.feature_mean_)
        self.tree_ = DecisionTreeClassifier(min_samples_leaf=self.tree_min_samples_leaf,
                                            random_state=self.random_state)
        self.tree_.fit(features, (targets >= 0.5).astype(int))
        self.training_ = tuple(labelled)
        return self

    # -- features for the tree ------------------------------------------------------------------
    def feature_names(self) -> list[str]:
        """Names of the tree's input columns: ``attribute[:context_i]=entity``."""
        names = []
        for attribute in self.schema.attributes:
            for c in range(attribute.contexts):
                prefix = attribute.name if attribute.contexts == 1 else f"{attribute.name}:context_{c + 1}"
                names += [f"{prefix}={e}" for e in attribute.entities]
        return names

    def _feature_attributes(self) -> list[str]:
        return [a.name for a in self.schema.attributes for _ in range(a.contexts) for _ in a.entities]

    def _tree_row(self, observation: Observation, *, impute: bool = True) -> NDArray[np.float64]:
        blocks = []
        for attribute in self.schema.attributes:
            n = len(attribute.entities)
            posterior = observation.posteriors.get(attribute.name)
            if posterior is None:
                blocks += [np.full(n, np.nan)] * attribute.contexts
                continue
            if attribute.contexts == 1:
                blocks.append(posterior.probabilities)
                continue
            order = np.argsort(-posterior.probabilities, kind="stable")
            for c in range(attribute.contexts):
                block = np.zeros(n)
                block[order[c]] = posterior.probabilities[order[c]]
                blocks.append(block)
        row = np.concatenate(blocks)
        if impute:
            row = np.where(np.isnan(row), self.feature_mean_, row)
        return row

    # -- reasoning ------------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "tree_"):
            raise InputError("expected a fitted knowledge base, got one that was never fitted (call fit first)")

    def bayes_log_odds(self, observation: Observation) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
        """Log-odds of each affordance holding, and each observed attribute's term in it."""
        terms = {}
        for name, posterior in observation.posteriors.items():
            q = posterior.probabilities
            terms[name] = np.log(self.likelihood_pos_[name] @ q) - np.log(self.likelihood_neg_[name] @ q)
        total = np.log(self.prior_) - np.log1p(-self.prior_) + sum(terms.values(), np.zeros(len(self.prior_)))
        return total, terms

    def votes(self, observation: Observation) -> tuple[Vote, ...]:
        """Each observed attribute's vote, schema order: the affordance its most likely entity
        supports most (largest Bayes factor in the bayes tables), when that factor reaches
        ``uncertainty.vote_bayes_factor``. Attributes no training observation had cast none."""
        self._check_fitted()
        least = math.log(self.uncertainty.vote_bayes_factor)
        out = []
        for attribute in self.schema.attributes:
            posterior = observation.posteriors.get(attribute.name)
            if posterior is None or not self.evidence_counts_.get(attribute.name, 0):
                continue
            i = int(np.argmax(posterior.probabilities))
            log_factor = (np.log(self.likelihood_pos_[attribute.name][:, i])
                          - np.log(self.likelihood_neg_[attribute.name][:, i]))
            z = int(np.argmax(log_factor))
            if log_factor[z] >= least:
                out.append(Vote(attribute.name, attribute.entities[i], self.schema.affordances[z],
                                float(np.exp(log_factor[z]))))
        return tuple(out)

    def _tree_proba(self, row: NDArray[np.float64]) -> NDArray[np.float64]:
        probas = self.tree_.predict_proba(row[None, :])
        classes_per_output = self.tree_.classes_
        if len(self.schema.affordances) == 1:  # scikit-learn drops the per-output lists for one output
            probas, classes_per_output = [probas], [classes_per_output]
        out = np.zeros(len(self.schema.affordances))
        for j, (proba, classes) in enumerate(zip(probas, classes_per_output)):
            out[j] = proba[0, list(classes).index(1)] if 1 in classes else 0.0
        return out

    def _tree_contributions(self, row: NDArray[np.float64]) -> list[tuple[str, float, str]]:
        """Per attribute: the impurity its tests removed along the row's decision path (the
        tree's impurity is over all affordances together), and the tests themselves."""
        tree = self.tree_.tree_
        path = self.tree_.decision_path(row[None, :]).indices
        names, owners = self.feature_names(), self._feature_attributes()
        gains: dict[str, float] = {}
        tests: dict[str, list[str]] = {}
        for node in path:
            left, right = tree.children_left[node], tree.children_right[node]
            if left < 0:
                continue
            feature = tree.feature[node]
            w = tree.weighted_n_node_samples
            gain = (w[node] * tree.impurity[node] - w[left] * tree.impurity[left]
                    - w[right] * tree.impurity[right]) / w[0]
            owner = owners[feature]
            gains[owner] = gains.get(owner, 0.0) + float(gain)
            side = "<=" if row[feature] <= tree.threshold[node] else ">"
            tests.setdefault(owner, []).append(f"{names[feature]} {side} {tree.threshold[node]:.3g}")
        return [(a, g, "; ".join(tests[a])) for a, g in gains.items()]

    def ranked_path(self, observation: Observation) -> tuple[PathStep, ...]:
        """The thesis's hierarchical ranking: best entities attribute by attribute, each scored by
        the object's posterior times Psi from the entity chosen before it."""
        self._check_fitted()
        steps = []
        previous: int | None = None
        for k, attribute in enumerate(self.schema.attributes):
            posterior = observation.posteriors.get(attribute.name)
            score = posterior.probabilities.copy() if posterior is not None else np.ones(len(attribute.entities))
            if previous is not None:
                score = score * self.psi_[k - 1][previous]
            if score.sum() <= 0.0:
                score = np.ones_like(score)
            score = score / score.sum()
            order = np.argsort(-score, kind="stable")
            chosen = tuple(attribute.entities[i] for i in order[:attribute.contexts])
            steps.append(PathStep(attribute.name, chosen,
                                  {e: float(s) for e, s in zip(attribute.entities, score)}, posterior is not None))
            previous = int(order[0])
        return tuple(steps)

    def predict(self, observation: Observation, *, reasoner: Reasoner = "bayes") -> Prediction:
        """Ranked affordances for one observation, with the path and the attributes that moved it."""
        self._check_fitted()
        if reasoner not in REASONERS:
            raise UnknownLabelError(f"expected a reasoner in {', '.join(REASONERS)}, got {reasoner!r}")
        observation.check(self.schema)
        missing = tuple(a for a in self.schema.attribute_names if a not in observation.posteriors)
        if reasoner == "bayes":
            log_odds, terms = self.bayes_log_odds(observation)
            probabilities = 1.0 / (1.0 + np.exp(-log_odds))
            best = int(np.argmax(probabilities))
            raw = [(a, float(t[best]), observation.posteriors[a].reason or observation.posteriors[a].source)
                   for a, t in terms.items()]
            order = sorted(range(len(raw)), key=lambda i: -abs(raw[i][1]))
        else:
            row = self._tree_row(observation)
            probabilities = self._tree_proba(row)
            best = int(np.argmax(probabilities))
            raw = self._tree_contributions(row)
            order = sorted(range(len(raw)), key=lambda i: -raw[i][1])
        ranking = np.argsort(-probabilities, kind="stable")
        affordances = tuple((self.schema.affordances[i], float(probabilities[i])) for i in ranking)
        holds = tuple(a for a, p in affordances if p >= self.threshold) or (affordances[0][0],)
        contributions = tuple(Contribution(*raw[i]) for i in order)
        margin, entropy = _margin_and_entropy(probabilities)
        votes = self.votes(observation)
        conflicts = votes if len({v.affordance for v in votes}) > 1 else ()
        return Prediction(observation.name, affordances, holds, self.ranked_path(observation), contributions,
                          reasoner, missing, margin=margin, entropy=entropy,
                          unsure=margin < self.uncertainty.margin, conflicts=conflicts,
                          unsure_margin=self.uncertainty.margin)

    def predict_proba(self, observations: Sequence[Observation], *, reasoner: Reasoner = "bayes") -> NDArray[np.float64]:
        """(n, n_affordances) probability of each affordance holding, schema order."""
        out = np.empty((len(observations), len(self.schema.affordances)))
        for i, observation in enumerate(observations):
            prediction = self.predict(observation, reasoner=reasoner)
            lookup = dict(prediction.affordances)
            out[i] = [lookup[z] for z in self.schema.affordances]
        return out

    def relations(self) -> list[tuple[str, str, str, str, float]]:
        """Every weighted relation: (attribute, entity, next attribute or "affordance", entity, psi)."""
        self._check_fitted()
        names = list(self.schema.attribute_names) + ["affordance"]
        out = []
        for k, psi in enumerate(self.psi_):
            upper = self.schema.attribute(names[k]).entities
            lower = self.schema.affordances if names[k + 1] == "affordance" else self.schema.attribute(names[k + 1]).entities
            out += [(names[k], upper[i], names[k + 1], lower[j], float(psi[i, j]))
                    for i in range(len(upper)) for j in range(len(lower))]
        return out

    def describe(self) -> Mapping[str, Any]:
        """Counts for a summary."""
        self._check_fitted()
        return {"schema": self.schema.name, "observations": len(self.training_),
                "entities": sum(len(a.entities) for a in self.schema.attributes) + len(self.schema.affordances),
                "relations": len(self.relations()), "tree_leaves": int(self.tree_.get_n_leaves())}
