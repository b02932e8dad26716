"""Label-free attribute sources: posteriors that need no training on affordgrasp's data.

* shape from the fitted superquadric's exponents and axis ratios;
* category from an ImageNet classifier's 1000 probabilities, each class mapped to a category
  through its WordNet hypernyms (the committed table of :mod:`affordgrasp.perception.imagenet`);
* environment from the ImageNet objects seen in a scene image (the same table maps classes
  to the rooms they are typical of), or from a room the caller names.

Each returns an :class:`~affordgrasp.knowledge.evidence.AttributePosterior` over the
schema attribute's entities with the reason in words, or None when it has no evidence (no
ImageNet class of a known category, say). Entities a source cannot speak of get only the
share of the probability it leaves unassigned.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.errors import InputError, UnknownLabelError
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.knowledge.evidence import AttributePosterior
from affordgrasp.knowledge.schema import Attribute, Schema
from affordgrasp.perception.imagenet import N_CLASSES, ImageNetTable, category_weights, room_weights

__all__ = ["ShapeRules", "SourceOptions", "shape_from_superquadric", "category_from_imagenet",
           "environment_from_imagenet", "environment_from_room", "check_room"]


@dataclass(frozen=True)
class ShapeRules:
    """Soft rules from a superquadric to the thesis's shapes (all dimensionless).

    The model's exponents say how square its profiles are (e1: along its z axis, e2: the
    x-y section; 0.1 square, 1 round, 2 pinched) and its semi-axes how elongated it is.

    Attributes
    ----------
    square_exponent, exponent_width
        An exponent below ``square_exponent`` counts as square, with a logistic transition
        of this width.
    round_exponent_sigma
        Spread of an exponent about 1 that still counts as round.
    round_ratio_sigma
        Spread of log axis ratios about 0 that still counts as equal axes.
    long_ratio, long_ratio_round, long_width
        Longest over middle semi-axis from which a shape is long (``long_ratio_round`` for
        a round section, so that bottles stay cylinders), logistic width in log units.
    irregular_residual, irregular_width
        Fit residual over mean semi-axis above which the model is a poor description.
    floor
        Probability mass spread evenly over all shapes, so that no rule vetoes a shape.

    The values were set on the built-in data set's views (real meshes seen from one side,
    whose fit residuals are 4-20 % of the object's size; the irregular ones are above 14 %).
    """

    square_exponent: float = 0.5
    exponent_width: float = 0.08
    round_exponent_sigma: float = 0.3
    round_ratio_sigma: float = 0.35
    long_ratio: float = 2.7
    long_ratio_round: float = 4.5
    long_width: float = 0.05
    irregular_residual: float = 0.14
    irregular_width: float = 0.02
    floor: float = 0.05


@dataclass(frozen=True)
class SourceOptions:
    """Settings of the ImageNet and room sources.

    Attributes
    ----------
    min_mapped_mass : float
        Below this total probability on mapped ImageNet classes a source has no evidence.
    room_confidence : float
        Probability a named room gets; the rest is shared by the other rooms (a robot may
        be told the wrong room, and objects wander).
    """

    min_mapped_mass: float = 0.05
    room_confidence: float = 0.9


def _sigmoid(x: float) -> float:
    return float(1.0 / (1.0 + np.exp(-x)))


def _over(attribute: Attribute, scores: dict[str, float], floor: float, source: str,
          reason: str) -> AttributePosterior | None:
    """Scores on named entities -> posterior over the attribute's entities, with a floor."""
    p = np.array([scores.get(e, 0.0) for e in attribute.entities], dtype=np.float64)
    if p.sum() <= 0.0:
        return None
    p = (1.0 - floor) * p / p.sum() + floor / len(p)
    return AttributePosterior(attribute.name, attribute.entities, p, source, reason)


