"""Fusion of several posteriors about one attribute into one, with the reason kept.

Sources are pooled log-linearly (a weighted product of experts): log p = sum_s w_s log p_s
+ const. Each source is first mixed with a little of the uniform distribution, so that one
source's zero cannot veto what the others agree on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from affordgrasp.errors import InputError
from affordgrasp.knowledge.evidence import AttributePosterior

__all__ = ["FusionOptions", "fuse"]


def _default_weights() -> Mapping[str, float]:
    # A named room is what the robot was told; a trained head has seen labelled images; the
    # label-free sources are informative but coarse (on the built-in views the superquadric
    # rules name the annotated shape about half the time).
    return MappingProxyType({"room": 2.0, "head": 1.0, "scene": 1.0, "superquadric": 0.5,
                             "imagenet": 0.7, "evidence": 1.0})


@dataclass(frozen=True)
class FusionOptions:
    """Attributes
    ----------
    weights : Mapping[str, float]
        Exponent of each source in the pooled product (sources not listed get 1).
    uniform_mix : float
        Share of the uniform distribution mixed into each source before pooling.
    """

    weights: Mapping[str, float] = field(default_factory=_default_weights)
    uniform_mix: float = 0.02


def fuse(posteriors: Sequence[AttributePosterior], *, options: FusionOptions = FusionOptions()) -> AttributePosterior:
    """One posterior from several about the same attribute (a single one is returned as is)."""
    if not posteriors:
        raise InputError("expected at least one posterior to fuse, got none")
    first = posteriors[0]
    for other in posteriors[1:]:
        if other.attribute != first.attribute or other.entities != first.entities:
            raise InputError(f"expected posteriors over the same {first.attribute} entities, got "
                             f"{other.attribute} over {', '.join(other.entities)}")
    if len(posteriors) == 1:
        return first
    n = len(first.entities)
    log_p = np.zeros(n)
    parts = []
    for posterior in posteriors:
        weight = float(options.weights.get(posterior.source, 1.0))
        mixed = (1.0 - options.uniform_mix) * posterior.probabilities + options.uniform_mix / n
        log_p += weight * np.log(mixed)
        entity, p = posterior.ranked(1)[0]
        parts.append(f"{posterior.source} (w={weight:g}) {entity} {p:.2f}")
    p = np.exp(log_p - log_p.max())
    p /= p.sum()
    best = first.entities[int(np.argmax(p))]
    reason = f"fused {'; '.join(parts)} -> {best} {p.max():.2f}"
    return AttributePosterior(first.attribute, first.entities, p, "fused", reason)
