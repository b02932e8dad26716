"""Hypothesis strategies shared by the geometry tests."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from affordgrasp.geometry.camera import CameraIntrinsics
from affordgrasp.geometry.superquadric import Superquadric


# Finite floats only; camera intrinsics of any plausible sensor.
finite = dict(allow_nan=False, allow_infinity=False)
intrinsics_strategy = st.builds(
    CameraIntrinsics,
    width=st.integers(16, 800), height=st.integers(16, 600),
    fx=st.floats(100, 1500, **finite), fy=st.floats(100, 1500, **finite),
    cx=st.floats(-5, 700, **finite), cy=st.floats(-5, 500, **finite),
)


@st.composite
def superquadrics(draw: st.DrawFn) -> Superquadric:
    """Posed superquadrics: semi-axes 1.5-15 cm, exponents 0.1-2, any rotation, within 0.5 m."""
    scale = [draw(st.floats(0.015, 0.15)) for _ in range(3)]
    exponents = [draw(st.floats(0.1, 2.0)) for _ in range(2)]
    quat = np.array([draw(st.floats(-1.0, 1.0)) for _ in range(4)])
    rotation = Rotation.from_quat(quat).as_matrix() if np.linalg.norm(quat) > 0.1 else np.eye(3)
    translation = [draw(st.floats(-0.5, 0.5)) for _ in range(3)]
    return Superquadric(scale=scale, exponents=exponents, rotation=rotation, translation=translation)
