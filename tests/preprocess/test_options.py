"""Stage 1 options check themselves: every bad threshold is refused with its name and range."""

from __future__ import annotations

import pytest

from affordgrasp.errors import InputError
from affordgrasp.preprocess import PreprocessOptions


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"units": "km"}, "expected units in"),
        ({"plane_distance_m": 0.0}, "expected plane_distance_m > 0, got 0.0"),
        ({"min_plane_fraction": 0.0}, r"expected min_plane_fraction in \(0.0, 1.0\], got 0.0"),
        ({"min_viewpoint_side_fraction": 1.0}, r"expected min_viewpoint_side_fraction in \[0.0, 1.0\)"),
        ({"min_view_angle_deg": 90.0}, r"expected min_view_angle_deg in \[0.0, 90.0\)"),
        ({"max_below_fraction": 1.5}, r"expected max_below_fraction in \[0.0, 1.0\], got 1.5"),
        ({"min_surround_fraction": -0.1}, r"expected min_surround_fraction in \[0.0, 1.0\]"),
        ({"min_outline_height_ratio": 2.0}, r"expected min_outline_height_ratio in \[0.0, 1.0\]"),
        ({"below_distance_m": 0.0}, "expected below_distance_m > 0, got 0.0"),
        ({"surface_cell_m": -0.01}, "expected surface_cell_m > 0, got -0.01"),
        ({"surround_margin_m": float("nan")}, "expected surround_margin_m >= 0, got nan"),
        ({"surround_sectors": 0}, "expected surround_sectors as an integer >= 1, got 0"),
        ({"surface_cell_points": 1.5}, "expected surface_cell_points as an integer >= 1, got 1.5"),
        ({"ransac_iterations": 0}, "expected ransac_iterations as an integer >= 1, got 0"),
        ({"ransac_confidence": 1.0}, r"expected ransac_confidence in \(0.0, 1.0\), got 1.0"),
        ({"ransac_confidence": 0.0}, r"expected ransac_confidence in \(0.0, 1.0\), got 0.0"),
        ({"outlier_neighbours": 2.5}, "expected outlier_neighbours as an integer >= 1, got 2.5"),
        ({"max_points": 5}, r"expected max_points as None or an integer >= min_points \(10\), got 5"),
        ({"presample_points": 3}, r"expected presample_points as None or an integer >= min_points \(10\), got 3"),
        ({"min_extent_m": 2.0, "max_extent_m": 1.0}, "expected 0 < min_extent_m < max_extent_m"),
        ({"extent_quantile": 0.5}, r"expected extent_quantile in \[0.0, 0.5\)"),
    ],
)
def test_bad_options(kwargs, pattern):
    with pytest.raises(InputError, match=pattern):
        PreprocessOptions(**kwargs)
