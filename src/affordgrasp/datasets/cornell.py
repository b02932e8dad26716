"""Cornell grasping data set (Jiang, Moseson and Saxena, ICRA 2011), read in place.

Published files, found anywhere under the root (the original download splits them
into folders ``01`` ... ``10``; other copies use other folders)::

    pcdNNNN.txt       ASCII PCD v0.7 cloud, FIELDS x y z rgb index, millimetres, robot base frame
    pcdNNNNr.png      RGB image, 640 x 480
    pcdNNNNcpos.txt   positive grasp rectangles, four "x y" vertex lines each (pixels)
    pcdNNNNcneg.txt   negative grasp rectangles, same layout
    z.txt             image number -> object id (and a short object description)

``index`` in a cloud is the pixel of the point: ``row = index // 640``, ``col = index % 640``
(zero-based, :func:`index_to_row_col`).

Rectangle convention (the data set's readme): the first two vertices define the line of
the gripper plate, and vertices go counter-clockwise. So edge v0->v1 lies along a plate
and edge v1->v2 is the distance between the plates. A :class:`LabelledRectangle` keeps the
four vertices as the file gives them; the metric's rectangle
(:meth:`affordgrasp.evaluation.rectangles.GraspRectangle.from_corners`) reads them as a
centre, the opening |v1 - v2|, the plate length |v0 - v1| and the closing direction v1->v2
(image axes: x right, y down, so a positive angle turns clockwise on screen). A rectangle
with a NaN vertex (the data set has some) is dropped whole.

The layout of ``z.txt`` is read as whitespace-separated ``<image> <object id>
[<description ...>]`` per line, where ``<image>`` is the image number (``0100``,
``pcd0100`` or ``pcd0100r.png``).
"""

from __future__ import annotations

import logging
import math
import os
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from affordgrasp.datasets._inspect import InspectReport, Skipped, Split
from affordgrasp.errors import DatasetError, InputError
from affordgrasp.io.images import image_problem, load_image_array

if TYPE_CHECKING:
    from affordgrasp.io.clouds import Cloud

__all__ = [
    "IMAGE_SHAPE_PX",
    "MAX_VERTEX_PX",
    "CornellDataset",
    "CornellSample",
    "LabelledRectangle",
    "image_wise_folds",
    "index_to_row_col",
    "inspect_cornell",
    "object_wise_folds",
    "read_cornell",
    "read_rectangles",
]

logger = logging.getLogger(__name__)

#: (rows, columns) of every image, which fixes the pixel ``index`` encoding.
IMAGE_SHAPE_PX = (480, 640)

_FILE_RE = re.compile(r"pcd(\d{4})(r\.png|\.txt|cpos\.txt|cneg\.txt)")
_OBJECT_MAP = "z.txt"
_Z_IMAGE_RE = re.compile(r"(?:pcd)?([0-9]{1,18})(?:r\.png|\.txt)?")
# Integers of z.txt have at most 18 digits: ids are small, and int() refuses thousands of digits.
_Z_OBJECT_RE = re.compile(r"-?[0-9]{1,18}")
#: Largest vertex coordinate magnitude, pixels, in a rectangle file (images are 640 x 480).
MAX_VERTEX_PX = 1e5
_PCD_FIELDS = ("x", "y", "z", "rgb", "index")
_PCD_HEADER_MAX_LINES = 20
_PCD_HEADER_MAX_LINE = 4096
_VERTICES_PER_RECTANGLE = 4


@dataclass(frozen=True)
class LabelledRectangle:
    """One labelled grasp rectangle as the file gives it.

    Attributes
    ----------
    vertices_px : tuple of four (x, y)
        The vertices in file order (x = column, y = row, pixels); see the module docstring
        for what they mean, and ``GraspRectangle.from_corners`` of
        :mod:`affordgrasp.evaluation.cornell_metric` for the rectangle they draw.
    """

    vertices_px: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        if len(self.vertices_px) != _VERTICES_PER_RECTANGLE or any(
                len(v) != 2 or not all(math.isfinite(c) for c in v) for v in self.vertices_px):
            raise InputError(f"expected 4 finite (x, y) vertices, got {self.vertices_px!r}")


