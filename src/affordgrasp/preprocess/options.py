"""What stage-1 pre-processing is told and what it gives back.

:class:`PreprocessOptions` holds every threshold and checks itself on construction;
:class:`Preprocessed` is the cleaned cloud with one :class:`StepReport` per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from affordgrasp._checks import MAX_EXTENT_M, MIN_THICKNESS_RATIO
from affordgrasp.errors import InputError
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.io.clouds import UNIT_TO_METRES

__all__ = ["PreprocessOptions", "StepReport", "Preprocessed"]


@dataclass(frozen=True)
class PreprocessOptions:
    """Every threshold of :func:`~affordgrasp.preprocess.preprocess` and :func:`~affordgrasp._checks.check_cloud`.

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
    below_distance_m
        Metres: a point farther than this under a plane counts as lying below it. Twice
        ``plane_distance_m``: a Kinect-class sensor's depth noise at 1-1.5 m is 2-4 mm, so a table
        point more than 10 mm under the table is a stray return, not noise.
    max_below_fraction
        A support has at most this share of the points off it (counted as above) under it. A
        camera above a table cannot see under it, so nothing but scattered stray returns lies
        there; a face of an object has the object's other faces or its curved sides behind it
        (several percent of the points off it, and they form surfaces). One percent leaves room
        for a small surface seen through a gap at the table's edge.
    surface_cell_m, surface_cell_points
        Points under a plane, or standing on it, count only when they lie in a surface: when
        their cube of side ``surface_cell_m`` (metres, on a grid) holds at least
        ``surface_cell_points`` of them. A surface seen by a Kinect-class sensor at about a
        metre (a point every 2 mm) puts tens of points in a 2 cm cube, even seen edge-on or
        thinned to a few thousand points; stray returns (multipath, flying pixels, the outliers
        the next step removes) are scattered, one to a cube (1 % of a view spread through its
        box leaves about one in ten thousand cubes with three), and must neither hide under a
        table nor widen the object's outline.
    object_height_m
        Metres: points farther than this above a plane stand on it (the object; a support needs
        ``min_object_points`` of them). Twice ``plane_distance_m``, like ``below_distance_m``,
        so that the table's own noise does not count as an object.
    min_object_points
        A support needs at least this many points standing on it: with none, the plane is all
        there is (a face of the object seen squarely, or a bare table). Three, as few as the
        later steps can still be told about (``min_points`` then decides what is usable).
    near_height_m
        Metres: the object's outline, for the surround and past-the-top tests, is every point (in
        surfaces) more than this above the plane. Above a thin layer that belongs to the support
        (a tray's floor, a plate, a mat: a few millimetres, spread to about 7 mm by the sensor's
        noise), hence 7.5 mm, half-way between the band and ``object_height_m``; the table's own
        noise (1.2-1.9 mm at 0.6-1 m) reaches it in fewer than one point in 10,000. Not only
        what clears ``object_height_m``: an object lying flat and low (a knife, a toothbrush,
        scissors, 1-2 cm high) has much of itself under 10 mm, and the walls that ring a shallow
        tray's floor rise from it past 7.5 mm first.
    min_standing_fraction
        With a share above 0, a support also has at least that share of the points more than
        ``near_height_m`` above it standing on it (more than ``object_height_m``): a plane that
        skims a thin object's faces at a slant (a thin block lies within a few millimetres of
        many planes) has much of the object between the two, an object that rises steeply only
        a strip of its sides. Off (0) by default: an object lying flat and low, or a floor (a
        bin's, 9 mm thick), puts its own top or floor between them once the sensor's noise
        spreads it, so the slab cannot tell it from a skimming plane. At 0.6, on every 2nd view
        of the 62-object built-in set, it refused the true table under 3 % of the scenes (a
        knife, a toothbrush, scissors, a bin) to refuse a face in 0.5 % of the objects alone
        (see ``benchmarks/support_plane.py``); it suits scenes without low objects.
    surround_sectors
        Equal directions (sectors of 360 / n degrees) around the object's centre in the image
        (as the viewpoint sees it), in which ``min_surround_fraction`` looks for the plane.
    min_surround_fraction
        A support shows past the object's outline in the image in more than this share of the
        sectors. A table seen in a crop around the object shows past it on every side (behind
        it too, past the part the object hides, and in front of it even under an overhang), so
        in all sectors but those lost where the crop meets the image border or the table ends;
        a face of a concave object (a tray's floor, a bowl's or a pan's bottom) is ringed by the
        object's own walls and shows in none, and a face beside the rest of the object shows on
        its side only. At least half: support on opposite sides of the object.
    footprint_quantile
        The object's reach in a sector is this quantile of its points' image distances from
        its centre, so that a few stray returns above the plane do not stretch it; its top is
        the same quantile of its heights.
    surround_margin_m
        Metres at the object's distance: a plane inlier shows past the object when it lies
        farther out than the reach by at least this much (the plane's band: the outline is
        that uncertain).
    min_sector_points
        A sector shows the plane beyond the object with at least this many inliers there (fewer
        could be stray returns that happen to lie in the band).
    min_outline_height_ratio
        Where a support shows past the object, the object's outline (its outermost points in a
        sector, their median height) stands, in at least one sector, at least this share of the
        object's top (its ``footprint_quantile`` height) above it. Seen from above, a table
        shows past the object's top outline, behind it: a box's top edge stands at its full
        height, a sphere's at (1 + cos(elevation)) / 2 of it (0.75 at 60 degrees, two thirds at
        70); a plane cut through a bulging face (the rim of a convex object's visible side lies
        nearly in a plane) shows only past where the face crosses it, half the bulge or less.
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
    below_distance_m: float = 0.01
    max_below_fraction: float = 0.01
    object_height_m: float = 0.01
    min_object_points: int = 3
    surface_cell_m: float = 0.02
    surface_cell_points: int = 3
    near_height_m: float = 0.0075
    min_standing_fraction: float = 0.0
    surround_sectors: int = 12
    min_surround_fraction: float = 0.5
    footprint_quantile: float = 0.95
    surround_margin_m: float = 0.005
    min_sector_points: int = 5
    min_outline_height_ratio: float = 2 / 3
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
        for name in ("max_below_fraction", "min_standing_fraction", "min_surround_fraction", "footprint_quantile",
                     "min_outline_height_ratio"):
            _check_range(name, getattr(self, name), 0.0, 1.0)
        if not self.surround_margin_m >= 0:
            raise InputError(f"expected surround_margin_m >= 0, got {self.surround_margin_m}")
        for name in ("plane_distance_m", "outlier_std_ratio", "voxel_size_rtol", "min_thickness_ratio",
                     "below_distance_m", "object_height_m", "surface_cell_m", "near_height_m"):
            if not getattr(self, name) > 0:
                raise InputError(f"expected {name} > 0, got {getattr(self, name)}")
        counts = ("ransac_iterations", "ransac_score_points", "ransac_chunk_elements", "outlier_neighbours",
                  "min_points", "min_object_points", "surround_sectors", "min_sector_points", "surface_cell_points")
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
