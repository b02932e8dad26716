"""Slabs along the vertical, the central band, heights above the support, sectors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from affordgrasp.errors import InputError
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.slabs import (
    SlabOptions,
    central_slabs,
    sector_indices,
    slab_indices,
    vertical_axis,
)
from affordgrasp.geometry.superquadric import Superquadric


def test_central_band_is_the_middle_four_of_ten():
    assert central_slabs() == (3, 4, 5, 6)
    assert central_slabs(SlabOptions(n_slabs=6, central=2)) == (2, 3)
    with pytest.raises(InputError, match="central"):
        SlabOptions(n_slabs=10, central=3)
    with pytest.raises(InputError, match="n_slabs"):
        SlabOptions(n_slabs=0)


@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3), st.integers(1, 20))
def test_slabs_split_the_height_evenly_whatever_the_axis(rx, ry, rz, n_slabs):
    axis = Rotation.from_rotvec([rx, ry, rz]).apply([0.0, 0.0, 1.0])
    heights = np.linspace(0.0, 0.2, 1001)
    sideways = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    points = heights[:, None] * axis + 0.03 * np.sin(heights * 50)[:, None] * sideways
    slabs = slab_indices(points, axis, n_slabs=n_slabs)
    assert slabs.min() == 0 and slabs.max() == n_slabs - 1
    assert np.all(np.diff(slabs) >= 0)  # monotone in height
    counts = np.bincount(slabs, minlength=n_slabs)
    assert counts.max() - counts.min() <= 2  # equal heights hold equal shares of a uniform column


def test_vertical_axis_prefers_the_support_then_the_closest_model_axis():
    tilted = Rotation.from_euler("x", 80, degrees=True).as_matrix()
    sq = Superquadric(scale=[0.03, 0.03, 0.08], exponents=[0.1, 1.0], rotation=tilted)
    np.testing.assert_allclose(vertical_axis(sq, support_plane=SupportPlane([0, 0, 2], 0.1)), [0, 0, 1])
    np.testing.assert_allclose(vertical_axis(sq, up=[0, 0, 1]), tilted[:, 1] * np.sign(tilted[2, 1]))
    np.testing.assert_allclose(vertical_axis(sq), tilted[:, 2])
    with pytest.raises(InputError, match="up"):
        vertical_axis(sq, up=[0, 0, 0])
    with pytest.raises(InputError, match="expected support_plane as a SupportPlane or None, got list"):
        vertical_axis(sq, support_plane=[0, 0, 1])


def test_sectors():
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False) + 0.01
    ring = np.column_stack([np.cos(angles), np.sin(angles), np.zeros(12)])
    sectors = sector_indices(ring, [0, 0, 0], [0, 0, 1], sector_rad=np.pi / 2)
    assert sorted(np.bincount(sectors).tolist()) == [3, 3, 3, 3]
    # neighbours on the ring share a sector or follow each other
    assert np.all(np.isin(np.diff(sectors) % 4, [0, 1]))
    with pytest.raises(InputError, match="points"):
        slab_indices(np.zeros((0, 3)), [0, 0, 1], n_slabs=10)
