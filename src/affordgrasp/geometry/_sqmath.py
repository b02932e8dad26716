"""Broadcasting kernels of the inside-outside function, shared by the model and the fitter.

Everything works in the log domain: with ``l_j = log(|p_j| / a_j)``,

    log u = (2/e2) l_x,  log v = (2/e2) l_y,  log w = (2/e1) l_z,
    log s = logaddexp(log u, log v),  log F = logaddexp((e2/e1) log s, log w),

so exponents down to 0.1 (powers of 20) and far outliers never overflow. The partial
derivatives of ``log F`` then reduce to the two mixing weights ``alpha = s^(e2/e1) / F`` and
``beta = u / s``, both in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

# Coordinates closer to an axis plane than this (relative to the semi-axis) are nudged off it:
# the gradient's 0/0 at the plane has the limit the nudge gives.
_TINY_REL = 1e-12


@dataclass(frozen=True)
class LogTerms:
    """Pieces of ``log F`` at points ``p`` (object frame), all of shape ``(..., n)`` or ``(..., n, 3)``."""

    p_safe: NDArray[np.float64]  # (..., n, 3) coordinates, none exactly zero
    log_s: NDArray[np.float64]
    log_u: NDArray[np.float64]
    log_v: NDArray[np.float64]
    log_w: NDArray[np.float64]
    log_f: NDArray[np.float64]
    alpha: NDArray[np.float64]
    beta: NDArray[np.float64]
    dlogf_dl: NDArray[np.float64]  # (..., n, 3): d log F / d l_j

    @property
    def gradient(self) -> NDArray[np.float64]:
        """(..., n, 3) ``grad_p log F``: ``d log F / d l_j`` over ``p_j``, as ``l_j = log(|p_j| / a_j)``."""
        return self.dlogf_dl / self.p_safe


def log_terms(
    p_obj: NDArray[np.float64], scale: NDArray[np.float64], exponents: NDArray[np.float64]
) -> LogTerms:
    """Evaluate ``log F`` and its building blocks.

    ``p_obj`` is (..., n, 3) metres in the object frame; ``scale`` (..., 1, 3) or (3,) metres;
    ``exponents`` (..., 1, 2) or (2,), ``(e1, e2)``.
    """
    scale = np.asarray(scale)
    exponents = np.asarray(exponents)
    e1 = exponents[..., 0]
    e2 = exponents[..., 1]
    tiny = _TINY_REL * scale
    magnitude = np.maximum(np.abs(p_obj), tiny)
    p_safe = np.copysign(magnitude, p_obj)
    ell = np.log(magnitude / scale)
    log_u = ell[..., 0] * (2.0 / e2)
    log_v = ell[..., 1] * (2.0 / e2)
    log_w = ell[..., 2] * (2.0 / e1)
    log_s, beta = _log_sum_and_share(log_u, log_v)
    ratio = e2 / e1
    log_f, alpha = _log_sum_and_share(ratio * log_s, log_w)
    two_over_e1 = 2.0 / e1
    dlogf_dl = np.empty(p_obj.shape)
    dlogf_dl[..., 0] = alpha * beta
    dlogf_dl[..., 1] = alpha - dlogf_dl[..., 0]
    dlogf_dl[..., 2] = 1.0 - alpha
    dlogf_dl *= np.asarray(two_over_e1)[..., None]
    return LogTerms(p_safe, log_s, log_u, log_v, log_w, log_f, alpha, beta, dlogf_dl)


def _log_sum_and_share(
    log_a: NDArray[np.float64], log_b: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``log(a + b)`` and ``a / (a + b)`` from ``log a`` and ``log b``, sharing one exponential."""
    diff = log_a - log_b
    small = np.exp(-np.abs(diff))  # the smaller term over the larger, in (0, 1]
    inverse = 1.0 / (1.0 + small)
    share = np.where(diff >= 0, inverse, small * inverse)
    return np.maximum(log_a, log_b) + np.log1p(small), share


def log_inside_outside(
    p_obj: NDArray[np.float64], scale: NDArray[np.float64], exponents: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``log F`` (thesis eq. 3.1) at (..., n, 3) object-frame points."""
    return log_terms(p_obj, scale, exponents).log_f


def unit_normals(
    p_obj: NDArray[np.float64], scale: NDArray[np.float64], exponents: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(..., n, 3) outward unit normals, object frame, of the level sets of ``F`` through the points.

    The normalised gradient of ``log F``; arguments as for :func:`log_terms`.
    """
    gradient = log_terms(p_obj, scale, exponents).gradient
    return gradient / np.linalg.norm(gradient, axis=-1, keepdims=True)
