"""The support-plane search: vectorised RANSAC over point triplets, refined by least squares,
then the evidence that the plane is a support and not a face of the object.

Every hypothesis is drawn at once from ``rng`` and scored, in batches until
``ransac_confidence`` is reached, on a random subset of the points. A hypothesis is a candidate
only if it holds at least ``min_plane_fraction`` of the points, is seen from the viewpoint at an
angle of at least ``min_view_angle_deg``, *and* most of the points off it
(``min_viewpoint_side_fraction``) lie on the viewpoint's side. The best candidate is refined by
least squares (SVD of its inliers) and must pass the same test again. When it fails (an
object's own face can hold more points than the table in view, a bin's floor over the table
around the bin, and then has the table on its far side), the best candidate under it is tried
in the same way, up to ``_MAX_PLANES`` planes. The plane is then a support only with all of
this evidence (:func:`support_evidence`), measured on every point:

- *one side*: at most ``max_below_fraction`` of the points off the plane lie more than
  ``below_distance_m`` under it, in surfaces (``surface_cell_m``). A camera above a table
  cannot see under it; a face of an object has the object's other faces behind it.
- *something stands on it*: at least ``min_object_points`` points rise more than
  ``object_height_m`` above it, in surfaces (and, with ``min_standing_fraction`` set, that
  share of those more than ``near_height_m`` above it: off by default, see its description).
- *around the object*: in the image, the plane shows past the object's outline (of every point
  more than ``near_height_m`` above it, in surfaces; by ``surround_margin_m``) in at least
  ``min_surround_fraction`` of ``surround_sectors`` equal directions around it. A table seen
  in a crop of the object extends past it on every side (even behind it, past the part the
  object hides); a face of a concave object (the floor of a
  tray, a pan or a bowl) is ringed by the object's own walls, and a face beside the rest of the
  object covers one side at most.
- *past the object's top*: where the plane shows past the object, the object's outline stands,
  in some direction, at least ``min_outline_height_ratio`` of its height above the plane. The
  camera sees a table behind the object's top outline; a plane through the rim of a bulging
  face (a convex object's visible rim lies nearly in a plane) shows only past where the face
  crosses it, low down.

When the evidence is not clear, no plane is reported and the step's detail says why.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.preprocess.options import PreprocessOptions

__all__ = ["SupportEvidence", "find_support_plane", "ransac_draws", "support_evidence"]


def find_support_plane(
    points: NDArray[np.float64],
    viewpoint: NDArray[np.float64],
    options: PreprocessOptions,
    rng: np.random.Generator,
) -> tuple[SupportPlane | None, str]:
    """The support plane of ``points`` seen from ``viewpoint`` (both metres, one frame; points
    (n, 3), viewpoint (3,)), its normal towards the viewpoint, or None; and the step's detail
    line, which says why when there is none.

    The largest candidate is tried first. When, refined, it has too many points on its far side
    (a face of the object, such as a bin's floor, holding more points than the table around
    it), the largest candidate under it is tried next (:func:`_under`: the rejected plane lies
    above it, not across it), up to ``_MAX_PLANES`` planes in all; hypotheses are scored until
    that candidate too would have been drawn with ``ransac_confidence``.
    """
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
    search = _Search(scorers, normals, offsets, anchors, viewpoint, options)
    rejected: list[str] = []
    faces: list[NDArray[np.float64]] = []  # points of the rejected planes, which a support lies under
    while len(rejected) < _MAX_PLANES:
        tests, eligible = search.until_certain(faces)
        if not eligible.any():
            break
        best = int(np.argmax(np.where(eligible, tests.inliers, -1)))
        members = points[np.abs(points @ tests.normals[best] + tests.offsets[best]) < band]
        centroid = members.mean(axis=0)
        normal = np.linalg.svd(members - centroid, full_matrices=False)[2][-1]
        # The refined plane must pass the same test, on every point: a hypothesis through noisy
        # points can put an obliquely seen face on the wrong side of the viewpoint.
        refined = _test_supports(points, normal[None], np.array([-normal @ centroid]), centroid[None], viewpoint,
                                 options)
        under = _under(faces, refined.normals, refined.offsets, options)[0]
        # The face is what the refined plane holds: a hypothesis can straddle two surfaces closer
        # than the band (a bin's floor and the table), its members mostly the lower one.
        face = points[np.abs(points @ refined.normals[0] + refined.offsets[0]) < band]
        face = face if len(face) else members
        faces.append(face[:: max(1, len(face) // _FACE_POINTS)])
        if not refined.supports[0] or not under:
            why = (_why_no_support(refined, n, options) if not refined.supports[0]
                   else "it does not lie under the larger plane refused before it")
            rejected.append(f", refined by least squares, fails: {why}")
            continue
        plane = SupportPlane(normal=refined.normals[0], offset_m=float(refined.offsets[0]))
        evidence = support_evidence(points, plane, viewpoint, options)
        found = (f"plane with {refined.inliers[0] / n:.1%} of the points within {band * 1e3:g} mm: normal "
                 f"({plane.normal[0]:.3f}, {plane.normal[1]:.3f}, {plane.normal[2]:.3f}), "
                 f"offset {plane.offset_m:.3f} m")
        if evidence.reason is None:
            below = f", under {len(rejected)} larger plane(s) that are not supports" if rejected else ""
            return plane, f"{found}; {evidence.summary}{below} ({search.tried})"
        # Only the refined test's failure (many points on the plane's far side) sends the search
        # under the plane: looking under every plane the evidence refuses too finds, in objects
        # alone, more planes of theirs that pass, and no more tables under objects (measured
        # with benchmarks/support_plane.py).
        rejected.append(f" ({found}) is not clearly a support: {evidence.reason}")
        break
    if not rejected:
        return None, f"no support plane: {_why_no_support(tests, len(scorers), options)} ({search.tried})"
    more = f"; nor are the {len(rejected) - 1} candidate(s) under it" if len(rejected) > 1 else ""
    return None, f"no support plane: the best candidate{rejected[0]}{more}"


class SupportEvidence(NamedTuple):
    """What tells a support from a face of the object, for one plane.

    ``below_fraction``: share (0-1) of the points off the plane that lie under it, in
    surfaces; ``object_points``: points standing on it, in surfaces; ``surround_fraction``:
    share (0-1) of the directions around the object, in the image, in which the plane shows
    past it; ``outline_height_ratio``: the highest that the object's outline stands, where the
    plane shows past it, as a share of the object's top (a high quantile of its heights, so
    the share may pass 1); ``reason``: why the plane is not a
    support, or None when it is one. Measures not reached (the checks stop at the first that
    fails) are NaN.
    """

    below_fraction: float
    object_points: int
    surround_fraction: float
    outline_height_ratio: float
    reason: str | None

    @property
    def summary(self) -> str:
        """One line: the evidence, as the step's detail reports it."""
        return (f"seen past the object in {self.surround_fraction:.0%} of the directions around it and past "
                f"its outline at {self.outline_height_ratio:.0%} of its height, "
                f"{self.below_fraction:.1%} of the points off it under it")


