"""What a report shows: plain, frozen values that the pipeline fills and the writers read.

Every coordinate is in metres, in the frame of the object's point cloud (``frame_id``).
Arrays are copied on construction and made read-only; mappings are copied into read-only
views, so a value cannot change after it has been checked.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp._checks import as_points, as_vector
from affordgrasp.errors import InputError

__all__ = ["Mesh", "ReportObject", "ReportRegion", "ReportTable", "annotated_value"]


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh.

    Attributes
    ----------
    vertices_m
        (v, 3) float, metres.
    faces
        (f, 3) int: vertex indices of each triangle, each in ``[0, v)``; ``f >= 1``.
    """

    vertices_m: NDArray[np.float64]
    faces: NDArray[np.int64]

    def __post_init__(self) -> None:
        _set(self, "vertices_m", _points(self.vertices_m, "Mesh.vertices_m", min_rows=3))
        faces = np.array(self.faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0 or faces.dtype.kind not in "iu":
            raise InputError(f"expected Mesh.faces as an (f, 3) integer array with f >= 1, "
                             f"got shape {faces.shape} of {faces.dtype}")
        n_vertices = len(self.vertices_m)
        if faces.min() < 0 or faces.max() >= n_vertices:
            raise InputError(f"expected Mesh.faces indices in [0, {n_vertices}), "
                             f"got [{faces.min()}, {faces.max()}]")
        _set(self, "faces", _frozen(faces.astype(np.int64)))


@dataclass(frozen=True, eq=False)
class ReportRegion:
    """A grasp region and the hand pose placed on it.

    Attributes
    ----------
    rank
        1 for the best region of its list, then 2, 3, ...
    points_m
        (k, 3) float, metres: the grasp candidates of the region, ``k >= 1``.
    centroid_m
        (3,) float, metres.
    score
        The region's score (higher is better).
    position_m
        (3,) float, metres: the palm centre of the hand pose.
    quaternion_xyzw
        (4,) float: the hand's orientation, scalar last (ROS order); hand ``z`` is the
        approach, from the hand towards the object.
    width_m
        Object width the fingers span, metres.
    feasible
        Whether the pose fits the hand (see ``affordgrasp.geometry.poses.GraspPose``).
    hand_mesh
        The hand's surface, already posed in the cloud frame, or None.
    """

    rank: int
    points_m: NDArray[np.float64]
    centroid_m: NDArray[np.float64]
    score: float
    position_m: NDArray[np.float64]
    quaternion_xyzw: NDArray[np.float64]
    width_m: float
    feasible: bool
    hand_mesh: Mesh | None = None

    def __post_init__(self) -> None:
        if isinstance(self.rank, bool) or not isinstance(self.rank, int | np.integer) or self.rank < 1:
            raise InputError(f"expected ReportRegion.rank as an integer >= 1, got {self.rank!r}")
        _set(self, "rank", int(self.rank))
        _set(self, "points_m", _points(self.points_m, "ReportRegion.points_m", min_rows=1))
        _set(self, "centroid_m", _frozen(as_vector(self.centroid_m, "ReportRegion.centroid_m")))
        _set(self, "position_m", _frozen(as_vector(self.position_m, "ReportRegion.position_m")))
        quaternion = _frozen(as_vector(self.quaternion_xyzw, "ReportRegion.quaternion_xyzw", size=4))
        if not np.any(quaternion):
            raise InputError("expected ReportRegion.quaternion_xyzw as a non-zero quaternion, got all zeros")
        _set(self, "quaternion_xyzw", quaternion)
        _set(self, "score", _number(self.score, "ReportRegion.score"))
        width_m = _number(self.width_m, "ReportRegion.width_m")
        if width_m < 0:
            raise InputError(f"expected ReportRegion.width_m >= 0 metres, got {width_m!r}")
        _set(self, "width_m", width_m)
        if not isinstance(self.feasible, bool | np.bool_):
            raise InputError(f"expected ReportRegion.feasible as a bool, got {self.feasible!r}")
        _set(self, "feasible", bool(self.feasible))
        if self.hand_mesh is not None and not isinstance(self.hand_mesh, Mesh):
            raise InputError(f"expected ReportRegion.hand_mesh as a Mesh or None, got {type(self.hand_mesh).__name__}")


@dataclass(frozen=True)
class ReportTable:
    """A table of text cells, e.g. an accuracy summary.

    Attributes
    ----------
    title
        Caption of the table.
    columns
        Column headers, at least one.
    rows
        One tuple of cells per row, each as long as ``columns``.
    """

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]

    def __post_init__(self) -> None:
        _text(self.title, "ReportTable.title")
        columns = tuple(self.columns)
        if not columns:
            raise InputError(f"expected at least one column in table {self.title!r}, got none")
        for column in columns:
            _text(column, f"a column name of table {self.title!r}")
        rows = tuple(tuple(row) for row in self.rows)
        for index, row in enumerate(rows):
            if len(row) != len(columns):
                raise InputError(f"expected {len(columns)} cells in row {index} of table {self.title!r}, "
                                 f"got {len(row)}")
            for cell in row:
                _text(cell, f"a cell of row {index} of table {self.title!r}", allow_empty=True)
        _set(self, "columns", columns)
        _set(self, "rows", rows)