def shape_from_superquadric(attribute: Attribute, superquadric: Superquadric, *, residual_m: float | None = None,
                            rules: ShapeRules = ShapeRules()) -> AttributePosterior | None:
    """Shape posterior from the model's exponents and axis ratios (and its fit residual when
    given); None if the attribute has none of the shapes box, cylinder, irregular, long, round."""
    a = np.asarray(superquadric.scale, float)
    e1, e2 = (float(v) for v in superquadric.exponents)
    sorted_a = np.sort(a)
    elongation = np.log(sorted_a[2] / sorted_a[1])
    section = abs(np.log(a[0] / a[1]))
    flat_z = _sigmoid((rules.square_exponent - e1) / rules.exponent_width)
    flat_xy = _sigmoid((rules.square_exponent - e2) / rules.exponent_width)
    round_z = np.exp(-0.5 * ((e1 - 1.0) / rules.round_exponent_sigma) ** 2)
    round_xy = np.exp(-0.5 * ((e2 - 1.0) / rules.round_exponent_sigma) ** 2) \
        * np.exp(-0.5 * (section / rules.round_ratio_sigma) ** 2)
    equal_axes = np.exp(-0.5 * (np.log(sorted_a[2] / sorted_a[0]) / rules.round_ratio_sigma) ** 2)
    cylinder_like = flat_z * round_xy
    long_cut = np.log(rules.long_ratio) * (1.0 - cylinder_like) + np.log(rules.long_ratio_round) * cylinder_like
    elongated = _sigmoid((elongation - long_cut) / rules.long_width)
    relative_residual = 0.0 if residual_m is None else residual_m / float(a.mean())
    poor_fit = _sigmoid((relative_residual - rules.irregular_residual) / rules.irregular_width)
    regular = 1.0 - poor_fit
    scores = {
        "box": flat_z * flat_xy * (1.0 - elongated) * regular,
        "cylinder": cylinder_like * (1.0 - elongated) * regular,
        "round": round_z * round_xy * equal_axes * (1.0 - elongated) * regular,
        "long": elongated * regular,
    }
    scores["irregular"] = max(poor_fit, 1.0 - min(1.0, sum(scores.values())))
    best = max(scores, key=scores.get)
    reason = (f"superquadric e1={e1:.2f} e2={e2:.2f}, semi-axes {', '.join(f'{v * 100:.1f}' for v in a)} cm"
              + (f", residual {relative_residual:.1%} of size" if residual_m is not None else "") + f" -> {best}")
    return _over(attribute, {k: float(v) for k, v in scores.items()}, rules.floor, "superquadric", reason)


def _check_probs(probs: ArrayLike) -> NDArray[np.float64]:
    p = np.asarray(probs, dtype=np.float64)
    if p.shape != (N_CLASSES,) or not np.all(np.isfinite(p)) or np.any(p < 0.0):
        raise InputError(f"expected {N_CLASSES} non-negative ImageNet probabilities, got shape {p.shape}")
    return p / max(p.sum(), np.finfo(float).tiny)


def _from_weights(attribute: Attribute, probs: NDArray[np.float64], weights: NDArray[np.float64],
                  table: ImageNetTable, options: SourceOptions, source: str, what: str) -> AttributePosterior | None:
    mass = probs @ weights
    mapped = float(mass.sum())
    if mapped < options.min_mapped_mass:
        return None
    # Probability on classes the table does not map is shared evenly: it says nothing.
    p = mass + (1.0 - mapped) / len(attribute.entities)
    contributing = np.argsort(-(probs * (weights.sum(axis=1) > 0)))[:3]
    seen = ", ".join(f"{table.names[i]} {probs[i]:.2f}" for i in contributing if probs[i] > 0.01)
    best = attribute.entities[int(np.argmax(p))]
    reason = f"ImageNet {what}: {seen or 'weak evidence'} ({mapped:.0%} on mapped classes) -> {best}"
    return AttributePosterior(attribute.name, attribute.entities, p / p.sum(), source, reason)


def category_from_imagenet(attribute: Attribute, imagenet_probs: ArrayLike, table: ImageNetTable, *,
                           options: SourceOptions = SourceOptions()) -> AttributePosterior | None:
    """Category posterior from the classes an ImageNet classifier sees in the object's crop."""
    probs = _check_probs(imagenet_probs)
    return _from_weights(attribute, probs, category_weights(table, attribute.entities), table, options,
                         "imagenet", "classes in the crop")


def environment_from_imagenet(attribute: Attribute, imagenet_probs: ArrayLike, table: ImageNetTable, *,
                              options: SourceOptions = SourceOptions()) -> AttributePosterior | None:
    """Environment posterior from the objects an ImageNet classifier sees in a scene image."""
    probs = _check_probs(imagenet_probs)
    return _from_weights(attribute, probs, room_weights(table, attribute.entities), table, options,
                         "scene", "objects in the scene")


def _room_key(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def environment_from_room(attribute: Attribute, room: str, *,
                          options: SourceOptions = SourceOptions()) -> AttributePosterior:
    """Environment posterior for a room the caller names (case, spaces, '_' and '-' are ignored:
    "living room" is livingroom); :class:`UnknownLabelError` for a room outside the schema."""
    by_key = {_room_key(e): e for e in attribute.entities}
    entity = by_key.get(_room_key(room))
    if entity is None:
        raise UnknownLabelError(f"expected a room in {', '.join(attribute.entities)}, got {room!r}")
    n = len(attribute.entities)
    p = np.full(n, (1.0 - options.room_confidence) / max(n - 1, 1))
    p[attribute.index(entity)] = options.room_confidence if n > 1 else 1.0
    return AttributePosterior(attribute.name, attribute.entities, p / p.sum(), "room", f"room named: {entity}")


def check_room(schema: Schema, room: str | None) -> None:
    """Raise :class:`UnknownLabelError` if ``room`` is named but is not one of the schema's
    environments (a schema without an environment attribute accepts any room: it is unused)."""
    if room is not None and "environment" in schema.attribute_names:
        environment_from_room(schema.attribute("environment"), room)
