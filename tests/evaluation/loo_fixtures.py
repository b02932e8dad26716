"""A small synthetic data set for the leave-one-object-out tests: random features, a few objects."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from affordgrasp.datasets._assets import ObjectAnnotation
from affordgrasp.datasets.labelled import LabelledImage
from affordgrasp.evaluation.knowledge import EvaluationItem
from affordgrasp.geometry.fitting import SuperquadricFit

# name, shape, texture, category, rooms, affordances (primary first)
OBJECTS = (
    ("cup", "cylinder", "plastic", "container", ("kitchen", "livingroom"), ("to_contain", "to_hand_over")),
    ("apple", "round", "smooth", "food", ("kitchen", "livingroom"), ("to_eat",)),
    ("brush", "long", "plastic", "personal", ("bathroom", "bedroom"), ("to_brush",)),
    ("sponge", "box", "coarse", "utensils", ("kitchen", "bathroom"), ("to_clean", "to_squeeze")),
    ("shirt", "irregular", "fabric", "personal", ("bedroom", "closet"), ("to_wear",)),
    ("ball", "round", "rubber", "miscellaneous", ("play-room", "livingroom"), ("to_hand_over", "to_squeeze")),
    ("can", "cylinder", "aluminium", "food", ("kitchen", "office"), ("to_eat", "to_contain")),
)
VIEWS = 3
FEATURES = 12


@dataclasses.dataclass(frozen=True)
class SyntheticSet:
    """Row for row over the views: what :meth:`LeaveOneObjectOut.evaluate` takes."""

    items: tuple[EvaluationItem, ...]
    images: tuple[LabelledImage, ...]
    features: np.ndarray
    probs: np.ndarray
    fits: tuple[SuperquadricFit | None, ...]

    def arguments(self) -> tuple[Any, ...]:
        return self.items, self.images, self.features, self.probs, self.fits

    @property
    def groups(self) -> list[str]:
        return [item.group for item in self.items]

    def relabelled(self, name: str, row: tuple[Any, ...]) -> SyntheticSet:
        """The same views with object ``name`` annotated as ``row`` (shape, texture, category,
        rooms, affordances) instead: its labels and annotation change, nothing else."""
        shape, texture, category, rooms, affordances = row
        truth = ObjectAnnotation(shape, texture, category, rooms, affordances, "train")
        labels = {"shape": shape, "texture": texture, "category": category, "environment": rooms[0]}
        items = tuple(dataclasses.replace(i, truth=truth) if i.group == name else i for i in self.items)
        images = tuple(dataclasses.replace(m, labels=labels) if m.group == name else m for m in self.images)
        return dataclasses.replace(self, items=items, images=images)


def synthetic_set(seed: int = 0, objects: tuple[tuple[Any, ...], ...] = OBJECTS) -> SyntheticSet:
    """``VIEWS`` views per object: features around an object's own random centre, random ImageNet
    probabilities, and a superquadric per view (one view of each object without a fit)."""
    rng = np.random.default_rng(seed)
    items, images, features, probs, fits = [], [], [], [], []
    for name, shape, texture, category, rooms, affordances in objects:
        truth = ObjectAnnotation(shape, texture, category, rooms, affordances, "train")
        labels = {"shape": shape, "texture": texture, "category": category, "environment": rooms[0]}
        centre = rng.normal(scale=2.0, size=FEATURES)
        for v in range(VIEWS):
            view = f"{name}_{v}_crop.png"
            items.append(EvaluationItem(view, name, truth))
            images.append(LabelledImage(Path(view), labels, name, None))
            features.append(centre + rng.normal(scale=0.5, size=FEATURES))
            probs.append(rng.dirichlet(np.full(1000, 0.05)))
            fits.append(None if v == 0 else SuperquadricFit(scale=rng.uniform(0.02, 0.1, size=3),
                                                           exponents=rng.uniform(0.2, 1.5, size=2),
                                                           residual_m=float(rng.uniform(0.001, 0.01))))
    return SyntheticSet(tuple(items), tuple(images), np.array(features), np.array(probs), tuple(fits))
