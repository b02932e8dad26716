"""Superquadric recovery from a point cloud (thesis section 3.1, eq. 3.3).

The cost is Solina and Bajcsy's volume-weighted algebraic distance
``sum_i (sqrt(a1 a2 a3) * (F(p_i)^e1 - 1))^2`` minimised by Levenberg-Marquardt with an
analytic Jacobian. Bounds (semi-axes positive, exponents in [0.1, 2]) are kept by projecting
each step onto the box. Rotations are updated multiplicatively (``R <- R exp([w]x)``), so the
optimiser never meets the gimbal lock of the Euler angles it reports.

Complete clouds are refined on a first-order Euclidean distance instead (the radial distance
times the cosine between the ray from the centre and the surface normal), also with an exact
Jacobian. Eq. 3.3 and the radial distance weigh a point's offset by where it lies on the
surface, so under noise their minimum drifts from the true shape, most on thin and
pointed ones.

Robustness, all batched in numpy:

* **Several starts at once.** Each start (which principal axis is the superquadric's z, a
  45-degree twist about it, round and square exponents, and with a viewpoint a centre pushed
  behind the visible surface) is one slice of a batched LM; all starts are screened on a small
  subsample and only the best is refined on the full cloud.
* **Outliers.** Before any model exists, points in sparse neighbourhoods (outliers scatter
  through the volume, surface points crowd on a sheet) are kept out of the starts. The
  refinement is an expectation-maximisation over an inlier (Gaussian in the distance)
  and an outlier (uniform) class, re-weighting the LM cost each round.
* **Partial views.** What a robot knows about free space becomes extra residuals that push the
  model away from points it must not contain: points just in front of each observed point
  (towards the camera), points beside the observed silhouette (the camera saw past the object
  there), and points below the support plane (nothing lies under the table).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, fields
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import ConvexHull, QhullError, cKDTree
from scipy.spatial.transform import Rotation

from affordgrasp.errors import FitError, InputError, UnitsError
from affordgrasp.geometry._sqmath import LogTerms, log_inside_outside, log_terms, unit_normals
from affordgrasp.geometry.superquadric import LIMITS, Superquadric
from affordgrasp._checks import MAX_EXTENT_M, check_cloud

__all__ = ["FitOptions", "SuperquadricFit", "SuperquadricFitter", "fit_superquadric"]

logger = logging.getLogger(__name__)

_N_PARAMS = 11


@dataclass(frozen=True)
class _DampingSchedule:
    """Levenberg-Marquardt's damping (dimensionless, relative to the diagonal of J^T J).

    Attributes
    ----------
    initial, smallest, giving_up
        Starting damping; the floor it may fall to; above ``giving_up`` a state has stalled
        (no step lowers its cost) and stops.
    shrink, grow
        Nielsen's update: after an accepted step with gain ratio ``rho`` (actual over predicted
        cost reduction) the damping is multiplied by ``max(1 / shrink, 1 - (2 rho - 1)^3)``;
        after a rejected one by ``grow``, doubled at each further rejection in a row.
    diagonal_floor
        Lower bound of the diagonal entries, so a parameter the cost ignores still gets damped.
    max_scale_extents
        Largest semi-axis, in units of the cloud's extent.
    """

    initial: float = 1e-3
    smallest: float = 1e-9
    giving_up: float = 1e8
    shrink: float = 3.0
    grow: float = 2.0
    diagonal_floor: float = 1e-12
    max_scale_extents: float = 2.0


_DAMPING = _DampingSchedule()
# The support function's exponent 2 / (2 - e) diverges at e = 2 (a diamond's sharp tip).
_DUAL_EXPONENT_MAX = 1.99


@dataclass(frozen=True)
class FitOptions:
    """Settings of :class:`SuperquadricFitter`; lengths in metres, counts in points.

    Attributes
    ----------
    screen_points, screen_iterations
        Subsample size and LM iterations per round used to rank the starts.
    fit_points
        Largest number of points the final refinement uses (a random subset beyond it).
    max_iterations
        LM iteration cap of each refinement round; the worst case is bounded by
        ``screen_iterations + em_rounds * max_iterations``.
    relative_tolerance
        LM stops once a step lowers the cost by less than this fraction.
    refine_starts
        How many of the best screened starts are refined on all points.
    em_rounds
        Expectation-maximisation rounds of the refinement. Each point is
        an inlier (Gaussian distance to the surface, sigma re-estimated each round) or an outlier
        (uniform over the object's extent); each round re-weights the points by their inlier
        probability and runs LM on the weighted cost.
    em_tolerance
        The EM stops early once a round would move the inlier weights by less than this
        fraction of their sum (summed absolute change).
    outlier_prior
        Starting fraction of outliers; 0 turns the outlier model off.
    sigma_floor
        Smallest noise sigma, as a fraction of the cloud's extent.
    noise_iterations
        Cap of the EM iterations on the noise model (sigma, outlier share) between LM rounds.
    inlier_sigmas
        A point within this many sigmas of the surface counts as an inlier in the result.
    free_space_weight
        Weight of a free-space or support violation relative to a data residual.
    free_space_offset
        How far in front of observed points (and below the support plane) free-space points
        are placed, as a fraction of the cloud's extent.
    silhouette_offset, silhouette_points, silhouette_layers
        Free space beside the silhouette (single views) or outside the convex hull (complete
        clouds): offset as a fraction of the extent, points around the silhouette, and depths
        along each silhouette ray.
    exponent_starts, twists_deg
        Starting ``(e1, e2)`` pairs, and twists about the starting z axis (degrees); every
        pair and twist is tried with each principal axis as z.
    density_neighbours, density_ratio
        Before the first model exists, points whose ``density_neighbours``-th neighbour is more
        than ``density_ratio`` times the median such distance away are left out of the starts.
    refine_distance
        Residual of the refinement: ``"algebraic"`` (thesis eq. 3.3 throughout),
        ``"euclidean"`` (first-order distance to the surface: an offset along the normal
        counts the same wherever it lies, which keeps the fit on the true shape under heavy
        noise), or ``"auto"``: Euclidean for complete clouds, eq. 3.3 for single views, whose
        volume factor keeps the unseen side compact.
    free_space_budget
        Most observed points the refinement puts free space in front of; the refinement uses
        at most twice this many free-space points (the screening: ``screen_points``).
    support_weight
        With a support plane, the model's lowest point is pulled onto it (the object rests on
        the plane): a gap of ``g`` metres costs as much as ``support_weight * g`` on every data
        point.
    visibility_weight, visibility_spacings
        Single views: every part of the model facing the camera must have observed points
        within ``visibility_spacings`` point spacings (plus the noise); a sample farther away
        costs as much, per metre, as ``visibility_weight`` times the data residuals do.
    free_space_margin
        Each EM round only watches the free-space points with ``F^e1`` below this value for
        some start (the others are far outside and cannot be reached within one round).
    min_points
        Fewest points a fit accepts.
    max_extent_m
        Largest plausible object extent, metres (the pre-processing's rule); a larger cloud is
        probably in millimetres.
    """

    screen_points: int = 128
    screen_iterations: int = 12
    fit_points: int = 1500
    max_iterations: int = 40
    relative_tolerance: float = 1e-5
    refine_starts: int = 1
    em_rounds: int = 2
    em_tolerance: float = 5e-4
    outlier_prior: float = 0.1
    sigma_floor: float = 0.002
    noise_iterations: int = 30
    inlier_sigmas: float = 3.0
    free_space_weight: float = 1.0
    free_space_offset: float = 0.05
    silhouette_offset: float = 0.02
    silhouette_points: int = 64
    silhouette_layers: int = 9
    exponent_starts: tuple[tuple[float, float], ...] = ((1.0, 1.0), (0.3, 0.3), (1.7, 1.7))
    twists_deg: tuple[float, ...] = (0.0, 45.0)
    density_neighbours: int = 8
    density_ratio: float = 2.0
    min_points: int = 10
    refine_distance: str = "auto"
    free_space_budget: int = 256
    free_space_margin: float = 2.0
    support_weight: float = 1.0
    visibility_weight: float = 1.0
    visibility_spacings: float = 2.0
    max_extent_m: float = MAX_EXTENT_M

    def __post_init__(self) -> None:
        if self.refine_distance not in ("auto", "algebraic", "euclidean"):
            raise InputError(
                f"expected refine_distance 'auto', 'algebraic' or 'euclidean', got {self.refine_distance!r}"
            )
        for name in ("screen_points", "fit_points", "refine_starts", "min_points", "free_space_budget"):
            if getattr(self, name) < 1:
                raise InputError(f"expected {name} >= 1, got {getattr(self, name)}")
        for name in ("screen_iterations", "max_iterations", "em_rounds", "noise_iterations", "silhouette_points", "silhouette_layers"):
            if getattr(self, name) < 1:
                raise InputError(f"expected {name} >= 1, got {getattr(self, name)}")
        for name in ("free_space_weight", "support_weight", "free_space_offset", "silhouette_offset", "em_tolerance"):
            if not getattr(self, name) >= 0:
                raise InputError(f"expected {name} >= 0, got {getattr(self, name)}")
        for name in ("sigma_floor", "density_ratio", "inlier_sigmas", "relative_tolerance", "max_extent_m", "free_space_margin"):
            if not getattr(self, name) > 0:
                raise InputError(f"expected {name} > 0, got {getattr(self, name)}")
        if not 0 <= self.outlier_prior < 1:
            raise InputError(f"expected outlier_prior in [0, 1), got {self.outlier_prior}")
        if not self.exponent_starts or not self.twists_deg:
            raise InputError("expected at least one exponent start and one twist")


@dataclass(frozen=True, eq=False)
class SuperquadricFit(Superquadric):
    """A fitted :class:`Superquadric` with the diagnostics of its fit.

    Attributes
    ----------
    residual_m
        RMS distance of the inliers to the surface, metres: the first-order Euclidean distance
        for complete clouds, the radial distance for single views (the distances the
        refinement's noise model uses).
    cost
        Final value of the refinement's objective: the inlier-weighted sum of squared residuals
        (eq. 3.3 for single views, first-order Euclidean distances for complete clouds) plus
        the free-space and support penalties.
    iterations
        LM iterations spent, all stages and starts included.
    time_s
        Wall time of the fit, seconds.
    inliers
        (n,) bool over the input points: within ``inlier_sigmas`` noise sigmas of the surface.
    """

    residual_m: float = 0.0
    cost: float = 0.0
    iterations: int = 0
    time_s: float = 0.0
    inliers: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))


class SuperquadricFitter:
    """Fit a superquadric to an object's point cloud (scikit-learn style estimator).

    Parameters
    ----------
    options
        A :class:`FitOptions`; defaults suit clouds of 100 to 100k points of one object.
    rng
        Random generator for subsampling; a fixed default seed keeps fits reproducible.
    """

    def __init__(self, *, options: FitOptions | None = None, rng: np.random.Generator | None = None):
        self.options = options if options is not None else FitOptions()
        self.rng = rng

    def fit(
        self,
        points_m: ArrayLike,
        *,
        viewpoint_m: ArrayLike | None = None,
        support_plane: tuple[ArrayLike, float] | None = None,
    ) -> SuperquadricFitter:
        """Fit to ``points_m``; the result is ``self.superquadric_``.

        Parameters
        ----------
        points_m
            (n, 3) float, metres, any frame (the cloud frame).
        viewpoint_m
            (3,) camera centre in the cloud frame, or None for a complete (fused) cloud.
        support_plane
            ``(normal, offset_m)`` with ``normal . p + offset_m = 0`` on the plane and the normal
            pointing towards the object, or None.
        """
        start_time = time.perf_counter()
        opts = self.options
        points = check_cloud(points_m, min_points=opts.min_points)
        extent = float(np.ptp(points, axis=0).max())
        if extent > opts.max_extent_m:
            raise UnitsError(
                f"expected one object in metres (at most {opts.max_extent_m:g} m across), got a cloud "
                f"{extent:.3g} units across: it looks like millimetres; convert it or pre-process "
                f"with units='auto'"
            )
        viewpoint = _optional_vector(viewpoint_m, "viewpoint_m")
        if viewpoint is not None:
            view = points.mean(axis=0) - viewpoint
            distance = float(np.linalg.norm(view))
            if distance == 0.0 or np.min((points - viewpoint) @ view) <= 0.0:
                raise InputError(
                    "expected the viewpoint outside the cloud, looking at it (every point in front "
                    f"of the camera), got a viewpoint {distance:.3g} m from the centroid with points beside or behind it"
                )
        plane = _optional_plane(support_plane)
        rng = self.rng if self.rng is not None else np.random.default_rng(0)

        fit_idx = _subset(points.shape[0], opts.fit_points, rng)
        data = points[fit_idx]
        # Surface points crowd on a 2-D sheet, outliers scatter through the volume: their
        # neighbour distances tell them apart before any model exists.
        dense = _dense_points(data, opts)
        starts = _initial_states(data[dense], viewpoint, extent, opts)

        # Screen every start on a subsample of the dense points. Free space in front of the
        # observed points waits for the refinement: in front of an outlier is not free, so
        # only points believed to be inliers give it.
        screen = data[dense][_subset(int(dense.sum()), opts.screen_points, rng)]
        constraints = _free_space_points(screen, viewpoint, plane, extent, opts, hull=False)
        constraints = constraints[_subset(constraints.shape[0], opts.screen_points, rng)]
        ones = np.ones(screen.shape[0])
        # Successive halving: every start gets half the iterations, the better half the rest.
        half = opts.screen_iterations // 2
        first = _em_fit(starts, screen, constraints, 1, half, False, extent, opts, initial_weights=ones, plane=plane,
                        scored=False)
        better_half = np.argsort(first.cost)[: max(opts.refine_starts, (starts.size + 1) // 2)]
        screened = _em_fit(
            first.states.take(better_half), screen, constraints, 1, opts.screen_iterations - half, False, extent,
            opts, initial_weights=ones, plane=plane, damping=first.damping[better_half],
        )
        starts, sigma, score = screened.states, screened.sigma, screened.score
        total_iters = first.iterations + screened.iterations

        # Refine the most promising starts together on all points; keep the best. Free space
        # now comes from the points the best screened start explains.
        top = np.argsort(-score)[: opts.refine_starts]
        distance = _distances(starts.take(top[0]), data)[0]
        sure = np.abs(distance) <= opts.inlier_sigmas * sigma[top[0]]
        if sure.sum() < opts.min_points:
            sure = dense
        front = None if viewpoint is None else data[sure][_subset(int(sure.sum()), opts.free_space_budget, rng)]
        constraints = _free_space_points(data[sure], viewpoint, plane, extent, opts, front_of=front)
        constraints = constraints[_subset(constraints.shape[0], 2 * opts.free_space_budget, rng)]
        euclidean = opts.refine_distance == "euclidean" or (opts.refine_distance == "auto" and viewpoint is None)
        refined = _em_fit(
            starts.take(top), data, constraints, opts.em_rounds, opts.max_iterations,
            euclidean, extent, opts, initial_weights=dense.astype(np.float64), plane=plane,
            seen_from=None if viewpoint is None or opts.visibility_weight == 0 else (data[sure], viewpoint),
            # The screen's damping suits the refinement if both measure eq. 3.3.
            damping=None if euclidean else screened.damping[top],
        )
        states, cost, sigma, score = refined.states, refined.cost, refined.sigma, refined.score
        total_iters += refined.iterations
        finite = np.isfinite(score) & np.all(np.isfinite(states.scale), axis=1) & np.all(np.isfinite(states.t), axis=1)
        if not finite.any():
            raise FitError("the fit diverged: no start reached a finite model")
        best_i = int(np.argmax(np.where(finite, score, -np.inf)))
        best, cost, sigma = states.take(best_i), cost[best_i : best_i + 1], sigma[best_i : best_i + 1]

        model = best.superquadric(0)
        # Inliers by the distance the noise model measured sigma in.
        distance_all = _distances(best, points, "euclidean" if euclidean else "radial")[0]
        inliers = np.abs(distance_all) <= opts.inlier_sigmas * sigma[0]
        if not inliers.any() or not np.isfinite(cost[0]):
            raise FitError("the fit diverged: no point lies near the recovered surface")
        residual = float(np.sqrt(np.mean(distance_all[inliers] ** 2)))
        self.superquadric_ = SuperquadricFit(
            scale=model.scale,
            exponents=model.exponents,
            rotation=model.rotation,
            translation=model.translation,
            residual_m=residual,
            cost=float(cost[0]),
            iterations=int(total_iters),
            time_s=time.perf_counter() - start_time,
            inliers=inliers,
        )
        logger.debug("superquadric fit: %d iterations, %.1f ms", total_iters, 1e3 * self.superquadric_.time_s)
        return self


def fit_superquadric(
    points_m: ArrayLike,
    viewpoint_m: ArrayLike | None = None,
    support_plane: tuple[ArrayLike, float] | None = None,
    *,
    options: FitOptions | None = None,
    rng: np.random.Generator | None = None,
) -> SuperquadricFit:
    """Fit a superquadric to one object's (n, 3) cloud in metres; see :class:`SuperquadricFitter`."""
    fitter = SuperquadricFitter(options=options, rng=rng)
    return fitter.fit(points_m, viewpoint_m=viewpoint_m, support_plane=support_plane).superquadric_


# ---------------------------------------------------------------------------------- batched state
@dataclass
class _States:
    """S superquadrics being optimised together: scale (S,3), exps (S,2), t (S,3), rot (S,3,3)."""

    scale: NDArray[np.float64]
    exps: NDArray[np.float64]
    t: NDArray[np.float64]
    rot: NDArray[np.float64]

    @property
    def size(self) -> int:
        return self.scale.shape[0]

    def take(self, index: NDArray[np.int64] | int) -> _States:
        index = np.atleast_1d(index)
        return _States(self.scale[index], self.exps[index], self.t[index], self.rot[index])

    def put(self, index: NDArray[np.int64], other: _States) -> None:
        """Overwrite the states at ``index`` with ``other`` (in place)."""
        self.scale[index] = other.scale
        self.exps[index] = other.exps
        self.t[index] = other.t
        self.rot[index] = other.rot

    def blocked(
        self, descent: NDArray[np.float64], low: NDArray[np.float64], high: NDArray[np.float64]
    ) -> NDArray[np.bool_] | None:
        """(S, 11) bool: semi-axes and exponents sitting on their bound (``low``, ``high``: (5,)
        bounds of those five) that the (S, 11) ``descent`` direction pushes through, as
        ``stepped`` would clip them back; None if there are none (the usual case)."""
        bounded = np.concatenate([self.scale, self.exps], axis=1)
        at_low, at_high = bounded <= low, bounded >= high
        if not (at_low.any() or at_high.any()):
            return None
        push = descent[:, :5]
        held = (at_low & (push < 0)) | (at_high & (push > 0))
        return np.concatenate([held, np.zeros((len(held), _N_PARAMS - 5), dtype=bool)], axis=1) if held.any() else None

    def stepped(self, step: NDArray[np.float64], max_scale: float) -> _States:
        scale = np.clip(self.scale + step[:, 0:3], LIMITS.scale_min_m, max_scale)
        exps = np.clip(self.exps + step[:, 3:5], LIMITS.exponent_min, LIMITS.exponent_max)
        increment = Rotation.from_rotvec(step[:, 8:11]).as_matrix()
        return _States(scale, exps, self.t + step[:, 5:8], self.rot @ increment)

    def superquadric(self, i: int) -> Superquadric:
        return Superquadric(self.scale[i], self.exps[i], self.rot[i], self.t[i])


@dataclass(frozen=True)
class _Problem:
    points: NDArray[np.float64]  # (n, 3) data
    weights: NDArray[np.float64]  # (n,) or (S, n)
    free_space: NDArray[np.float64]  # (m, 3) points the model must not contain
    free_space_weight: float | NDArray[np.float64]  # scalar or (S,)
    euclidean: bool = False  # data residuals: first-order Euclidean distances, else eq. 3.3
    plane: tuple[NDArray[np.float64], float] | None = None  # (normal, offset_m): the object rests on it
    plane_weight: float | NDArray[np.float64] = 0.0  # scalar or (S,)
    seen: _Seen | None = None  # single views: the model's visible surface must be observed

    @cached_property
    def stacked_points(self) -> NDArray[np.float64]:
        """Data points, then free-space points."""
        return np.concatenate([self.points, self.free_space]) if self.free_space.shape[0] else self.points

    def take(self, index: NDArray[np.int64]) -> _Problem:
        """The problem for a subset of the states (per-state weights follow them)."""
        weights = self.weights if self.weights.ndim == 1 else self.weights[index]
        free_weight, plane_weight = (
            np.asarray(w)[index] if np.ndim(w) == 1 else w for w in (self.free_space_weight, self.plane_weight)
        )
        seen = None if self.seen is None else self.seen.take(index)
        return _Problem(self.points, weights, self.free_space, free_weight, self.euclidean, self.plane, plane_weight, seen)


class _Seen:
    """Model surface a single view should have seen: samples facing the camera need data nearby.

    The samples sit at fixed parametric angles ``(eta, omega)``; which of them face the camera
    is frozen per EM round, the nearest observed point is looked up at every evaluation.
    Residual: ``w * max(0, distance to the nearest observed point - tolerance)``.
    """

    def __init__(
        self, tree: cKDTree, observed: NDArray[np.float64], facing: NDArray[np.bool_],
        weight: NDArray[np.float64], tolerance_m: NDArray[np.float64],
    ) -> None:
        self.tree, self.observed = tree, observed
        self.facing, self.weight, self.tolerance_m = facing, weight, tolerance_m

    @classmethod
    def build(
        cls, states: _States, tree: cKDTree, observed: NDArray[np.float64], viewpoint: NDArray[np.float64],
        weight: NDArray[np.float64], tolerance_m: NDArray[np.float64],
    ) -> _Seen:
        q, _, _ = _grid_points(states)
        points = _cloud_points(states, q)
        normals = unit_normals(q, states.scale[:, None, :], states.exps[:, None, :]) @ states.rot.transpose(0, 2, 1)
        facing = np.einsum("skj,skj->sk", normals, viewpoint - points) > 0
        return cls(tree, observed, facing, weight, tolerance_m)

    def take(self, index: NDArray[np.int64]) -> _Seen:
        return _Seen(self.tree, self.observed, self.facing[index], self.weight[index], self.tolerance_m[index])

    def residuals(
        self, states: _States, *, jacobian: bool
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        q, dq_de1, dq_de2 = _grid_points(states)
        points = _cloud_points(states, q)
        # Only samples facing the camera need their nearest observed point.
        distance = np.zeros(points.shape[:2])
        nearest = np.zeros(points.shape[:2], dtype=np.int64)
        distance[self.facing], nearest[self.facing] = self.tree.query(points[self.facing])
        gap = distance - self.tolerance_m[:, None]
        active = self.facing & (gap > 0)
        w = self.weight[:, None] * active
        r = w * np.maximum(gap, 0.0)
        if not jacobian:
            return r, None
        u = (points - self.observed[nearest].reshape(points.shape)) / np.maximum(distance, 1e-12)[..., None]
        u_obj = u @ states.rot  # the pull direction in the object frame
        jac = np.empty((r.shape[0], _N_PARAMS, r.shape[1]))  # parameters first, as in _distance_rows
        jac[:, 0:3] = (u_obj * q / states.scale[:, None, :]).transpose(0, 2, 1)
        jac[:, 3] = np.einsum("skj,skj->sk", u_obj, dq_de1)
        jac[:, 4] = np.einsum("skj,skj->sk", u_obj, dq_de2)
        jac[:, 5:8] = u.transpose(0, 2, 1)
        # m = t + R q and R <- R exp([w]x) moves m by -R [q]x w: dr/dw = q x u_obj.
        jac[:, 8:11] = _cross(q, u_obj).transpose(0, 2, 1)
        return r, jac * w[:, None, :]


# Parametric angles of the samples the visibility residual checks (kept off the axis planes,
# where the signed powers' logarithms diverge): rings of latitude by points per ring.
_GRID_ETA, _GRID_OMEGA = 12, 24
_ETA, _OMEGA = (
    g.ravel()
    for g in np.meshgrid(
        np.linspace(-np.pi / 2, np.pi / 2, _GRID_ETA + 2)[1:-1],
        np.linspace(-np.pi, np.pi, _GRID_OMEGA, endpoint=False) + np.pi / _GRID_OMEGA,
        indexing="ij",
    )
)
# q_j = sign_j a_j exp(e1 * _LOG_BY_E1[:, j] + e2 * _LOG_BY_E2[:, j]): the eta and omega terms of
# each coordinate's log, by the exponent they are raised to.
_LOG_COS_ETA, _LOG_SIN_ETA = np.log(np.abs(np.cos(_ETA))), np.log(np.abs(np.sin(_ETA)) + 1e-300)
_LOG_COS_OMEGA, _LOG_SIN_OMEGA = np.log(np.abs(np.cos(_OMEGA))), np.log(np.abs(np.sin(_OMEGA)))
_LOG_BY_E1 = np.column_stack([_LOG_COS_ETA, _LOG_COS_ETA, _LOG_SIN_ETA])
_LOG_BY_E2 = np.column_stack([_LOG_COS_OMEGA, _LOG_SIN_OMEGA, np.zeros(_ETA.size)])
_SIGNS = np.column_stack([np.sign(np.cos(_ETA)) * np.sign(np.cos(_OMEGA)), np.sign(np.cos(_ETA)) * np.sign(np.sin(_OMEGA)), np.sign(np.sin(_ETA))])


def _grid_points(states: _States) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(S, K, 3) object-frame points at the fixed parametric angles, and their derivatives
    with respect to ``e1`` and ``e2``."""
    e1, e2 = states.exps[:, 0, None, None], states.exps[:, 1, None, None]
    q = np.exp(e1 * _LOG_BY_E1 + e2 * _LOG_BY_E2) * _SIGNS * states.scale[:, None, :]
    return q, q * _LOG_BY_E1, q * _LOG_BY_E2


def _residuals(
    states: _States, problem: _Problem, *, jacobian: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Residuals (S, n + m + ...) and, optionally, their Jacobian (S, 11, n + m + ...).

    Data residual: ``w * sqrt(a1 a2 a3) * (F^e1 - 1)`` (eq. 3.3), or, for ``problem.euclidean``,
    the first-order Euclidean distance to the surface (see :func:`_distance_rows`).
    Free-space residual: the radial distance, kept only where violated (``F < 1``) and
    weighted; unlike eq. 3.3, which saturates at ``-sqrt(a1 a2 a3)`` inside, it keeps growing
    with the depth of the violation. Then the support gap and the visibility residuals.
    """
    n_data = problem.points.shape[0]
    p = _object_points(states, problem.stacked_points)
    terms = log_terms(p, states.scale[:, None, :], states.exps[:, None, :])
    # The cost is sum(w r^2) over data points (the EM's weighted least squares), so residuals
    # carry sqrt(w); free-space and support weights multiply their residuals directly.
    if problem.free_space.shape[0]:
        weight = np.empty(terms.log_f.shape)
        weight[:, :n_data] = np.sqrt(problem.weights)
        weight[:, n_data:] = np.asarray(problem.free_space_weight, dtype=np.float64).reshape(-1, 1)
        weight[:, n_data:] *= terms.log_f[:, n_data:] < 0.0  # free space counts only where violated
    else:
        weight = np.sqrt(problem.weights)  # (n,) or (S, n): broadcasts
    kind = "euclidean" if problem.euclidean else "algebraic"
    r, jac = _distance_rows(states, p, terms, kind, n_data, weight=weight, jacobian=jacobian)
    pieces, jac_pieces = [r], [jac]
    if problem.plane is not None:
        contact, contact_jac = _support_gap(states, problem.plane, jacobian=jacobian)
        plane_weight = np.broadcast_to(np.asarray(problem.plane_weight, dtype=np.float64).reshape(-1), (states.size,))
        pieces.append((plane_weight * contact)[:, None])
        if jacobian:
            jac_pieces.append((plane_weight[:, None] * contact_jac)[:, :, None])
    if problem.seen is not None:
        unseen, unseen_jac = problem.seen.residuals(states, jacobian=jacobian)
        pieces.append(unseen)
        jac_pieces.append(unseen_jac)
    if len(pieces) == 1:
        return r, jac
    return np.concatenate(pieces, axis=1), (np.concatenate(jac_pieces, axis=2) if jacobian else None)


def _object_points(states: _States, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """(S, k, 3) ``p_obj = R^T (x - t)`` of (k, 3) cloud points for each state."""
    return (points[None, :, :] - states.t[:, None, :]) @ states.rot


def _cloud_points(states: _States, points_obj: NDArray[np.float64]) -> NDArray[np.float64]:
    """(S, k, 3) ``x = t + R p_obj`` of each state's (S, k, 3) object-frame points."""
    return states.t[:, None, :] + points_obj @ states.rot.transpose(0, 2, 1)


def _distance_rows(
    states: _States,
    p: NDArray[np.float64],
    terms: LogTerms,
    kind: str,
    n_first: int,
    *,
    weight: NDArray[np.float64] | None = None,
    jacobian: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Residuals (S, k) of object-frame points ``p`` (S, k, 3), whose ``log F`` terms are
    ``terms``, times ``weight`` (S, k); and, optionally, their Jacobian (S, 11, k).

    The first ``n_first`` points are measured by ``kind``, the others radially. With
    ``G = F^e1``:

    * ``"algebraic"``: eq. 3.3, ``sqrt(a1 a2 a3) (G - 1)``;
    * ``"radial"``: ``|p| (1 - G^-1/2)``, the distance to the surface along the ray from the
      centre;
    * ``"euclidean"``: ``2 (1 - G^-1/2) / |grad log G|``, the radial distance times the
      cosine between the ray and the surface normal, i.e. the distance to the tangent plane
      where the ray meets the surface. Where the surface is oblique to the ray (the broad
      faces of a plate, far from its centre) the radial distance magnifies the noise by
      ``1 / cosine``, and a least-squares fit of it drifts from the truth as the noise grows.
    """
    scale = states.scale[:, None, :]
    e1, e2 = states.exps[:, None, 0], states.exps[:, None, 1]
    first = slice(0, n_first)
    radial = slice(0 if kind == "radial" else n_first, None)
    # Complete clouds screen eq. 3.3 alone: nothing radial to measure then.
    any_radial = kind == "radial" or n_first < p.shape[1]
    g = np.exp(e1 * terms.log_f)  # G = F^e1
    inv_sqrt_g = 1.0 / np.sqrt(g) if any_radial or kind == "euclidean" else None
    if any_radial:
        norm = np.sqrt(np.einsum("...j,...j->...", p, p))  # |p|; np.linalg.norm costs more on small arrays
        r = norm * (1.0 - inv_sqrt_g)
    else:
        r = np.empty(g.shape)
    if kind == "algebraic":
        volume = np.sqrt(states.scale[:, 0:1] * states.scale[:, 1:2] * states.scale[:, 2:3])
        r[:, first] = volume * (g[:, first] - 1.0)
    elif kind == "euclidean":
        first_terms = LogTerms(*(getattr(terms, f.name)[:, first] for f in fields(LogTerms)))
        r[:, first], euclidean_terms = _euclidean_distance(first_terms, inv_sqrt_g[:, first], e1)
    r_out = r if weight is None else r * weight
    if not jacobian:
        return r_out, None
    # d log G / d l_j = e1 d log F / d l_j with l_j = log(|p_j| / a_j); d log G / d e1, d e2.
    dlogg_de1 = terms.log_f - terms.alpha * (e2 / e1) * terms.log_s - (1 - terms.alpha) * terms.log_w
    dlogg_de2 = terms.alpha * (terms.log_s - terms.beta * terms.log_u - (1 - terms.beta) * terms.log_v)
    # Parameters first, rows last, and one coordinate at a time: every write is a contiguous
    # row, and numpy multiplies (S, k) arrays several times faster than it broadcasts an
    # (S, k, 1) factor over (S, k, 3).
    jac = np.empty((r.shape[0], _N_PARAMS, r.shape[1]))
    dr_dp = np.empty((p.shape[0], 3, p.shape[1]))
    # Rows measured by eq. 3.3 or radially are functions of log G (and |p|); Euclidean rows
    # get their own derivatives below.
    by_log_g = slice(n_first, None) if kind == "euclidean" else slice(None)
    # dr / d log G: of the radial distance, then of eq. 3.3's rows.
    outer = 0.5 * norm[:, by_log_g] * inv_sqrt_g[:, by_log_g] if any_radial else np.empty(g[:, by_log_g].shape)
    if kind == "algebraic":
        outer[:, first] = volume * g[:, first]
    dr_dlogf = outer * e1
    for j in range(3):
        dr_dl = dr_dlogf * terms.dlogf_dl[:, by_log_g, j]
        np.divide(dr_dl, terms.p_safe[:, by_log_g, j], out=dr_dp[:, j, by_log_g])
        np.divide(dr_dl, -scale[..., j], out=jac[:, j, by_log_g])
    np.multiply(outer, dlogg_de1[:, by_log_g], out=jac[:, 3, by_log_g])
    np.multiply(outer, dlogg_de2[:, by_log_g], out=jac[:, 4, by_log_g])
    if any_radial:
        # The radial distance's |p| moves with the point too; the rotation columns below
        # cancel that part, as they should (rotations about the centre keep |p|).
        along = (1.0 - inv_sqrt_g[:, radial]) / np.maximum(norm[:, radial], 1e-300)
        for j in range(3):
            dr_dp[:, j, radial] += along * p[:, radial, j]
    if kind == "algebraic":
        half_r = 0.5 * r[:, first]
        for j in range(3):
            jac[:, j, first] += half_r / scale[..., j]  # the sqrt(a1 a2 a3) factor
    elif kind == "euclidean":
        dr_dp[:, :, first] = _euclidean_jacobian(
            first_terms, euclidean_terms, r[:, first], inv_sqrt_g[:, first], e1[..., None] * terms.dlogf_dl[:, first],
            dlogg_de1[:, first], dlogg_de2[:, first], scale, e1, e2, jac[:, :, first],
        ).transpose(0, 2, 1)
    if weight is not None:
        weight = np.broadcast_to(weight, r.shape)[:, None, :]
        jac[:, 0:5] *= weight
        dr_dp *= weight
    np.negative(states.rot @ dr_dp, out=jac[:, 5:8])
    # d/dw of p_obj under R <- R exp([w]x) is [p]x, so dr/dw = dr/dp x p.
    jac[:, 8] = dr_dp[:, 1] * p[..., 2] - dr_dp[:, 2] * p[..., 1]
    jac[:, 9] = dr_dp[:, 2] * p[..., 0] - dr_dp[:, 0] * p[..., 2]
    jac[:, 10] = dr_dp[:, 0] * p[..., 1] - dr_dp[:, 1] * p[..., 0]
    return r_out, jac


def _euclidean_distance(
    terms: LogTerms, inv_sqrt_g: NDArray[np.float64], e1: NDArray[np.float64]
) -> tuple[NDArray[np.float64], tuple[NDArray[np.float64], ...]]:
    """``r = A / B`` with ``A = (2 / e1)(1 - G^-1/2)`` and ``B = |grad_p log F|``; also
    ``(A, B, grad_p log F)`` for the Jacobian.

    ``grad_p log F = D / p`` component-wise, ``D = d log F / d l``, and ``p . grad_p log F =
    2 / e1``, so ``A / B`` is the radial distance ``|p| (1 - G^-1/2)`` times the cosine between
    ``p`` and the normal.
    """
    grad = terms.gradient
    big_b = np.sqrt(np.einsum("...j,...j->...", grad, grad))
    big_a = (2.0 / e1) * (1.0 - inv_sqrt_g)
    return big_a / big_b, (big_a, big_b, grad)


def _euclidean_jacobian(
    terms: LogTerms,
    euclidean_terms: tuple[NDArray[np.float64], ...],
    r: NDArray[np.float64],
    inv_sqrt_g: NDArray[np.float64],
    dlogg_dl: NDArray[np.float64],
    dlogg_de1: NDArray[np.float64],
    dlogg_de2: NDArray[np.float64],
    scale: NDArray[np.float64],
    e1: NDArray[np.float64],
    e2: NDArray[np.float64],
    jac: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Fill the shape parameters' rows (0-4) of ``jac`` (S, 11, k) for ``r = A / B`` and
    return ``dr / dp`` (S, k, 3).

    ``dr = (dA - r dB) / B``. ``B``'s derivatives need those of ``D = (2 / e1) (alpha beta,
    alpha (1 - beta), 1 - alpha)``, through the mixing weights: ``d alpha = alpha (1 - alpha) dX``
    with ``X = (e2 / e1) log s - log w``, and ``d beta = beta (1 - beta) dY`` with
    ``Y = log u - log v``.
    """
    big_a, big_b, grad = euclidean_terms
    p, alpha, beta, D = terms.p_safe, terms.alpha, terms.beta, terms.dlogf_dl
    two_e1 = 2.0 / e1
    a_var, b_var = alpha * (1 - alpha), beta * (1 - beta)
    # With respect to l = log(|p| / a): dX/dl = (2 / e1) (beta, 1 - beta, -1), dY/dl = (2 / e2) (1, -1, 0).
    mix = np.stack([beta, 1 - beta, -np.ones_like(beta)], axis=-1)
    dalpha_dl = (a_var * two_e1)[..., None] * mix
    dbeta_dl = b_var * (2.0 / e2)  # times (1, -1, 0)
    dalpha_de1 = a_var * (terms.log_w - (e2 / e1) * terms.log_s) / e1
    dlogs_de2 = -(beta * terms.log_u + (1 - beta) * terms.log_v) / e2
    dalpha_de2 = a_var * (terms.log_s / e1 + (e2 / e1) * dlogs_de2)
    dbeta_de2 = -b_var * (terms.log_u - terms.log_v) / e2
    # dB = sum_j q_j dD_j + (explicit 1/p terms), with q_j = grad_j / (B p_j).
    q = grad / (big_b[..., None] * p)
    # sum_j q_j dD_j / dl_k, with D_x = (2/e1) alpha beta, D_y = (2/e1) alpha (1 - beta), D_z = (2/e1)(1 - alpha).
    q_alpha = two_e1 * (q[..., 0] * beta + q[..., 1] * (1 - beta) - q[..., 2])  # coefficient of d alpha
    q_beta = two_e1 * alpha * (q[..., 0] - q[..., 1])  # coefficient of d beta
    dB_dl = q_alpha[..., None] * dalpha_dl
    dB_dl[..., 0] += q_beta * dbeta_dl
    dB_dl[..., 1] -= q_beta * dbeta_dl
    dB_dp = dB_dl / p - q * D / p
    dB_de1 = -np.einsum("...j,...j->...", q, D) / e1 + q_alpha * dalpha_de1
    dB_de2 = q_alpha * dalpha_de2 + q_beta * dbeta_de2
    # dA = (1 / e1) G^-1/2 d log G - (A / e1) de1.
    da_coef = inv_sqrt_g / e1
    inv_b = 1.0 / big_b
    dr_dl = (da_coef * inv_b)[..., None] * dlogg_dl - (r * inv_b)[..., None] * dB_dl
    jac[:, 0:3] = (-dr_dl / scale).transpose(0, 2, 1)
    jac[:, 3] = (da_coef * dlogg_de1 - big_a / e1 - r * dB_de1) * inv_b
    jac[:, 4] = (da_coef * dlogg_de2 - r * dB_de2) * inv_b
    return (da_coef[..., None] * dlogg_dl / p - r[..., None] * dB_dp) * inv_b[..., None]


def _support_gap(
    states: _States, plane: tuple[NDArray[np.float64], float], *, jacobian: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """(S,) height of each model's lowest point above the plane, metres, and, optionally, its
    (S, 11) Jacobian.

    The lowest point comes from the support function of the superellipsoid, the dual norm with
    exponents ``2 / (2 - e)``: ``h(v) = ((|a1 v1|^q2 + |a2 v2|^q2)^(q1/q2) + |a3 v3|^q1)^(1/q1)``,
    so the gap is ``n . t + offset - h(R^T n)``.
    """
    normal, offset = plane
    v = normal @ states.rot  # R^T n, one row per state
    v_safe = np.where(np.abs(v) < 1e-12, 1e-12, v)
    log_x = np.log(states.scale * np.abs(v_safe))
    e = np.minimum(states.exps, _DUAL_EXPONENT_MAX)
    q = 2.0 / (2.0 - e)
    q1, q2 = q[:, 0], q[:, 1]
    log_xy = np.logaddexp(q2 * log_x[:, 0], q2 * log_x[:, 1]) / q2
    log_h = np.logaddexp(q1 * log_xy, q1 * log_x[:, 2]) / q1
    h = np.exp(log_h)
    gap = states.t @ normal + offset - h
    if not jacobian:
        return gap, None
    share_xy = np.exp(q1 * (log_xy - log_h))  # A: weight of the section term
    share_x = np.exp(q2 * (log_x[:, 0] - log_xy))  # B: weight of x within the section
    jac = np.empty((states.size, _N_PARAMS))
    # d log h / d log x: (A B, A (1 - B), 1 - A); the scale columns take -h times it over a.
    dlogh_dlogx = jac[:, 0:3]
    dlogh_dlogx[:, 0] = share_xy * share_x
    dlogh_dlogx[:, 1] = share_xy - dlogh_dlogx[:, 0]
    dlogh_dlogx[:, 2] = 1.0 - share_xy
    # v = R^T n moves as v x w under R <- R exp([w]x), so dh/dw = grad_v h x v.
    grad_v = h[:, None] * dlogh_dlogx / v_safe
    jac[:, 8:11] = _cross(v, grad_v)
    jac[:, 0:3] *= -h[:, None] / states.scale
    dlogh_dq1 = (share_xy * log_xy + (1 - share_xy) * log_x[:, 2] - log_h) / q1
    dlogxy_dq2 = (share_x * log_x[:, 0] + (1 - share_x) * log_x[:, 1] - log_xy) / q2
    # dq/de = 2 / (2 - e)^2 = q^2 / 2, zero where the exponent is clamped.
    dq_de = 0.5 * q * q * (states.exps < _DUAL_EXPONENT_MAX)
    jac[:, 3] = -h * dlogh_dq1 * dq_de[:, 0]
    jac[:, 4] = -h * share_xy * dlogxy_dq2 * dq_de[:, 1]
    jac[:, 5:8] = normal
    return gap, jac


def _levenberg_marquardt(
    states: _States, problem: _Problem, max_iterations: int, rtol: float, extent: float,
    damping: NDArray[np.float64] | None = None,
) -> tuple[_States, NDArray[np.float64], int, NDArray[np.float64]]:
    """Batched, box-projected LM with Marquardt's diagonal scaling.

    Returns the states, their costs, the iterations run (summed over the states) and the final
    damping, from which a follow-up run on a similar problem can start (``damping``).

    Each state stops on its own (relative cost change or step below ``rtol``); the ones still
    running are the only ones evaluated.
    """
    max_scale = _DAMPING.max_scale_extents * extent
    states = states.take(np.arange(states.size))  # a private copy, updated in place
    r, jac = _residuals(states, problem, jacobian=True)
    cost = np.einsum("sn,sn->s", r, r)
    jtj, jtr = _normal_equations(jac, r)
    damping = np.full(states.size, _DAMPING.initial) if damping is None else damping.copy()
    grow = np.full(states.size, _DAMPING.grow)
    active = np.arange(states.size)
    eye = np.eye(_N_PARAMS)
    # Parameter magnitudes that make a step "small": metres for lengths, 1 for exponents and radians.
    typical = np.concatenate([np.full(3, extent), np.ones(2), np.full(3, extent), np.ones(3)])
    low = np.array([LIMITS.scale_min_m] * 3 + [LIMITS.exponent_min] * 2)  # of the semi-axes and exponents
    high = np.array([max_scale] * 3 + [LIMITS.exponent_max] * 2)
    state_iterations = 0
    sub, sub_size = problem, states.size
    for iteration in range(max_iterations):
        state_iterations += active.size
        last = iteration == max_iterations - 1  # its Jacobian would never be used
        jtj_a, jtr_a = jtj[active], jtr[active]
        diag = np.einsum("sii->si", jtj_a)
        lhs = jtj_a + (damping[active, None] * np.maximum(diag, _DAMPING.diagonal_floor))[:, :, None] * eye
        # A parameter held on its bound takes no step: left in, its clipped step makes the
        # linear model promise a reduction the clipped state cannot give, and the damping
        # would grow step after step (an exponent at 0.1 for a box, say).
        current = states if active.size == states.size else states.take(active)
        blocked = current.blocked(-jtr_a, low, high)
        if blocked is not None:
            free = ~blocked
            lhs = lhs * (free[:, :, None] & free[:, None, :]) + blocked[:, :, None] * eye
            jtr_a = jtr_a * free
        step = -np.linalg.solve(lhs, jtr_a[..., None])[..., 0]
        # The cost reduction the linearised model predicts: -(2 h.J^T r + h.J^T J h).
        predicted = -(2.0 * np.einsum("si,si->s", step, jtr_a) + np.einsum("si,sij,sj->s", step, jtj_a, step))
        if active.size != sub_size:  # the active set only shrinks
            sub, sub_size = problem.take(active), active.size
        trial = current.stepped(step, max_scale)
        r_new, jac_new = _residuals(trial, sub, jacobian=not last)
        cost_new = np.einsum("sn,sn->s", r_new, r_new)
        better = cost_new < cost[active]
        small_step = np.max(np.abs(step) / typical, axis=1) < rtol
        converged = better & ((cost[active] - cost_new <= rtol * cost[active]) | small_step)
        gain = (cost[active] - cost_new) / np.maximum(predicted, 1e-300)
        accepted, rejected = active[better], active[~better]
        states.put(accepted, trial.take(np.flatnonzero(better)))
        cost[accepted] = cost_new[better]
        if not last:
            jtj[accepted], jtr[accepted] = _normal_equations(jac_new[better], r_new[better])
        factor = np.maximum(1.0 / _DAMPING.shrink, 1.0 - (2.0 * np.minimum(gain[better], 1.0) - 1.0) ** 3)
        damping[accepted] = np.maximum(damping[accepted] * factor, _DAMPING.smallest)
        grow[accepted] = _DAMPING.grow
        damping[rejected] *= grow[rejected]
        grow[rejected] *= 2.0
        active = active[~(converged | (damping[active] > _DAMPING.giving_up))]
        if active.size == 0:
            break
    return states, cost, state_iterations, damping


def _normal_equations(
    jac: NDArray[np.float64], r: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``J^T J`` (S, 11, 11) and ``J^T r`` (S, 11) from a Jacobian stored parameters first, (S, 11, k)."""
    return jac @ jac.transpose(0, 2, 1), (jac @ r[..., None])[..., 0]


# ---------------------------------------------------------------------------------- starts
def _initial_states(
    points: NDArray[np.float64], viewpoint: NDArray[np.float64] | None, extent: float, opts: FitOptions
) -> _States:
    """Starts: each principal axis as z, twisted 0 or 45 degrees about it, round and boxy exponents.

    With a viewpoint the visible points are one side of the object, so the centre is pushed
    behind them and the axes are taken from the cloud completed by point symmetry about it.
    """
    centre = points.mean(axis=0)
    if viewpoint is not None:
        view = centre - viewpoint
        view /= np.linalg.norm(view)
        depth = (points - centre) @ view
        centre = centre + view * 0.5 * (depth.max() - depth.min())
        completed = np.concatenate([points, 2 * centre - points])
    else:
        completed = points
    centred = completed - centre
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axes = vt.T  # columns: principal directions, largest spread first
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    twists = Rotation.from_euler("z", np.reshape(opts.twists_deg, (-1, 1)), degrees=True).as_matrix()
    rotations = []
    for z_col in range(3):
        x_col, y_col = [c for c in range(3) if c != z_col]
        base = axes[:, [x_col, y_col, z_col]]
        if np.linalg.det(base) < 0:
            base[:, 0] *= -1
        rotations.extend(base @ twists)
    rot = np.array(rotations)
    scales = np.maximum(np.percentile(np.abs(centred @ rot), 98, axis=1), 1e-3 * extent)
    n = rot.shape[0]
    exponent_starts = np.array(opts.exponent_starts, dtype=np.float64)
    reps = exponent_starts.shape[0]
    return _States(
        scale=np.repeat(scales, reps, axis=0),
        exps=np.tile(exponent_starts, (n, 1)),
        t=np.tile(centre, (n * reps, 1)),
        rot=np.repeat(rot, reps, axis=0),
    )


def _free_space_points(
    points: NDArray[np.float64],
    viewpoint: NDArray[np.float64] | None,
    plane: tuple[NDArray[np.float64], float] | None,
    extent: float,
    opts: FitOptions,
    *,
    front_of: NDArray[np.float64] | None = None,
    hull: bool = True,
) -> NDArray[np.float64]:
    """(m, 3) points known to be empty space, which the model must not contain.

    With a viewpoint: rays just beside the silhouette of ``points`` and, for ``front_of``,
    the space just in front of each point. Without one (and with ``hull``) the cloud is taken
    as complete, so nothing lies outside its convex hull; the hull of a subsample would cut
    corners off the object. With a support plane: just below the plane.
    """
    pieces = [np.empty((0, 3))]
    if viewpoint is not None:
        pieces.append(_silhouette_points(points, viewpoint, opts.silhouette_offset * extent, opts))
        if front_of is not None:
            rays = front_of - viewpoint
            rays /= np.linalg.norm(rays, axis=1, keepdims=True)
            pieces.append(front_of - opts.free_space_offset * extent * rays)
    elif hull:
        pieces.append(_beyond_hull_points(points, opts.silhouette_offset * extent))
    if plane is not None:
        normal, offset = plane
        below = points - ((points @ normal + offset)[:, None] + opts.free_space_offset * extent) * normal
        pieces.append(below)
    return np.concatenate(pieces)


def _beyond_hull_points(points: NDArray[np.float64], offset_m: float) -> NDArray[np.float64]:
    """Facet centres and vertices of the cloud's convex hull, pushed ``offset_m`` outwards."""
    try:
        hull = ConvexHull(points)
    except QhullError:
        return np.empty((0, 3))
    normals = hull.equations[:, :3]
    centres = points[hull.simplices].mean(axis=1) + offset_m * normals
    vertex_normals = np.zeros((points.shape[0], 3))
    np.add.at(vertex_normals, hull.simplices.ravel(), np.repeat(normals, 3, axis=0))
    vertex_normals = vertex_normals[hull.vertices]
    vertex_normals /= np.linalg.norm(vertex_normals, axis=1, keepdims=True)
    return np.concatenate([centres, points[hull.vertices] + offset_m * vertex_normals])


def _silhouette_points(
    points: NDArray[np.float64], viewpoint: NDArray[np.float64], offset_m: float, opts: FitOptions
) -> NDArray[np.float64]:
    """Points on rays just outside the silhouette, at depths spanning the object and beyond.

    The silhouette is the convex hull of the cloud's central projection, so the rays miss
    every observed point; had the object been there, the camera would have seen it.
    """
    centre = points.mean(axis=0)
    view = centre - viewpoint
    dist_c = float(np.linalg.norm(view))
    view /= dist_c
    least_aligned = np.eye(3)[int(np.argmin(np.abs(view)))]
    u = np.cross(view, least_aligned)
    u /= np.linalg.norm(u)
    v = np.cross(view, u)
    rel = points - viewpoint
    depth = rel @ view
    # Central projection onto the plane through the centroid, facing the camera.
    plane_xy = np.column_stack([rel @ u, rel @ v]) * (dist_c / depth)[:, None]
    try:
        hull = ConvexHull(plane_xy)
    except QhullError:
        return np.empty((0, 3))
    ring = _resample_closed(plane_xy[hull.vertices], opts.silhouette_points)
    outward = ring - plane_xy[hull.vertices].mean(axis=0)
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    ring = ring + offset_m * outward
    span = float(depth.max() - depth.min())
    depths = np.linspace(depth.min(), depth.max() + 2.0 * span, opts.silhouette_layers)
    # Ray through each ring point, scaled so that depth along ``view`` grows by 1 per unit.
    directions = (dist_c * view + ring[:, 0:1] * u + ring[:, 1:2] * v) / dist_c
    return (viewpoint + directions[None, :, :] * depths[:, None, None]).reshape(-1, 3)


def _resample_closed(polygon: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """``n`` points at equal arc length along a closed polygon (k, 2)."""
    closed = np.concatenate([polygon, polygon[:1]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    at = np.linspace(0.0, arc[-1], n, endpoint=False)
    return np.column_stack([np.interp(at, arc, closed[:, 0]), np.interp(at, arc, closed[:, 1])])


# ---------------------------------------------------------------------------------- utilities
def _dense_points(points: NDArray[np.float64], opts: FitOptions) -> NDArray[np.bool_]:
    """(n,) bool: points whose k-th neighbour is not much farther than is typical."""
    k = min(opts.density_neighbours, points.shape[0] - 1)
    knn, _ = cKDTree(points).query(points, k=k + 1)
    kth = knn[:, -1]
    dense = kth <= opts.density_ratio * np.median(kth)
    return dense if dense.sum() >= opts.min_points else np.ones(points.shape[0], dtype=bool)


def _distances(states: _States, points: NDArray[np.float64], kind: str = "radial") -> NDArray[np.float64]:
    """(S, n) signed distances, metres, of the points to each state's surface (``kind`` as in
    :func:`_distance_rows`: ``"radial"`` or ``"euclidean"``)."""
    p = _object_points(states, points)
    terms = log_terms(p, states.scale[:, None, :], states.exps[:, None, :])
    return _distance_rows(states, p, terms, kind, points.shape[0], jacobian=False)[0]


@dataclass(frozen=True)
class _EMResult:
    """What :func:`_em_fit` found, per state: LM cost, noise sigma (metres or eq. 3.3 units),
    score, the LM iterations summed over the states and the final LM damping. The score is
    the mixture log-likelihood of the distances minus the free-space violations in the same
    units, so starts with different weights compare fairly."""

    states: _States
    cost: NDArray[np.float64]
    sigma: NDArray[np.float64] | None
    score: NDArray[np.float64] | None
    iterations: int
    damping: NDArray[np.float64]


def _em_fit(
    states: _States,
    points: NDArray[np.float64],
    free_space: NDArray[np.float64],
    rounds: int,
    iterations: int,
    euclidean: bool,
    extent: float,
    opts: FitOptions,
    *,
    initial_weights: NDArray[np.float64] | None = None,
    plane: tuple[NDArray[np.float64], float] | None = None,
    seen_from: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    damping: NDArray[np.float64] | None = None,
    scored: bool = True,
) -> _EMResult:
    """Inlier/outlier EM around the batched LM, which starts from ``damping`` if given; each
    round's LM starts from the damping the previous one ended with. Without ``scored`` the
    final noise model and score are skipped (left None)."""
    sigma_floor = opts.sigma_floor * extent
    outlier_density = 1.0 / (2.0 * extent)  # distances of outliers spread over the extent
    if seen_from is not None:
        observed, viewpoint = seen_from
        tree = cKDTree(observed)
        spacing = float(np.median(tree.query(observed, k=2)[0][:, 1]))
    kind = "euclidean" if euclidean else "radial"
    distance = sigma = None  # measured when first needed
    outlier_share = np.full(states.size, opts.outlier_prior)
    iters_total = 0
    cost = np.zeros(states.size)
    previous = None
    for round_i in range(rounds):
        visibility_round = seen_from is not None and round_i == rounds - 1
        if round_i == 0 and initial_weights is not None:
            weights = np.broadcast_to(initial_weights, (states.size, points.shape[0]))
        else:
            distance = _distances(states, points, kind) if distance is None else distance
            weights, sigma, outlier_share = _noise_model(distance, sigma, outlier_share, outlier_density, sigma_floor, opts)
            # Converged: the weights barely moved, so this round's LM would start at its optimum
            # (unless the visibility residuals join in now).
            if previous is not None and not visibility_round and np.all(
                    np.abs(weights - previous).sum(axis=1) <= opts.em_tolerance * previous.sum(axis=1)):
                break
        previous = weights
        # Only free-space points near a model can be violated within one round.
        near = _free_space_near(states, free_space, opts.free_space_margin)
        to_data_units = _metres_to_residual_units(states, euclidean)
        seen = None
        # The visibility check joins in the last round, once the model is close.
        if visibility_round:
            if sigma is None:
                sigma = _robust_sigma(_distances(states, points, kind), sigma_floor)
            seen = _Seen.build(
                states, tree, observed, viewpoint,
                opts.visibility_weight * to_data_units * np.sqrt(points.shape[0] / _ETA.size),
                opts.visibility_spacings * spacing + opts.inlier_sigmas * sigma,
            )
        problem = _Problem(
            points, weights, free_space[near], opts.free_space_weight * to_data_units, euclidean,
            plane, opts.support_weight * np.sqrt(points.shape[0]) * to_data_units, seen,
        )
        states, cost, iters, damping = _levenberg_marquardt(
            states, problem, iterations, opts.relative_tolerance, extent, damping
        )
        iters_total += iters
        distance = None  # the states moved
    if not scored:
        return _EMResult(states, cost, None, None, iters_total, damping)
    distance = _distances(states, points, kind) if distance is None else distance  # kept if the EM stopped early
    _, sigma, outlier_share = _noise_model(distance, sigma, outlier_share, outlier_density, sigma_floor, opts)
    log_inlier = np.log1p(-outlier_share[:, None]) - 0.5 * (distance / sigma[:, None]) ** 2 - np.log(
        np.sqrt(2 * np.pi) * sigma[:, None]
    )
    with np.errstate(divide="ignore"):  # an outlier share of 0 means no outlier class
        log_outlier = np.log(outlier_share[:, None] * outlier_density)
    score = np.logaddexp(log_inlier, log_outlier).sum(axis=1)
    if free_space.shape[0]:
        inside = np.minimum(_distances(states, free_space), 0.0)
        score -= 0.5 * opts.free_space_weight * np.sum((inside / sigma[:, None]) ** 2, axis=1)
    return _EMResult(states, cost, sigma, score, iters_total, damping)


def _noise_model(
    distance: NDArray[np.float64],
    sigma: NDArray[np.float64] | None,
    outlier_share: NDArray[np.float64],
    outlier_density: float,
    sigma_floor: float,
    opts: FitOptions,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """EM on the noise model alone, shapes held fixed: inlier weights, sigma, outlier share.

    Cheap (no model evaluation), so it runs to convergence before each LM round; one step per
    round would leave sigma shrinking slowly from its rough start, which is the robust
    sigma of the distances when ``sigma`` is None.
    """
    sigma = _robust_sigma(distance, sigma_floor) if sigma is None else sigma
    weights = np.ones_like(distance)
    for _ in range(opts.noise_iterations):
        weights = _inlier_probability(distance, sigma, outlier_share, outlier_density)
        updated = np.maximum(
            np.sqrt(np.einsum("sn,sn->s", weights, distance**2) / np.maximum(weights.sum(axis=1), 1e-12)),
            sigma_floor,
        )
        if opts.outlier_prior > 0:
            outlier_share = np.clip(1.0 - weights.mean(axis=1), 0.01, 0.5)
        converged = np.all(np.abs(updated - sigma) <= 1e-3 * sigma)
        sigma = updated
        if converged:
            break
    return _inlier_probability(distance, sigma, outlier_share, outlier_density), sigma, outlier_share


def _robust_sigma(distance: NDArray[np.float64], sigma_floor: float) -> NDArray[np.float64]:
    """(S,) sigma of (S, n) distances from their median absolute value (Gaussian-consistent)."""
    return np.maximum(1.4826 * np.median(np.abs(distance), axis=1), sigma_floor)


def _metres_to_residual_units(states: _States, euclidean: bool) -> NDArray[np.float64]:
    """(S,) factor that puts a violation in metres on the data residuals' scale.

    Near the surface eq. 3.3 is ``sqrt(a1 a2 a3) * 2 d / a`` for a point ``d`` outside a
    surface at radius ``a``; the factor is frozen for the round.
    """
    if euclidean:
        return np.ones(states.size)
    return 2.0 * np.sqrt(np.prod(states.scale, axis=1)) / states.scale.mean(axis=1)


def _free_space_near(states: _States, free_space: NDArray[np.float64], margin: float) -> NDArray[np.bool_]:
    """(m,) bool: free-space points with ``F^e1 < margin`` for at least one state."""
    if free_space.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    log_f = log_inside_outside(_object_points(states, free_space), states.scale[:, None, :], states.exps[:, None, :])
    return np.any(states.exps[:, None, 0] * log_f < np.log(margin), axis=0)


def _inlier_probability(
    distance: NDArray[np.float64], sigma: NDArray[np.float64], outlier_share: NDArray[np.float64], outlier_density: float
) -> NDArray[np.float64]:
    if not np.any(outlier_share > 0):
        return np.ones_like(distance)
    z = distance / sigma[:, None]
    inlier = (1 - outlier_share[:, None]) * np.exp(-0.5 * z**2) / (np.sqrt(2 * np.pi) * sigma[:, None])
    return inlier / (inlier + outlier_share[:, None] * outlier_density)


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cross product over the last axis; ``np.cross`` costs several times more on small arrays."""
    return np.stack(
        [a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
         a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]],
        axis=-1,
    )


def _subset(n: int, budget: int, rng: np.random.Generator) -> NDArray[np.int64]:
    if n <= budget:
        return np.arange(n)
    return np.sort(rng.choice(n, size=budget, replace=False))


def _optional_vector(value: ArrayLike | None, name: str) -> NDArray[np.float64] | None:
    if value is None:
        return None
    vec = np.asarray(value, dtype=np.float64).reshape(-1)
    if vec.size != 3 or not np.all(np.isfinite(vec)):
        raise InputError(f"expected {name} as 3 finite numbers (metres), got {np.asarray(value).tolist()}")
    return vec


def _optional_plane(plane: tuple[ArrayLike, float] | None) -> tuple[NDArray[np.float64], float] | None:
    if plane is None:
        return None
    try:
        normal_raw, offset_raw = plane
        offset = float(offset_raw)
    except (TypeError, ValueError):
        raise InputError(f"expected support_plane as (normal, offset_m), got {plane!r}") from None
    normal = _optional_vector(normal_raw, "support_plane normal")
    length = float(np.linalg.norm(normal))
    if length == 0.0 or not np.isfinite(offset):
        raise InputError(f"expected a non-zero plane normal and a finite offset, got {plane!r}")
    return normal / length, offset / length
