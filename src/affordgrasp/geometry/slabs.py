"""Slabs along an object's vertical, clearance above its support, sectors around its axis.

The geometric tools of thesis 5.1's affordance constraint: grasp candidates are split into
``n_slabs`` slabs of equal height along the object's vertical, from its lowest to its
highest candidate; a band of central slabs keeps a hand away from both the opening and the
base of a container. Regions on a band that goes all the way round an object are split into
sectors about the vertical axis, so that each one is a place a hand can reach from one side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp._checks import as_unit_vector
from affordgrasp.errors import InputError
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.superquadric import Superquadric

__all__ = ["SlabOptions", "vertical_axis", "slab_indices", "central_slabs", "sector_indices"]


@dataclass(frozen=True)
class SlabOptions:
    """Attributes
    ----------
    n_slabs : int
        Slabs of equal height between the lowest and highest candidate (thesis: 10).
    central : int
        How many slabs in the middle make the central band (thesis: 4 for containers).
    sector_rad : float
        Angular width of the sectors a band region is split into, radians (rounded so that a
        whole number of sectors goes round: 100 degrees gives four of 90).
    """

    n_slabs: int = 10
    central: int = 4
    sector_rad: float = float(np.deg2rad(60.0))

    def __post_init__(self) -> None:
        if not (isinstance(self.n_slabs, int) and self.n_slabs >= 1):
            raise InputError(f"expected n_slabs as a positive integer, got {self.n_slabs!r}")
        if not (isinstance(self.central, int) and 1 <= self.central <= self.n_slabs
                and (self.n_slabs - self.central) % 2 == 0):
            raise InputError(f"expected central in 1..{self.n_slabs} leaving as many slabs above as below, "
                             f"got {self.central!r}")
        if not (0.0 < self.sector_rad <= 2.0 * np.pi):
            raise InputError(f"expected sector_rad in (0, 2 pi], got {self.sector_rad!r}")


def vertical_axis(superquadric: Superquadric, *, support_plane: SupportPlane | None = None,
                  up: ArrayLike | None = None) -> NDArray[np.float64]:
    """(3,) unit vector, cloud frame: the object's vertical.

    The support plane's normal when there is one (it points from the support to the object);
    otherwise the superquadric axis closest to ``up`` (a hint of which way is up in the cloud
    frame, e.g. a robot base's z), signed to agree with it; with neither, the superquadric's z.
    """
    if support_plane is not None:
        if not isinstance(support_plane, SupportPlane):
            raise InputError(f"expected support_plane as a SupportPlane or None, got {type(support_plane).__name__}")
        return as_unit_vector(support_plane.normal, "support_plane.normal")
    axes = superquadric.rotation.T  # rows: the object's axes in the cloud frame
    if up is None:
        return axes[2].copy()
    hint = as_unit_vector(up, "up")
    along = axes @ hint
    best = int(np.argmax(np.abs(along)))
    return axes[best] * np.sign(along[best])


def slab_indices(points_m: ArrayLike, axis: ArrayLike, *, n_slabs: int) -> NDArray[np.int64]:
    """(n,) int in [0, n_slabs): the slab of each point, 0 at the bottom, along ``axis``."""
    points = np.asarray(points_m, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise InputError(f"expected (n, 3) points with n >= 1, got shape {points.shape}")
    height = points @ as_unit_vector(axis, "axis")
    low, span = height.min(), np.ptp(height)
    if span == 0.0:
        return np.zeros(len(points), dtype=np.int64)
    return np.minimum(((height - low) / span * n_slabs).astype(np.int64), n_slabs - 1)


def central_slabs(options: SlabOptions = SlabOptions()) -> tuple[int, ...]:
    """The indices of the central band (3, 4, 5, 6 for 4 of 10)."""
    first = (options.n_slabs - options.central) // 2
    return tuple(range(first, first + options.central))


def sector_indices(points_m: ArrayLike, centre_m: ArrayLike, axis: ArrayLike, *, sector_rad: float) -> NDArray[np.int64]:
    """(n,) int: the angular sector of each point about the line through ``centre_m`` along
    ``axis`` (``round(2 pi / sector_rad)`` equal sectors, counted from an arbitrary but fixed
    direction)."""
    points = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    u = as_unit_vector(axis, "axis")
    # A fixed reference perpendicular to the axis: the world axis least aligned with it.
    ref = np.eye(3)[int(np.argmin(np.abs(u)))]
    e1 = ref - (ref @ u) * u
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    rel = points - np.asarray(centre_m, dtype=np.float64)
    angle = np.mod(np.arctan2(rel @ e2, rel @ e1), 2.0 * np.pi)
    n_sectors = max(1, int(np.round(2.0 * np.pi / sector_rad)))
    return np.minimum((angle / (2.0 * np.pi) * n_sectors).astype(np.int64), n_sectors - 1)
