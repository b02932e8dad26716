"""Labelled images to train attribute heads on: the built-in set, Washington RGB-D Object, MIT Indoor-67.

:func:`labelled_images` turns one data set on disk into :class:`LabelledImage` records (an RGB
image, the attribute entities it shows, the group that must stay on one side of a train/test
split, and the data set's own split where it has one). The three formats:

``"builtin"``
    Every view's RGB crop (:mod:`affordgrasp.datasets.builtin`). Labels ``shape``, ``texture``,
    ``category`` and ``environment`` from the object's annotation, ``environment`` being its
    first room: a head predicts one room distribution, the knowledge base keeps the two most
    likely rooms of that distribution as its two contexts; and ``meaning``, what the object is
    for, the meaning of its primary affordance
    (:data:`~affordgrasp.perception.imagenet.MEANING_OF_AFFORDANCE`), for the schemas that have
    that attribute. Group: the object's name. Split: the annotation's.
``"washington"``
    Every frame's ``_crop.png`` (:mod:`affordgrasp.datasets.washington`), labelled with its
    category's row of the attribute table below (the same five labels). Group: the instance,
    ``<category>_<instance>`` (``"apple_1"``): the frames of one object are near-duplicates.
    Split: None (the data set defines its splits by instance or video, see
    :func:`~affordgrasp.datasets.washington.leave_one_instance_out`). A category the table does not
    list is one :class:`~affordgrasp.datasets._inspect.Skipped` entry, not an error.
``"mit67"``
    The images of the seven classes that are thesis environments
    (:data:`~affordgrasp.datasets.mit67.ENVIRONMENT_BY_CLASS`), labelled ``environment`` only.
    The other 60 classes are not rooms of the thesis and are left out by design, without a
    skipped entry. Group: the image's ``<class>/<file>`` entry (each image is its own scene).
    Split: from ``TrainImages.txt`` / ``TestImages.txt``, None for an image in neither.

Files the readers could not use are passed on in :attr:`LabelledImageSet.skipped`. Images are
decoded only by :meth:`LabelledImage.load_rgb`.

The Washington attribute table
------------------------------
Lai et al.'s data set names 51 categories but gives no attributes. ``affordgrasp/data/
washington_attributes.csv`` holds one row per category, in the vocabulary of Ardón 2018 thesis
table 4.1 (:func:`affordgrasp.knowledge.schema.default_schema`). Columns:

``category_name``
    The category's folder name in the data set (``coffee_mug``).
``shape``, ``texture``, ``category``
    One entity each.
``environment_1``, ``environment_2``
    The two rooms the object is most likely found in, most likely first, different.
``affordances``
    One or more affordance groups, most likely first, joined by ``;``.

Annotation policy: a row describes the typical instance of the category as a person would
name it at a glance, in the same way as the built-in annotation table (a class present in both,
such as ``coffee_mug``, is annotated identically).

- Shape: ``long`` for objects much longer than wide and held along their length (banana,
  toothbrush, marker); ``cylinder`` for upright cylinders (cans, bottles, mugs); ``round`` for
  spheres and discs (fruit, bowls, plates); ``box`` for boxes and slabs (packaging, keyboard,
  phone); ``irregular`` for the rest (pliers, pears, deformable towels and bags).
- Texture: the material the surface looks like; ``aluminium`` stands for any bare metal
  (cans, batteries, pliers and scissor blades), ``cardboard`` for paper and card, ``coarse``
  for rough or dimpled surfaces (citrus peel, potato skin, sponge), ``smooth`` for glazed,
  waxy or glossy ones (ceramics, most fruit).
- Category: ``food`` for food and its packaging (as the built-in table: a soda can is food);
  ``container`` for things made to hold food or drink that are not its packaging (mug, bowl,
  plate, pitcher, bottle); ``personal`` for what is worn, used on the body or carried about
  (cap, comb, toothpaste, tissues, phone, camera); ``utensils`` for hand tools and implements
  that act on something else (scissors, pliers, stapler, sponge); ``miscellaneous`` for the
  rest (stationery, electronics, toys, light bulbs).
- Environments: the thesis's rooms have no dining room or store room, so ``livingroom`` is
  where food is served and eaten (the second room of every food), a desk at home is in the
  ``bedroom`` (second room of office objects), children's craft material is in the
  ``play-room``, and ``closet`` is where clothes and stored tools are kept.
- Affordances: the grasp-relevant use first. ``to_contain`` first for open vessels and
  liquids, whose grasp must keep them upright; ``to_eat`` first for solid food, with
  ``to_contain`` second for packaged food; ``to_squeeze`` first where squeezing is how the
  object is used (toothpaste, shampoo); ``to_hand_over`` for objects whose grasp has no critical
  effect (thesis section 5.1: scissors).
"""

