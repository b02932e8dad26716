"""The 1000 ImageNet-1k classes in the knowledge base's vocabulary: category, rooms, meaning.

An ImageNet classifier's class probabilities become evidence about two attributes of Ardón
2018 thesis table 4.1: the *category* of the object in a crop (container, food, personal,
miscellaneous, utensils) and the *environment* of a scene, from the objects it shows
(bathroom, bedroom, play-room, closet, kitchen, livingroom, office); and about the *meaning*
of the built-in schema ``affordgrasp``: what WordNet says the object is for, one entity per
affordance group (vessel, edible, handheld, cleaner, wearable, brush, squeezable). The link
is the table ``data/imagenet_classes.csv`` beside this module, one row per class in class-id
order::

    class_id,wnid,name,category,category_synset,rooms,room_synsets,meaning,meaning_synset
    968,n07930864,tea cup,container,cup.n.06,kitchen;livingroom,cup.n.06;cup.n.06,vessel,cup.n.06

``wnid`` is the class's WordNet 3.0 noun synset (ImageNet class ids are WordNet offsets),
``category`` its category or empty, ``category_synset`` the synset whose rule decided it (the
class's own or one of its hypernyms), ``rooms`` the rooms the object is typical of
(``;``-joined, possibly none), ``room_synsets`` the synset that gave each room, ``meaning``
its meaning or empty and ``meaning_synset`` the synset whose rule decided it, so an
explanation can cite WordNet. Most classes (animals, plants, vehicles, buildings, landscapes)
have no category, no room and no meaning.

The table is built from WordNet 3.0 hypernyms by ``scripts/build_imagenet_table.py``, whose
ordered rules are the readable statement of the mapping; it is committed so that reading it
needs neither WordNet nor NLTK.
"""

from __future__ import annotations

import csv
import functools
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import DatasetError, InputError
from affordgrasp.knowledge.schema import builtin_schema, default_schema

__all__ = ["N_CLASSES", "MEANING_OF_AFFORDANCE", "MEANING_SCHEMA", "ImageNetTable", "imagenet_table", "category_weights", "room_weights",
           "meaning_weights"]

N_CLASSES = 1000
"""Number of ImageNet-1k classes, the length of a classifier's probability vector."""

_FILE = "imagenet_classes.csv"
MEANING_SCHEMA = "affordgrasp"
"""The built-in schema whose ``meaning`` attribute names the table's meanings."""

MEANING_OF_AFFORDANCE = MappingProxyType({
    "to_contain": "vessel", "to_eat": "edible", "to_hand_over": "handheld", "to_clean": "cleaner",
    "to_wear": "wearable", "to_brush": "brush", "to_squeeze": "squeezable"})
"""The ``meaning`` entity of each affordance group: what an object is for, one to one. An
annotated object's meaning is that of its primary affordance, which is how attribute heads
learn to see the meaning of a crop (the table's meanings are the label-free reading of it)."""

_COLUMNS = ("class_id", "wnid", "name", "category", "category_synset", "rooms", "room_synsets", "meaning",
            "meaning_synset")
_WNID = re.compile(r"n\d{8}")
_SYNSET = re.compile(r"[^\s.][^\s]*\.n\.\d{2}")


