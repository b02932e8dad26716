"""Which attribute heads a leave-one-object-out run fits, and which of them speaks of which view.

In the fold of held-out object ``o``, the heads trained on every other object give ``o``'s
posteriors, and the knowledge base learns from the other objects' *out-of-fold* posteriors:
those of a view of object ``g`` come from heads that saw neither ``o`` nor ``g``, so that the
knowledge base learns what posteriors of unseen objects look like. One model per pair
``(o, g)`` would be N (N - 1) / 2 fits. Instead the objects are dealt into B blocks and one
model is fitted without each pair of blocks (B (B - 1) / 2 models, each on about (B - 2) / B of
the objects, as an inner (B / 2)-fold split would): ``g``'s posterior in ``o``'s fold comes
from the model without the blocks of ``o`` and ``g`` (without their block and the next one
when they share a block). That makes N + B (B - 1) / 2 fits in all (26 objects and 6 blocks:
41, where an inner 3-fold split per fold fits 104), and the pair models, which depend on no
fold, are fitted once.

Blocks: the objects sorted by name, dealt in turn. The plan reads no label: which models a fold
uses cannot depend on what its held-out object is annotated with.

:func:`fit_and_perceive` is the work of one fit (top-level, for the batch executors): train the
heads on the views of every object but the excluded ones, then give the head posteriors of the
views the plan asks for.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from affordgrasp._checks import check_count
from affordgrasp.datasets.labelled import LabelledImage
from affordgrasp.errors import DatasetError
from affordgrasp.evaluation.evidence_settings import Sources
from affordgrasp.evaluation.knowledge import _view_posteriors
from affordgrasp.knowledge.schema import Schema
from affordgrasp.perception.heads import HeadOptions
from affordgrasp.perception.perceiver import AttributePerceiver, PerceptionOptions
from affordgrasp.perception.training import train_attribute_model

__all__ = ["HeadData", "HeadFit", "HeadPlan", "fit_and_perceive", "plan_heads"]

logger = logging.getLogger(__name__)

#: Backbone name the evaluation's heads are recorded with (features come from the cache).
BACKBONE_NAME = "evaluation"


@dataclass(frozen=True)
class HeadFit:
    """One model: trained on every object but ``excluded``, asked for the posteriors of ``views``
    (indices into the run's views)."""

    excluded: frozenset[str]
    views: tuple[int, ...]


@dataclass(frozen=True)
class HeadPlan:
    """The models of a run (see the module docstring).

    Attributes
    ----------
    objects : tuple of str
        Every object, sorted.
    blocks : tuple of tuple of str
        The objects dealt into blocks.
    fits : tuple of HeadFit
        One model per held-out object (``excluded`` is that object), then one per pair of blocks.
    """

    objects: tuple[str, ...]
    blocks: tuple[tuple[str, ...], ...]
    fits: tuple[HeadFit, ...]

    def _block(self, name: str) -> int:
        return next(k for k, block in enumerate(self.blocks) if name in block)

    def test_key(self, held_out: str) -> frozenset[str]:
        """The model giving ``held_out``'s posteriors in its own fold."""
        return frozenset({held_out})

    def oof_key(self, held_out: str, group: str) -> frozenset[str]:
        """The model giving ``group``'s posteriors in the fold of ``held_out`` (another object)."""
        a, b = self._block(held_out), self._block(group)
        if a == b:
            b = (a + 1) % len(self.blocks)
        return frozenset(self.blocks[a]) | frozenset(self.blocks[b])


def plan_heads(groups: Sequence[str], *, blocks: int = 6) -> HeadPlan:
    """The plan for views of objects ``groups`` (one per view): ``min(blocks, objects)`` blocks,
    at least 3 objects."""
    check_count(blocks, "blocks")
    objects = tuple(sorted(set(groups)))
    if len(objects) < 3:
        raise DatasetError(f"expected at least 3 objects to leave one out (two left to learn from, out of "
                           f"fold), got {len(objects)}")
    if blocks < 3:
        raise DatasetError(f"expected at least 3 blocks of objects, got {blocks}")
    n_blocks = min(blocks, len(objects))
    dealt: list[list[str]] = [[] for _ in range(n_blocks)]
    for k, name in enumerate(objects):
        dealt[k % n_blocks].append(name)
    block_sets = tuple(tuple(sorted(b)) for b in dealt)
    views_of: dict[str, list[int]] = {}
    for i, g in enumerate(groups):
        views_of.setdefault(g, []).append(i)
    fits = [HeadFit(frozenset({o}), tuple(views_of[o])) for o in objects]
    for a in range(n_blocks):
        for b in range(a + 1, n_blocks):
            members = block_sets[a] + block_sets[b]
            fits.append(HeadFit(frozenset(members), tuple(sorted(i for g in members for i in views_of[g]))))
    return HeadPlan(objects, block_sets, tuple(fits))


@dataclass(frozen=True)
class HeadData:
    """What every fit reads (the batch executors' setup: sent to each worker once).

    ``images`` and ``features`` (n, d) are row for row over the run's views. ``augmented``
    holds the features of augmented copies of the views, (m, d), and the view each copy was
    made from, (m,) indices into ``images``; a fit trains on the copies of its training views
    too (never on a copy of an excluded object's view), and perceives the originals only.
    """

    schema: Schema
    images: tuple[LabelledImage, ...]
    features: NDArray[np.floating]
    head_options: HeadOptions = HeadOptions()
    augmented: tuple[NDArray[np.floating], NDArray[np.integer]] | None = None

    def __post_init__(self) -> None:
        if self.augmented is not None:
            rows, sources = self.augmented
            if (np.ndim(rows) != 2 or np.shape(rows)[1] != np.shape(self.features)[1] or np.shape(sources) != (len(rows),)
                    or (len(sources) and not 0 <= int(np.min(sources)) <= int(np.max(sources)) < len(self.images))):
                raise DatasetError(f"expected augmented features (m, {np.shape(self.features)[1]}) with one view index "
                                   f"in [0, {len(self.images)}) each, got {np.shape(rows)} and {np.shape(sources)}")

    def build(self) -> HeadData:
        return self


def fit_and_perceive(data: HeadData, fit: HeadFit) -> dict[int, Sources]:
    """Heads on the views of every object but ``fit.excluded``; view index -> attribute -> source
    -> posterior of the heads alone, for ``fit.views``. Empty posteriors when no attribute has
    two classes among the training views (logged)."""
    rows = [i for i, image in enumerate(data.images) if image.group not in fit.excluded]
    images = [data.images[i] for i in rows]
    features = data.features[rows]
    if data.augmented is not None:
        copies, sources = data.augmented
        kept = [k for k, i in enumerate(sources) if data.images[i].group not in fit.excluded]
        images += [data.images[sources[k]] for k in kept]
        features = np.vstack([features, copies[kept]])
    try:
        model = train_attribute_model(data.schema, images, features, backbone_name=BACKBONE_NAME,
                                      options=data.head_options)
    except DatasetError as exc:
        logger.warning("no heads without %s: %s", ", ".join(sorted(fit.excluded)), exc)
        return {i: {} for i in fit.views}
    perceiver = AttributePerceiver(data.schema, model=model, options=PerceptionOptions(use_label_free=False))
    out: dict[int, Sources] = {}
    for i in fit.views:
        found = _view_posteriors(perceiver, data.features[i], None, None)
        out[i] = {a: {s: p for s, p in by.items() if s != "fused"} for a, by in found.items()}
    return out