from __future__ import annotations

import csv
import functools
import io
import logging
import re
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import MappingProxyType

import numpy as np

from affordgrasp.datasets._inspect import Skipped
from affordgrasp.datasets.builtin import load_builtin
from affordgrasp.datasets.mit67 import read_mit67
from affordgrasp.datasets.washington import read_washington
from affordgrasp.errors import DatasetError, UnknownLabelError
from affordgrasp.io.images import load_image_array
from affordgrasp.knowledge.schema import default_schema
from affordgrasp.perception.imagenet import MEANING_OF_AFFORDANCE

__all__ = ["FORMATS", "LabelledImage", "LabelledImageSet", "labelled_images", "washington_attributes"]

logger = logging.getLogger(__name__)

FORMATS = ("builtin", "washington", "mit67")
"""The data-set formats :func:`labelled_images` reads."""

_TABLE = "washington_attributes.csv"
_COLUMNS = ("category_name", "shape", "texture", "category", "environment_1", "environment_2", "affordances")
_NAME = re.compile(r"[a-z][a-z0-9_]*")

Labels = Mapping[str, str]


@dataclass(frozen=True)
class LabelledImage:
    """One RGB image and the attribute entities it shows: a
    :class:`~affordgrasp.perception.training.TrainingImage`, what attribute heads train on.

    Attributes
    ----------
    image_path : Path
        The image file (decoded by :meth:`load_rgb`).
    labels : Mapping[str, str]
        Attribute name -> entity, only for the attributes the source knows (read-only; records
        of one object or class share one mapping).
    group : str
        Images of one group must not be split between train and test: the built-in object's
        name, the Washington instance (``"apple_1"``), the MIT image's ``<class>/<file>``.
    split : "train", "test" or None
        The data set's own split, None where it defines none.
    mask_path : Path or None
        The object's mask in the image (nonzero on the object), where the data set has one:
        augmentation may then replace the background.
    """

    image_path: Path
    labels: Labels
    group: str
    split: str | None
    mask_path: Path | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.labels, MappingProxyType):
            object.__setattr__(self, "labels", MappingProxyType(dict(self.labels)))

    def load_rgb(self) -> np.ndarray:
        """(h, w, 3) uint8 RGB. Raises CloudFormatError for an unreadable file."""
        return load_image_array(self.image_path, mode="RGB")

    def load_mask(self) -> np.ndarray | None:
        """(h, w) uint8, nonzero on the object, or None without a mask."""
        return None if self.mask_path is None else load_image_array(self.mask_path, mode="L")


@dataclass(frozen=True)
class LabelledImageSet:
    """The labelled images of one data set, and what could not be used (with the reason)."""

    images: tuple[LabelledImage, ...]
    skipped: tuple[Skipped, ...]


def _parse_table(text: str, where: str) -> Mapping[str, Mapping[str, str]]:
    schema = default_schema()
    reader = csv.DictReader(io.StringIO(text))
    missing = [c for c in _COLUMNS if c not in (reader.fieldnames or ())]
    if missing:
        raise DatasetError(f"{where}: expected columns {','.join(_COLUMNS)}, got none named {', '.join(missing)}")
    table: dict[str, Mapping[str, str]] = {}
    for row in reader:
        line = f"{where}:{reader.line_num}"
        if None in row or any(row[c] is None for c in _COLUMNS):
            raise DatasetError(f"{line}: expected {len(_COLUMNS)} fields, got "
                               f"{'more' if None in row else 'fewer'}")
        values = {c: row[c].strip() for c in _COLUMNS[1:]}
        name = row["category_name"].strip()
        if not _NAME.fullmatch(name):
            raise DatasetError(f"{line}: expected a category name of [a-z0-9_], got {name!r}")
        if name in table:
            raise DatasetError(f"{line}: expected each category once, got {name!r} again")
        environments = (values["environment_1"], values["environment_2"])
        affordances = tuple(a.strip() for a in values["affordances"].split(";"))
        try:
            for attribute in ("shape", "texture", "category"):
                schema.check_labels(attribute, [values[attribute]])
            schema.check_labels("environment", environments)
            schema.check_labels("affordance", affordances)
        except UnknownLabelError as exc:
            raise DatasetError(f"{line} ({name}): {exc}") from None
        if environments[0] == environments[1]:
            raise DatasetError(f"{line} ({name}): expected two different environments, "
                               f"got {environments[0]!r} twice")
        if len(set(affordances)) != len(affordances):
            raise DatasetError(f"{line} ({name}): expected distinct affordances, got {values['affordances']!r}")
        values["affordances"] = ";".join(affordances)
        table[name] = MappingProxyType(values)
    if not table:
        raise DatasetError(f"{where}: expected at least one category row, got none")
    return MappingProxyType(table)


