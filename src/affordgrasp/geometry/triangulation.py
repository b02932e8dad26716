"""Grasp candidates (thesis 3.2): a Delaunay triangulation of model samples and observed points.

The fitted superquadric is sampled at near-equal distances (``Superquadric.sample_surface``),
the observed points that lie close to its surface are added, the union is triangulated, and
only triangles whose circumcircle diameter is within a threshold are kept. Their vertices
are the grasp candidates.

Triangulation domain
--------------------
A 3-D Delaunay tetrahedralisation of points spread over a closed surface is slow (a few
hundred milliseconds for 10^4 points) and mostly produces tetrahedra through the object's
interior; a Delaunay triangulation of the directions from the centre (on the sphere)
distorts long shapes so badly that their sides come out as slivers. Instead the surface
is cut into six overlapping charts, one per face of the superquadric's bounding box. A
point belongs to the chart of face ``+-k`` when its outward normal is within 60 degrees
of that face's normal (``CandidateOptions.chart_cos``), so every point is in at least one
chart: the largest component of a unit normal is at least ``1/sqrt(3)``, i.e. within 54.7
degrees. A convex surface seen along a face normal is a graph over that face, so the
orthographic projection of a chart is one-to-one, and flat faces are projected without
distortion. Each chart is triangulated in 2-D with CDT (``pythoncdt``, exact predicates;
about three times faster than Qhull's lifted hull on these charts); the union of the chart
triangles, without duplicates, is filtered by the circumcircle diameter of the 3-D
triangles, in metres. Triangles may overlap where charts do; they are
used for their vertices and sizes, not as a mesh. Where a bend is tighter than the
sampling spacing (a sharp apex, the rim of a thin plate) a point's neighbours can fall in
other charts; the few points left without a small triangle get one from a 3-D Delaunay
tetrahedralisation of their neighbourhood.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
import pythoncdt
from scipy.spatial import Delaunay, QhullError, cKDTree

from affordgrasp._checks import as_points
from affordgrasp.errors import DegenerateCloudError, InputError, UnitsError
from affordgrasp.geometry.superquadric import Superquadric

__all__ = ["CandidateOptions", "GraspCandidates", "grasp_candidates", "circumcircle_diameters", "close_pairs"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class CandidateOptions:
    """Settings of the candidate extraction.

    Attributes
    ----------
    spacing_m
        Distance between neighbouring model samples on the superquadric surface, metres.
        At 3 mm the model alone gives about 7-9 samples per 10 mm disc on smooth parts, so
        the region density rule (more than 15 per disc) fires where observed points add to
        the model, and at sharp edges and corners where the surface folds into the disc. At
        2 mm or less the model alone passes the rule everywhere and the whole closed surface
        becomes a single region.
    surface_tolerance_m
        Observed points farther than this from the surface (radial distance, metres) are
        not merged.
    diameter_threshold_m
        Triangles whose circumcircle diameter exceeds this (metres) are dropped. Most model
        triangles measure 1.2-1.5 times ``spacing_m``, a few at chart borders up to about
        3 times; slivers formed by stray points are far larger.
    chart_cos
        A point joins the chart of a bounding-box face when the cosine between its normal
        and the face normal is at least this. Below ``1/sqrt(3)`` every point is in a chart;
        the lower, the more the charts overlap, so fewer points on tight bends need the 3-D
        repair, at the cost of more points per chart.
    max_model_points
        Guard against a spacing that is tiny for the object (e.g. an object fitted in
        millimetres, sampled at a spacing in metres): the estimated number of model
        samples may not exceed this.
    """

    spacing_m: float = 0.003
    surface_tolerance_m: float = 0.005
    diameter_threshold_m: float = 0.010
    max_model_points: int = 200_000
    chart_cos: float = 0.5

    def __post_init__(self) -> None:
        for name in ("spacing_m", "surface_tolerance_m", "diameter_threshold_m"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise InputError(f"expected {name} as a positive number of metres, got {value!r}")
        if not 0 < self.chart_cos < 1 / np.sqrt(3):
            raise InputError(f"expected chart_cos in (0, 1/sqrt(3)), got {self.chart_cos!r}")
        if not (isinstance(self.max_model_points, int) and self.max_model_points > 0):
            raise InputError(
                f"expected max_model_points as a positive integer, got {self.max_model_points!r}"
            )


@dataclass(frozen=True, eq=False)
class GraspCandidates:
    """Vertices of the kept triangles: the points a grasp may be placed on.

    Attributes
    ----------
    points_m
        (n, 3) float, metres, in the superquadric's cloud frame.
    from_model
        (n,) bool: True for superquadric samples, False for observed points.
    triangles
        (m, 3) int: the kept triangles as indices into ``points_m``.
    diameter_threshold_m
        The circumcircle-diameter threshold the triangles passed, metres.
    """

    points_m: NDArray[np.float64]
    from_model: NDArray[np.bool_]
    triangles: NDArray[np.int64]
    diameter_threshold_m: float
    _pairs: dict[float, NDArray[np.int64]] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("points_m", "from_model", "triangles"):
            getattr(self, name).setflags(write=False)

    def __len__(self) -> int:
        return int(self.points_m.shape[0])

    def close_pairs(self, radius_m: float) -> NDArray[np.int64]:
        """(p, 2) int: each pair of distinct candidates at most ``radius_m`` apart, once.
        Searched once per radius: the density rule and the region links of every affordance
        constraint share it (with the default radii, one search serves both)."""
        key = float(radius_m)
        if key not in self._pairs:
            pairs = close_pairs(self.points_m, key)
            pairs.setflags(write=False)
            self._pairs[key] = pairs
        return self._pairs[key]


def close_pairs(points_m: NDArray[np.float64], radius_m: float) -> NDArray[np.int64]:
    """(p, 2) int: each pair of distinct points of (n, 3) ``points_m`` at most ``radius_m`` apart, once."""
    if len(points_m) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    return cKDTree(points_m).query_pairs(radius_m, output_type="ndarray").astype(np.int64)


def circumcircle_diameters(points_m: ArrayLike, triangles: ArrayLike) -> NDArray[np.float64]:
    """(m,) metres: circumcircle diameters of 3-D triangles; ``inf`` for degenerate ones.

    ``points_m`` is (n, 3), ``triangles`` (m, 3) indices. Uses ``D = a b c / (2 K)`` with
    side lengths ``a, b, c`` and area ``K``.
    """
    points = np.asarray(points_m, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    a, b, c = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    ab, ac, bc = b - a, c - a, c - b
    squares = np.einsum("ij,ij->i", ab, ab) * np.einsum("ij,ij->i", ac, ac) * np.einsum("ij,ij->i", bc, bc)
    cross = np.cross(ab, ac)
    sides, twice_area = np.sqrt(squares), np.sqrt(np.einsum("ij,ij->i", cross, cross))
    with np.errstate(divide="ignore", invalid="ignore"):
        diameters = sides / twice_area
    return np.where(twice_area > 0, diameters, np.inf)


def grasp_candidates(
    superquadric: Superquadric,
    observed_m: ArrayLike | None = None,
    *,
    options: CandidateOptions = CandidateOptions(),
) -> GraspCandidates:
    """Grasp candidates from a fitted superquadric and (optionally) the observed cloud.

    Parameters
    ----------
    superquadric
        The fitted model; its cloud frame is the frame of all inputs and outputs.
    observed_m
        (k, 3) float, metres, cloud frame; may be empty or None. Points farther than
        ``options.surface_tolerance_m`` from the surface are left out.
    options
        Sampling spacing, merge tolerance and triangle threshold.

    Raises
    ------
    InputError
        ``observed_m`` is not (k, 3) or holds NaN/inf.
    UnitsError
        The spacing is not small against the object (likely a unit mistake).
    """
    observed = as_points(
        np.empty((0, 3)) if observed_m is None else observed_m, min_points=0, name="observed points", finite=True
    )
    _check_spacing(superquadric, options)

    model_m = superquadric.sample_surface(options.spacing_m)
    near = np.abs(superquadric.radial_distance(observed)) <= options.surface_tolerance_m
    points_m = np.concatenate([model_m, observed[near]])
    n_model = model_m.shape[0]
    logger.debug(
        "merging %d model samples with %d of %d observed points", n_model, int(near.sum()), len(observed)
    )

    threshold = options.diameter_threshold_m
    triangles = _chart_triangles(superquadric, points_m, options.chart_cos)
    kept = triangles[circumcircle_diameters(points_m, triangles) <= threshold]
    used = np.zeros(len(points_m), dtype=bool)
    used[kept.ravel()] = True
    if not used.all():
        repair = _local_triangles(points_m, np.flatnonzero(~used), threshold)
        repair = repair[circumcircle_diameters(points_m, repair) <= threshold]
        kept = np.concatenate([kept, repair])
        used[repair.ravel()] = True
    # Overlapping charts (and neighbouring tetrahedra) give some triangles twice: once is enough.
    kept = _unique_rows(kept)
    new_index = np.cumsum(used) - 1
    return GraspCandidates(
        points_m=points_m[used],
        from_model=np.flatnonzero(used) < n_model,
        triangles=new_index[kept].astype(np.int64),
        diameter_threshold_m=float(options.diameter_threshold_m),
    )


def _chart_triangles(
    superquadric: Superquadric, points_m: NDArray[np.float64], chart_cos: float
) -> NDArray[np.int64]:
    """(m, 3) int: the 2-D Delaunay triangles of the six face charts, together (a triangle of
    two overlapping charts comes twice)."""
    points_obj = superquadric.obj_from_cloud(points_m)
    normals_obj = superquadric.normals(points_m) @ superquadric.rotation
    parts = []
    for axis in range(3):
        plane = [k for k in range(3) if k != axis]
        for side in (1.0, -1.0):
            members = np.flatnonzero(side * normals_obj[:, axis] >= chart_cos)
            if members.size >= 3:
                parts.append(members[_delaunay_2d(points_obj[np.ix_(members, plane)])])
    if not parts or not sum(len(part) for part in parts):
        raise DegenerateCloudError("could not triangulate the candidate points in any chart")
    return np.concatenate(parts)


def _delaunay_2d(xy: NDArray[np.float64]) -> NDArray[np.int64]:
    """(m, 3) int: Delaunay triangles of (n, 2) points, indices into ``xy``; none when they
    are collinear. Of points at the same place only the first is triangulated."""
    xy = np.ascontiguousarray(xy, dtype=np.float64)
    try:
        return _cdt_triangles(xy)
    except RuntimeError:  # CDT refuses coincident vertices; rare, so looked for only then
        _, first = np.unique(xy, axis=0, return_index=True)
        first.sort()
    if first.size < 3:
        return np.zeros((0, 3), dtype=np.int64)
    try:
        return first[_cdt_triangles(xy[first])]
    except RuntimeError as exc:
        raise DegenerateCloudError(f"could not triangulate a candidate chart of {len(xy)} points: {exc}") from None


def _cdt_triangles(xy: NDArray[np.float64]) -> NDArray[np.int64]:
    triangulation = pythoncdt.Triangulation(
        pythoncdt.VertexInsertionOrder.AUTO, pythoncdt.IntersectingConstraintEdges.NOT_ALLOWED, 0.0
    )
    triangulation.insert_vertices(xy)
    triangulation.erase_super_triangle()  # what is left triangulates the convex hull
    return triangulation.triangles_array(copy=False)["vertices"].astype(np.int64)


def _local_triangles(
    points_m: NDArray[np.float64], orphans: NDArray[np.int64], radius_m: float
) -> NDArray[np.int64]:
    """(m, 3) int: faces of a 3-D Delaunay tetrahedralisation around points no chart served
    (a face two tetrahedra share comes twice).

    A bend tighter than the sampling spacing can put a point's neighbours in other charts
    than its own; in 3-D they are still neighbours. Only the points within ``radius_m`` of
    such orphans are tetrahedralised, so this stays cheap.
    """
    tree = cKDTree(points_m)
    # A triangle within the threshold has all its edges within it: an orphan needs two
    # neighbours that close to be served at all.
    servable = orphans[tree.query_ball_point(points_m[orphans], radius_m, return_length=True) >= 3]
    if servable.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    nearby = np.unique(np.concatenate(tree.query_ball_point(points_m[servable], radius_m)))
    if nearby.size < 4:
        return np.zeros((0, 3), dtype=np.int64)
    try:
        tetrahedra = Delaunay(points_m[nearby]).simplices
    except QhullError:  # coplanar neighbourhood: the charts were right to leave it
        return np.zeros((0, 3), dtype=np.int64)
    faces = tetrahedra[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]].reshape(-1, 3)
    return nearby[faces]


def _unique_rows(triangles: NDArray[np.int64]) -> NDArray[np.int64]:
    """Triangles with their indices sorted, each once, in lexicographic order."""
    if len(triangles) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    x, y, z = triangles.T
    low = np.minimum(np.minimum(x, y), z)
    high = np.maximum(np.maximum(x, y), z)
    rows = np.column_stack([low, x + y + z - low - high, high])
    # One int64 key per row, sorted in place and compared with its predecessor: several times
    # faster than a row-wise or even a 1-D np.unique. Exact while n^3 < 2^63.
    n = int(high.max()) + 1
    if n**3 >= 2**63:
        return np.unique(rows, axis=0)
    keys = (rows[:, 0] * n + rows[:, 1]) * n + rows[:, 2]
    keys.sort()
    keys = keys[np.concatenate([[True], keys[1:] != keys[:-1]])]
    return np.column_stack([keys // (n * n), (keys // n) % n, keys % n])


def _check_spacing(superquadric: Superquadric, options: CandidateOptions) -> None:
    largest_m = float(superquadric.scale.max())
    if options.spacing_m >= largest_m:
        raise UnitsError(
            f"expected a sampling spacing well below the object size ({largest_m:.4g} m), "
            f"got {options.spacing_m} m; are millimetres given as metres?"
        )
    # Knud Thomsen's ellipsoid area; a box-like shape has up to twice as much, fine for a guard.
    a, b, c = superquadric.scale
    p = 1.6075
    area_m2 = 4 * np.pi * (((a * b) ** p + (a * c) ** p + (b * c) ** p) / 3) ** (1 / p)
    estimate = int(area_m2 / (0.5 * np.sqrt(3) * options.spacing_m**2))
    if estimate > options.max_model_points:
        raise UnitsError(
            f"expected at most {options.max_model_points} model samples, got about {estimate} "
            f"at a spacing of {options.spacing_m} m for semi-axes {superquadric.scale.tolist()} m"
        )
