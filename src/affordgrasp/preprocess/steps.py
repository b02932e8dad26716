"""Pre-processing of an observed object cloud (pipeline stage 1).

:func:`preprocess` runs, in order, and reports each step in :attr:`Preprocessed.steps`:

1. ``finite`` — drop points with a NaN or infinite coordinate.
2. ``units`` — scale to metres (then, only with ``presample_points`` set and exceeded, a
   ``presample`` step: a random subset of that many points, so that the plane and outlier
   steps work on fewer points). ``units="auto"`` measures the cloud's extent, the largest
   side of the box holding its central points (``extent_quantile`` trimmed from each end per
   axis, so stray points do not count), and takes the first of metres, millimetres, centimetres
   in which that extent lies in ``[min_extent_m, max_extent_m]``, the size range of one
   household object (about 1 cm to 1.5 m) plus a margin of its support surface. With the
   defaults: up to 3 units is metres, 10 to 3000 units is millimetres, 3 to 10 units is
   centimetres. Centimetre clouds of objects larger than 10 cm cannot be told from millimetre
   clouds by their size alone: pass ``units="cm"`` for them. An explicit unit is checked
   against the same range, so millimetres passed as metres raise
   :class:`~affordgrasp.errors.UnitsError`.
3. ``support_plane`` — RANSAC plane fit, vectorised: every hypothesis is drawn at once from
   ``rng`` and scored, in batches until ``ransac_confidence`` is reached, on a random subset
   of the points. A plane is a support only if it holds at least ``min_plane_fraction`` of the
   points, is seen from the viewpoint at an angle of at least ``min_view_angle_deg``, *and* most
   of the points off it (``min_viewpoint_side_fraction``) lie on the viewpoint's side, as an
   object standing on a table does; a face of the object itself has the rest of the object
   behind it. The best such plane is refined by least squares (SVD of
   its inliers) and must pass the same test again; its inliers and everything below it go.
4. ``outliers`` — statistical outlier removal: a point goes if its mean distance to its
   ``outlier_neighbours`` nearest neighbours exceeds the cloud's mean of that distance by more
   than ``outlier_std_ratio`` standard deviations.
5. ``voxel`` — only above the ``max_points`` budget: the smallest voxel size (found by
   bisection on a log scale) whose occupied voxels fit the budget; one centroid per voxel,
   colors averaged.

After each step at least ``min_points`` must remain, and with ``require_volume`` the result must
span a volume (:func:`~affordgrasp._checks.check_cloud`); otherwise :class:`~affordgrasp.errors.DegenerateCloudError`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from affordgrasp._checks import MAX_EXTENT_M, MIN_THICKNESS_RATIO, as_points, check_cloud, require_points
from affordgrasp.errors import DegenerateCloudError, InputError, UnitsError
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.io.clouds import UNIT_TO_METRES

__all__ = [
    "PreprocessOptions",
    "StepReport",
    "Preprocessed",
    "preprocess",
]

logger = logging.getLogger(__name__)

_UNIT_NAMES = {"m": "metres", "mm": "millimetres", "cm": "centimetres"}
_AUTO_ORDER = ("m", "mm", "cm")
# Linear voxel keys are ix + nx * (iy + ny * iz); this many cells per axis keeps them in int64.
_MAX_CELLS_PER_AXIS = 2**20


@dataclass(frozen=True)
class PreprocessOptions:
    """Every threshold of :func:`preprocess` and :func:`~affordgrasp._checks.check_cloud`.

    Attributes
    ----------
    units
        Unit of the input coordinates: ``"auto"`` (detect from the extent), ``"m"``, ``"cm"``
        or ``"mm"``.
    min_extent_m, max_extent_m
        Metres: the plausible extent of one object's cloud, used to detect and to check units.
    extent_quantile
        Fraction of points trimmed from each end of every axis before measuring the extent.
    remove_plane
        Whether to look for and remove a support plane.
    plane_distance_m
        Metres: half-width of the band around a plane whose points are its inliers.
    ransac_iterations
        Most plane hypotheses (point triplets) drawn.
    ransac_confidence
        Hypotheses are scored in batches; the search stops once any plane holding at least the
        share ``w`` of the points that the best support so far holds would have been drawn
        (three of its points in one triplet) with this probability, i.e. after
        ``log(1 - confidence) / log(1 - w^3)`` hypotheses (the standard RANSAC bound, Fischler
        and Bolles 1981). A table filling half of the cloud needs 52 at 0.999; a cloud without
        a support plane uses every hypothesis.
    ransac_score_points
        At most this many randomly chosen points score the hypotheses; the final inliers are
        taken from all points.
    ransac_chunk_elements
        Hypotheses x points evaluated per block while scoring (bounds memory, about 8 bytes each).
    min_plane_points
        A support plane also needs at least this many inliers (the three points that drew a
        hypothesis always count), so a face of a tiny cloud is not taken for the table.
    min_plane_fraction
        Smallest share of the points (0-1] a support plane must hold.
    min_viewpoint_side_fraction
        A support plane needs more than this share of its off-plane points on the viewpoint's
        side. Well above one half, so that a plane cutting through the object (seen obliquely,
        a slanted band can hold a large share of one face) does not pass.
    min_view_angle_deg
        Degrees: a support plane must be seen from the viewpoint at least this steeply (angle
        between the plane and the line of sight to it); at grazing angles a few millimetres of
        noise decide which side of the plane the viewpoint is on.
    remove_outliers
        Whether to run statistical outlier removal.
    outlier_neighbours
        Neighbours whose mean distance is a point's outlier score.
    outlier_std_ratio
        Standard deviations above the mean score beyond which a point is an outlier.
    max_points
        Point budget for voxel downsampling; None keeps every point.
    presample_points
        Clouds larger than this are cut to a random subset of this many points right after
        the unit step (reported as a ``presample`` step), because plane search and outlier
        removal cost time in proportion to the points; None (the default) skips it.
    voxel_size_rtol
        The voxel-size bisection stops when its bracket is narrower than this relative width.
    min_points
        Fewest points allowed after any step.
    require_volume
        Whether the result must span a volume (not coincident, collinear or coplanar).
    min_thickness_ratio
        A cloud whose second or third principal extent is at most this fraction of its largest
        is collinear or coplanar.
    """

    units: str = "auto"
    min_extent_m: float = 0.01
    max_extent_m: float = MAX_EXTENT_M
    extent_quantile: float = 0.01
    remove_plane: bool = True
    plane_distance_m: float = 0.005
    ransac_iterations: int = 1000
    ransac_confidence: float = 0.999
    ransac_score_points: int = 10_000
    ransac_chunk_elements: int = 2**21
    min_plane_fraction: float = 0.2
    min_plane_points: int = 30
    min_viewpoint_side_fraction: float = 0.8
    min_view_angle_deg: float = 10.0
    remove_outliers: bool = True
    outlier_neighbours: int = 10
    outlier_std_ratio: float = 2.0
    max_points: int | None = 20_000
    presample_points: int | None = None
    voxel_size_rtol: float = 0.01
    min_points: int = 10
    require_volume: bool = True
    min_thickness_ratio: float = MIN_THICKNESS_RATIO

    def __post_init__(self) -> None:
        if self.units != "auto" and self.units not in UNIT_TO_METRES:
            choices = ", ".join(map(repr, ["auto", *UNIT_TO_METRES]))
            raise InputError(f"expected units in [{choices}], got {self.units!r}")
        _check_range("min_view_angle_deg", self.min_view_angle_deg, 0.0, 90.0, upper_open=True)
        if not 0 < self.min_extent_m < self.max_extent_m:
            raise InputError(
                f"expected 0 < min_extent_m < max_extent_m, got {self.min_extent_m} and {self.max_extent_m}"
            )
        _check_range("extent_quantile", self.extent_quantile, 0.0, 0.5, upper_open=True)
        _check_range("min_plane_fraction", self.min_plane_fraction, 0.0, 1.0, lower_open=True)
        _check_range("ransac_confidence", self.ransac_confidence, 0.0, 1.0, lower_open=True, upper_open=True)
        if self.min_plane_points < 3:
            raise InputError(f"expected min_plane_points >= 3, got {self.min_plane_points}")
        _check_range(
            "min_viewpoint_side_fraction", self.min_viewpoint_side_fraction, 0.0, 1.0, upper_open=True
        )
        for name in ("plane_distance_m", "outlier_std_ratio", "voxel_size_rtol", "min_thickness_ratio"):
            if not getattr(self, name) > 0:
                raise InputError(f"expected {name} > 0, got {getattr(self, name)}")
        counts = ("ransac_iterations", "ransac_score_points", "ransac_chunk_elements", "outlier_neighbours",
                  "min_points")
        for name in counts:
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise InputError(f"expected {name} as an integer >= 1, got {value!r}")
        for name in ("max_points", "presample_points"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, (int, np.integer)) or value < self.min_points):
                raise InputError(
                    f"expected {name} as None or an integer >= min_points ({self.min_points}), got {value!r}"
                )


def _check_range(
    name: str, value: float, low: float, high: float, *, lower_open: bool = False, upper_open: bool = False
) -> None:
    above = value > low if lower_open else value >= low
    below = value < high if upper_open else value <= high
    if not (above and below):
        interval = f"{'(' if lower_open else '['}{low}, {high}{')' if upper_open else ']'}"
        raise InputError(f"expected {name} in {interval}, got {value}")


_DEFAULTS = PreprocessOptions()


@dataclass(frozen=True)
class StepReport:
    """What one pre-processing step did.

    Attributes
    ----------
    name
        ``finite``, ``units``, ``support_plane``, ``outliers`` or ``voxel``.
    points_in, points_out
        Point counts before and after the step.
    detail
        Human-readable summary, e.g. ``"voxel 3.1 mm"``.
    """

    name: str
    points_in: int
    points_out: int
    detail: str


@dataclass(frozen=True, eq=False)
class Preprocessed:
    """The cleaned cloud and the record of how it was obtained.

    Attributes
    ----------
    points_m
        (n, 3) float64, metres, the input's frame.
    colors_rgb
        (n, 3) uint8 (averaged per voxel), or None if no colors were given.
    support_plane
        The plane the object stands on: the one found (and removed), or the caller's (reported
        even with removal off), or None.
    units_scale
        The multiplier applied to the input coordinates to reach metres.
    viewpoint_m
        (3,) float64, metres: the camera position, scaled like the points.
    steps
        One report per step, in order.
    """

    points_m: NDArray[np.float64]
    colors_rgb: NDArray[np.uint8] | None
    support_plane: SupportPlane | None
    units_scale: float
    viewpoint_m: NDArray[np.float64]
    steps: tuple[StepReport, ...]

    def __post_init__(self) -> None:
        self.points_m.setflags(write=False)
        self.viewpoint_m.setflags(write=False)
        if self.colors_rgb is not None:
            self.colors_rgb.setflags(write=False)


def preprocess(
    points: ArrayLike,
    *,
    colors_rgb: ArrayLike | None = None,
    viewpoint: ArrayLike | None = None,
    support_plane: SupportPlane | None = None,
    options: PreprocessOptions = _DEFAULTS,
    rng: np.random.Generator,
) -> Preprocessed:
    """Clean an observed object cloud (see the module docstring for the steps).

    Parameters
    ----------
    points
        (n, 3) float, in the unit given by ``options.units``; may contain NaN/inf.
    colors_rgb
        Optional (n, 3) uint8 colors, kept in step with the points.
    viewpoint
        (3,) the camera position in the points' frame and unit (scaled with them); default the
        origin (points in the sensor frame). Decides which side of a plane is "up".
    support_plane
        The plane the object stands on, in metres, when the caller knows it (a robot's table
        model, a data set's ground truth): no plane is searched for, its points and everything
        below them are removed (if ``options.remove_plane``), and it is reported as found.
    options
        Thresholds; see :class:`PreprocessOptions`.
    rng
        Source of all randomness (RANSAC); equal generators give equal results.

    Raises
    ------
    InputError
        Wrong shapes or dtypes, or a bad ``rng``.
    UnitsError
        The extent is implausible for the given unit, or for every unit with ``"auto"``.
    DegenerateCloudError
        Empty input, too few points after a step, or no volume spanned.
    """
    if not isinstance(rng, np.random.Generator):
        raise InputError(f"expected rng as a numpy.random.Generator, got {type(rng).__name__}")
    if not isinstance(options, PreprocessOptions):
        raise InputError(f"expected options as PreprocessOptions, got {type(options).__name__}")
    pts = as_points(points, min_points=options.min_points)
    colors = _as_colors(colors_rgb, len(pts))
    viewpoint = _as_viewpoint(viewpoint)
    steps: list[StepReport] = []

    def record(name: str, n_in: int, n_out: int, detail: str, after: str) -> None:
        steps.append(StepReport(name, n_in, n_out, detail))
        logger.debug("%s: %d -> %d points, %s", name, n_in, n_out, detail)
        require_points(n_out, options.min_points, after)

    n_in = len(pts)
    require_points(n_in, options.min_points)
    finite = np.all(np.isfinite(pts), axis=1)
    if not finite.any():
        raise DegenerateCloudError(f"expected finite points, got none among {n_in}")
    if not finite.all():
        pts, colors = _select(pts, colors, finite)
    dropped = n_in - len(pts)
    detail = f"dropped {dropped} non-finite points" if dropped else "all finite"
    record("finite", n_in, len(pts), detail, "dropping non-finite points")

    scale, detail = _units_scale(pts, options)
    pts = pts * scale
    viewpoint = viewpoint * scale
    record("units", len(pts), len(pts), detail, "unit conversion")

    if options.presample_points is not None and len(pts) > options.presample_points:
        n_in = len(pts)
        # A random subset: it costs nothing next to the steps it speeds up, and the voxel step
        # evens the density out later anyway.
        keep = np.zeros(n_in, dtype=bool)
        keep[rng.choice(n_in, options.presample_points, replace=False)] = True
        pts, colors = _select(pts, colors, keep)
        record("presample", n_in, len(pts), "random subset before the plane and outlier steps", "presampling")

    plane = None
    n_in = len(pts)
    if options.remove_plane:
        if support_plane is None:
            plane, detail = _find_support_plane(pts, viewpoint, options, rng)
        else:
            plane, detail = support_plane, "given plane"
        if plane is not None:
            pts, colors = _select(pts, colors, plane.signed_distance(pts) >= options.plane_distance_m)
    else:
        plane, detail = support_plane, "disabled"
    record("support_plane", n_in, len(pts), detail, "support-plane removal")

    n_in = len(pts)
    if options.remove_outliers:
        keep, detail = _inliers_by_neighbour_distance(pts, options)
        pts, colors = _select(pts, colors, keep)
    else:
        detail = "disabled"
    record("outliers", n_in, len(pts), detail, "outlier removal")

    n_in = len(pts)
    if options.max_points is None:
        detail = "disabled"
    elif len(pts) <= options.max_points:
        detail = f"within budget ({len(pts)} <= {options.max_points}), not downsampled"
    else:
        pts, colors, size_m = _voxel_downsample(pts, colors, options.max_points, options.voxel_size_rtol)
        detail = f"voxel {size_m * 1e3:.3g} mm"
    record("voxel", n_in, len(pts), detail, "voxel downsampling")

    if options.require_volume:
        check_cloud(pts, min_points=options.min_points, min_thickness_ratio=options.min_thickness_ratio)
    return Preprocessed(
        points_m=pts, colors_rgb=colors, support_plane=plane, units_scale=scale,
        viewpoint_m=viewpoint, steps=tuple(steps),
    )


def _as_colors(colors_rgb: ArrayLike | None, n: int) -> NDArray[np.uint8] | None:
    if colors_rgb is None:
        return None
    colors = np.asarray(colors_rgb)
    if colors.shape != (n, 3) or colors.dtype != np.uint8:
        raise InputError(
            f"expected colors as an ({n}, 3) uint8 array, got shape {colors.shape} {colors.dtype}"
        )
    return colors


def _as_viewpoint(viewpoint: ArrayLike | None) -> NDArray[np.float64]:
    if viewpoint is None:
        return np.zeros(3)
    array = np.asarray(viewpoint)
    if array.shape != (3,) or array.dtype.kind not in "iuf" or not np.all(np.isfinite(array)):
        raise InputError(f"expected viewpoint as a finite (3,) array, got {array!r}")
    return array.astype(np.float64)


def _select(
    points: NDArray[np.float64], colors: NDArray[np.uint8] | None, mask: NDArray[np.bool_]
) -> tuple[NDArray[np.float64], NDArray[np.uint8] | None]:
    return points[mask], None if colors is None else colors[mask]


# --------------------------------------------------------------------------- units


def _units_scale(points: NDArray[np.float64], options: PreprocessOptions) -> tuple[float, str]:
    low, high = np.quantile(points, [options.extent_quantile, 1.0 - options.extent_quantile], axis=0)
    extent = float(np.max(high - low))
    if extent == 0:
        raise DegenerateCloudError(
            f"points coincide: the central {100 * (1 - 2 * options.extent_quantile):.0f} % span 0 units"
        )
    low_m, high_m = options.min_extent_m, options.max_extent_m
    plausible = f"one object of {low_m:g}-{high_m:g} m"
    guess = next((u for u in _AUTO_ORDER if low_m <= extent * UNIT_TO_METRES[u] <= high_m), None)
    if options.units == "auto":
        if guess is None:
            raise UnitsError(
                f"cloud spans {extent:.3g} units: expected {plausible} in metres, millimetres or "
                f"centimetres; pass units explicitly"
            )
        scale = UNIT_TO_METRES[guess]
        return scale, f"auto: extent {extent:.3g} units -> {_UNIT_NAMES[guess]}, x{scale:g}"
    scale = UNIT_TO_METRES[options.units]
    if not low_m <= extent * scale <= high_m:
        if guess is None:
            hint = "pass the unit the cloud is in"
        else:
            hint = f"it looks like {_UNIT_NAMES[guess]}: pass units={guess!r} or 'auto'"
        raise UnitsError(
            f"cloud spans {extent:.3g} units, {extent * scale:.3g} m as {_UNIT_NAMES[options.units]}: "
            f"expected {plausible}; {hint}"
        )
    return scale, f"{_UNIT_NAMES[options.units]}, x{scale:g}"


# --------------------------------------------------------------------------- support plane


def _find_support_plane(
    points: NDArray[np.float64],
    viewpoint: NDArray[np.float64],
    options: PreprocessOptions,
    rng: np.random.Generator,
) -> tuple[SupportPlane | None, str]:
    n = len(points)
    band = options.plane_distance_m
    triplets = rng.integers(0, n, size=(options.ransac_iterations, 3))
    anchors = points[triplets[:, 0]]
    normals = np.cross(points[triplets[:, 1]] - anchors, points[triplets[:, 2]] - anchors)
    lengths = np.linalg.norm(normals, axis=1)
    usable = lengths > 0
    if not usable.any():
        return None, f"no support plane: all {len(triplets)} point triplets drawn are collinear"
    normals, anchors = normals[usable] / lengths[usable, None], anchors[usable]
    offsets = -np.einsum("ij,ij->i", normals, anchors)
    scorers = points if n <= options.ransac_score_points else points[
        rng.choice(n, options.ransac_score_points, replace=False)]
    batches: list[_PlaneTests] = []
    best_share = 0.0
    for first in range(0, len(normals), _RANSAC_BATCH):
        part = slice(first, first + _RANSAC_BATCH)
        batches.append(_test_supports(scorers, normals[part], offsets[part], anchors[part], viewpoint, options))
        held = batches[-1].inliers[batches[-1].supports]
        best_share = max(best_share, held.max(initial=0) / len(scorers))
        if first + _RANSAC_BATCH >= _ransac_draws(best_share, options.ransac_confidence):
            break
    tests = _PlaneTests(*(np.concatenate(column) for column in zip(*batches, strict=True)))
    tried = f"{len(tests.supports)} of {len(normals)} hypotheses"
    if not tests.supports.any():
        return None, f"no support plane: {_why_no_support(tests, len(scorers), options)} ({tried})"

    best = int(np.argmax(np.where(tests.supports, tests.inliers, -1)))
    members = points[np.abs(points @ tests.normals[best] + tests.offsets[best]) < band]
    centroid = members.mean(axis=0)
    normal = np.linalg.svd(members - centroid, full_matrices=False)[2][-1]
    # The refined plane must pass the same test, on every point: a hypothesis through noisy
    # points can put an obliquely seen face on the wrong side of the viewpoint.
    refined = _test_supports(points, normal[None], np.array([-normal @ centroid]), centroid[None], viewpoint, options)
    if not refined.supports[0]:
        reason = _why_no_support(refined, n, options)
        return None, f"no support plane: the best candidate, refined by least squares, fails: {reason}"
    plane = SupportPlane(normal=refined.normals[0], offset_m=float(refined.offsets[0]))
    return plane, (
        f"plane with {refined.inliers[0] / n:.1%} of the points within {band * 1e3:g} mm: normal "
        f"({plane.normal[0]:.3f}, {plane.normal[1]:.3f}, {plane.normal[2]:.3f}), "
        f"offset {plane.offset_m:.3f} m ({tried})"
    )


# Plane hypotheses scored between two checks of the RANSAC stopping bound.
_RANSAC_BATCH = 64


def _ransac_draws(share: float, confidence: float) -> float:
    """Hypotheses after which a plane holding ``share`` of the points has been drawn (three of
    its points at once) with probability ``confidence``; infinite for a share of 0."""
    if share <= 0.0:
        return np.inf
    all_inliers = share**3
    return 1.0 if all_inliers >= 1.0 else float(np.log1p(-confidence) / np.log1p(-all_inliers))


class _PlaneTests(NamedTuple):
    """Per plane (row): the verdict, its inlier count, the plane flipped so the viewpoint is on
    its positive side (normal, offset), whether it is large enough and seen steeply enough."""

    supports: NDArray[np.bool_]
    inliers: NDArray[np.int64]
    normals: NDArray[np.float64]
    offsets: NDArray[np.float64]
    large: NDArray[np.bool_]
    steep: NDArray[np.bool_]


def _test_supports(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    offsets: NDArray[np.float64],
    anchors: NDArray[np.float64],
    viewpoint: NDArray[np.float64],
    options: PreprocessOptions,
) -> _PlaneTests:
    """Which planes (one per row) could be the support, as seen from the viewpoint.
    ``anchors`` are points on each plane."""
    height = normals @ viewpoint + offsets
    sign = np.where(height < 0, -1.0, 1.0)
    normals, offsets = normals * sign[:, None], offsets * sign
    sight = np.linalg.norm(anchors - viewpoint, axis=1)
    steep = np.abs(height) >= np.sin(np.radians(options.min_view_angle_deg)) * sight
    inliers, above = _count_sides(
        points, normals, offsets, options.plane_distance_m, options.ransac_chunk_elements
    )
    # The three points that drew a plane always lie on it: a tiny cloud needs more than that.
    large = (inliers >= options.min_plane_fraction * len(points)) & (inliers >= options.min_plane_points)
    in_front = above > options.min_viewpoint_side_fraction * (len(points) - inliers)
    return _PlaneTests(large & steep & in_front, inliers, normals, offsets, large, steep)


def _why_no_support(tests: _PlaneTests, n_points: int, options: PreprocessOptions) -> str:
    """Why none of the tested planes (over ``n_points`` points) is a support."""
    if not tests.large.any():
        return (f"the largest plane holds {tests.inliers.max(initial=0) / n_points:.1%} of the points "
                f"(< {options.min_plane_fraction:.0%})")
    if not (tests.large & tests.steep).any():
        return (f"every plane holding >= {options.min_plane_fraction:.0%} of the points is seen at "
                f"less than {options.min_view_angle_deg:g} deg from the viewpoint")
    return (f"every plane holding >= {options.min_plane_fraction:.0%} of the points has at most "
            f"{options.min_viewpoint_side_fraction:.0%} of the others on the viewpoint's side "
            f"(a face of the object)")


def _count_sides(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    offsets: NDArray[np.float64],
    band: float,
    chunk_elements: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Per plane: points within ``band`` of it, and points farther than that on its positive side.

    Distances are computed in float32 (the many-planes scoring is memory-bound): its rounding,
    well under a micrometre for coordinates of a few metres, is far below any band.
    """
    inliers = np.zeros(len(normals), dtype=np.int64)
    above = np.zeros(len(normals), dtype=np.int64)
    rows = max(1, chunk_elements // max(1, len(normals)))
    points32, normals32, offsets32 = (a.astype(np.float32) for a in (points, normals.T, offsets))
    for start in range(0, len(points), rows):
        distance = points32[start : start + rows] @ normals32 + offsets32
        # |d| < band is d > -band without d >= band: two comparisons instead of three passes.
        beyond = np.count_nonzero(distance > -band, axis=0)
        far = np.count_nonzero(distance >= band, axis=0)
        inliers += beyond - far
        above += far
    return inliers, above


# --------------------------------------------------------------------------- outliers, voxels


def _inliers_by_neighbour_distance(
    points: NDArray[np.float64], options: PreprocessOptions
) -> tuple[NDArray[np.bool_], str]:
    k = min(options.outlier_neighbours, len(points) - 1)
    if k < 1:
        return np.ones(len(points), dtype=bool), "skipped: a single point"
    distances, _ = cKDTree(points).query(points, k=k + 1)
    score = distances[:, 1:].mean(axis=1)  # column 0 is the point itself
    threshold = score.mean() + options.outlier_std_ratio * score.std()
    keep = score <= threshold
    return keep, (
        f"removed {np.count_nonzero(~keep)} with mean distance to {k} neighbours > {threshold * 1e3:.3g} mm"
    )


def _voxel_downsample(
    points: NDArray[np.float64], colors: NDArray[np.uint8] | None, max_points: int, rtol: float
) -> tuple[NDArray[np.float64], NDArray[np.uint8] | None, float]:
    origin = points.min(axis=0)
    extent = float(np.max(points.max(axis=0) - origin))
    if extent == 0:  # every point lands in one voxel, whatever its size
        centroids, averaged = _voxel_centroids(points, colors, np.zeros(len(points), dtype=np.int64))
        return centroids, averaged, 0.0

    def keys(size: float) -> NDArray[np.int64]:
        cells = np.floor((points - origin) / size).astype(np.int64)
        dims = cells.max(axis=0) + 1
        return cells[:, 0] + dims[0] * (cells[:, 1] + dims[1] * cells[:, 2])

    def occupied(size: float) -> int:
        return len(np.unique(keys(size)))

    # Bracket the size by doubling or halving from a first guess (a surface `extent` wide holds
    # about max_points voxels at that size), then bisect on a log scale. Invariant: `high` fits
    # the budget and `low` does not, unless even the finest grid fits.
    finest = extent / min(len(points), _MAX_CELLS_PER_AXIS)
    high = low = max(finest, extent / np.sqrt(max_points))
    if occupied(high) <= max_points:
        while low > finest and occupied(low := max(finest, low / 2)) <= max_points:
            high = low
    else:
        while occupied(high := 2 * high) > max_points:
            low = high
    while high > low * (1.0 + rtol):
        middle = float(np.sqrt(low * high))
        if occupied(middle) <= max_points:
            high = middle
        else:
            low = middle
    centroids, averaged = _voxel_centroids(points, colors, keys(high))
    return centroids, averaged, high


def _voxel_centroids(
    points: NDArray[np.float64], colors: NDArray[np.uint8] | None, keys: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.uint8] | None]:
    _, voxel, counts = np.unique(keys, return_inverse=True, return_counts=True)
    voxel = voxel.ravel()

    def mean(values: NDArray[Any]) -> NDArray[np.float64]:
        sums = [np.bincount(voxel, weights=values[:, i], minlength=len(counts)) for i in range(3)]
        return np.column_stack(sums) / counts[:, None]

    averaged = None if colors is None else np.rint(mean(colors.astype(np.float64))).astype(np.uint8)
    return mean(points), averaged
