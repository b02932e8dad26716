"""The surface an object rests on, shared by pre-processing, the fitter, the hand and the regions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.errors import InputError

__all__ = ["SupportPlane"]


@dataclass(frozen=True, eq=False)
class SupportPlane:
    """The surface the object rests on: ``normal . p + offset_m = 0``.

    Attributes
    ----------
    normal
        (3,) unit vector pointing from the plane towards the object (and the viewpoint).
    offset_m
        Metres; ``-offset_m`` is the plane's distance from the origin along ``normal``.
    """

    normal: NDArray[np.float64]
    offset_m: float

    def __post_init__(self) -> None:
        normal = np.array(self.normal, dtype=np.float64)
        if normal.shape != (3,) or not np.all(np.isfinite(normal)) or not np.any(normal):
            raise InputError(f"expected a finite, non-zero (3,) normal, got {normal.tolist()}")
        if not np.isfinite(self.offset_m):
            raise InputError(f"expected a finite offset_m, got {self.offset_m}")
        length = np.linalg.norm(normal)
        normal = normal / length
        normal.setflags(write=False)
        object.__setattr__(self, "normal", normal)
        object.__setattr__(self, "offset_m", float(self.offset_m) / length)

    def signed_distance(self, points_m: ArrayLike) -> NDArray[np.float64]:
        """(n,) metres from the plane for (n, 3) points in metres; positive on the object's side."""
        return np.asarray(points_m, dtype=np.float64) @ self.normal + self.offset_m