def support_evidence(
    points: NDArray[np.float64],
    plane: SupportPlane,
    viewpoint: NDArray[np.float64],
    options: PreprocessOptions,
) -> SupportEvidence:
    """The evidence that ``plane`` (normal towards the viewpoint) supports the object in
    ``points`` ((n, 3) metres) seen from ``viewpoint`` ((3,) metres, same frame): one side,
    something standing on it, seen all around it.

    The surround is measured as the camera sees it, on the image plane through the object's
    centre: a table shows past the object's outline on every side, even under an overhang (the
    front of a ball), where, seen along the normal, it would lie inside the footprint.
    One pass over the points, O(n), plus a sort of the object's points by direction.
    """
    height = plane.signed_distance(points)
    band = options.plane_distance_m
    on_plane = np.abs(height) < band
    above = height >= band
    # Only points in surfaces count: scattered stray returns neither stand on a plane nor hide
    # under it.
    standing = _in_surfaces(points, height > options.object_height_m, options)
    below = _in_surfaces(points, height <= -options.below_distance_m, options)
    n_above, n_below = int(np.count_nonzero(above)), int(np.count_nonzero(below))
    n_rising = int(np.count_nonzero(height > options.near_height_m))
    below_fraction = n_below / max(n_above + n_below, 1)
    n_standing = int(np.count_nonzero(standing))
    sectors = options.surround_sectors

    def verdict(surround: float, reason: str | None, occluding: float = np.nan) -> SupportEvidence:
        return SupportEvidence(float(below_fraction), n_standing, surround, occluding, reason)

    if below_fraction > options.max_below_fraction:
        return verdict(np.nan, (
            f"{below_fraction:.1%} of the points off it lie more than {options.below_distance_m * 1e3:g} mm "
            f"under it (> {options.max_below_fraction:.0%}; a camera cannot see under a table, so it is "
            f"likely a face of the object)"))
    if n_standing < options.min_object_points or n_standing < options.min_standing_fraction * n_rising:
        return verdict(np.nan, (
            f"nothing clearly stands on it ({n_standing} of the {n_rising} points more than "
            f"{options.near_height_m * 1e3:g} mm above it rise more than {options.object_height_m * 1e3:g} mm; "
            f"a plane skimming the object's faces has the rest of the object close to it)"))
    # The object's outline is all of it that rises past a thin layer on the plane (near_height_m),
    # not only what stands clear of it: a low object (a knife lying flat) has much of itself
    # under object_height_m, and the walls of a shallow tray ring its floor from near_height_m up.
    rising = _in_surfaces(points, height > options.near_height_m, options)
    # The image plane through the object's centre: directions from the viewpoint, divided by
    # their depth along the central line of sight (a pinhole image up to scale). Only the
    # object's points and the plane's are projected.
    rays_object, rays_plane = points[rising] - viewpoint, points[on_plane] - viewpoint
    axis = rays_object.mean(axis=0)
    axis /= np.linalg.norm(axis)
    across = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    across /= np.linalg.norm(across)
    basis = np.column_stack([across, np.cross(axis, across)])
    image_object, depth_object = _image(rays_object, axis, basis)
    image_plane, _ = _image(rays_plane, axis, basis)
    centre = np.median(image_object, axis=0)
    radius_object, sector_object = _polar(image_object - centre, sectors)
    radius_plane, sector_plane = _polar(image_plane - centre, sectors)
    # The object's reach per direction: a high quantile of its points' image radii, so that a
    # few stray returns above the plane do not stretch it; the margin, a length at the object.
    reach = _grouped_quantile(radius_object, sector_object, sectors, options.footprint_quantile)
    margin = options.surround_margin_m / float(np.median(depth_object))
    beyond = radius_plane > reach[sector_plane] + margin
    counts = np.bincount(sector_plane[beyond], minlength=sectors)
    shown = counts >= options.min_sector_points
    surround = float(np.count_nonzero(shown) / sectors)
    # How high the object's outline stands where the plane shows past it, against the object's
    # top: the outermost points of each sector (beyond its reach quantile).
    lift = height[rising][np.flatnonzero(rays_object @ axis > 0)]
    outer = radius_object >= reach[sector_object]
    outline = _grouped_quantile(lift[outer], sector_object[outer], sectors, 0.5)
    top = float(np.quantile(lift, options.footprint_quantile))
    occluding = float(outline[shown].max(initial=0.0) / top)
    if surround < options.min_surround_fraction:
        return verdict(surround, (
            f"it shows beyond the object in {surround:.0%} of the directions around it "
            f"(< {options.min_surround_fraction:.0%}; a table shows all around the object, a face of "
            f"the object lies within or beside it)"), occluding)
    if not occluding >= options.min_outline_height_ratio:
        return verdict(surround, (
            f"where it shows past the object, the object's outline stands at most {occluding:.0%} of its "
            f"height above it (< {options.min_outline_height_ratio:.0%}; a table shows past the object's "
            f"top, a plane cut through a bulging face only past where the face crosses it)"), occluding)
    return verdict(surround, None, occluding)