@dataclass(frozen=True, eq=False)
class ImageNetTable:
    """The class table, as parallel per-class sequences in class-id order.

    Attributes
    ----------
    class_ids : (1000,) int64
        0..999 (read-only).
    wnids : tuple of str
        WordNet 3.0 noun ids, ``"n03063599"``.
    names : tuple of str
        Readable class names (not necessarily unique: ImageNet has two "sunglasses").
    categories : tuple of str
        A category entity of the default schema, or ``""`` for a class without one.
    category_synsets : tuple of str
        The WordNet synset that decided the category, ``""`` when there is none.
    rooms : tuple of tuple of str
        Environment entities the class is typical of, possibly none.
    room_synsets : tuple of tuple of str
        For each room, the WordNet synset that gave it.
    meanings : tuple of str
        A ``meaning`` entity of the :data:`MEANING_SCHEMA` schema, or ``""`` for a class without one.
    meaning_synsets : tuple of str
        The WordNet synset that decided the meaning, ``""`` when there is none.
    """

    class_ids: NDArray[np.int64]
    wnids: tuple[str, ...]
    names: tuple[str, ...]
    categories: tuple[str, ...]
    category_synsets: tuple[str, ...]
    rooms: tuple[tuple[str, ...], ...]
    room_synsets: tuple[tuple[str, ...], ...]
    meanings: tuple[str, ...]
    meaning_synsets: tuple[str, ...]

    def __post_init__(self) -> None:
        self.class_ids.setflags(write=False)


@functools.cache
def imagenet_table() -> ImageNetTable:
    """The table shipped with affordgrasp, read once per process.

    Raises
    ------
    DatasetError
        If the file does not hold 1000 rows with ids 0..999 in order, names a category or room
        outside :func:`~affordgrasp.knowledge.schema.default_schema`, or a meaning outside the
        :data:`MEANING_SCHEMA` schema.
    """
    return _read_table(resources.files("affordgrasp.perception").joinpath("data", _FILE))


def _read_table(source: Path | Traversable) -> ImageNetTable:
    """Read and check a table file in the format of the module docstring."""
    try:
        text = source.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{source}: expected a readable UTF-8 ImageNet class table, got {exc}") from None
    schema = default_schema()
    categories = schema.attribute("category").entities
    environments = schema.attribute("environment").entities
    meanings = builtin_schema(MEANING_SCHEMA).attribute("meaning").entities
    lines = list(csv.reader(io.StringIO(text, newline="")))
    if not lines or tuple(lines[0]) != _COLUMNS:
        raise DatasetError(f"{source}: expected header {','.join(_COLUMNS)}, "
                           f"got {','.join(lines[0]) if lines else 'an empty file'}")
    rows = lines[1:]
    if len(rows) != N_CLASSES:
        raise DatasetError(f"{source}: expected {N_CLASSES} class rows, got {len(rows)}")
    columns: list[list[object]] = [[] for _ in _COLUMNS]
    for class_id, fields in enumerate(rows):
        where = f"{source} line {class_id + 2}"
        if len(fields) != len(_COLUMNS):
            raise DatasetError(f"{where}: expected {len(_COLUMNS)} fields, got {len(fields)}")
        raw_id, wnid, name, category, category_synset, rooms, room_synsets, meaning, meaning_synset = fields
        if raw_id != str(class_id):
            raise DatasetError(f"{where}: expected class_id {class_id} (ids 0..{N_CLASSES - 1} in order), "
                               f"got {raw_id!r}")
        if not _WNID.fullmatch(wnid):
            raise DatasetError(f"{where}: expected a WordNet noun id like n03063599, got {wnid!r}")
        if not name.strip():
            raise DatasetError(f"{where}: expected a class name, got an empty one")
        if category and category not in categories:
            raise DatasetError(f"{where}: expected a category in {', '.join(categories)} or none, "
                               f"got {category!r}")
        if bool(category) != bool(category_synset) or (category_synset and not _SYNSET.fullmatch(category_synset)):
            raise DatasetError(f"{where}: expected a noun synset like container.n.01 exactly when there is "
                               f"a category, got category {category!r} with synset {category_synset!r}")
        room_tuple = tuple(rooms.split(";")) if rooms else ()
        synset_tuple = tuple(room_synsets.split(";")) if room_synsets else ()
        unknown = [room for room in room_tuple if room not in environments]
        if unknown or len(set(room_tuple)) != len(room_tuple):
            raise DatasetError(f"{where}: expected distinct rooms in {', '.join(environments)}, got {rooms!r}")
        if len(synset_tuple) != len(room_tuple) or not all(map(_SYNSET.fullmatch, synset_tuple)):
            raise DatasetError(f"{where}: expected one noun synset per room, got {room_synsets!r} "
                               f"for rooms {rooms!r}")
        if meaning and meaning not in meanings:
            raise DatasetError(f"{where}: expected a meaning in {', '.join(meanings)} or none, got {meaning!r}")
        if bool(meaning) != bool(meaning_synset) or (meaning_synset and not _SYNSET.fullmatch(meaning_synset)):
            raise DatasetError(f"{where}: expected a noun synset like container.n.01 exactly when there is "
                               f"a meaning, got meaning {meaning!r} with synset {meaning_synset!r}")
        for column, value in zip(columns, (class_id, wnid, name, category, category_synset,
                                           room_tuple, synset_tuple, meaning, meaning_synset), strict=True):
            column.append(value)
    wnids = tuple(columns[1])
    if len(set(wnids)) != N_CLASSES:
        repeated = sorted({w for w in wnids if wnids.count(w) > 1})
        raise DatasetError(f"{source}: expected distinct wnids, got {', '.join(repeated)} more than once")
    return ImageNetTable(class_ids=np.arange(N_CLASSES, dtype=np.int64), wnids=wnids,
                         names=tuple(columns[2]), categories=tuple(columns[3]),
                         category_synsets=tuple(columns[4]), rooms=tuple(columns[5]),
                         room_synsets=tuple(columns[6]), meanings=tuple(columns[7]),
                         meaning_synsets=tuple(columns[8]))


