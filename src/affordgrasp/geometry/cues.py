"""Geometric cues that carry over to objects never seen: an open cavity, flatness, elongation, size.

Every measure is taken in the frame of the object's vertical ``u`` (a (3,) unit vector in the
cloud frame): the support plane's normal when there is one, else the superquadric axis closest
to an ``up`` hint (see :func:`~affordgrasp.geometry.slabs.vertical_axis`), else the superquadric's
z axis signed towards the camera. Heights are metres along ``u`` (from the support plane when
there is one); horizontal coordinates are metres in the plane perpendicular to ``u``. Nothing
depends on where the object is or how it is turned about its vertical.

Measures (:class:`CloudCues`):

* **extents**: ``height_m`` along the vertical (from the support to the top), ``length_m`` and
  ``width_m`` the sides of the smallest-area rectangle around the points seen from above
  (length >= width); ``extent_m`` the largest of the three.
* **flatness**: smallest extent / largest (a plate, a tray or a book lying down is flat).
* **elongation**: largest extent / middle one (a knife, a spoon, a bottle on its side or upright).
* **cavity**: the share of what the camera sees that it sees *through an opening*, at least
  ``rim_depth_m`` below the opening's level. At a level ``L``, the object's outline is the
  convex hull of the points within ``band_m`` of ``L``, seen from above; a point counts when it
  lies ``rim_depth_m`` or more below ``L`` and its line of sight to the camera crosses level
  ``L`` more than ``outline_margin_m`` inside that outline, with the slice's points all round
  the crossing (no stretch of directions wider than ``max_rim_gap_rad`` free of them: a rim
  surrounds its opening, while a hull also spans the notch between two ears). A visible point
  of a convex closed object never counts (its line of sight leaves the object and stays outside
  every cross-section), nor does the outside wall of a bowl widening upwards; the inside of a
  bowl, mug, pan, tray or basket does. The score is the largest share over levels from the top
  down. For a complete cloud (no camera) lines of sight are vertical, and only the points seen
  from straight above (within a cell of ``visibility_cell_m`` of the highest in their cell)
  count, as points and as the share's total. An object lower than ``rim_depth_m`` scores 0.
  *Unknown* (None) when the view cannot show a cavity: the camera is too low to see
  ``rim_depth_m`` down into an opening as long as the object is along the line of sight
  (``across * tan(elevation) < rim_depth_m``, ``across`` the object's extent along the line of
  sight seen from above: an object seen from the side), or the vertical's sign is unknown (no
  support plane, no ``up`` hint, no camera).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import ConvexHull, QhullError

from affordgrasp._checks import as_points, as_vector, require_points
from affordgrasp.errors import InputError
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.slabs import vertical_axis
from affordgrasp.geometry.superquadric import Superquadric

__all__ = ["CueOptions", "CloudCues", "cloud_cues"]

# Extents below this are reported as this, so that ratios stay finite (metres; the fitter's
# smallest semi-axis).
_MIN_EXTENT_M = 1e-4


@dataclass(frozen=True)
class CueOptions:
    """Settings of :func:`cloud_cues`, chosen from physical reasoning (not fitted to any objects).

    Attributes
    ----------
    rim_depth_m : float
        How far below an opening's level a point must lie to be inside a cavity, metres. 1.5 cm:
        the least depth that holds something (a spoonful, a small part) and more than five
        times a consumer depth sensor's noise at a metre (2-3 mm), so sensor noise and the
        lip of a can's lid never make a cavity.
    outline_margin_m : float
        How far inside the outline a line of sight must cross, metres. 5 mm: twice the depth
        noise, which is also how far noisy rim points push the convex hull outwards.
    band_m : float
        Half-height of the slice of points that makes the outline at a level, metres (also the
        step between levels). 5 mm: several rows of a depth camera's points (1-2 mm apart at
        0.5-1 m) on a wall seen obliquely, so a wall's slice is never empty.
    max_levels : int
        At most this many levels are tried; taller objects get a coarser step.
    trim_fraction : float
        Share of points left out at each end of a distribution (the top and bottom heights,
        the farthest points from the centroid seen from above), so that a few stray points do
        not set an extent. 0.5 %.
    visibility_cell_m : float
        Complete clouds only: cell size of the view from straight above, metres; a point is
        seen from above when it is within one cell of the highest point of its cell (a
        surface sloped up to 45 degrees stays seen).
    max_rim_gap_rad : float
        A line of sight crosses an opening when the opening's rim surrounds it: no stretch of
        directions wider than this, seen from the crossing, is free of rim points. A quarter
        turn: a spout, a pouring lip or a gap in a basket's weave leaves the rim closed; the
        notch between two ears or two handles is open on two sides, each wider than that.
    min_points : int
        Fewest points to measure anything.
    """

    rim_depth_m: float = 0.015
    outline_margin_m: float = 0.005
    band_m: float = 0.005
    max_levels: int = 40
    trim_fraction: float = 0.005
    visibility_cell_m: float = 0.005
    max_rim_gap_rad: float = float(np.pi / 2.0)
    min_points: int = 30

    def __post_init__(self) -> None:
        for name in ("rim_depth_m", "outline_margin_m", "band_m", "visibility_cell_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < value < 1.0:
                raise InputError(f"expected {name} in metres, in (0, 1), got {value!r}")
        for name in ("max_levels", "min_points"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 3:
                raise InputError(f"expected {name} as an integer >= 3, got {value!r}")
        if isinstance(self.max_rim_gap_rad, bool) or not isinstance(self.max_rim_gap_rad, (int, float)) \
                or not 0.0 < self.max_rim_gap_rad < np.pi:
            raise InputError(f"expected max_rim_gap_rad in (0, pi), got {self.max_rim_gap_rad!r}")
        if isinstance(self.trim_fraction, bool) or not isinstance(self.trim_fraction, (int, float)) \
                or not 0.0 <= self.trim_fraction < 0.1:
            raise InputError(f"expected trim_fraction in [0, 0.1), got {self.trim_fraction!r}")


@dataclass(frozen=True, eq=False)
class CloudCues:
    """What an object's cloud says of its form, in the frame of its vertical (module docstring).

    Attributes
    ----------
    vertical
        (3,) unit vector, cloud frame: the object's vertical.
    height_m
        Extent along the vertical, metres (from the support plane when there is one).
    length_m, width_m
        Sides of the smallest-area rectangle around the points seen from above, metres,
        ``length_m >= width_m``.
    cavity
        Share in [0, 1] of the seen points seen through an opening, ``rim_depth_m`` or more
        below it; None when unknown (the view cannot show a cavity).
    cavity_depth_m
        Median depth below the opening's level of the points that make ``cavity``, metres;
        None when there are none or the cavity is unknown.
    view_elevation_rad
        Elevation of the camera above the object's top, seen from the top's centre, radians
        (pi / 2 straight above); None for a complete cloud or an unknown vertical sign.
    n_points
        Points measured.
    """

    vertical: NDArray[np.float64]
    height_m: float
    length_m: float
    width_m: float
    cavity: float | None
    cavity_depth_m: float | None
    view_elevation_rad: float | None
    n_points: int

    def __post_init__(self) -> None:
        vertical = as_vector(self.vertical, "vertical")
        vertical.setflags(write=False)
        object.__setattr__(self, "vertical", vertical)
        if not (self.height_m >= 0.0 and self.length_m >= self.width_m >= 0.0):
            raise InputError(f"expected height_m >= 0 and length_m >= width_m >= 0, got {self.height_m}, "
                             f"{self.length_m}, {self.width_m}")
        if self.cavity is not None and not 0.0 <= self.cavity <= 1.0:
            raise InputError(f"expected cavity in [0, 1] or None, got {self.cavity}")

    @property
    def extents_m(self) -> tuple[float, float, float]:
        """(3,) metres, largest first: the extents along the vertical and the two sides."""
        return tuple(sorted((self.height_m, self.length_m, self.width_m), reverse=True))  # type: ignore[return-value]

    @property
    def extent_m(self) -> float:
        """The largest extent, metres."""
        return self.extents_m[0]

    @property
    def flatness(self) -> float:
        """Smallest extent / largest, in (0, 1]: small for plates, trays, books lying down."""
        largest, _, smallest = (max(e, _MIN_EXTENT_M) for e in self.extents_m)
        return smallest / largest

    @property
    def elongation(self) -> float:
        """Largest extent / middle one, >= 1: large for knives, spoons, bottles."""
        largest, middle, _ = (max(e, _MIN_EXTENT_M) for e in self.extents_m)
        return largest / middle

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON view: metres, radians; ``cavity`` and its companions null when unknown."""
        return {
            "vertical": self.vertical.tolist(),
            "height_m": self.height_m,
            "length_m": self.length_m,
            "width_m": self.width_m,
            "extent_m": self.extent_m,
            "flatness": self.flatness,
            "elongation": self.elongation,
            "cavity": self.cavity,
            "cavity_depth_m": self.cavity_depth_m,
            "view_elevation_rad": self.view_elevation_rad,
            "n_points": self.n_points,
        }


