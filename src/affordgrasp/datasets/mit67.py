"""MIT Indoor-67 scene data set (Quattoni and Torralba, CVPR 2009), read in place.

Published layout::

    <root>/Images/<class>/<file>.jpg
    <root>/TrainImages.txt      one "<class>/<file>.jpg" per line
    <root>/TestImages.txt       the same, for the test images

The two list files are the standard split (80 training and 20 test images per class);
without them every image has ``split=None``. Seven classes are the thesis's
environments (:data:`ENVIRONMENT_BY_CLASS`, ``children_room`` being its play-room);
the other 60 classes are kept with ``environment=None``.
"""

from __future__ import annotations

import logging
import os
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Literal

import numpy as np

from affordgrasp.datasets._inspect import (
    InspectReport,
    Skipped,
    Split,
    list_folder,
)
from affordgrasp.errors import DatasetError
from affordgrasp.io.images import image_problem, load_image_array

__all__ = [
    "ENVIRONMENT_BY_CLASS",
    "Mit67Dataset",
    "Mit67Image",
    "inspect_mit67",
    "read_mit67",
    "standard_split",
]

logger = logging.getLogger(__name__)

#: MIT Indoor-67 class -> thesis environment (table 4.1).
ENVIRONMENT_BY_CLASS: Mapping[str, str] = MappingProxyType({
    "bathroom": "bathroom",
    "bedroom": "bedroom",
    "children_room": "play-room",
    "closet": "closet",
    "kitchen": "kitchen",
    "livingroom": "livingroom",
    "office": "office",
})

_LIST_FILES: Mapping[str, str] = MappingProxyType({"train": "TrainImages.txt",
                                                    "test": "TestImages.txt"})
# Image files as they occur in the data set (a few of its ".jpg" files are other formats).
_IMAGE_SUFFIXES = frozenset({".jpg", ".jpeg", ".png", ".gif"})

SplitName = Literal["train", "test"]


@dataclass(frozen=True)
class Mit67Image:
    """One scene image.

    Attributes
    ----------
    path : Path
    class_name : str
        The MIT Indoor-67 class (its directory name).
    environment : str or None
        The thesis environment of the class, None for the 60 unmapped classes.
    split : "train", "test" or None
        From TrainImages.txt / TestImages.txt; None when listed in neither.
    """

    path: Path
    class_name: str
    environment: str | None
    split: SplitName | None

    def load_rgb(self) -> np.ndarray:
        """(h, w, 3) uint8 RGB (greyscale, palette, CMYK and alpha images are converted)."""
        return load_image_array(self.path, mode="RGB")


@dataclass(frozen=True)
class Mit67Dataset:
    """The images found under ``root`` and the files that could not be used."""

    root: Path
    images: tuple[Mit67Image, ...]
    skipped: tuple[Skipped, ...]

    @property
    def classes(self) -> tuple[str, ...]:
        """Sorted class names that have at least one image."""
        return tuple(sorted({i.class_name for i in self.images}))


def _read_list(path: Path, images_dir: Path, skipped: list[Skipped]) -> set[str]:
    """The ``<class>/<file>`` entries of one split list that exist on disk."""
    entries: set[str] = set()
    try:
        lines = path.read_text(encoding="utf-8", errors="strict").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        skipped.append(Skipped(str(path), f"expected a UTF-8 text file, got {exc}"))
        return entries
    for number, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        parts = line.split("/")
        if len(parts) != 2 or not all(parts):
            skipped.append(Skipped(str(path), f"line {number}: expected '<class>/<file>.jpg', "
                                              f"got {line[:60]!r}"))
            continue
        if not (images_dir / line).is_file():
            skipped.append(Skipped(str(images_dir / line),
                                   f"listed in {path.name} line {number}, but not on disk"))
            continue
        entries.add(line)
    return entries


