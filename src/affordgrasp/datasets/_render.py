"""A simulated RGB-D camera looking at one object on a table (PyBullet's CPU TinyRenderer).

Frames and conventions
----------------------
- Table frame: z up, the table top is the plane z = 0, the object stands on it centred on the
  z axis. Metres.
- Camera frame, poses and pixels: those of :mod:`affordgrasp.geometry.camera` (OpenCV axes,
  ``cam2table`` maps camera-frame points to the table frame, pixel ``(u, v)`` centred at
  ``(u, v)``). Each rendered pixel is the ray through its centre, so the geometry module's
  back-projection inverts the rendering. PyBullet's own matrices are OpenGL ones (camera
  looking down -z, column-major lists); they are built here from the OpenCV pose and
  intrinsics, never the other way round.

Camera: the intrinsics default to the Microsoft Kinect v1 / PrimeSense color-depth numbers that
ROS's ``openni`` driver and the TUM RGB-D benchmark use (640 x 480, fx = fy = 525 px,
cx = 319.5, cy = 239.5), the class of camera the Washington RGB-D Object data set was recorded
with.

Depth noise: the axial model of Nguyen, Izadi & Lovell, "Modeling Kinect sensor noise for
improved 3D reconstruction and tracking" (3DIMPVT 2012):
``sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 + 0.0001 / sqrt(z) * theta^2 / (pi/2 - theta)^2`` metres,
with ``theta`` the angle between the viewing ray and the surface normal; then the disparity
quantisation of Khoshelham & Oude Elberink, "Accuracy and resolution of Kinect depth data for
indoor mapping applications" (Sensors 2012): disparity in 1/8 pixel steps, depth ``f b / d`` with
f = 580 px and b = 7.5 cm, so the depth step grows as ``z^2``. Lateral noise is not modelled.

PyBullet prints ``b3Printf`` lines on the C-level standard output; every call that can print runs
inside :func:`_silenced_stdio`, which points file descriptors 1 and 2 at ``/dev/null`` for its
duration.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import logging
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import DatasetError, InputError
from affordgrasp.geometry.camera import CameraIntrinsics, pixel_rays

if TYPE_CHECKING:
    from affordgrasp.datasets._assets import ObjectAsset

__all__ = [
    "KINECT_V1",
    "DepthNoiseModel",
    "RenderSettings",
    "RENDER_SETTINGS",
    "RgbdImage",
    "PlacedObject",
    "TabletopScene",
    "projection_matrix_gl",
    "viewing_distance_m",
]

logger = logging.getLogger(__name__)


KINECT_V1 = CameraIntrinsics(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5)
"""Kinect v1 / PrimeSense defaults as used by ROS ``openni`` and the TUM RGB-D benchmark."""


@dataclass(frozen=True)
class DepthNoiseModel:
    """Kinect v1 depth errors: axial Gaussian noise (Nguyen et al. 2012) and disparity
    quantisation (Khoshelham & Oude Elberink 2012), plus the sensor's working range.

    Attributes
    ----------
    scale
        Multiplier of the axial sigma (dimensionless): 1 is the published model, 0 turns noise
        and quantisation off (the exact rendered depth, still limited to the working range).
    sigma_const_m
        Constant term of the axial sigma, metres (0.0012).
    sigma_quad_m_per_m2
        Coefficient of ``(z - z_ref)^2``, metres per square metre (0.0019).
    z_ref_m
        Depth at which the quadratic term vanishes, metres (0.4).
    sigma_angle_m
        Coefficient of the angular term ``theta^2 / (pi/2 - theta)^2 / sqrt(z)``, metres^1.5
        (0.0001).
    max_angle_rad
        Incidence angle at which the angular term is capped, radians (the model was fitted up to
        about 70 degrees; grazing and silhouette pixels are capped there).
    disparity_focal_px
        Focal length of the infrared camera, pixels (580).
    baseline_m
        Projector-camera baseline, metres (0.075).
    disparity_step_px
        Disparity resolution, pixels (1/8).
    min_range_m, max_range_m
        Working range, metres; depths outside it read 0 ("no measurement").
    """

    scale: float = 1.0
    sigma_const_m: float = 0.0012
    sigma_quad_m_per_m2: float = 0.0019
    z_ref_m: float = 0.4
    sigma_angle_m: float = 0.0001
    max_angle_rad: float = float(np.radians(70.0))
    disparity_focal_px: float = 580.0
    baseline_m: float = 0.075
    disparity_step_px: float = 0.125
    min_range_m: float = 0.5
    max_range_m: float = 4.5

    def __post_init__(self) -> None:
        if not (np.isfinite(self.scale) and self.scale >= 0):
            raise InputError(f"expected a depth-noise scale >= 0, got {self.scale}")

    def axial_sigma_m(self, depth_m: NDArray[np.floating], angle_rad: NDArray[np.floating]) -> NDArray[np.float64]:
        """Axial standard deviation, metres, for depths ``depth_m`` (metres, > 0) seen at
        incidence angles ``angle_rad`` (radians, same shape), before ``scale``."""
        z = np.asarray(depth_m, dtype=np.float64)
        theta = np.clip(np.asarray(angle_rad, dtype=np.float64), 0.0, self.max_angle_rad)
        angular = self.sigma_angle_m / np.sqrt(z) * theta**2 / (np.pi / 2 - theta) ** 2
        return self.sigma_const_m + self.sigma_quad_m_per_m2 * (z - self.z_ref_m) ** 2 + angular

    def apply(self, depth_m: NDArray[np.floating], angle_rad: NDArray[np.floating], *,
              rng: np.random.Generator) -> NDArray[np.float32]:
        """Measured depth for the true depth ``depth_m`` seen at incidence angles ``angle_rad``.

        Parameters
        ----------
        depth_m
            (h, w) float, metres, 0 where nothing was hit.
        angle_rad
            (h, w) float, radians: angle between each pixel's ray and the surface normal.
        rng
            Source of the Gaussian noise; one standard normal is drawn per pixel whatever the
            content, so the stream depends only on the image size.

        Returns
        -------
        (h, w) float32, metres, 0 = no measurement.
        """
        z = np.asarray(depth_m, dtype=np.float64)
        normal = rng.standard_normal(z.shape)
        valid = (z >= self.min_range_m) & (z <= self.max_range_m)
        if self.scale > 0:
            safe_z = np.where(valid, z, 1.0)
            noisy = safe_z + self.scale * self.axial_sigma_m(safe_z, angle_rad) * normal
            fb = self.disparity_focal_px * self.baseline_m
            steps = np.maximum(np.round(fb / np.maximum(noisy, 1e-6) / self.disparity_step_px), 1.0)
            z = fb / (steps * self.disparity_step_px)
            valid &= (z >= self.min_range_m) & (z <= self.max_range_m)
        return np.where(valid, z, 0.0).astype(np.float32)

    def measure(self, depth_m: NDArray[np.floating], intrinsics: CameraIntrinsics, *,
                rng: np.random.Generator) -> NDArray[np.float32]:
        """:meth:`apply` with incidence angles estimated from ``depth_m`` itself.

        ``depth_m`` is (h, w) float, metres, exact, 0 = nothing hit, with ``intrinsics`` of the
        same size; normals come from the gradients of its back-projected points (silhouette
        pixels get grazing angles, where the model is capped).
        """
        return self.apply(depth_m, _incidence_angle_rad(np.asarray(depth_m, dtype=np.float64), intrinsics), rng=rng)

    def to_dict(self) -> dict[str, float]:
        """All fields by name."""
        return {k: float(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class RenderSettings:
    """Scene, lighting and framing constants of the simulated turntable.

    Attributes
    ----------
    near_m, far_m
        Clipping planes of the renderer, metres.
    table_half_extent_m
        Half the side of the square table top, metres.
    table_rgba
        Table color, RGBA in [0, 1].
    light_direction
        Direction towards the light in the table frame (fixed while the camera moves, as with a
        turntable under room lights).
    shadow
        Whether TinyRenderer casts shadows.
    min_distance_m
        Smallest camera-to-object-centre distance, metres, kept above the sensor's minimum range.
    fill_fraction
        Fraction of the vertical field of view the object's bounding sphere spans at most.
    crop_margin_px
        Pixels added around the object's mask when cropping.
    min_object_pixels
        Fewest object pixels a view must have; fewer means the object is not in view.
    """

    near_m: float = 0.05
    far_m: float = 6.0
    table_half_extent_m: float = 3.0
    table_rgba: tuple[float, float, float, float] = (0.72, 0.62, 0.50, 1.0)
    light_direction: tuple[float, float, float] = (0.5, 0.3, 1.0)
    shadow: bool = True
    min_distance_m: float = 0.7
    fill_fraction: float = 0.55
    crop_margin_px: int = 8
    min_object_pixels: int = 30


RENDER_SETTINGS = RenderSettings()


@dataclass(frozen=True)
class RgbdImage:
    """One rendered view.

    Attributes
    ----------
    rgb
        (h, w, 3) uint8.
    depth_m
        (h, w) float32, metres along the optical axis, exact, 0 where nothing was hit.
    object_mask
        (h, w) bool, True on the object's pixels.
    """

    rgb: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    object_mask: NDArray[np.bool_]


@dataclass(frozen=True)
class PlacedObject:
    """An object standing on the table.

    Attributes
    ----------
    body_ids
        PyBullet bodies of its parts (the segmentation ids of its pixels).
    obj2table
        (4, 4) float: pose of the mesh frame in the table frame, read back from PyBullet; the
        mesh vertices are scaled by the asset's scale before this pose applies.
    height_m
        Height of its top above the table, metres.
    radius_m
        Radius of its bounding sphere about ``centre_table``, metres.
    centre_table
        (3,) float, metres: centre of its bounding box in the table frame.
    """

    body_ids: tuple[int, ...]
    obj2table: NDArray[np.float64]
    height_m: float
    radius_m: float
    centre_table: NDArray[np.float64]


@functools.cache
def _libc() -> ctypes.CDLL | None:
    try:
        return ctypes.CDLL(None)
    except OSError:
        return None


def _libc_fflush() -> None:
    """Flush C stdio buffers, so buffered ``printf`` output goes where fd 1 points now."""
    libc = _libc()
    if libc is not None:
        libc.fflush(None)


@contextlib.contextmanager
def _silenced_stdio() -> Iterator[None]:
    """Point the C-level stdout and stderr at /dev/null (PyBullet's ``b3Printf`` lines)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(AttributeError, ValueError, OSError):
            stream.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        _libc_fflush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def _pybullet() -> ModuleType:
    try:
        with _silenced_stdio():
            import pybullet
    except ImportError as exc:
        raise DatasetError("rendering the built-in data set needs pybullet; "
                           "expected it installed (pip install pybullet), got ImportError") from exc
    return pybullet


def _pose_matrix(position: Sequence[float], quaternion_xyzw: Sequence[float]) -> NDArray[np.float64]:
    from scipy.spatial.transform import Rotation

    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(np.asarray(quaternion_xyzw, dtype=np.float64)).as_matrix()
    pose[:3, 3] = position
    return pose


def projection_matrix_gl(intrinsics: CameraIntrinsics, near_m: float, far_m: float) -> list[float]:
    """PyBullet's projection matrix for ``intrinsics``: 16 floats, column-major.

    Maps OpenGL camera coordinates (x right, y up, looking down -z) to clip space so that
    pixel ``(u, v)`` of the rendered image is the ray through OpenCV pixel ``(u, v)``;
    ``near_m`` and ``far_m`` are the clipping planes, metres.
    """
    w, h = intrinsics.width, intrinsics.height
    # TinyRenderer samples pixel (u, v) at the integer point (u, h - 1 - v) of its bottom-up
    # raster, not at the pixel centre; in top-down continuous coordinates that is (u, v + 1).
    # Placing the principal point there makes each sample the OpenCV ray of (u, v).
    cxc, cyc = intrinsics.cx, intrinsics.cy + 1.0
    proj = np.array([
        [2.0 * intrinsics.fx / w, 0.0, 1.0 - 2.0 * cxc / w, 0.0],
        [0.0, 2.0 * intrinsics.fy / h, 2.0 * cyc / h - 1.0, 0.0],
        [0.0, 0.0, -(far_m + near_m) / (far_m - near_m), -2.0 * far_m * near_m / (far_m - near_m)],
        [0.0, 0.0, -1.0, 0.0],
    ])
    return proj.T.reshape(-1).tolist()


def viewing_distance_m(radius_m: float, intrinsics: CameraIntrinsics, *,
                       settings: RenderSettings = RENDER_SETTINGS) -> float:
    """Camera distance, metres, at which a bounding sphere of ``radius_m`` spans
    ``settings.fill_fraction`` of the vertical field of view (never below the minimum)."""
    half_angle = settings.fill_fraction * intrinsics.vertical_fov_rad / 2.0
    return float(max(settings.min_distance_m, radius_m / np.sin(half_angle)))


def _incidence_angle_rad(depth_m: NDArray[np.float64], intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """(h, w) float, radians: angle between each pixel's ray and the surface normal estimated
    from the depth image's gradients (large at depth edges, where the model is capped)."""
    rays = pixel_rays(intrinsics)
    points = rays * depth_m[..., None]
    normals = np.cross(np.gradient(points, axis=1), np.gradient(points, axis=0))
    norm = np.linalg.norm(normals, axis=-1) * np.linalg.norm(rays, axis=-1)
    cos = np.abs(np.einsum("hwk,hwk->hw", normals, rays)) / np.where(norm > 0, norm, 1.0)
    return np.where(norm > 0, np.arccos(np.clip(cos, 0.0, 1.0)), 0.0)


class TabletopScene:
    """A PyBullet world (``DIRECT``, no display, no GPU) holding a table and one object at a
    time; use as a context manager so the physics server is always disconnected."""

    def __init__(self, *, settings: RenderSettings = RENDER_SETTINGS) -> None:
        self.settings = settings
        self._p = _pybullet()
        with _silenced_stdio():
            self._client = self._p.connect(self._p.DIRECT)
            half = settings.table_half_extent_m
            table_vis = self._p.createVisualShape(
                self._p.GEOM_BOX, halfExtents=[half, half, 0.01], rgbaColor=list(settings.table_rgba),
                physicsClientId=self._client)
            self._table = self._p.createMultiBody(
                baseMass=0, baseVisualShapeIndex=table_vis, basePosition=[0.0, 0.0, -0.01],
                physicsClientId=self._client)
        self._textures: dict[str, int] = {}

    def __enter__(self) -> TabletopScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect from the physics server (idempotent)."""
        if self._client is not None:
            with _silenced_stdio():
                self._p.disconnect(physicsClientId=self._client)
            self._client = None

    def _texture(self, path: str) -> int:
        if path not in self._textures:
            with _silenced_stdio():
                self._textures[path] = self._p.loadTexture(path, physicsClientId=self._client)
        return self._textures[path]

    def place(self, asset: ObjectAsset, *, textured: bool = True) -> PlacedObject:
        """Stand ``asset`` upright on the table, its bounding box centred on the z axis.

        Each mesh part becomes a static body (no collision shape) posed by the visual mesh's own
        bounds, so the rendered surface is exactly the asset's mesh under ``obj2table``.
        ``textured=False`` skips loading texture images (geometry checks do not need them).
        """
        from affordgrasp.datasets._assets import placement_pose

        pose = placement_pose(asset)
        quat = _rotation_to_quat(pose.obj2table[:3, :3])
        position = pose.obj2table[:3, 3].tolist()
        body_ids = []
        with _silenced_stdio():
            for part in asset.parts():
                kwargs: dict[str, object] = {}
                if part.color_rgba is not None:
                    kwargs["rgbaColor"] = list(part.color_rgba)
                visual = self._p.createVisualShape(
                    self._p.GEOM_MESH, fileName=str(part.mesh_path), meshScale=list(asset.scale),
                    physicsClientId=self._client, **kwargs)
                if visual < 0:
                    raise DatasetError(f"expected PyBullet to load the mesh {part.mesh_path}, got an error")
                body = self._p.createMultiBody(baseMass=0, baseVisualShapeIndex=visual, basePosition=position,
                                               baseOrientation=quat, physicsClientId=self._client)
                body_ids.append(body)
        for body, part in zip(body_ids, asset.parts(), strict=True):
            if textured and part.texture_path is not None:
                texture = self._texture(str(part.texture_path))
                with _silenced_stdio():
                    self._p.changeVisualShape(body, -1, textureUniqueId=texture, physicsClientId=self._client)
        pos, orn = self._p.getBasePositionAndOrientation(body_ids[0], physicsClientId=self._client)
        obj2table = _pose_matrix(pos, orn)
        return PlacedObject(body_ids=tuple(body_ids), obj2table=obj2table, height_m=pose.height_m,
                            radius_m=pose.radius_m, centre_table=np.array([0.0, 0.0, pose.height_m / 2.0]))

    def remove(self, placed: PlacedObject) -> None:
        """Take ``placed`` off the table."""
        with _silenced_stdio():
            for body in placed.body_ids:
                self._p.removeBody(body, physicsClientId=self._client)

    def render(self, placed: PlacedObject, cam2table: NDArray[np.floating],
               intrinsics: CameraIntrinsics) -> RgbdImage:
        """Render RGB, exact depth and the object's mask from ``cam2table`` (OpenCV axes)."""
        s = self.settings
        gl_axes = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera axes -> OpenGL camera axes
        view = np.linalg.inv(np.asarray(cam2table, dtype=np.float64) @ gl_axes)
        _, _, rgba, zbuffer, seg = self._p.getCameraImage(
            intrinsics.width, intrinsics.height,
            viewMatrix=view.T.reshape(-1).tolist(),
            projectionMatrix=projection_matrix_gl(intrinsics, s.near_m, s.far_m),
            lightDirection=list(s.light_direction), shadow=int(s.shadow),
            renderer=self._p.ER_TINY_RENDERER, physicsClientId=self._client)
        shape = (intrinsics.height, intrinsics.width)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(*shape, 4)[..., :3].copy()
        seg = np.asarray(seg).reshape(shape)
        zbuf = np.asarray(zbuffer, dtype=np.float64).reshape(shape)
        depth = s.far_m * s.near_m / (s.far_m - (s.far_m - s.near_m) * zbuf)
        depth[seg < 0] = 0.0  # nothing hit: beyond the table
        return RgbdImage(rgb=rgb, depth_m=depth.astype(np.float32), object_mask=np.isin(seg, placed.body_ids))


def _rotation_to_quat(rotation: NDArray[np.floating]) -> list[float]:
    """x y z w quaternion of a (3, 3) rotation."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(rotation, dtype=np.float64)).as_quat().tolist()