def cloud_cues(points_m: ArrayLike, superquadric: Superquadric, *, support_plane: SupportPlane | None = None,
               viewpoint_m: ArrayLike | None = None, up: ArrayLike | None = None,
               options: CueOptions = CueOptions()) -> CloudCues:
    """Measure an object's cloud (the module docstring defines the measures).

    Parameters
    ----------
    points_m
        (n, 3) float, metres, cloud frame: the object's points after pre-processing (the
        support removed).
    superquadric
        The model fitted to them; gives the vertical when there is no support plane.
    support_plane
        The plane the object rests on, cloud frame, or None.
    viewpoint_m
        (3,) camera centre, metres, cloud frame, for a single view; None for a complete cloud
        (fused views, a scan).
    up
        (3,) which way is up in the cloud frame, used when there is no support plane.
    options
        The measures' settings.

    Raises
    ------
    InputError
        Points not (n, 3) finite numbers, or a viewpoint or ``up`` not 3 finite numbers.
    DegenerateCloudError
        Fewer than ``options.min_points`` points.
    """
    points = as_points(points_m, min_points=options.min_points, name="points_m", finite=True)
    require_points(len(points), options.min_points)
    if not isinstance(superquadric, Superquadric):
        raise InputError(f"expected a Superquadric, got {type(superquadric).__name__}")
    viewpoint = None if viewpoint_m is None else as_vector(viewpoint_m, "viewpoint_m", ravel=True)
    if support_plane is not None or up is not None:
        axis = vertical_axis(superquadric, support_plane=support_plane, up=up)
        signed = True
    else:
        axis = superquadric.rotation[:, 2].copy()
        signed = viewpoint is not None
        if viewpoint is not None and (viewpoint - points.mean(axis=0)) @ axis < 0.0:
            axis = -axis  # the camera looks down on the object
    # Heights along the vertical, from the support when there is one (its normal is the axis).
    offset_m = 0.0 if support_plane is None else support_plane.offset_m
    height = points @ axis + offset_m
    viewpoint_height = None if viewpoint is None else float(viewpoint @ axis) + offset_m
    trim = 100.0 * options.trim_fraction
    low, top = (float(v) for v in np.percentile(height, [trim, 100.0 - trim]))
    bottom = min(low, 0.0) if support_plane is not None else low
    basis = _horizontal_basis(axis)
    flat = points @ basis.T
    trimmed = _trimmed(flat, options.trim_fraction)
    length, width, frame = _rectangle(trimmed)
    cues = dict(vertical=axis, height_m=max(top - bottom, 0.0), length_m=length, width_m=width, n_points=len(points))
    if not signed:
        return CloudCues(cavity=None, cavity_depth_m=None, view_elevation_rad=None, **cues)
    seen = np.ones(len(points), dtype=bool)
    elevation = across = None
    if viewpoint is not None:
        top_centre = flat[height >= top - options.band_m].mean(axis=0)
        towards = viewpoint @ basis.T - top_centre
        distance = float(np.linalg.norm(towards))
        elevation = float(np.arctan2(viewpoint_height - top, distance))
        # How far the line of sight runs across the object, seen from above: an opening that
        # wide shows its inside down to across * tan(elevation) below its rim.
        across = float(np.ptp(trimmed @ (towards / distance))) if distance > 0.0 else np.inf
    if top - low < options.rim_depth_m:  # too low to hold anything: no cavity, whatever the view
        return CloudCues(cavity=0.0, cavity_depth_m=None, view_elevation_rad=elevation, **cues)
    if viewpoint is None:
        seen = _seen_from_above(flat, height, frame, options.visibility_cell_m)
    elif elevation <= 0.0 or across * np.tan(elevation) < options.rim_depth_m:
        return CloudCues(cavity=None, cavity_depth_m=None, view_elevation_rad=elevation, **cues)
    camera = None if viewpoint is None else (viewpoint @ basis.T, viewpoint_height)
    share, depth = _cavity(flat, height, seen, low, top, camera, frame[1:], options)
    return CloudCues(cavity=share, cavity_depth_m=depth, view_elevation_rad=elevation, **cues)