def _scan(path: Path) -> tuple[Path, list[tuple[str, str, Path]], dict[str, set[str]], list[Skipped]]:
    """(root, [(class, file, path)], split lists, skipped) by listing the tree."""
    root = Path(path)
    images_dir = root / "Images"
    if not images_dir.is_dir():
        raise DatasetError(f"{root}: expected the MIT Indoor-67 layout with an Images/<class>/ "
                           f"directory, got {'no such path' if not root.exists() else 'no Images/'}")
    skipped: list[Skipped] = []
    found: list[tuple[str, str, Path]] = []
    for class_entry in (e for e in list_folder(images_dir, None) if e.is_dir()):
        for entry in list_folder(class_entry.path, skipped):
            if not entry.is_file():
                continue
            if os.path.splitext(entry.name)[1].lower() not in _IMAGE_SUFFIXES:
                skipped.append(Skipped(entry.path, "expected an image (.jpg), got "
                                                   f"{entry.name!r}"))
            elif entry.stat().st_size == 0:
                skipped.append(Skipped(entry.path, "expected a non-empty file, got 0 bytes"))
            else:
                found.append((class_entry.name, entry.name, Path(entry.path)))
    if not found:
        raise DatasetError(f"{images_dir}: expected <class>/*.jpg images, got none")
    lists = {name: _read_list(root / file, images_dir, skipped)
             for name, file in _LIST_FILES.items() if (root / file).is_file()}
    both = lists.get("train", set()) & lists.get("test", set())
    for entry in sorted(both):
        skipped.append(Skipped(str(images_dir / entry),
                               "expected in one of TrainImages.txt and TestImages.txt, got both"))
    for name in lists:
        lists[name] -= both
    return root, found, lists, skipped


def read_mit67(path: Path, *, verify_images: bool = False) -> Mit67Dataset:
    """Read MIT Indoor-67 in place.

    Parameters
    ----------
    path : Path
        The directory holding ``Images/`` (and, if present, the two split lists).
    verify_images : bool
        Decode every image now and move unreadable ones to ``skipped`` (slow; by default
        images are only decoded by :meth:`Mit67Image.load_rgb`).

    Raises
    ------
    DatasetError
        ``path`` has no ``Images/`` directory or no images in it.
    """
    root, found, lists, skipped = _scan(path)
    images = []
    for class_name, file_name, image_path in found:
        if verify_images:
            why = image_problem(image_path)
            if why is not None:
                skipped.append(Skipped(str(image_path), why))
                continue
        entry = f"{class_name}/{file_name}"
        split: SplitName | None = next((s for s, entries in lists.items() if entry in entries), None)
        images.append(Mit67Image(image_path, class_name, ENVIRONMENT_BY_CLASS.get(class_name), split))
    logger.info("read %d MIT Indoor-67 images under %s (%d files skipped)", len(images), root,
                len(skipped))
    return Mit67Dataset(root, tuple(images), tuple(skipped))


def inspect_mit67(path: Path, *, verify: bool = False) -> InspectReport:
    """Count MIT Indoor-67 by listing it (images are decoded only with ``verify``).

    Counts ``images``, ``classes``, ``train`` and ``test`` (images in each split list) and
    ``environment_images`` (images of the seven mapped classes); labels are classes with
    their image counts.
    """
    dataset = read_mit67(path, verify_images=verify)
    per_class = Counter(i.class_name for i in dataset.images)
    counts = {
        "images": len(dataset.images),
        "classes": len(per_class),
        "train": sum(i.split == "train" for i in dataset.images),
        "test": sum(i.split == "test" for i in dataset.images),
        "environment_images": sum(i.environment is not None for i in dataset.images),
    }
    return InspectReport("mit67", counts, dict(sorted(per_class.items())), dataset.skipped)


def standard_split(dataset: Mit67Dataset) -> Split[Mit67Image]:
    """The published split from TrainImages.txt / TestImages.txt.

    Raises
    ------
    DatasetError
        The data set has no split lists (no image is in either).
    """
    train = tuple(i for i in dataset.images if i.split == "train")
    test = tuple(i for i in dataset.images if i.split == "test")
    if not train and not test:
        raise DatasetError(f"{dataset.root}: expected TrainImages.txt and TestImages.txt listing "
                           "'<class>/<file>.jpg', got no listed image")
    return Split(train, test)
