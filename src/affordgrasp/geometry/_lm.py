"""Batched Levenberg-Marquardt over the states of :mod:`affordgrasp.geometry._states`.

All states are solved together, each with its own damping and its own stopping test; a state
that has stopped is no longer evaluated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from affordgrasp.geometry._residuals import Problem, residuals
from affordgrasp.geometry._states import N_PARAMS, States
from affordgrasp.geometry.superquadric import LIMITS

__all__ = ["DAMPING", "DampingSchedule", "levenberg_marquardt"]


@dataclass(frozen=True)
class DampingSchedule:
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


DAMPING = DampingSchedule()


def levenberg_marquardt(
    states: States, problem: Problem, max_iterations: int, rtol: float, extent: float,
    damping: NDArray[np.float64] | None = None,
) -> tuple[States, NDArray[np.float64], int, NDArray[np.float64]]:
    """Batched, box-projected LM with Marquardt's diagonal scaling.

    Returns the states, their costs, the iterations run (summed over the states) and the final
    damping, from which a follow-up run on a similar problem can start (``damping``).

    Each state stops on its own (relative cost change or step below ``rtol``); the ones still
    running are the only ones evaluated.
    """
    max_scale = DAMPING.max_scale_extents * extent
    states = states.take(np.arange(states.size))  # a private copy, updated in place
    r, jac = residuals(states, problem, jacobian=True)
    cost = np.einsum("sn,sn->s", r, r)
    jtj, jtr = _normal_equations(jac, r)
    damping = np.full(states.size, DAMPING.initial) if damping is None else damping.copy()
    grow = np.full(states.size, DAMPING.grow)
    active = np.arange(states.size)
    eye = np.eye(N_PARAMS)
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
        lhs = jtj_a + (damping[active, None] * np.maximum(diag, DAMPING.diagonal_floor))[:, :, None] * eye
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
        r_new, jac_new = residuals(trial, sub, jacobian=not last)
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
        factor = np.maximum(1.0 / DAMPING.shrink, 1.0 - (2.0 * np.minimum(gain[better], 1.0) - 1.0) ** 3)
        damping[accepted] = np.maximum(damping[accepted] * factor, DAMPING.smallest)
        grow[accepted] = DAMPING.grow
        damping[rejected] *= grow[rejected]
        grow[rejected] *= 2.0
        active = active[~(converged | (damping[active] > DAMPING.giving_up))]
        if active.size == 0:
            break
    return states, cost, state_iterations, damping


def _normal_equations(
    jac: NDArray[np.float64], r: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``J^T J`` (S, 11, 11) and ``J^T r`` (S, 11) from a Jacobian stored parameters first, (S, 11, k)."""
    return jac @ jac.transpose(0, 2, 1), (jac @ r[..., None])[..., 0]