def _horizontal_basis(axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """(2, 3): two unit vectors spanning the plane perpendicular to ``axis``."""
    ref = np.eye(3)[int(np.argmin(np.abs(axis)))]
    e1 = ref - (ref @ axis) * axis
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(axis, e1)])


def _trimmed(flat: NDArray[np.float64], fraction: float) -> NDArray[np.float64]:
    """The (m, 2) points without the ``fraction`` farthest from their centroid."""
    distance = np.linalg.norm(flat - flat.mean(axis=0), axis=1)
    return flat[distance <= np.quantile(distance, 1.0 - fraction)]


def _rectangle(flat: NDArray[np.float64]) -> tuple[float, float, NDArray[np.float64]]:
    """Length and width (metres) of the smallest-area rectangle around (m, 2) points, and its
    frame as a (3, 2) array: centre, then the unit length direction, then the width direction."""
    try:
        corners = flat[ConvexHull(flat).vertices]
    except (QhullError, ValueError):  # collinear or too few points: a segment
        centred = flat - flat.mean(axis=0)
        direction = np.linalg.svd(centred, full_matrices=False)[2][0] if len(flat) > 1 else np.array([1.0, 0.0])
        along = centred @ direction
        centre = flat.mean(axis=0) + 0.5 * (along.max() + along.min()) * direction
        return max(float(np.ptp(along)), _MIN_EXTENT_M), _MIN_EXTENT_M, np.stack(
            [centre, direction, np.array([-direction[1], direction[0]])])
    edges = np.roll(corners, -1, axis=0) - corners
    directions = edges / np.linalg.norm(edges, axis=1, keepdims=True)
    best = None
    for direction in directions:
        normal = np.array([-direction[1], direction[0]])
        u, v = corners @ direction, corners @ normal
        area = np.ptp(u) * np.ptp(v)
        if best is None or area < best[0]:
            best = (area, direction, normal, u, v)
    _, direction, normal, u, v = best
    centre = 0.5 * (u.max() + u.min()) * direction + 0.5 * (v.max() + v.min()) * normal
    if np.ptp(u) < np.ptp(v):
        direction, normal, u, v = normal, -direction, v, -u
    return (max(float(np.ptp(u)), _MIN_EXTENT_M), max(float(np.ptp(v)), _MIN_EXTENT_M),
            np.stack([centre, direction, normal]))