@dataclass(frozen=True)
class CornellSample:
    """One image of the data set with its cloud, rectangles and object.

    Attributes
    ----------
    number : int
        The NNNN of the file names.
    image_path : Path
        ``pcdNNNNr.png``.
    cloud_path : Path or None
        ``pcdNNNN.txt`` if present with a valid header.
    positives, negatives : tuple of LabelledRectangle
        From ``cpos`` / ``cneg`` (rectangles with NaN vertices dropped).
    object_id : int or None
        From ``z.txt``, None if it does not list the image.
    object_label : str or None
        The object description of ``z.txt``, if it gives one.
    """

    number: int
    image_path: Path
    cloud_path: Path | None
    positives: tuple[LabelledRectangle, ...]
    negatives: tuple[LabelledRectangle, ...]
    object_id: int | None
    object_label: str | None

    def load_rgb(self) -> np.ndarray:
        """(480, 640, 3) uint8 RGB. Raises CloudFormatError for an unreadable file."""
        return load_image_array(self.image_path)

    def load_cloud(self) -> Cloud:
        """The cloud in metres (the file is in millimetres), ``fields['index']`` the pixel."""
        if self.cloud_path is None:
            raise DatasetError(f"{self.image_path}: expected a readable pcd{self.number:04d}.txt "
                               "cloud beside it, got none")
        from affordgrasp.io.clouds import read_cloud

        return read_cloud(self.cloud_path, units="mm")


@dataclass(frozen=True)
class CornellDataset:
    """The samples found under ``root`` and the files that could not be used."""

    root: Path
    samples: tuple[CornellSample, ...]
    skipped: tuple[Skipped, ...]
    rectangles_nan: int
    """Rectangles dropped because a vertex was NaN (part of the published data)."""


