"""Grasp regions as a learnt output: P(region | attributes, affordance).

Evidence such as the release of Ardón et al., RA-L 2019 ("Learning Grasp Affordance Reasoning
through Semantic Relations") labels, besides an object's affordance, the region of the object
a grasp for that affordance uses (``graspRegion(x,2)``). Regions are labels, as many as the data
has. The model is a naive Bayes over the regions, with the affordance as its prior's condition:

    P(g | z, y) proportional to P(g | z) prod_k sum_e P(a_k = e | g) q_k(e)

where ``q_k`` is the object's posterior over attribute ``k`` (virtual evidence, as in the
``bayes`` reasoner; a missing attribute leaves its factor out). P(g | z) and P(e | g) are
smoothed soft counts over the training observations: an observation with affordances ``t``
and regions ``r`` (each scaled to sum to 1) adds ``t_z r_g`` to the pair (z, g), and ``r_g``
times its posterior to P(. | g). The attribute likelihoods are conditioned on the region alone,
not on the pair, because most pairs are seen a few times only.

What decided a ranking: each factor's log-ratio between the best region and the second best
(the affordance's prior term included); the largest is named.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import InputError
from affordgrasp.knowledge.evidence import LabelledObservation, Observation
from affordgrasp.knowledge.schema import Schema

__all__ = ["RegionModel", "RegionRanking"]

#: The name the affordance's factor takes among a ranking's contributions.
AFFORDANCE_FACTOR = "affordance"


@dataclass(frozen=True)
class RegionRanking:
    """Ranked grasp regions for one observation and affordance.

    ``regions`` are (region, probability) pairs, best first, probabilities summing to 1;
    ``contributions`` are (factor, log-ratio of the best region over the second best), factor
    an attribute name or ``"affordance"``, strongest first.
    """

    affordance: str
    regions: tuple[tuple[str, float], ...]
    contributions: tuple[tuple[str, float], ...]

    @property
    def decided_by(self) -> str | None:
        return self.contributions[0][0] if self.contributions else None


@dataclass(frozen=True)
class RegionModel:
    """The learnt tables; build with :meth:`fit`.

    Attributes
    ----------
    regions : tuple of str
        The schema's regions (column order of every table).
    prior : (n_affordances, n_regions) float
        P(g | z), rows sum to 1.
    likelihood : Mapping[str, (n_regions, n_entities) float]
        P(a_k = e | g) per attribute, rows sum to 1.
    pair_counts : (n_affordances, n_regions) float
        Soft counts of each (affordance, region) pair before smoothing.
    """

    schema: Schema
    prior: NDArray[np.float64]
    likelihood: dict[str, NDArray[np.float64]]
    pair_counts: NDArray[np.float64]

    @property
    def regions(self) -> tuple[str, ...]:
        return self.schema.regions

    @classmethod
    def fit(cls, schema: Schema, labelled: Sequence[LabelledObservation], *, smoothing: float = 1.0) -> RegionModel:
        """Learn from the observations that name a region and an affordance.

        Raises
        ------
        InputError
            The schema has no region, or no observation names both.
        """
        if schema.region is None:
            raise InputError(f"expected a schema with grasp regions, got {schema.name!r} without")
        usable = [item for item in labelled if sum(item.regions.values()) > 0 and sum(item.affordances.values()) > 0]
        if not usable:
            raise InputError("expected observations with a grasp region and an affordance, got none")
        for item in usable:
            schema.check_labels("region", item.regions)
        regions = schema.regions
        t = np.array([[item.affordances.get(z, 0.0) for z in schema.affordances] for item in usable])
        r = np.array([[item.regions.get(g, 0.0) for g in regions] for item in usable])
        t /= t.sum(axis=1, keepdims=True)
        r /= r.sum(axis=1, keepdims=True)
        pairs = t.T @ r
        prior = pairs + smoothing
        prior /= prior.sum(axis=1, keepdims=True)
        likelihood = {}
        for attribute in schema.attributes:
            seen = [i for i, item in enumerate(usable) if attribute.name in item.observation.posteriors]
            counts = np.full((len(regions), len(attribute.entities)), smoothing)
            if seen:
                q = np.array([usable[i].observation.posteriors[attribute.name].probabilities for i in seen])
                counts += r[seen].T @ q
            likelihood[attribute.name] = counts / counts.sum(axis=1, keepdims=True)
        return cls(schema, prior, likelihood, pairs)

    def rank(self, observation: Observation, affordance: str) -> RegionRanking:
        """The regions for ``observation`` used with ``affordance``, with what decided them."""
        z = self.schema.affordance_index(affordance)
        blocks = {}
        for attribute in self.schema.attributes:
            posterior = observation.posteriors.get(attribute.name)
            q = np.zeros((1, len(attribute.entities)))
            if posterior is not None:
                q[0] = posterior.probabilities
            blocks[attribute.name] = (np.array([posterior is not None]), q)
        return self.rank_many(blocks, np.array([z]), [list(observation.posteriors)])[0]

    def rank_many(self, blocks: Mapping[str, tuple[NDArray[np.bool_], NDArray[np.float64]]],
                  affordances: NDArray[np.intp], orders: Sequence[Sequence[str]]) -> list[RegionRanking]:
        """:meth:`rank` for n observations at once: ``blocks`` attribute -> (which of the n have a
        posterior (n,), the posteriors (n, n_entities)); ``affordances`` the affordance index of
        each (n,); ``orders`` each observation's attributes in the order its factors are listed."""
        n = len(affordances)
        terms = {AFFORDANCE_FACTOR: np.log(self.prior[affordances])}
        observed = {}
        for name, (mask, q) in blocks.items():
            table = self.likelihood.get(name)
            if table is None or not mask.any():
                continue
            term = np.zeros((n, len(self.regions)))
            term[mask] = np.log(q[mask] @ table.T)
            terms[name], observed[name] = term, mask
        total = sum(terms.values())
        p = np.exp(total - total.max(axis=1, keepdims=True))
        p /= p.sum(axis=1, keepdims=True)
        order = np.argsort(-p, axis=1, kind="stable")
        rows = np.arange(n)
        if len(self.regions) >= 2:
            gaps = {name: (term[rows, order[:, 0]] - term[rows, order[:, 1]]).tolist() for name, term in terms.items()}
        out = []
        probabilities, ranks = p.tolist(), order.tolist()
        for k in range(n):
            ranked = tuple((self.regions[i], probabilities[k][i]) for i in ranks[k])
            contributions: tuple[tuple[str, float], ...] = ()
            if len(self.regions) >= 2:
                factors = [AFFORDANCE_FACTOR] + [a for a in orders[k] if a in observed and observed[a][k]]
                contributions = tuple(sorted(((f, gaps[f][k]) for f in factors), key=lambda item: -item[1]))
            out.append(RegionRanking(self.schema.affordances[affordances[k]], ranked, contributions))
        return out

    def relations(self) -> list[tuple[str, str, float]]:
        """(affordance, region, P(region | affordance)) for every pair."""
        return [(z, g, float(self.prior[i, j])) for i, z in enumerate(self.schema.affordances)
                for j, g in enumerate(self.regions)]
