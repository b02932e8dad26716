"""Batched residuals of the fit and their analytic Jacobians, for S states at once.

The rows of one state: the data points (thesis eq. 3.3, or the first-order Euclidean distance
to the surface), the free-space points the model contains (radial distance), the gap between
the model's lowest point and the support plane, and the visible model surface no observed
point lies near. Jacobians are stored parameters first, (S, 11, rows), in the parameter order
of :mod:`affordgrasp.geometry._states`; the rotation columns are the derivatives with respect
to the increment ``w`` of ``R <- R exp([w]x)``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from affordgrasp.geometry._sqmath import LogTerms, log_terms, unit_normals
from affordgrasp.geometry._states import N_PARAMS, States, cloud_points, object_points
from affordgrasp.geometry.plane import SupportPlane

__all__ = ["GRID_SAMPLES", "Problem", "Seen", "distances", "grid_points", "residuals"]

# The support function's exponent 2 / (2 - e) diverges at e = 2 (a diamond's sharp tip).
_DUAL_EXPONENT_MAX = 1.99


@dataclass(frozen=True)
class Problem:
    """One batched least-squares problem: data points and their EM weights, free space, and
    the optional support and visibility terms."""

    points: NDArray[np.float64]  # (n, 3) data
    weights: NDArray[np.float64]  # (n,) or (S, n)
    free_space: NDArray[np.float64]  # (m, 3) points the model must not contain
    free_space_weight: float | NDArray[np.float64]  # scalar or (S,)
    euclidean: bool = False  # data residuals: first-order Euclidean distances, else eq. 3.3
    plane: SupportPlane | None = None  # the object rests on it
    plane_weight: float | NDArray[np.float64] = 0.0  # scalar or (S,)
    seen: Seen | None = None  # single views: the model's visible surface must be observed

    @cached_property
    def stacked_points(self) -> NDArray[np.float64]:
        """Data points, then free-space points."""
        return np.concatenate([self.points, self.free_space]) if self.free_space.shape[0] else self.points

    def take(self, index: NDArray[np.int64]) -> Problem:
        """The problem for a subset of the states (per-state weights follow them)."""
        weights = self.weights if self.weights.ndim == 1 else self.weights[index]
        free_weight, plane_weight = (
            np.asarray(w)[index] if np.ndim(w) == 1 else w for w in (self.free_space_weight, self.plane_weight)
        )
        seen = None if self.seen is None else self.seen.take(index)
        return Problem(self.points, weights, self.free_space, free_weight, self.euclidean, self.plane, plane_weight, seen)


class Seen:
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
        cls, states: States, tree: cKDTree, observed: NDArray[np.float64], viewpoint: NDArray[np.float64],
        weight: NDArray[np.float64], tolerance_m: NDArray[np.float64],
    ) -> Seen:
        q, _, _ = grid_points(states)
        points = cloud_points(states, q)
        normals = unit_normals(q, states.scale[:, None, :], states.exps[:, None, :]) @ states.rot.transpose(0, 2, 1)
        facing = np.einsum("skj,skj->sk", normals, viewpoint - points) > 0
        return cls(tree, observed, facing, weight, tolerance_m)

    def take(self, index: NDArray[np.int64]) -> Seen:
        return Seen(self.tree, self.observed, self.facing[index], self.weight[index], self.tolerance_m[index])

    def residuals(
        self, states: States, *, jacobian: bool
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        q, dq_de1, dq_de2 = grid_points(states)
        points = cloud_points(states, q)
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
        jac = np.empty((r.shape[0], N_PARAMS, r.shape[1]))  # parameters first, as in _distance_rows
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
GRID_SAMPLES = _ETA.size  # samples per model the visibility residual checks


def grid_points(states: States) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(S, K, 3) object-frame points at the fixed parametric angles, and their derivatives
    with respect to ``e1`` and ``e2``."""
    e1, e2 = states.exps[:, 0, None, None], states.exps[:, 1, None, None]
    q = np.exp(e1 * _LOG_BY_E1 + e2 * _LOG_BY_E2) * _SIGNS * states.scale[:, None, :]
    return q, q * _LOG_BY_E1, q * _LOG_BY_E2


def residuals(
    states: States, problem: Problem, *, jacobian: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Residuals (S, n + m + ...) and, optionally, their Jacobian (S, 11, n + m + ...).

    Data residual: ``w * sqrt(a1 a2 a3) * (F^e1 - 1)`` (eq. 3.3), or, for ``problem.euclidean``,
    the first-order Euclidean distance to the surface (see :func:`_distance_rows`).
    Free-space residual: the radial distance, kept only where violated (``F < 1``) and
    weighted; unlike eq. 3.3, which saturates at ``-sqrt(a1 a2 a3)`` inside, it keeps growing
    with the depth of the violation. Then the support gap and the visibility residuals.
    """
    n_data = problem.points.shape[0]
    p = object_points(states, problem.stacked_points)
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


def _distance_rows(
    states: States,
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
    jac = np.empty((r.shape[0], N_PARAMS, r.shape[1]))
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
    states: States, plane: SupportPlane, *, jacobian: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """(S,) height of each model's lowest point above the plane, metres, and, optionally, its
    (S, 11) Jacobian.

    The lowest point comes from the support function of the superellipsoid, the dual norm with
    exponents ``2 / (2 - e)``: ``h(v) = ((|a1 v1|^q2 + |a2 v2|^q2)^(q1/q2) + |a3 v3|^q1)^(1/q1)``,
    so the gap is ``n . t + offset - h(R^T n)``.
    """
    normal = plane.normal
    v = normal @ states.rot  # R^T n, one row per state
    v_safe = np.where(np.abs(v) < 1e-12, 1e-12, v)
    log_x = np.log(states.scale * np.abs(v_safe))
    e = np.minimum(states.exps, _DUAL_EXPONENT_MAX)
    q = 2.0 / (2.0 - e)
    q1, q2 = q[:, 0], q[:, 1]
    log_xy = np.logaddexp(q2 * log_x[:, 0], q2 * log_x[:, 1]) / q2
    log_h = np.logaddexp(q1 * log_xy, q1 * log_x[:, 2]) / q1
    h = np.exp(log_h)
    gap = plane.signed_distance(states.t) - h
    if not jacobian:
        return gap, None
    share_xy = np.exp(q1 * (log_xy - log_h))  # A: weight of the section term
    share_x = np.exp(q2 * (log_x[:, 0] - log_xy))  # B: weight of x within the section
    jac = np.empty((states.size, N_PARAMS))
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


def distances(states: States, points: NDArray[np.float64], kind: str = "radial") -> NDArray[np.float64]:
    """(S, n) signed distances, metres, of the points to each state's surface (``kind`` as in
    :func:`_distance_rows`: ``"radial"`` or ``"euclidean"``)."""
    p = object_points(states, points)
    terms = log_terms(p, states.scale[:, None, :], states.exps[:, None, :])
    return _distance_rows(states, p, terms, kind, points.shape[0], jacobian=False)[0]


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cross product over the last axis; ``np.cross`` costs several times more on small arrays."""
    return np.stack(
        [a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
         a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]],
        axis=-1,
    )
