"""The batched parameter state the fitter optimises: S superquadrics at once.

Each state has 11 parameters, in the order of every Jacobian's parameter axis: semi-axes
``a1 a2 a3`` (0-2, metres), exponents ``e1 e2`` (3-4), translation ``t`` (5-7, metres, cloud
frame) and a rotation increment ``w`` (8-10, radians). The rotation itself is stored as a
matrix and updated multiplicatively, ``R <- R exp([w]x)``, so the optimiser never meets the
gimbal lock of Euler angles; the bounds on semi-axes and exponents are kept by projecting each
step onto the box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from affordgrasp.geometry.superquadric import LIMITS, Superquadric

__all__ = ["N_PARAMS", "States", "cloud_points", "object_points"]

N_PARAMS = 11


@dataclass
class States:
    """S superquadrics being optimised together: scale (S,3), exps (S,2), t (S,3), rot (S,3,3)."""

    scale: NDArray[np.float64]
    exps: NDArray[np.float64]
    t: NDArray[np.float64]
    rot: NDArray[np.float64]

    @property
    def size(self) -> int:
        return self.scale.shape[0]

    def take(self, index: NDArray[np.int64] | int) -> States:
        index = np.atleast_1d(index)
        return States(self.scale[index], self.exps[index], self.t[index], self.rot[index])

    def put(self, index: NDArray[np.int64], other: States) -> None:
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
        return np.concatenate([held, np.zeros((len(held), N_PARAMS - 5), dtype=bool)], axis=1) if held.any() else None

    def stepped(self, step: NDArray[np.float64], max_scale: float) -> States:
        """The states moved by an (S, 11) ``step``, projected onto the bounds (semi-axes at
        most ``max_scale`` metres)."""
        scale = np.clip(self.scale + step[:, 0:3], LIMITS.scale_min_m, max_scale)
        exps = np.clip(self.exps + step[:, 3:5], LIMITS.exponent_min, LIMITS.exponent_max)
        increment = Rotation.from_rotvec(step[:, 8:11]).as_matrix()
        return States(scale, exps, self.t + step[:, 5:8], self.rot @ increment)

    def superquadric(self, i: int) -> Superquadric:
        return Superquadric(self.scale[i], self.exps[i], self.rot[i], self.t[i])


def object_points(states: States, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """(S, k, 3) ``p_obj = R^T (x - t)`` of (k, 3) cloud points for each state."""
    return (points[None, :, :] - states.t[:, None, :]) @ states.rot


def cloud_points(states: States, points_obj: NDArray[np.float64]) -> NDArray[np.float64]:
    """(S, k, 3) ``x = t + R p_obj`` of each state's (S, k, 3) object-frame points."""
    return states.t[:, None, :] + points_obj @ states.rot.transpose(0, 2, 1)