@dataclass(frozen=True, eq=False)
class ReportObject:
    """Everything the report shows about one object.

    Attributes
    ----------
    name
        The object's name (any text; the writers escape it and derive safe file names).
    rgb
        (h, w, 3) uint8 image crop of the object, or None.
    points_m
        (n, 3) float, metres: the object's point cloud, ``n >= 1``.
    colors_rgb
        (n, 3) uint8 color of each point, or None.
    superquadric_mesh
        The fitted superquadric's surface, or None.
    candidates_m
        (c, 3) float, metres: the grasp candidates (``c`` may be 0).
    regions_before, regions_after
        Grasp regions ranked by geometry alone, and after affordance reasoning.
    affordances
        ``(affordance, score)`` pairs, best first.
    truth
        Annotated labels, e.g. ``shape``, ``texture``, ``category``, ``environments``,
        ``affordances``; may be empty.
    attributes
        ``attribute -> {"best", "probability", "source", "reason"}``.
    explanation
        The knowledge base's reasoning: ``{"path": [{"attribute", "entities", "observed"}],
        "decided_by": str | None, "contributions": [{"attribute", "value", "evidence"}]}``.
    timings_s
        Stage name -> wall time, seconds.
    frame_id
        Name of the cloud frame.
    notes
        Free lines shown under the object's name.
    """

    name: str
    rgb: NDArray[np.uint8] | None
    points_m: NDArray[np.float64]
    colors_rgb: NDArray[np.uint8] | None
    superquadric_mesh: Mesh | None
    candidates_m: NDArray[np.float64]
    regions_before: tuple[ReportRegion, ...]
    regions_after: tuple[ReportRegion, ...]
    affordances: tuple[tuple[str, float], ...]
    truth: Mapping[str, Any]
    attributes: Mapping[str, Mapping[str, Any]]
    explanation: Mapping[str, Any]
    timings_s: Mapping[str, float]
    frame_id: str
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        _text(self.name, "ReportObject.name")
        _text(self.frame_id, f"the frame_id of object {self.name!r}")
        if self.rgb is not None:
            rgb = np.asarray(self.rgb)
            if rgb.ndim != 3 or rgb.shape[2] != 3 or 0 in rgb.shape or rgb.dtype != np.uint8:
                raise InputError(f"expected the rgb of object {self.name!r} as an (h, w, 3) uint8 image, "
                                 f"got shape {rgb.shape} of {rgb.dtype}")
            _set(self, "rgb", _frozen(rgb.copy()))
        points_m = _points(self.points_m, f"the points_m of object {self.name!r}", min_rows=1)
        _set(self, "points_m", points_m)
        if self.colors_rgb is not None:
            colors = np.asarray(self.colors_rgb)
            if colors.shape != points_m.shape or colors.dtype != np.uint8:
                raise InputError(f"expected the colors_rgb of object {self.name!r} as a {points_m.shape} uint8 "
                                 f"array, got shape {colors.shape} of {colors.dtype}")
            _set(self, "colors_rgb", _frozen(colors.copy()))
        if self.superquadric_mesh is not None and not isinstance(self.superquadric_mesh, Mesh):
            raise InputError(f"expected the superquadric_mesh of object {self.name!r} as a Mesh or None, "
                             f"got {type(self.superquadric_mesh).__name__}")
        _set(self, "candidates_m", _points(self.candidates_m, f"the candidates_m of object {self.name!r}", min_rows=0))
        for name in ("regions_before", "regions_after"):
            regions = tuple(getattr(self, name))
            for region in regions:
                if not isinstance(region, ReportRegion):
                    raise InputError(f"expected the {name} of object {self.name!r} as ReportRegion values, "
                                     f"got {type(region).__name__}")
            _set(self, name, regions)
        _set(self, "affordances", self._checked_affordances())
        for name in ("truth", "attributes", "explanation"):
            value = getattr(self, name)
            if not isinstance(value, Mapping):
                raise InputError(f"expected the {name} of object {self.name!r} as a mapping, "
                                 f"got {type(value).__name__}")
            _set(self, name, MappingProxyType(dict(value)))
        for attribute, entry in self.attributes.items():
            if not isinstance(entry, Mapping):
                raise InputError(f"expected attribute {attribute!r} of object {self.name!r} as a mapping, "
                                 f"got {type(entry).__name__}")
        timings = {str(stage): _number(seconds, f"the timing of stage {stage!r}")
                   for stage, seconds in dict(self.timings_s).items()}
        if any(seconds < 0 for seconds in timings.values()):
            raise InputError(f"expected non-negative timings_s for object {self.name!r}, got {timings}")
        _set(self, "timings_s", MappingProxyType(timings))
        notes = tuple(self.notes)
        for note in notes:
            _text(note, f"a note of object {self.name!r}", allow_empty=True)
        _set(self, "notes", notes)

    def _checked_affordances(self) -> tuple[tuple[str, float], ...]:
        pairs = []
        for pair in self.affordances:
            if len(pair) != 2:
                raise InputError(f"expected (affordance, score) pairs for object {self.name!r}, got {pair!r}")
            label, score = pair
            pairs.append((_text(label, f"an affordance of object {self.name!r}"),
                          _number(score, f"the score of affordance {label!r}")))
        scores = np.array([score for _, score in pairs])
        if np.any(np.diff(scores) > 0):
            raise InputError(f"expected the affordances of object {self.name!r} best first, got {pairs}")
        return tuple(pairs)


