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
   of the points. A plane is a candidate only if it holds at least ``min_plane_fraction`` of the
   points, is seen from the viewpoint at an angle of at least ``min_view_angle_deg``, *and* most
   of the points off it (``min_viewpoint_side_fraction``) lie on the viewpoint's side. The best
   candidate is refined by least squares (SVD of its inliers), must pass the same test again,
   and is reported only with the evidence that it is a support and not a face of the object
   (:func:`~affordgrasp.preprocess.plane.support_evidence`): nothing seen under it, something
   standing on it, the plane showing past the object all around it, and past its top. Otherwise
   no plane is reported and the step's detail says why (so does the fit's JSON report). A
   plane the caller gives is used as it is; with ``remove_plane`` off none is searched for.
   A support's inliers and everything below it go.
4. ``outliers`` — statistical outlier removal: a point goes if its mean distance to its
   ``outlier_neighbours`` nearest neighbours exceeds the cloud's mean of that distance by more
   than ``outlier_std_ratio`` standard deviations.
5. ``voxel`` — only above the ``max_points`` budget: the smallest voxel size (found by
   bisection on a log scale) whose occupied voxels fit the budget; one centroid per voxel,
   colors averaged.

After each step at least ``min_points`` must remain, and with ``require_volume`` the result must
span a volume (:func:`~affordgrasp._checks.check_cloud`); otherwise :class:`~affordgrasp.errors.DegenerateCloudError`.

The steps' work is in :mod:`~affordgrasp.preprocess.units`, :mod:`~affordgrasp.preprocess.plane`
and :mod:`~affordgrasp.preprocess.filters`; this module runs them in order and checks what remains.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp._checks import as_points, check_cloud, require_points
from affordgrasp.errors import DegenerateCloudError, InputError
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.preprocess.filters import inliers_by_neighbour_distance, voxel_downsample
from affordgrasp.preprocess.options import Preprocessed, PreprocessOptions, StepReport
from affordgrasp.preprocess.plane import find_support_plane
from affordgrasp.preprocess.units import units_scale

__all__ = ["preprocess"]

logger = logging.getLogger(__name__)

_DEFAULTS = PreprocessOptions()

# (points_m (n, 3), viewpoint_m (3,), options, rng) -> (plane or None, the step's detail line)
PlaneSearch = Callable[[NDArray[np.float64], NDArray[np.float64], PreprocessOptions, np.random.Generator],
                       tuple[SupportPlane | None, str]]


def preprocess(
    points: ArrayLike,
    *,
    colors_rgb: ArrayLike | None = None,
    viewpoint: ArrayLike | None = None,
    support_plane: SupportPlane | None = None,
    options: PreprocessOptions = _DEFAULTS,
    rng: np.random.Generator,
    plane_search: PlaneSearch | None = None,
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
    plane_search
        Stands in for :func:`~affordgrasp.preprocess.plane.find_support_plane` (same arguments
        and return), e.g. to follow the plane of an earlier frame of a sequence; only used when
        no ``support_plane`` is given.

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

    scale, detail = units_scale(pts, options)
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
            plane, detail = (plane_search or find_support_plane)(pts, viewpoint, options, rng)
        else:
            plane, detail = support_plane, "given plane"
        if plane is not None:
            pts, colors = _select(pts, colors, plane.signed_distance(pts) >= options.plane_distance_m)
    else:
        plane, detail = support_plane, "disabled"
    record("support_plane", n_in, len(pts), detail, "support-plane removal")

    n_in = len(pts)
    if options.remove_outliers:
        keep, detail = inliers_by_neighbour_distance(pts, options)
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
        pts, colors, size_m = voxel_downsample(pts, colors, options.max_points, options.voxel_size_rtol)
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