@functools.cache
def _shipped_table() -> Mapping[str, Mapping[str, str]]:
    text = resources.files("affordgrasp").joinpath("data", _TABLE).read_text(encoding="utf-8")
    return _parse_table(text, _TABLE)


def washington_attributes(path: str | Path | None = None) -> Mapping[str, Mapping[str, str]]:
    """The attribute table of the Washington categories (see the module docstring).

    Parameters
    ----------
    path
        A table in the same format; None reads the one shipped with affordgrasp (once per
        process).

    Returns
    -------
    Mapping[str, Mapping[str, str]]
        Category name -> its row: ``shape``, ``texture``, ``category``, ``environment_1``,
        ``environment_2`` and ``affordances`` (``;``-joined, most likely first). Read-only.

    Raises
    ------
    DatasetError
        Missing file or column, a row with the wrong number of fields, a repeated category, or a
        label outside the thesis vocabulary; the message names the file and line.
    """
    if path is None:
        return _shipped_table()
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: expected a readable UTF-8 attribute table, got {exc}") from None
    return _parse_table(text, str(path))


def _from_builtin(path: Path) -> LabelledImageSet:
    dataset = load_builtin(path)
    by_object = {
        name: MappingProxyType({"shape": obj.annotation.shape, "texture": obj.annotation.texture,
                                "category": obj.annotation.category,
                                "environment": obj.annotation.environments[0],
                                "meaning": MEANING_OF_AFFORDANCE[obj.annotation.affordances[0]]})
        for name, obj in dataset.objects.items()}
    images = tuple(LabelledImage(view.rgb_path, by_object[view.object_name], view.object_name,
                                 view.annotation.split, view.mask_path) for view in dataset.views)
    return LabelledImageSet(images, ())


def _from_washington(path: Path) -> LabelledImageSet:
    dataset = read_washington(path)
    by_category = {
        name: MappingProxyType({"shape": row["shape"], "texture": row["texture"], "category": row["category"],
                                "environment": row["environment_1"],
                                "meaning": MEANING_OF_AFFORDANCE[row["affordances"].split(";")[0]]})
        for name, row in washington_attributes().items()}
    images: list[LabelledImage] = []
    unknown: Counter[str] = Counter()
    for view in dataset.views:
        labels = by_category.get(view.category)
        if labels is None:
            unknown[view.category] += 1
        else:
            images.append(LabelledImage(view.crop_path, labels, view.instance_name, None))
    skipped = list(dataset.skipped)
    skipped += [Skipped(str(dataset.root / category),
                        f"expected a category of {_TABLE}, got {category!r} (its {count} views are left out)")
                for category, count in sorted(unknown.items())]
    return LabelledImageSet(tuple(images), tuple(skipped))


def _from_mit67(path: Path) -> LabelledImageSet:
    dataset = read_mit67(path)
    by_environment: dict[str, Labels] = {}
    images = tuple(
        LabelledImage(image.path, by_environment.setdefault(image.environment,
                                                            MappingProxyType({"environment": image.environment})),
                      f"{image.class_name}/{image.path.name}", image.split)
        for image in dataset.images if image.environment is not None)
    logger.info("%d of %d MIT Indoor-67 images are of thesis environments", len(images), len(dataset.images))
    return LabelledImageSet(images, dataset.skipped)


_READERS: Mapping[str, Callable[[Path], LabelledImageSet]] = MappingProxyType({
    "builtin": _from_builtin, "washington": _from_washington, "mit67": _from_mit67})


def labelled_images(format: str, path: str | Path) -> LabelledImageSet:
    """The labelled images of a data set on disk (formats and labels: see the module docstring).

    Parameters
    ----------
    format
        One of :data:`FORMATS`.
    path
        The data set's root, as its reader takes it.

    Raises
    ------
    UnknownLabelError
        ``format`` is not one of :data:`FORMATS`.
    DatasetError
        The data set's reader refuses ``path`` (see each reader).
    """
    reader = _READERS.get(format)
    if reader is None:
        raise UnknownLabelError(f"expected a format in {', '.join(FORMATS)}, got {format!r}")
    result = reader(Path(path))
    logger.info("%d labelled %s images under %s (%d skipped)", len(result.images), format, path,
                len(result.skipped))
    return result