def _seen_from_above(flat: NDArray[np.float64], height: NDArray[np.float64], frame: NDArray[np.float64],
                     cell_m: float) -> NDArray[np.bool_]:
    """(n,) bool: the points a camera straight above sees, in a grid of ``cell_m`` cells laid
    on the outline's rectangle (so that it turns and moves with the object)."""
    local = (flat - frame[0]) @ frame[1:].T
    cells = np.floor(local / cell_m).astype(np.int64)
    _, cell_of = np.unique(cells, axis=0, return_inverse=True)
    cell_of = cell_of.reshape(-1)
    highest = np.full(cell_of.max() + 1, -np.inf)
    np.maximum.at(highest, cell_of, height)
    return height >= highest[cell_of] - cell_m


def _cavity(flat: NDArray[np.float64], height: NDArray[np.float64], seen: NDArray[np.bool_], low: float, top: float,
            camera: tuple[NDArray[np.float64], float] | None, axes: NDArray[np.float64],
            options: CueOptions) -> tuple[float, float | None]:
    """The cavity share and its median depth (module docstring); ``camera`` is its horizontal
    position (2,) and height, or None for vertical lines of sight; ``axes`` (2, 2) the outline
    rectangle's directions."""
    n_seen = int(seen.sum())
    span = top - low - options.rim_depth_m
    if span < 0.0 or n_seen == 0:
        return 0.0, None  # too low to hold anything
    step = max(options.band_m, span / (options.max_levels - 1))
    # First the crossings inside each level's outline (cheap), then, levels with most first,
    # the rim's enclosure of them (dear) until no level left can beat the best.
    candidates = []
    for level in top - step * np.arange(int(np.floor(span / step)) + 1):
        below = seen & (height <= level - options.rim_depth_m)
        if camera is not None:
            below &= camera[1] > level
        slice_ = flat[np.abs(height - level) <= options.band_m]
        if not below.any() or len(slice_) < 3:
            continue
        try:
            equations = ConvexHull(slice_).equations  # rows (a, b, c): a x + b y + c <= 0 inside
        except QhullError:
            continue
        if camera is None:
            crossing = flat[below]
        else:
            t = (level - height[below]) / (camera[1] - height[below])
            crossing = flat[below] + t[:, None] * (camera[0] - flat[below])
        inside = (crossing @ equations[:, :2].T + equations[:, 2]).max(axis=1) <= -options.outline_margin_m
        if inside.any():
            candidates.append((int(inside.sum()), float(level), crossing[inside], height[below][inside], slice_))
    best_count, best_depth = 0, None
    for bound, level, crossing, below_height, slice_ in sorted(candidates, key=lambda c: (-c[0], -c[1])):
        if bound <= best_count:
            break
        enclosed = _enclosed(crossing, slice_, options.max_rim_gap_rad, axes)
        count = int(enclosed.sum())
        if count > best_count:
            best_count, best_depth = count, float(np.median(level - below_height[enclosed]))
    return best_count / n_seen, best_depth


