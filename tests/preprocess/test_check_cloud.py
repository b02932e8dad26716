"""The shared cloud check that stage 1 ends with: too few points, non-finite, coincident, collinear, coplanar."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from affordgrasp._checks import check_cloud
from affordgrasp.errors import DegenerateCloudError, InputError


def test_check_cloud_messages():
    with pytest.raises(DegenerateCloudError, match="^expected at least 10 points, got 1$"):
        check_cloud([[0.0, 0.0, 0.0]], min_points=10)
    with pytest.raises(InputError, match=r"^expected points as an \(n, 3\) array, got shape \(5, 2\)$"):
        check_cloud(np.zeros((5, 2)), min_points=3)
    with pytest.raises(InputError, match="expected finite coordinates, got 1 of 4 points with NaN or inf"):
        check_cloud([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, np.inf]], min_points=3)
    with pytest.raises(DegenerateCloudError, match="points coincide: all 4 at one location"):
        check_cloud(np.ones((4, 3)), min_points=3)
    rectangle = np.array([[0, 0, 0], [0.12, 0, 0], [0, 0.05, 0], [0.12, 0.05, 0], [0.06, 0.02, 0]])
    coplanar = "^points are coplanar: smallest extent 0.0 mm across 0.12 m$"
    with pytest.raises(DegenerateCloudError, match=coplanar):
        check_cloud(rectangle, min_points=4)
    line = np.outer(np.linspace(0, 0.12, 6), [1.0, 0.0, 0.0])
    collinear = "^points are collinear: second extent 0.0 mm across 0.12 m$"
    with pytest.raises(DegenerateCloudError, match=collinear):
        check_cloud(line, min_points=4)


@settings(max_examples=50, deadline=None)
@given(
    quaternion=st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1),
    thickness_m=st.sampled_from([0.0, 1e-6, 0.01]),
    seed=st.integers(0, 2**16),
)
def test_check_cloud_detects_coplanarity_in_any_pose(quaternion, thickness_m, seed):
    rng = np.random.default_rng(seed)
    points = np.column_stack([rng.uniform(-0.1, 0.1, (200, 2)), rng.uniform(0, thickness_m, 200)])
    points = Rotation.from_quat(quaternion).apply(points) + rng.uniform(-1, 1, 3)
    if thickness_m < 1e-4:
        with pytest.raises(DegenerateCloudError, match="points are coplanar"):
            check_cloud(points, min_points=10)
    else:
        checked = check_cloud(points, min_points=10)
        assert checked.dtype == np.float64
        np.testing.assert_array_equal(checked, points)
