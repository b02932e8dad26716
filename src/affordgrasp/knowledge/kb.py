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

With a schema that has grasp regions (``Schema.region``), the knowledge base also learns
P(region | attributes, affordance) (:mod:`affordgrasp.knowledge.regions`), and every prediction
ranks the regions for its best affordance.

What a prediction holds, and when it says "unsure", is in :mod:`affordgrasp.knowledge.prediction`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from affordgrasp._checks import check_count
from affordgrasp.errors import InputError, UnknownLabelError
from affordgrasp.knowledge.evidence import LabelledObservation, Observation
from affordgrasp.knowledge.prediction import (
    Contribution,
    PathStep,
    Prediction,
    UncertaintyOptions,
    Vote,
)
from affordgrasp.knowledge.regions import RegionModel
from affordgrasp.knowledge.schema import Schema

__all__ = ["CLASS_PRIORS", "KnowledgeBase", "REASONERS"]

Reasoner = Literal["bayes", "tree"]
REASONERS: tuple[str, ...] = ("bayes", "tree")
CLASS_PRIORS: tuple[str, ...] = ("balanced", "training")


def _blocks(schema: Schema, observations: Sequence[Observation]
            ) -> dict[str, tuple[NDArray[np.bool_], NDArray[np.float64]]]:
    """Per attribute: which observations have a posterior (n,) and the posteriors (n, n_entities),
    zero rows where missing."""
    out = {}
    for attribute in schema.attributes:
        found = [o.posteriors.get(attribute.name) for o in observations]
        mask = np.array([f is not None for f in found], dtype=bool)
        q = np.zeros((len(observations), len(attribute.entities)))
        if mask.any():
            q[mask] = np.array([f.probabilities for f in found if f is not None])
        out[attribute.name] = (mask, q)
    return out


