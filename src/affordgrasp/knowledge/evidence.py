"""What the knowledge base reasons over: one posterior per attribute, some possibly missing.

Perception turns pixels and geometry into :class:`AttributePosterior` values; annotations and
evidence databases are read into the same values (hard facts as one-hot vectors, soft facts
as their truth values). The knowledge base never sees an image, nor a data-set format.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import InputError, UnknownLabelError
from affordgrasp.knowledge.schema import Attribute, Schema

__all__ = ["AttributePosterior", "Observation", "LabelledObservation", "observation_from_labels"]

# Posteriors are normalised; this is how far from 1 a given vector's sum may be.
_SUM_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class AttributePosterior:
    """A distribution over one attribute's entities, and where it came from.

    Attributes
    ----------
    attribute : str
        The attribute's name in the schema.
    entities : tuple of str
        The attribute's entities, in schema order.
    probabilities : (n,) float
        Non-negative, sums to 1, in the order of ``entities``.
    source : str
        What produced it: ``"head"``, ``"superquadric"``, ``"imagenet"``, ``"scene"``,
        ``"room"``, ``"evidence"``, ``"fused"``, ...
    reason : str
        One human-readable line on why it says what it says.
    """

    attribute: str
    entities: tuple[str, ...]
    probabilities: NDArray[np.float64]
    source: str
    reason: str = ""

    def __post_init__(self) -> None:
        p = np.array(self.probabilities, dtype=np.float64)
        if p.shape != (len(self.entities),):
            raise InputError(f"expected {len(self.entities)} probabilities for {self.attribute}, got shape {p.shape}")
        # Values near the float limit overflow when summed or rounded: they are refused, not warned of.
        with np.errstate(over="ignore", invalid="ignore"):
            bad = not np.all(np.isfinite(p)) or np.any(p < 0.0) or not abs(p.sum() - 1.0) <= _SUM_TOLERANCE
            shown = np.round(p, 6).tolist() if bad else None
        if bad:
            raise InputError(f"expected finite non-negative {self.attribute} probabilities summing to 1, "
                             f"got {shown}")
        p.setflags(write=False)
        object.__setattr__(self, "probabilities", p)

    @classmethod
    def trusted(cls, attribute: str, entities: tuple[str, ...], probabilities: NDArray[np.float64], source: str,
                reason: str = "") -> AttributePosterior:
        """A posterior the library built itself (a float64 vector of the right length, known to
        be a distribution), without the checks of the constructor; the array is taken, not copied."""
        posterior = object.__new__(cls)
        probabilities.setflags(write=False)
        for name, value in (("attribute", attribute), ("entities", entities), ("probabilities", probabilities),
                            ("source", source), ("reason", reason)):
            object.__setattr__(posterior, name, value)
        return posterior

    @classmethod
    def one_hot(cls, attribute: Attribute, values: Sequence[str], *, source: str = "evidence",
                reason: str = "") -> AttributePosterior:
        """Equal mass on ``values`` (one entity, or an object's several contexts)."""
        p = np.zeros(len(attribute.entities))
        for value in values:
            p[attribute.index(value)] += 1.0 / len(values)
        return cls(attribute.name, attribute.entities, p, source, reason or f"given: {', '.join(values)}")

    def ranked(self, k: int | None = None) -> list[tuple[str, float]]:
        """(entity, probability) pairs, most likely first (ties in schema order)."""
        order = np.argsort(-self.probabilities, kind="stable")[:k]
        return [(self.entities[i], float(self.probabilities[i])) for i in order]

    @property
    def best(self) -> str:
        return self.entities[int(np.argmax(self.probabilities))]

    def to_dict(self) -> dict[str, Any]:
        return {"attribute": self.attribute, "source": self.source, "reason": self.reason,
                "probabilities": {e: round(float(p), 6) for e, p in zip(self.entities, self.probabilities)}}


@dataclass(frozen=True)
class Observation:
    """Posteriors about one object; an attribute absent from ``posteriors`` is missing evidence."""

    posteriors: Mapping[str, AttributePosterior]
    name: str = ""

    def __post_init__(self) -> None:
        for key, posterior in self.posteriors.items():
            if key != posterior.attribute:
                raise InputError(f"expected the posterior under {key!r} to be about {key}, got {posterior.attribute}")
        object.__setattr__(self, "posteriors", MappingProxyType(dict(self.posteriors)))

    def check(self, schema: Schema) -> None:
        """Raise :class:`UnknownLabelError` if a posterior's attribute or entities are not the schema's."""
        for name, posterior in self.posteriors.items():
            attribute = schema.attribute(name)
            if posterior.entities != attribute.entities:
                raise UnknownLabelError(f"expected {name} entities {', '.join(attribute.entities)}, "
                                        f"got {', '.join(posterior.entities)}")

    def without(self, *attributes: str) -> Observation:
        """The same observation with ``attributes`` missing (for ablations)."""
        return Observation({k: v for k, v in self.posteriors.items() if k not in attributes}, self.name)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "attributes": {k: v.to_dict() for k, v in self.posteriors.items()}}


@dataclass(frozen=True)
class LabelledObservation:
    """An observation with the affordances that hold for it and the grasp regions it is held
    by (soft labels in [0, 1]; ``regions`` empty when the data names none)."""

    observation: Observation
    affordances: Mapping[str, float] = field(default_factory=dict)
    regions: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for kind in ("affordances", "regions"):
            values = getattr(self, kind)
            bad = {k: v for k, v in values.items() if not 0.0 <= float(v) <= 1.0}
            if bad:
                raise InputError(f"expected {kind[:-1]} truths in [0, 1], got {bad}")
            object.__setattr__(self, kind, MappingProxyType({k: float(v) for k, v in values.items()}))


def observation_from_labels(schema: Schema, labels: Mapping[str, str | Sequence[str]], *,
                            name: str = "", source: str = "evidence") -> Observation:
    """One-hot posteriors from labels (attribute -> entity, or several for multi-context
    attributes); unknown attributes or entities raise :class:`UnknownLabelError`."""
    posteriors = {}
    for attr_name, value in labels.items():
        attribute = schema.attribute(attr_name)
        values = [value] if isinstance(value, str) else list(value)
        schema.check_labels(attr_name, values)
        posteriors[attr_name] = AttributePosterior.one_hot(attribute, values, source=source)
    return Observation(posteriors, name)