def _entity_array(entities: Sequence[str]) -> NDArray[np.str_]:
    entities = tuple(entities)
    if not all(isinstance(e, str) and e for e in entities):
        raise InputError(f"expected entities as non-empty strings, got {entities!r}")
    if len(set(entities)) != len(entities):
        raise InputError(f"expected distinct entities, got {entities!r}")
    return np.array(entities, dtype=str)


def category_weights(table: ImageNetTable, entities: Sequence[str]) -> NDArray[np.float64]:
    """(n_classes, len(entities)) float: row i is the one-hot of class i's category.

    A class without a category, or whose category is not among ``entities`` (another schema
    may name other categories), has a zero row. ``probs @ category_weights(...)`` is the
    probability an ImageNet classifier puts on each category.
    """
    return _one_hot(table.categories, entities)


def meaning_weights(table: ImageNetTable, entities: Sequence[str]) -> NDArray[np.float64]:
    """(n_classes, len(entities)) float: row i is the one-hot of class i's meaning.

    As :func:`category_weights`: a class without a meaning, or whose meaning is not among
    ``entities``, has a zero row, and ``probs @ meaning_weights(...)`` is the probability an
    ImageNet classifier puts on each meaning.
    """
    return _one_hot(table.meanings, entities)


def _one_hot(values: Sequence[str], entities: Sequence[str]) -> NDArray[np.float64]:
    wanted = _entity_array(entities)
    return (np.array(values, dtype=str)[:, None] == wanted[None, :]).astype(np.float64)


def room_weights(table: ImageNetTable, entities: Sequence[str]) -> NDArray[np.float64]:
    """(n_classes, len(entities)) float: class i's probability shared evenly among its rooms.

    Row i holds ``1 / len(table.rooms[i])`` in the column of each of the class's rooms, so it
    sums to 1 when all of them are among ``entities``; a room ``entities`` does not name gets no
    column and its share is dropped. A class without rooms has a zero row.
    """
    wanted = _entity_array(entities)
    counts = np.array([len(rooms) for rooms in table.rooms], dtype=np.int64)
    owner = np.repeat(np.arange(len(table.rooms)), counts)  # class index of each (class, room) pair
    flat = np.array([room for rooms in table.rooms for room in rooms], dtype=str)
    share = (flat[:, None] == wanted[None, :]) / counts[owner][:, None]
    weights = np.zeros((len(table.rooms), len(wanted)))
    np.add.at(weights, owner, share)
    return weights