def _margins_and_entropies(probabilities: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`~affordgrasp.knowledge.prediction.margin_and_entropy` for each row of (n, m)."""
    n, m = probabilities.shape
    p = -np.sort(-probabilities, axis=1)
    margin = p[:, 0] - (p[:, 1] if m > 1 else 0.0)
    if m < 2:
        return margin, np.zeros(n)
    total = p.sum(axis=1, keepdims=True)
    q = np.where(total > 0.0, p / np.where(total > 0.0, total, 1.0), 1.0 / m)
    logs = np.log(np.where(q > 0.0, q, 1.0))
    entropy = -(q * logs).sum(axis=1) / math.log(m)
    return np.clip(margin, 0.0, 1.0), np.clip(entropy, 0.0, 1.0)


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
    class_prior : "balanced" or "training"
        The prior odds the bayes reasoner starts from. ``"training"``: each affordance's share of
        the training observations. ``"balanced"``: the same prior for every affordance (the mean
        of those shares, so probabilities keep their overall level): how often a catalogue holds
        each kind of object says nothing about the next object a robot meets, and the learnt
        shares would otherwise outvote the evidence for every rare affordance.
    """

    def __init__(self, schema: Schema, *, smoothing: float = 1.0, threshold: float = 0.5,
                 tree_min_samples_leaf: int = 2, random_state: int = 0,
                 uncertainty: UncertaintyOptions = UncertaintyOptions(),
                 class_prior: Literal["balanced", "training"] = "balanced") -> None:
        if class_prior not in CLASS_PRIORS:
            raise InputError(f"expected class_prior in {', '.join(CLASS_PRIORS)}, got {class_prior!r}")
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
        self.class_prior = class_prior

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
        # log Bayes factor P(e | z) / P(e | not z), (n_affordances, n_entities), for the votes.
        self.log_factor_ = {name: np.log(self.likelihood_pos_[name]) - np.log(self.likelihood_neg_[name])
                            for name in self.likelihood_pos_}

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
        with_regions = schema.region is not None and any(item.regions for item in labelled)
        self.regions_ = RegionModel.fit(schema, labelled, smoothing=alpha) if with_regions else None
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

    def _prior_log_odds(self) -> NDArray[np.float64]:
        """(n_affordances,) the bayes reasoner's prior log-odds (see ``class_prior``)."""
        prior = self.prior_ if self.class_prior == "training" else np.full_like(self.prior_, self.prior_.mean())
        return np.log(prior) - np.log1p(-prior)

    def bayes_log_odds(self, observation: Observation) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
        """Log-odds of each affordance holding, and each observed attribute's term in it."""
        terms = {}
        for name, posterior in observation.posteriors.items():
            q = posterior.probabilities
            terms[name] = np.log(self.likelihood_pos_[name] @ q) - np.log(self.likelihood_neg_[name] @ q)
        total = self._prior_log_odds() + sum(terms.values(), np.zeros(len(self.prior_)))
        return total, terms

    def votes(self, observation: Observation) -> tuple[Vote, ...]:
        """Each observed attribute's vote, schema order: the affordance its most likely entity
        supports most (largest Bayes factor in the bayes tables), when that factor reaches
        ``uncertainty.vote_bayes_factor``. Attributes no training observation had cast none."""
        self._check_fitted()
        return self._votes(_blocks(self.schema, [observation]), 1)[0]

    def _votes(self, blocks: Mapping[str, tuple[NDArray[np.bool_], NDArray[np.float64]]], n: int
               ) -> list[tuple[Vote, ...]]:
        least = math.log(self.uncertainty.vote_bayes_factor)
        out: list[list[Vote]] = [[] for _ in range(n)]
        for attribute in self.schema.attributes:
            mask, q = blocks[attribute.name]
            if not mask.any() or not self.evidence_counts_.get(attribute.name, 0):
                continue
            entity = q.argmax(axis=1)
            factors = self.log_factor_[attribute.name][:, entity]  # (n_affordances, n)
            z = factors.argmax(axis=0)
            strength = factors[z, np.arange(n)]
            for k in np.flatnonzero(mask & (strength >= least)).tolist():
                out[k].append(Vote(attribute.name, attribute.entities[entity[k]], self.schema.affordances[z[k]],
                                   float(np.exp(strength[k]))))
        return [tuple(v) for v in out]

    def _tree_proba(self, rows: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n, n_affordances) for (n, n_features) rows."""
        probas = self.tree_.predict_proba(rows)
        classes_per_output = self.tree_.classes_
        if len(self.schema.affordances) == 1:  # scikit-learn drops the per-output lists for one output
            probas, classes_per_output = [probas], [classes_per_output]
        out = np.zeros((len(rows), len(self.schema.affordances)))
        for j, (proba, classes) in enumerate(zip(probas, classes_per_output)):
            out[:, j] = proba[:, list(classes).index(1)] if 1 in classes else 0.0
        return out

    def _tree_contributions(self, row: NDArray[np.float64], path: NDArray[np.intp] | None = None
                            ) -> list[tuple[str, float, str]]:
        """Per attribute: the impurity its tests removed along the row's decision path (the
        tree's impurity is over all affordances together), and the tests themselves; ``path``
        the path's nodes when already known."""
        tree = self.tree_.tree_
        if path is None:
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
        return self._ranked_paths(_blocks(self.schema, [observation]), 1)[0]

    def _ranked_paths(self, blocks: Mapping[str, tuple[NDArray[np.bool_], NDArray[np.float64]]], n: int
                      ) -> list[tuple[PathStep, ...]]:
        steps: list[list[PathStep]] = [[] for _ in range(n)]
        previous: NDArray[np.intp] | None = None
        for k, attribute in enumerate(self.schema.attributes):
            mask, q = blocks[attribute.name]
            score = np.where(mask[:, None], q, 1.0)
            if previous is not None:
                score = score * self.psi_[k - 1][previous]
            total = score.sum(axis=1, keepdims=True)
            empty = total[:, 0] <= 0.0
            if empty.any():
                score[empty], total[empty] = 1.0, float(score.shape[1])
            score = score / total
            order = np.argsort(-score, axis=1, kind="stable")
            chosen = order[:, :attribute.contexts].tolist()
            weights, observed = score.tolist(), mask.tolist()
            entities = attribute.entities
            for i in range(n):
                steps[i].append(PathStep(attribute.name, tuple(entities[j] for j in chosen[i]),
                                         dict(zip(entities, weights[i])), observed[i]))
            previous = order[:, 0]
        return [tuple(path) for path in steps]

    def predict(self, observation: Observation, *, reasoner: Reasoner = "bayes") -> Prediction:
        """Ranked affordances for one observation, with the path and the attributes that moved it."""
        return self.predict_many([observation], reasoner=reasoner)[0]

    def predict_many(self, observations: Sequence[Observation], *, reasoner: Reasoner = "bayes") -> list[Prediction]:
        """:meth:`predict` for each observation, in order, computed for all of them at once."""
        self._check_fitted()
        if reasoner not in REASONERS:
            raise UnknownLabelError(f"expected a reasoner in {', '.join(REASONERS)}, got {reasoner!r}")
        for observation in observations:
            observation.check(self.schema)
        n = len(observations)
        if not n:
            return []
        blocks = _blocks(self.schema, observations)
        affordances = self.schema.affordances
        if reasoner == "bayes":
            terms = {}
            for name, (mask, q) in blocks.items():
                term = np.zeros((n, len(affordances)))
                if mask.any():
                    term[mask] = (np.log(q[mask] @ self.likelihood_pos_[name].T)
                                  - np.log(q[mask] @ self.likelihood_neg_[name].T))
                terms[name] = term
            log_odds = (self._prior_log_odds()
                        + sum(terms.values(), np.zeros((n, len(affordances)))))
            probabilities = 1.0 / (1.0 + np.exp(-log_odds))
        else:
            rows = np.array([self._tree_row(o) for o in observations])
            probabilities = self._tree_proba(rows)
            decision = self.tree_.decision_path(rows)
        best = probabilities.argmax(axis=1)
        ranking = np.argsort(-probabilities, axis=1, kind="stable").tolist()
        margins, entropies = _margins_and_entropies(probabilities)
        paths = self._ranked_paths(blocks, n)
        votes = self._votes(blocks, n)
        regions: list[Any] = [None] * n
        if getattr(self, "regions_", None) is not None:
            regions = self.regions_.rank_many(blocks, best, [list(o.posteriors) for o in observations])
        out = []
        for k, observation in enumerate(observations):
            if reasoner == "bayes":
                raw = [(a, float(terms[a][k, best[k]]), p.reason or p.source)
                       for a, p in observation.posteriors.items()]
                order = sorted(range(len(raw)), key=lambda i: -abs(raw[i][1]))
            else:
                path = decision.indices[decision.indptr[k]:decision.indptr[k + 1]]
                raw = self._tree_contributions(rows[k], path)
                order = sorted(range(len(raw)), key=lambda i: -raw[i][1])
            p = probabilities[k].tolist()
            ranked = tuple((affordances[i], p[i]) for i in ranking[k])
            holds = tuple(a for a, q in ranked if q >= self.threshold) or (ranked[0][0],)
            conflicts = votes[k] if len({v.affordance for v in votes[k]}) > 1 else ()
            out.append(Prediction(
                observation.name, ranked, holds, paths[k], tuple(Contribution(*raw[i]) for i in order), reasoner,
                tuple(a for a in self.schema.attribute_names if a not in observation.posteriors),
                margin=float(margins[k]), entropy=float(entropies[k]),
                unsure=bool(margins[k] < self.uncertainty.margin), conflicts=conflicts,
                unsure_margin=self.uncertainty.margin, regions=regions[k]))
        return out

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
