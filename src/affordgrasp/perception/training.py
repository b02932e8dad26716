"""Training attribute heads on labelled images.

Features come from the backbone (batched; pass a :class:`~affordgrasp.perception.cache.CachedBackbone`
to reuse them between runs), one :class:`~affordgrasp.perception.heads.AttributeHead` per
attribute that has labels, folds grouped by object instance. An image is anything that meets
:class:`TrainingImage`: the data-set readers build such records, perception only reads them.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import DatasetError
from affordgrasp.progress import Progress
from affordgrasp.knowledge.schema import Schema
from affordgrasp.perception.augment import AugmentOptions, augmented_copies
from affordgrasp.perception.backbone import Backbone
from affordgrasp.perception.heads import AttributeHead, AttributeModel, HeadOptions

__all__ = ["TrainingImage", "augmented_features", "extract_features", "train_attribute_model"]

logger = logging.getLogger(__name__)

class TrainingImage(Protocol):
    """What training reads of one image: its pixels, its labels and its group.

    Attributes
    ----------
    labels : Mapping[str, str]
        Attribute name -> entity, only for the attributes the image is labelled with.
    group : str
        Images of one group (one object instance, one scene) are never split between a head's
        training and validation folds.
    """

    @property
    def labels(self) -> Mapping[str, str]: ...

    @property
    def group(self) -> str: ...

    def load_rgb(self) -> NDArray[np.uint8]:
        """(h, w, 3) uint8 RGB."""
        ...


def _mask(image: Any) -> NDArray[Any] | None:
    """The image's object mask where the record has one (``load_mask()``), else None."""
    load = getattr(image, "load_mask", None)
    return None if load is None else load()


def extract_features(backbone: Backbone, images: Sequence[TrainingImage], *, batch_size: int = 32,
                     progress: Progress | None = None) -> tuple[NDArray[np.float32], NDArray[np.float32] | None]:
    """(n, d) features and (n, 1000) ImageNet probabilities (None without an ImageNet head),
    in the order of ``images``; ``progress("extracting features", done, total)`` after each batch."""
    features, probs = [], []
    for start in range(0, len(images), batch_size):
        batch = [item.load_rgb() for item in images[start:start + batch_size]]
        output = backbone(batch)
        features.append(output.features)
        if output.imagenet_probs is not None:
            probs.append(output.imagenet_probs)
        if progress is not None:
            progress("extracting features", min(start + batch_size, len(images)), len(images))
    if not features:
        return np.zeros((0, backbone.feature_dim), np.float32), None
    return np.vstack(features), (np.vstack(probs) if probs else None)


def augmented_features(backbone: Backbone, images: Sequence[TrainingImage], *, copies: int, seed: int = 0,
                       options: AugmentOptions = AugmentOptions(), batch_size: int = 32,
                       progress: Progress | None = None) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """Features of ``copies`` augmented versions of each image
    (:func:`~affordgrasp.perception.augment.augmented_copies`, with the image's mask where it has
    one): (n * copies, d) float32 and, for each row, the index of its original in ``images``
    (copies of one image are consecutive). ``progress("augmenting", done, total)`` per batch of
    originals.
    """
    rows, sources = [], []
    for start in range(0, len(images), batch_size):
        batch, owners = [], []
        for i in range(start, min(start + batch_size, len(images))):
            copies_i = augmented_copies(images[i].load_rgb(), index=i, copies=copies, seed=seed, options=options,
                                        mask=_mask(images[i]))
            batch += copies_i
            owners += [i] * len(copies_i)
        if batch:
            rows.append(backbone(batch).features)
            sources += owners
        if progress is not None:
            progress("augmenting", min(start + batch_size, len(images)), len(images))
    if not rows:
        return np.zeros((0, backbone.feature_dim), np.float32), np.zeros(0, np.int64)
    return np.vstack(rows), np.asarray(sources, np.int64)


def train_attribute_model(schema: Schema, images: Sequence[TrainingImage], features: NDArray[np.floating],
                          *, backbone_name: str, options: HeadOptions = HeadOptions(),
                          training: dict[str, Any] | None = None) -> AttributeModel:
    """One head per schema attribute that at least two classes of ``images`` label.

    ``features`` are the images' backbone features, row for row. Labels outside the schema
    raise :class:`~affordgrasp.errors.UnknownLabelError`; an attribute with fewer than two
    labelled classes is left without a head (logged).
    """
    if len(images) != len(features):
        raise DatasetError(f"expected one feature row per image, got {len(features)} for {len(images)}")
    if not images:
        raise DatasetError("expected labelled images to train on, got none")
    heads = {}
    counts = {}
    for attribute in schema.attributes:
        rows = [i for i, item in enumerate(images) if attribute.name in item.labels]
        labels = [images[i].labels[attribute.name] for i in rows]
        schema.check_labels(attribute.name, labels)
        if len(set(labels)) < 2:
            logger.info("no head for %s: %d labelled image(s) of %d class(es)", attribute.name, len(rows),
                        len(set(labels)))
            continue
        groups = [images[i].group for i in rows]
        heads[attribute.name] = AttributeHead(options=options).fit(features[rows], labels, groups=groups)
        counts[attribute.name] = {"images": len(rows), "groups": len(set(groups)), "classes": len(set(labels))}
    if not heads:
        raise DatasetError("expected at least one attribute with two or more labelled classes, got none")
    return AttributeModel(schema, backbone_name, int(features.shape[1]), heads,
                          {**(training or {}), "counts": counts})