# ---------------------------------------------------------------------------- checks
def _set(obj: object, name: str, value: Any) -> None:
    # The dataclasses are frozen; normalised values are stored once, during __post_init__.
    object.__setattr__(obj, name, value)


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _points(value: Any, what: str, *, min_rows: int) -> NDArray[np.float64]:
    array = as_points(value, min_points=0, name=what, finite=True)
    if len(array) < min_rows:
        raise InputError(f"expected {what} as an (n, 3) array with n >= {min_rows}, got shape {array.shape}")
    return _frozen(array)


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating) \
            or not np.isfinite(value):
        raise InputError(f"expected {what} as a finite number, got {value!r}")
    return float(value)


def _text(value: Any, what: str, *, allow_empty: bool = False) -> str:
    if not isinstance(value, str) or not (value or allow_empty):
        raise InputError(f"expected {what} as a {'' if allow_empty else 'non-empty '}string, got {value!r}")
    return value


def annotated_value(truth: Mapping[str, Any], attribute: str) -> Any:
    """The annotation of ``attribute`` in ``truth`` (an annotation's ``to_dict``, as in
    :attr:`ReportObject.truth`), also found under its plural (``environment`` ->
    ``environments``); None when it has none."""
    return truth.get(attribute, truth.get(f"{attribute}s"))
