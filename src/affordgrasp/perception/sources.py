"""Label-free attribute sources: posteriors that need no training on affordgrasp's data.

* shape from the fitted superquadric's exponents and axis ratios, its confidence capped by
  the fit's residual;
* category from an ImageNet classifier's 1000 probabilities, each class mapped to a category
  through its WordNet hypernyms (the committed table of :mod:`affordgrasp.perception.imagenet`);
* environment from the ImageNet objects seen in a scene image (the same table maps classes
  to the rooms they are typical of), or from a room the caller names;
* meaning (what the object is for) from the same crop probabilities, each class mapped by
  WordNet to one affordance group's meaning through the same table.

Each returns an :class:`~affordgrasp.knowledge.evidence.AttributePosterior` over the
schema attribute's entities with the reason in words, or None when it has no evidence (no
ImageNet class of a known category, say). Entities a source cannot speak of get only the
share of the probability it leaves unassigned. The open cavity, proportions and size of the
object's cloud are :mod:`affordgrasp.perception.cues`'s.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.errors import InputError, UnknownLabelError
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.knowledge.evidence import AttributePosterior
from affordgrasp.knowledge.schema import Attribute, Schema
from affordgrasp.perception.imagenet import N_CLASSES, ImageNetTable, category_weights, meaning_weights, room_weights

__all__ = ["ShapeRules", "SourceOptions", "capped_posterior", "shape_from_superquadric", "category_from_imagenet",
           "environment_from_imagenet", "environment_from_room", "check_room", "meaning_from_imagenet"]


@dataclass(frozen=True)
class ShapeRules:
    """Soft rules from a superquadric to the thesis's shapes (all dimensionless), calibrated a
    priori: every setting below comes from what a superquadric fitted to one noisy view can
    tell, none from any data set's results.

    The model's exponents say how square its profiles are (e1: along its z axis, e2: the
    x-y section; 0.1 square, 1 round, 2 pinched) and its semi-axes how elongated it is.

    Attributes
    ----------
    square_exponent, exponent_width
        An exponent below ``square_exponent`` (0.5, halfway between square and round) counts
        as square, with a logistic transition of scale ``exponent_width`` (0.12: exponents
        fitted to one side of an object are uncertain by about 0.1-0.2, as rounded edges and
        sensor noise trade off against the semi-axes).
    round_exponent_sigma
        Spread of an exponent about 1 that still counts as round (0.3).
    round_ratio_sigma
        Spread of log axis ratios about 0 that still counts as equal axes (0.35: about 40 %).
    long_ratio, long_ratio_round, long_width
        Longest over middle semi-axis from which a shape is long: 3 (a spoon or a brush is 4-10;
        a box twice as long as it is wide is still a box), 4.5 for a round section, so that
        bottles stay cylinders (a 0.75 l bottle is 4); logistic scale in log units 0.15 (semi-
        axes from one view are good to about 15 %).
    irregular_residual, irregular_width
        Fit residual over mean semi-axis above which the model is a poor description: 0.12,
        scale 0.03. Sensor noise (1-3 mm at 0.5-1 m) is at most about 5 % of a hand-sized
        object's semi-axis; a residual over a tenth of its size means whole parts (a handle,
        a cavity, a limb) are off the model's surface.
    cap, cap_residual
        Highest probability a shape gets from a perfect fit: 0.8 (neighbouring shapes -- a
        box with rounded edges and a cylinder, a short cylinder and a ball -- differ by less
        than one view can tell). The cap falls with the relative residual ``r`` towards the
        uniform ``1 / n``: ``1/n + (cap - 1/n) / (1 + (r / cap_residual)^2)``, halfway at a
        residual of ``cap_residual`` (0.2: the surface is off by a fifth of the object's size,
        so the model's shape, irregular included, is a guess); so a wrong shape costs the
        knowledge base little.
    """

    square_exponent: float = 0.5
    exponent_width: float = 0.12
    round_exponent_sigma: float = 0.3
    round_ratio_sigma: float = 0.35
    long_ratio: float = 3.0
    long_ratio_round: float = 4.5
    long_width: float = 0.15
    irregular_residual: float = 0.12
    irregular_width: float = 0.03
    cap: float = 0.8
    cap_residual: float = 0.2

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
                raise InputError(f"expected {f.name} as a positive number, got {value!r}")
        if self.cap > 1.0:
            raise InputError(f"expected cap in (0, 1], got {self.cap!r}")
        if not 1.0 < self.long_ratio <= self.long_ratio_round:
            raise InputError(f"expected 1 < long_ratio <= long_ratio_round, got {self.long_ratio!r} and "
                             f"{self.long_ratio_round!r}")

    def confidence_cap(self, relative_residual: float | None, n_entities: int) -> float:
        """Highest probability for a fit with this residual (over mean semi-axis; None: unknown,
        the cap of a perfect fit) over ``n_entities`` shapes."""
        uniform = 1.0 / max(n_entities, 1)
        top = max(self.cap, uniform)
        if relative_residual is None:
            return top
        return uniform + (top - uniform) / (1.0 + (relative_residual / self.cap_residual) ** 2)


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
    min_meaning_mass : float
        Below this total probability on ImageNet classes with a meaning the meaning source has
        no evidence. 0.5, set a priori: the classifier must find it more likely than not that
        the crop shows a thing WordNet gives a use; a classifier that knows nothing (equal
        probabilities) puts 0.32 there, the share of the 1000 classes that have a meaning.
    meaning_confidence : float
        The most probability the meaning source gives one meaning. 0.5, set a priori: even
        odds, since the top ImageNet class of a crop of an object ImageNet never saw is often
        wrong and a word gives an object's first use only (a lemon is eaten, and squeezed).
    """

    min_mapped_mass: float = 0.05
    room_confidence: float = 0.9
    min_meaning_mass: float = 0.5
    meaning_confidence: float = 0.5


def _sigmoid(x: float) -> float:
    return float(1.0 / (1.0 + np.exp(-x)))


def capped_posterior(attribute: Attribute, scores: Mapping[str, float], cap: float, source: str,
                     reason: str) -> AttributePosterior | None:
    """Memberships on named entities -> posterior over the attribute's entities, mixed with the
    uniform distribution just enough that no entity exceeds ``cap`` (entities not named get
    only that share); None if no named entity of the attribute has a positive score."""
    p = np.array([max(float(scores.get(e, 0.0)), 0.0) for e in attribute.entities], dtype=np.float64)
    if p.sum() <= 0.0:
        return None
    n = len(p)
    p /= p.sum()
    if n > 1:
        mix = (1.0 - min(max(cap, 1.0 / n), 1.0)) / (1.0 - 1.0 / n)
        p = (1.0 - mix) * p + mix / n
    return AttributePosterior(attribute.name, attribute.entities, p / p.sum(), source, reason)


def shape_from_superquadric(attribute: Attribute, superquadric: Superquadric, *, residual_m: float | None = None,
                            rules: ShapeRules = ShapeRules()) -> AttributePosterior | None:
    """Shape posterior from the model's exponents and axis ratios (and its fit residual when
    given); None if the attribute has none of the shapes box, cylinder, irregular, long, round.

    Soft memberships of the shapes (:class:`ShapeRules`), normalised, then mixed with the
    uniform distribution so that no shape exceeds :meth:`ShapeRules.confidence_cap`, which
    falls with the fit residual: a poor fit says little, whatever shape it looks like."""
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
    cap = rules.confidence_cap(None if residual_m is None else relative_residual, len(attribute.entities))
    reason = (f"superquadric e1={e1:.2f} e2={e2:.2f}, semi-axes {', '.join(f'{v * 100:.1f}' for v in a)} cm"
              + (f", residual {relative_residual:.1%} of size" if residual_m is not None else "")
              + f" -> {best} (at most {cap:.2f})")
    return capped_posterior(attribute, {k: float(v) for k, v in scores.items()}, cap, "superquadric", reason)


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


def meaning_from_imagenet(attribute: Attribute, imagenet_probs: ArrayLike, table: ImageNetTable, *,
                          options: SourceOptions = SourceOptions()) -> AttributePosterior | None:
    """Meaning posterior (what the object is for) from the classes an ImageNet classifier sees
    in the object's crop, each class with the meaning WordNet gives it in ``table``.

    The posterior is the probability on the classes of each meaning, renormalised over the
    classes that have one of the attribute's meanings (the rest says nothing about what the
    object is for), then mixed with the uniform distribution so that no meaning gets more than
    ``options.meaning_confidence``: a classifier sure of one class gives that meaning exactly
    the cap. None when less than ``options.min_meaning_mass`` falls on classes with a meaning
    (an attribute none of whose entities is a meaning of the table has none), or when the cap
    leaves nothing above the uniform distribution.
    """
    if not 0.0 < options.min_meaning_mass <= 1.0 or not 0.0 < options.meaning_confidence <= 1.0:
        raise InputError(f"expected min_meaning_mass and meaning_confidence in (0, 1], got "
                         f"{options.min_meaning_mass} and {options.meaning_confidence}")
    probs = _check_probs(imagenet_probs)
    n = len(attribute.entities)
    weights = meaning_weights(table, attribute.entities)
    mass = probs @ weights
    mapped = float(mass.sum())
    if n < 2 or options.meaning_confidence <= 1.0 / n or mapped <= 0.0 or mapped < options.min_meaning_mass:
        return None
    has_meaning = weights.any(axis=1)
    contributing = np.argsort(-(probs * has_meaning), kind="stable")[:3]
    seen = ", ".join(f"{table.names[i]} {probs[i]:.2f} ({table.meanings[i]}: {table.meaning_synsets[i]})"
                     for i in contributing if has_meaning[i] and probs[i] > 0.01)
    best = attribute.entities[int(np.argmax(mass))]
    reason = (f"WordNet meaning of ImageNet classes in the crop: {seen or 'weak evidence'} "
              f"({mapped:.0%} on classes with a meaning) -> {best}")
    return capped_posterior(attribute, dict(zip(attribute.entities, mass.tolist())), options.meaning_confidence,
                            "imagenet", reason)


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