def index_to_row_col(index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zero-based (row, column) pixel of Cornell cloud ``index`` values, (n,) each."""
    index = np.asarray(index)
    if index.size and (index.min() < 0 or index.max() >= IMAGE_SHAPE_PX[0] * IMAGE_SHAPE_PX[1]):
        raise InputError(f"expected pixel indices in [0, {IMAGE_SHAPE_PX[0] * IMAGE_SHAPE_PX[1]}), "
                         f"got range [{index.min()}, {index.max()}]")
    rows, cols = np.divmod(index.astype(np.int64), IMAGE_SHAPE_PX[1])
    return rows, cols


def read_rectangles(path: Path) -> tuple[tuple[LabelledRectangle, ...], int, tuple[str, ...]]:
    """Parse a ``cpos`` / ``cneg`` file.

    Returns
    -------
    rectangles : tuple of LabelledRectangle
        The complete, finite rectangles in file order.
    n_nan : int
        Rectangles dropped because a vertex was NaN.
    problems : tuple of str
        What could not be read ("line 7: expected ...", an incomplete last rectangle);
        the rectangle a bad line belongs to is dropped, the rest of the file is kept.
    """
    try:
        lines = Path(path).read_text(encoding="ascii").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        return (), 0, (f"expected an ASCII file of 'x y' lines, got {exc}",)
    numbered = [(n, line.strip()) for n, line in enumerate(lines, start=1) if line.strip()]
    problems: list[str] = []
    remainder = len(numbered) % _VERTICES_PER_RECTANGLE
    if remainder:
        problems.append(f"expected a multiple of 4 vertex lines, got {len(numbered)}; "
                        f"the last {remainder} line(s) were ignored")
        numbered = numbered[: len(numbered) - remainder]
    rectangles: list[LabelledRectangle] = []
    n_nan = 0
    for start in range(0, len(numbered), _VERTICES_PER_RECTANGLE):
        vertices: list[tuple[float, float]] = []
        for number, line in numbered[start:start + _VERTICES_PER_RECTANGLE]:
            tokens = line.split()
            try:
                if len(tokens) != 2:
                    raise ValueError
                vertices.append((float(tokens[0]), float(tokens[1])))
            except ValueError:
                problems.append(f"line {number}: expected 'x y' (two numbers), got {line[:40]!r}")
        if len(vertices) < _VERTICES_PER_RECTANGLE:
            continue
        if any(math.isnan(c) for v in vertices for c in v):
            n_nan += 1
            continue
        if not all(math.isfinite(c) and abs(c) <= MAX_VERTEX_PX for v in vertices for c in v):
            problems.append(f"line {numbered[start][0]}: expected finite vertices within "
                            f"{MAX_VERTEX_PX:g} pixels, got {vertices}")
            continue
        rectangles.append(LabelledRectangle(tuple(vertices)))
    return tuple(rectangles), n_nan, tuple(problems)


def _pcd_header_problem(path: Path) -> str | None:
    """Why a cloud's header is not the published one, or None (reads the header only)."""
    keys: dict[str, list[str]] = {}
    try:
        with open(path, "rb") as f:
            for _ in range(_PCD_HEADER_MAX_LINES):
                raw = f.readline(_PCD_HEADER_MAX_LINE)
                if not raw:
                    break
                line = raw.decode("ascii").strip()
                if not line or line.startswith("#"):
                    continue
                key, *values = line.split()
                keys[key.upper()] = values
                if key.upper() == "DATA":
                    break
    except (OSError, UnicodeDecodeError) as exc:
        return f"expected an ASCII PCD header, got {exc}"
    if "DATA" not in keys:
        return f"expected a PCD header ending in a DATA line within {_PCD_HEADER_MAX_LINES} lines, got none"
    if tuple(keys.get("FIELDS", ())) != _PCD_FIELDS:
        return f"expected FIELDS {' '.join(_PCD_FIELDS)}, got {' '.join(keys.get('FIELDS', [])) or 'none'}"
    if keys["DATA"] != ["ascii"]:
        return f"expected DATA ascii, got DATA {' '.join(keys['DATA'])}"
    points = keys.get("POINTS", [])
    if len(points) != 1 or not points[0].isdigit():
        return f"expected POINTS <count>, got POINTS {' '.join(points) or 'missing'}"
    return None


def _read_object_map(paths: Sequence[Path], skipped: list[Skipped]) -> dict[int, tuple[int, str | None]]:
    objects: dict[int, tuple[int, str | None]] = {}
    for path in paths:
        try:
            lines = path.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            skipped.append(Skipped(str(path), f"expected a text file, got {exc}"))
            continue
        for number, raw in enumerate(lines, start=1):
            tokens = raw.split()
            if not tokens:
                continue
            image = _Z_IMAGE_RE.fullmatch(tokens[0])
            if len(tokens) < 2 or image is None or _Z_OBJECT_RE.fullmatch(tokens[1]) is None:
                skipped.append(Skipped(str(path), f"line {number}: expected '<image number> "
                                                  f"<object id> [<description>]', got {raw.strip()[:60]!r}"))
                continue
            entry = (int(tokens[1]), " ".join(tokens[2:]) or None)
            key = int(image.group(1))
            if key in objects and objects[key][0] != entry[0]:
                skipped.append(Skipped(str(path), f"line {number}: image {key:04d} already has "
                                                  f"object {objects[key][0]}, got {entry[0]}"))
                continue
            objects[key] = entry
    return objects


def _scan(path: Path) -> tuple[Path, dict[int, dict[str, Path]], list[Path]]:
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: expected a directory holding the Cornell grasping files "
                           f"pcdNNNN{{r.png,.txt,cpos.txt,cneg.txt}}, got "
                           f"{'a file' if root.exists() else 'nothing (no such path)'}")
    files: dict[int, dict[str, Path]] = {}
    object_maps: list[Path] = []
    for directory, subdirs, names in os.walk(root):
        subdirs.sort()
        for name in sorted(names):
            m = _FILE_RE.fullmatch(name)
            if m is not None:
                files.setdefault(int(m.group(1)), {})[m.group(2)] = Path(directory, name)
            elif name == _OBJECT_MAP:
                object_maps.append(Path(directory, name))
    if not any("r.png" in kinds for kinds in files.values()):
        raise DatasetError(f"{root}: expected Cornell images pcdNNNNr.png, got none")
    return root, files, object_maps


