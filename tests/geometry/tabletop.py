"""A superquadric standing on a table in front of a camera: the scene of the scoring and pipeline tests."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from affordgrasp.evaluation.synthetic import view_cloud
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.superquadric import Superquadric

# The table 0.6 m in front of an OpenCV camera looking down 45 degrees.
CAM2TABLE = np.eye(4)
CAM2TABLE[:3, :3] = Rotation.from_euler("x", -135, degrees=True).as_matrix()
CAM2TABLE[:3, 3] = [0.0, -0.42, 0.42]
TABLE2CAM = np.linalg.inv(CAM2TABLE)


def standing_object(scale, exponents) -> tuple[Superquadric, SupportPlane]:
    """A superquadric standing on the table (z up), in the camera frame, and the table plane."""
    obj2table = np.eye(4)
    obj2table[2, 3] = scale[2]
    obj2cam = TABLE2CAM @ obj2table
    truth = Superquadric(scale=np.array(scale), exponents=np.array(exponents), rotation=obj2cam[:3, :3],
                         translation=obj2cam[:3, 3])
    plane = SupportPlane(normal=CAM2TABLE[2, :3], offset_m=float(CAM2TABLE[2, 3]))
    return truth, plane


def camera_view(truth: Superquadric, seed: int = 0) -> np.ndarray:
    """(6000, 3) metres, camera frame: the side of ``truth`` the camera sees, with 1 % noise."""
    return view_cloud(truth, np.random.default_rng(seed), n_points=6000, partial=True, noise=0.01).points_m
