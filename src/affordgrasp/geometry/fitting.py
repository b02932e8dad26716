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

**Warm starts.** The next frame of a tracked object starts from the last model alone
(``fit(warm_start=...)``): no starts to screen, a few hundred points, one short EM round.

This module holds the public estimator; the batched state is in ``_states``, the residuals
and Jacobians in ``_residuals``, the solver in ``_lm``, the starts and free-space points in
``_starts`` and the EM rounds in ``_em``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.errors import FitError, InputError, UnitsError
from affordgrasp.geometry._em import EMResult, em_fit
from affordgrasp.geometry._residuals import distances
from affordgrasp.geometry._starts import dense_points, free_space_points, initial_states
from affordgrasp.geometry._states import States
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp._checks import MAX_EXTENT_M, check_cloud

__all__ = ["FitOptions", "SuperquadricFit", "SuperquadricFitter", "fit_superquadric"]

logger = logging.getLogger(__name__)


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
    warm_points, warm_rounds, warm_iterations
        A fit warm-started from an earlier model (``SuperquadricFitter.fit(warm_start=...)``,
        the next frame of the same object): the most points it uses, its EM rounds and the LM
        iteration cap of each. There are no starts to screen and the model is already close,
        so a few hundred points suffice; a second round (its weights from the first round's
        noise model, the visibility check joining in) matters more than longer rounds (on a
        rendered 40-frame sequence of the built-in cereal box, median IoU with a cold fit of
        the frame 0.944 with 2 rounds of 5 iterations on 400 points, against 0.906 with one of
        8 on 600, and 0.906 with one of 20).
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
    warm_points: int = 400
    warm_rounds: int = 2
    warm_iterations: int = 5
    max_extent_m: float = MAX_EXTENT_M

    def __post_init__(self) -> None:
        if self.refine_distance not in ("auto", "algebraic", "euclidean"):
            raise InputError(
                f"expected refine_distance 'auto', 'algebraic' or 'euclidean', got {self.refine_distance!r}"
            )
        for name in ("screen_points", "fit_points", "refine_starts", "min_points", "free_space_budget", "warm_points"):
            if getattr(self, name) < 1:
                raise InputError(f"expected {name} >= 1, got {getattr(self, name)}")
        for name in ("screen_iterations", "max_iterations", "em_rounds", "noise_iterations", "silhouette_points",
                     "silhouette_layers", "warm_rounds", "warm_iterations"):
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
        support_plane: SupportPlane | None = None,
        warm_start: Superquadric | None = None,
    ) -> SuperquadricFitter:
        """Fit to ``points_m``; the result is ``self.superquadric_``.

        Parameters
        ----------
        points_m
            (n, 3) float, metres, any frame (the cloud frame).
        viewpoint_m
            (3,) camera centre in the cloud frame, or None for a complete (fused) cloud.
        support_plane
            The :class:`~affordgrasp.geometry.plane.SupportPlane` the object rests on, in the
            cloud frame (its normal points towards the object), or None.
        warm_start
            A model of the same object in the same frame, close to this cloud's (the previous
            frame's fit): it is the only start, refined by ``warm_rounds`` EM rounds of at most
            ``warm_iterations`` LM iterations, with no screening. Whether it still fits is the
            caller's to judge (``residual_m``, ``inliers``).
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
                    f"of the camera), got a viewpoint {distance:.3g} m from the centroid with points beside or behind it; "
                    "for a cloud in a table or robot base frame, give the camera centre in the cloud's frame "
                    "(--viewpoint X,Y,Z; viewpoint in Python); for a cloud fused from several views that covers "
                    "the whole object, give --complete (complete=True)"
                )
        if support_plane is not None and not isinstance(support_plane, SupportPlane):
            raise InputError(f"expected support_plane as a SupportPlane or None, got {support_plane!r}")
        if warm_start is not None and not isinstance(warm_start, Superquadric):
            raise InputError(f"expected warm_start as a Superquadric or None, got {type(warm_start).__name__}")
        rng = self.rng if self.rng is not None else np.random.default_rng(0)

        fit_idx = _subset(points.shape[0], opts.fit_points if warm_start is None else opts.warm_points, rng)
        data = points[fit_idx]
        euclidean = opts.refine_distance == "euclidean" or (opts.refine_distance == "auto" and viewpoint is None)
        if warm_start is not None:
            refined = self._warm(warm_start, data, viewpoint, support_plane, extent, euclidean, rng)
            return self._finish(refined, points, euclidean, refined.iterations, start_time)
        # Surface points crowd on a 2-D sheet, outliers scatter through the volume: their
        # neighbour distances tell them apart before any model exists.
        dense = dense_points(data, opts)
        starts = initial_states(data[dense], viewpoint, extent, opts)

        # Screen every start on a subsample of the dense points. Free space in front of the
        # observed points waits for the refinement: in front of an outlier is not free, so
        # only points believed to be inliers give it.
        screen = data[dense][_subset(int(dense.sum()), opts.screen_points, rng)]
        constraints = free_space_points(screen, viewpoint, support_plane, extent, opts, hull=False)
        constraints = constraints[_subset(constraints.shape[0], opts.screen_points, rng)]
        ones = np.ones(screen.shape[0])
        # Successive halving: every start gets half the iterations, the better half the rest.
        half = opts.screen_iterations // 2
        first = em_fit(starts, screen, constraints, 1, half, False, extent, opts, initial_weights=ones,
                       plane=support_plane, scored=False)
        better_half = np.argsort(first.cost)[: max(opts.refine_starts, (starts.size + 1) // 2)]
        screened = em_fit(
            first.states.take(better_half), screen, constraints, 1, opts.screen_iterations - half, False, extent,
            opts, initial_weights=ones, plane=support_plane, damping=first.damping[better_half],
        )
        starts, sigma, score = screened.states, screened.sigma, screened.score
        total_iters = first.iterations + screened.iterations

        # Refine the most promising starts together on all points; keep the best. Free space
        # now comes from the points the best screened start explains.
        top = np.argsort(-score)[: opts.refine_starts]
        distance = distances(starts.take(top[0]), data)[0]
        sure = np.abs(distance) <= opts.inlier_sigmas * sigma[top[0]]
        if sure.sum() < opts.min_points:
            sure = dense
        front = None if viewpoint is None else data[sure][_subset(int(sure.sum()), opts.free_space_budget, rng)]
        constraints = free_space_points(data[sure], viewpoint, support_plane, extent, opts, front_of=front)
        constraints = constraints[_subset(constraints.shape[0], 2 * opts.free_space_budget, rng)]
        refined = em_fit(
            starts.take(top), data, constraints, opts.em_rounds, opts.max_iterations,
            euclidean, extent, opts, initial_weights=dense.astype(np.float64), plane=support_plane,
            seen_from=None if viewpoint is None or opts.visibility_weight == 0 else (data[sure], viewpoint),
            # The screen's damping suits the refinement if both measure eq. 3.3.
            damping=None if euclidean else screened.damping[top],
        )
        return self._finish(refined, points, euclidean, total_iters + refined.iterations, start_time)

    def _warm(
        self, warm_start: Superquadric, data: NDArray[np.float64], viewpoint: NDArray[np.float64] | None,
        support_plane: SupportPlane | None, extent: float, euclidean: bool, rng: np.random.Generator,
    ) -> EMResult:
        """One start, the earlier model, refined on ``data`` as the cold fit refines its best start."""
        opts = self.options
        states = States(
            scale=np.asarray(warm_start.scale, dtype=np.float64).reshape(1, 3).copy(),
            exps=np.asarray(warm_start.exponents, dtype=np.float64).reshape(1, 2).copy(),
            t=np.asarray(warm_start.translation, dtype=np.float64).reshape(1, 3).copy(),
            rot=np.asarray(warm_start.rotation, dtype=np.float64).reshape(1, 3, 3).copy(),
        )
        # The points the earlier model already explains give the free space, as the screened
        # start's do in a cold fit (in front of an outlier is not free).
        distance = distances(states, data)[0]
        sigma = max(1.4826 * float(np.median(np.abs(distance))), opts.sigma_floor * extent)
        sure = np.abs(distance) <= opts.inlier_sigmas * sigma
        if sure.sum() < opts.min_points:
            sure = np.ones(data.shape[0], dtype=bool)
        budget = max(1, opts.free_space_budget * data.shape[0] // opts.fit_points)  # as dense as a cold fit's
        front = None if viewpoint is None else data[sure][_subset(int(sure.sum()), budget, rng)]
        constraints = free_space_points(data[sure], viewpoint, support_plane, extent, opts, front_of=front)
        constraints = constraints[_subset(constraints.shape[0], 2 * budget, rng)]
        return em_fit(
            states, data, constraints, opts.warm_rounds, opts.warm_iterations, euclidean, extent, opts,
            plane=support_plane,
            seen_from=None if viewpoint is None or opts.visibility_weight == 0 else (data[sure], viewpoint),
        )

    def _finish(
        self, refined: EMResult, points: NDArray[np.float64], euclidean: bool, total_iters: int, start_time: float,
    ) -> SuperquadricFitter:
        """Keep the best refined state and measure it on every point: ``self.superquadric_``."""
        opts = self.options
        states, cost, sigma, score = refined.states, refined.cost, refined.sigma, refined.score
        finite = np.isfinite(score) & np.all(np.isfinite(states.scale), axis=1) & np.all(np.isfinite(states.t), axis=1)
        if not finite.any():
            raise FitError("the fit diverged: no start reached a finite model")
        best_i = int(np.argmax(np.where(finite, score, -np.inf)))
        best, cost, sigma = states.take(best_i), cost[best_i : best_i + 1], sigma[best_i : best_i + 1]

        model = best.superquadric(0)
        # Inliers by the distance the noise model measured sigma in.
        distance_all = distances(best, points, "euclidean" if euclidean else "radial")[0]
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
    support_plane: SupportPlane | None = None,
    *,
    options: FitOptions | None = None,
    rng: np.random.Generator | None = None,
    warm_start: Superquadric | None = None,
) -> SuperquadricFit:
    """Fit a superquadric to one object's (n, 3) cloud in metres; see :class:`SuperquadricFitter`."""
    fitter = SuperquadricFitter(options=options, rng=rng)
    return fitter.fit(points_m, viewpoint_m=viewpoint_m, support_plane=support_plane,
                      warm_start=warm_start).superquadric_


def _subset(n: int, budget: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """Sorted indices of at most ``budget`` of ``n`` items, drawn without replacement."""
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
