"""Expectation-maximisation of the fit: an inlier and an outlier class around the batched LM.

Each point is an inlier (Gaussian distance to the surface) or an outlier (uniform over the
object's extent). Each round re-estimates the noise model with the shapes held fixed, then
runs LM on the cost weighted by the inlier probabilities.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from affordgrasp.geometry._lm import levenberg_marquardt
from affordgrasp.geometry._residuals import GRID_SAMPLES, Problem, Seen, distances
from affordgrasp.geometry._sqmath import log_inside_outside
from affordgrasp.geometry._states import States, object_points
from affordgrasp.geometry.plane import SupportPlane

if TYPE_CHECKING:
    from affordgrasp.geometry.fitting import FitOptions

__all__ = ["EMResult", "em_fit"]


@dataclass(frozen=True)
class EMResult:
    """What :func:`em_fit` found, per state: LM cost, noise sigma (metres or eq. 3.3 units),
    score, the LM iterations summed over the states and the final LM damping. The score is
    the mixture log-likelihood of the distances minus the free-space violations in the same
    units, so starts with different weights compare fairly."""

    states: States
    cost: NDArray[np.float64]
    sigma: NDArray[np.float64] | None
    score: NDArray[np.float64] | None
    iterations: int
    damping: NDArray[np.float64]


def em_fit(
    states: States,
    points: NDArray[np.float64],
    free_space: NDArray[np.float64],
    rounds: int,
    iterations: int,
    euclidean: bool,
    extent: float,
    opts: FitOptions,
    *,
    initial_weights: NDArray[np.float64] | None = None,
    plane: SupportPlane | None = None,
    seen_from: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    damping: NDArray[np.float64] | None = None,
    scored: bool = True,
) -> EMResult:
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
            distance = distances(states, points, kind) if distance is None else distance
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
                sigma = _robust_sigma(distances(states, points, kind), sigma_floor)
            seen = Seen.build(
                states, tree, observed, viewpoint,
                opts.visibility_weight * to_data_units * np.sqrt(points.shape[0] / GRID_SAMPLES),
                opts.visibility_spacings * spacing + opts.inlier_sigmas * sigma,
            )
        problem = Problem(
            points, weights, free_space[near], opts.free_space_weight * to_data_units, euclidean,
            plane, opts.support_weight * np.sqrt(points.shape[0]) * to_data_units, seen,
        )
        states, cost, iters, damping = levenberg_marquardt(
            states, problem, iterations, opts.relative_tolerance, extent, damping
        )
        iters_total += iters
        distance = None  # the states moved
    if not scored:
        return EMResult(states, cost, None, None, iters_total, damping)
    distance = distances(states, points, kind) if distance is None else distance  # kept if the EM stopped early
    _, sigma, outlier_share = _noise_model(distance, sigma, outlier_share, outlier_density, sigma_floor, opts)
    log_inlier = np.log1p(-outlier_share[:, None]) - 0.5 * (distance / sigma[:, None]) ** 2 - np.log(
        np.sqrt(2 * np.pi) * sigma[:, None]
    )
    with np.errstate(divide="ignore"):  # an outlier share of 0 means no outlier class
        log_outlier = np.log(outlier_share[:, None] * outlier_density)
    score = np.logaddexp(log_inlier, log_outlier).sum(axis=1)
    if free_space.shape[0]:
        inside = np.minimum(distances(states, free_space), 0.0)
        score -= 0.5 * opts.free_space_weight * np.sum((inside / sigma[:, None]) ** 2, axis=1)
    return EMResult(states, cost, sigma, score, iters_total, damping)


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


def _metres_to_residual_units(states: States, euclidean: bool) -> NDArray[np.float64]:
    """(S,) factor that puts a violation in metres on the data residuals' scale.

    Near the surface eq. 3.3 is ``sqrt(a1 a2 a3) * 2 d / a`` for a point ``d`` outside a
    surface at radius ``a``; the factor is frozen for the round.
    """
    if euclidean:
        return np.ones(states.size)
    return 2.0 * np.sqrt(np.prod(states.scale, axis=1)) / states.scale.mean(axis=1)


def _free_space_near(states: States, free_space: NDArray[np.float64], margin: float) -> NDArray[np.bool_]:
    """(m,) bool: free-space points with ``F^e1 < margin`` for at least one state."""
    if free_space.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    log_f = log_inside_outside(object_points(states, free_space), states.scale[:, None, :], states.exps[:, None, :])
    return np.any(states.exps[:, None, 0] * log_f < np.log(margin), axis=0)


def _inlier_probability(
    distance: NDArray[np.float64], sigma: NDArray[np.float64], outlier_share: NDArray[np.float64], outlier_density: float
) -> NDArray[np.float64]:
    """(S, n) posterior probability that each point, at ``distance`` from the surface, is an inlier."""
    if not np.any(outlier_share > 0):
        return np.ones_like(distance)
    z = distance / sigma[:, None]
    inlier = (1 - outlier_share[:, None]) * np.exp(-0.5 * z**2) / (np.sqrt(2 * np.pi) * sigma[:, None])
    return inlier / (inlier + outlier_share[:, None] * outlier_density)