def read_cornell(path: Path, *, verify_images: bool = False) -> CornellDataset:
    """Read the Cornell grasping data set in place.

    Reads the rectangle files and ``z.txt`` and checks each cloud's header; images and
    clouds are decoded only by ``load_*`` (or now, for images, with ``verify_images``).

    Raises
    ------
    DatasetError
        ``path`` is missing or holds no ``pcdNNNNr.png`` image.
    """
    root, files, object_maps = _scan(path)
    skipped: list[Skipped] = []
    objects = _read_object_map(object_maps, skipped)
    samples = []
    n_nan_total = 0
    for number in sorted(files):
        kinds = files[number]
        image = kinds.get("r.png")
        if image is None:
            skipped.extend(Skipped(str(p), f"expected the image pcd{number:04d}r.png beside it, got none")
                           for p in kinds.values())
            continue
        if image.stat().st_size == 0:
            skipped.append(Skipped(str(image), "expected a non-empty file, got 0 bytes"))
            continue
        if verify_images:
            why = image_problem(image)
            if why is not None:
                skipped.append(Skipped(str(image), why))
                continue
        cloud = kinds.get(".txt")
        if cloud is not None:
            why = _pcd_header_problem(cloud)
            if why is not None:
                skipped.append(Skipped(str(cloud), why))
                cloud = None
        rectangles: dict[str, tuple[LabelledRectangle, ...]] = {}
        for kind in ("cpos.txt", "cneg.txt"):
            rect_path = kinds.get(kind)
            if rect_path is None:
                rectangles[kind] = ()
                continue
            rects, n_nan, problems = read_rectangles(rect_path)
            skipped.extend(Skipped(str(rect_path), why) for why in problems)
            rectangles[kind] = rects
            n_nan_total += n_nan
        object_id, object_label = objects.get(number, (None, None))
        samples.append(CornellSample(number, image, cloud, rectangles["cpos.txt"],
                                     rectangles["cneg.txt"], object_id, object_label))
    logger.info("read %d Cornell samples under %s (%d problems)", len(samples), root, len(skipped))
    return CornellDataset(root, tuple(samples), tuple(skipped), n_nan_total)


def inspect_cornell(path: Path, *, verify: bool = False) -> InspectReport:
    """Count the Cornell data set: images, clouds, rectangles and objects.

    Reads only the small text files and the cloud headers (images are decoded with
    ``verify``). Labels are the objects of ``z.txt`` (description, else ``object_<id>``)
    with their image counts.
    """
    dataset = read_cornell(path, verify_images=verify)
    labels = Counter(s.object_label or f"object_{s.object_id}" for s in dataset.samples
                     if s.object_id is not None)
    counts = {
        "images": len(dataset.samples),
        "clouds": sum(s.cloud_path is not None for s in dataset.samples),
        "rectangles_pos": sum(len(s.positives) for s in dataset.samples),
        "rectangles_neg": sum(len(s.negatives) for s in dataset.samples),
        "rectangles_nan": dataset.rectangles_nan,
        "objects": len({s.object_id for s in dataset.samples if s.object_id is not None}),
    }
    return InspectReport("cornell", counts, dict(sorted(labels.items())), dataset.skipped)


def _folds(units: Sequence[object], k: int, rng: np.random.Generator) -> list[set[int]]:
    if not 2 <= k <= len(units):
        raise InputError(f"expected 2 <= k <= {len(units)} (the number of items to split), got {k}")
    order = rng.permutation(len(units))
    return [set(chunk.tolist()) for chunk in np.array_split(order, k)]


def image_wise_folds(samples: Sequence[CornellSample], *, k: int = 5,
                     rng: np.random.Generator) -> tuple[Split[CornellSample], ...]:
    """k-fold cross-validation over images (an object's views may fall in both parts).

    Each sample is in the test part of exactly one fold; fold sizes differ by at most 1.
    """
    folds = _folds(samples, k, rng)
    return tuple(Split(tuple(s for i, s in enumerate(samples) if i not in test),
                       tuple(s for i, s in enumerate(samples) if i in test)) for test in folds)


def object_wise_folds(samples: Sequence[CornellSample], *, k: int = 5,
                      rng: np.random.Generator) -> tuple[Split[CornellSample], ...]:
    """k-fold cross-validation over objects: all images of an object share a part.

    Raises
    ------
    DatasetError
        A sample has no object id (``z.txt`` missing or not listing it).
    """
    missing = [s.number for s in samples if s.object_id is None]
    if missing:
        raise DatasetError(f"expected an object id from z.txt for every image, got none for "
                           f"{len(missing)} (first: pcd{missing[0]:04d})")
    objects = sorted({s.object_id for s in samples})
    folds = _folds(objects, k, rng)
    test_objects = [{objects[i] for i in fold} for fold in folds]
    return tuple(Split(tuple(s for s in samples if s.object_id not in test),
                       tuple(s for s in samples if s.object_id in test)) for test in test_objects)