def _image(
    rays: NDArray[np.float64], axis: NDArray[np.float64], basis: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(k, 2) image coordinates (tangents of the angle off ``axis``, along the two ``basis``
    columns) and (k,) depths along ``axis`` of the rays in front of the viewpoint."""
    depth = rays @ axis
    ahead = depth > 0
    return (rays[ahead] @ basis) / depth[ahead, None], depth[ahead]


def _polar(offsets: NDArray[np.float64], sectors: int) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """(k,) radii and (k,) sector indices (0 .. sectors - 1) of (k, 2) image offsets."""
    angle = np.arctan2(offsets[:, 1], offsets[:, 0])
    sector = np.minimum((angle + np.pi) * (sectors / (2 * np.pi)), sectors - 1).astype(np.int64)
    return np.hypot(offsets[:, 0], offsets[:, 1]), sector


def _in_surfaces(points: NDArray[np.float64], mask: NDArray[np.bool_], options: PreprocessOptions) -> NDArray[np.bool_]:
    """``mask`` (over the rows of ``points``) without the points whose cube of side
    ``surface_cell_m`` holds fewer than ``surface_cell_points`` of the masked points."""
    rows = np.flatnonzero(mask)
    kept = np.zeros_like(mask)
    kept[rows[_cell_counts(points[rows], options.surface_cell_m) >= options.surface_cell_points]] = True
    return kept


def _cell_counts(points: NDArray[np.float64], cell_m: float) -> NDArray[np.int64]:
    """(n,) for each of ``points`` ((n, 3) metres), how many of them share its cube of side
    ``cell_m`` on a grid."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    cells = np.floor(points / cell_m).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    return counts[inverse]


def _grouped_quantile(
    values: NDArray[np.float64], groups: NDArray[np.int64], n_groups: int, quantile: float
) -> NDArray[np.float64]:
    """(n_groups,) the ``quantile`` of ``values`` (>= 0) within each group (lower order
    statistic); 0 for an empty group."""
    # One sort of a single key (group, then value): a two-key lexsort was the check's largest cost.
    span = float(values.max(initial=0.0)) + 1.0
    order = np.argsort(groups * span + values)
    counts = np.bincount(groups, minlength=n_groups)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    picks = starts + np.floor(quantile * np.maximum(counts - 1, 0)).astype(np.int64)
    out = np.zeros(n_groups)
    present = counts > 0
    out[present] = values[order][picks[present]]
    return out


# Plane hypotheses scored between two checks of the RANSAC stopping bound.
_RANSAC_BATCH = 64
# Planes tried as the support, each under the ones before: the largest, and up to two under it
# (an object's floor or top over the table, and a step or a mat between them).
_MAX_PLANES = 3
# Points of a rejected plane kept to test whether a later candidate lies under it.
_FACE_POINTS = 500


def ransac_draws(share: float, confidence: float) -> float:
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


class _Search:
    """Plane hypotheses (rows of ``normals``, ``offsets``, ``anchors``) scored on ``scorers`` in
    batches of ``_RANSAC_BATCH``, only as many as the RANSAC stopping bound asks for."""

    def __init__(
        self,
        scorers: NDArray[np.float64],
        normals: NDArray[np.float64],
        offsets: NDArray[np.float64],
        anchors: NDArray[np.float64],
        viewpoint: NDArray[np.float64],
        options: PreprocessOptions,
    ) -> None:
        self._scorers, self._normals, self._offsets, self._anchors = scorers, normals, offsets, anchors
        self._viewpoint, self._options = viewpoint, options
        self._batches: list[_PlaneTests] = []
        self._scored = 0

    @property
    def tried(self) -> str:
        """How many hypotheses have been scored, of how many drawn."""
        return f"{self._scored} of {len(self._normals)} hypotheses"

    def until_certain(self, over: list[NDArray[np.float64]]) -> tuple[_PlaneTests, NDArray[np.bool_]]:
        """The tests of the hypotheses scored so far, and which of them are eligible: candidates
        under every one of the rejected planes' points ``over`` (:func:`_under`). Scores more
        hypotheses until a plane holding the share of the largest eligible one would have been
        drawn with ``ransac_confidence`` (with none eligible: all of them)."""
        options = self._options
        while True:
            if self._batches:
                tests = _PlaneTests(*(np.concatenate(column) for column in zip(*self._batches, strict=True)))
                eligible = tests.supports & _under(over, tests.normals, tests.offsets, options)
                share = tests.inliers[eligible].max(initial=0) / len(self._scorers)
                done = self._scored >= len(self._normals)
                if done or self._scored >= ransac_draws(share, options.ransac_confidence):
                    return tests, eligible
            part = slice(self._scored, self._scored + _RANSAC_BATCH)
            self._batches.append(_test_supports(self._scorers, self._normals[part], self._offsets[part],
                                                self._anchors[part], self._viewpoint, options))
            self._scored = min(self._scored + _RANSAC_BATCH, len(self._normals))


def _under(
    faces: list[NDArray[np.float64]], normals: NDArray[np.float64], offsets: NDArray[np.float64],
    options: PreprocessOptions,
) -> NDArray[np.bool_]:
    """(m,) for each plane (rows of ``normals``, ``offsets``, viewpoint on the positive side),
    whether it lies under every one of ``faces`` ((k_i, 3) metres each, points of planes found
    not to be supports): the face's median point more than the band above it, and more than
    ``min_viewpoint_side_fraction`` of its points not more than the band under it (a face an
    object stands on, not one that crosses it)."""
    band = options.plane_distance_m
    under = np.ones(len(normals), dtype=bool)
    for face in faces:
        heights = face @ normals.T + offsets
        under &= (np.median(heights, axis=0) > band) & (
            (heights > -band).mean(axis=0) > options.min_viewpoint_side_fraction)
    return under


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