_SECTORS = 16  # angular resolution of the rim's enclosure test
_MAX_RIM_POINTS = 128  # the rim's slice is thinned to this many points for that test


@functools.cache
def _longest_empty_runs() -> NDArray[np.int64]:
    """(2**16,) int: for each 16-bit mask of occupied sectors, the longest run of empty ones, cyclic."""
    bits = (np.arange(1 << _SECTORS)[:, None] >> np.arange(_SECTORS)) & 1
    empty = np.concatenate([bits == 0, bits == 0], axis=1)
    run = np.zeros(len(bits), dtype=np.int64)
    longest = np.zeros(len(bits), dtype=np.int64)
    for column in empty.T:
        run = (run + 1) * column
        np.maximum(longest, run, out=longest)
    return np.minimum(longest, _SECTORS)



def _enclosed(crossing: NDArray[np.float64], rim: NDArray[np.float64], max_gap_rad: float,
              axes: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(m,) bool: the (m, 2) crossings that the (k, 2) rim points surround, i.e. seen from the
    crossing no stretch of directions wider than ``max_gap_rad`` is free of rim points, to the
    resolution of 16 sectors counted from the outline rectangle's ``axes`` (2, 2), so that they
    turn with the object (for a quarter turn: gaps under 90 degrees always pass, gaps of 112.5
    or more never). A convex hull also covers the notch between two ears or two fingers; an
    opening's rim goes round it."""
    rim = rim[:: max(1, int(np.ceil(len(rim) / _MAX_RIM_POINTS)))]
    offset = (rim[None, :, :] - crossing[:, None, :]) @ axes.T
    angle = np.arctan2(offset[..., 1], offset[..., 0])
    sector = np.minimum(((angle + np.pi) * (_SECTORS / (2.0 * np.pi))).astype(np.int64), _SECTORS - 1)
    occupied = np.bitwise_or.reduce(np.left_shift(1, sector), axis=1)
    return _longest_empty_runs()[occupied] * (2.0 * np.pi / _SECTORS) < max_gap_rad
