"""Unit detection: the scale that brings a cloud's coordinates to metres.

``units="auto"`` measures the cloud's extent, the largest side of the box holding its central
points (``extent_quantile`` trimmed from each end per axis, so stray points do not count), and
takes the first of metres, millimetres, centimetres in which that extent lies in
``[min_extent_m, max_extent_m]``. An explicit unit is checked against the same range.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import DegenerateCloudError, UnitsError
from affordgrasp.io.clouds import UNIT_TO_METRES
from affordgrasp.preprocess.options import PreprocessOptions

__all__ = ["units_scale"]

_UNIT_NAMES = {"m": "metres", "mm": "millimetres", "cm": "centimetres"}
_AUTO_ORDER = ("m", "mm", "cm")


def units_scale(points: NDArray[np.float64], options: PreprocessOptions) -> tuple[float, str]:
    """The multiplier from the cloud's unit to metres, and the step's detail line.

    ``points`` are (n, 3) finite coordinates in the unit ``options.units`` names, or in an
    unknown one with ``"auto"``.

    Raises
    ------
    UnitsError
        The extent is implausible for the given unit, or for every unit with ``"auto"``.
    DegenerateCloudError
        The central points span no extent.
    """
    low, high = np.quantile(points, [options.extent_quantile, 1.0 - options.extent_quantile], axis=0)
    extent = float(np.max(high - low))
    if extent == 0:
        raise DegenerateCloudError(
            f"points coincide: the central {100 * (1 - 2 * options.extent_quantile):.0f} % span 0 units"
        )
    low_m, high_m = options.min_extent_m, options.max_extent_m
    plausible = f"one object of {low_m:g}-{high_m:g} m"
    guess = next((u for u in _AUTO_ORDER if low_m <= extent * UNIT_TO_METRES[u] <= high_m), None)
    if options.units == "auto":
        if guess is None:
            raise UnitsError(
                f"cloud spans {extent:.3g} units: expected {plausible} in metres, millimetres or "
                f"centimetres; pass units explicitly"
            )
        scale = UNIT_TO_METRES[guess]
        return scale, f"auto: extent {extent:.3g} units -> {_UNIT_NAMES[guess]}, x{scale:g}"
    scale = UNIT_TO_METRES[options.units]
    if not low_m <= extent * scale <= high_m:
        if guess is None:
            hint = "pass the unit the cloud is in"
        else:
            hint = f"it looks like {_UNIT_NAMES[guess]}: pass units={guess!r} or 'auto'"
        raise UnitsError(
            f"cloud spans {extent:.3g} units, {extent * scale:.3g} m as {_UNIT_NAMES[options.units]}: "
            f"expected {plausible}; {hint}"
        )
    return scale, f"{_UNIT_NAMES[options.units]}, x{scale:g}"
