"""The superellipsoid model of thesis chapter 3 (Jaklič, Leonardis & Solina's notation).

Object frame: the superquadric is centred at the origin with its semi-axes ``a1, a2, a3`` along
x, y, z. The inside-outside function (thesis eq. 3.1) is::

    F(x, y, z) = ((|x|/a1)^(2/e2) + (|y|/a2)^(2/e2))^(e2/e1) + (|z|/a3)^(2/e1)

``F < 1`` inside, ``F = 1`` on the surface, ``F > 1`` outside; ``e1`` shapes the profile along z
and ``e2`` the x-y cross-section (1 = round, -> 0 = square, 2 = diamond).

Cloud frame: ``p_cloud = rotation @ p_obj + translation``, so the columns of ``rotation`` are the
object's axes expressed in the cloud's frame. Euler angles are intrinsic Z-Y-X (``phi`` about z,
then ``theta`` about the new y, then ``psi`` about the newest x), radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation
from scipy.special import beta

from affordgrasp._checks import as_vector
from affordgrasp.errors import InputError
from affordgrasp.geometry._sqmath import log_inside_outside, unit_normals

__all__ = ["Superquadric", "SuperquadricLimits", "LIMITS"]


@dataclass(frozen=True)
class SuperquadricLimits:
    """Admissible parameter ranges, shared by the model and the fitter.

    Attributes
    ----------
    exponent_min, exponent_max
        Bounds of ``e1`` and ``e2`` (dimensionless). Below 0.1 the inside-outside function is
        numerically a box indicator; above 2 the shape is no longer convex.
    scale_min_m
        Smallest admissible semi-axis, metres.
    """

    exponent_min: float = 0.1
    exponent_max: float = 2.0
    scale_min_m: float = 1e-4


LIMITS = SuperquadricLimits()


@dataclass(frozen=True, eq=False)
class Superquadric:
    """A posed superellipsoid: a frozen value object with 11 degrees of freedom.

    Attributes
    ----------
    scale
        (3,) float, metres: semi-axes ``(a1, a2, a3)`` along the object's x, y, z.
    exponents
        (2,) float: ``(e1, e2)`` as in thesis eq. 3.1, each in ``[0.1, 2]``.
    rotation
        (3, 3) float: object axes in the cloud frame, ``p_cloud = rotation @ p_obj + translation``.
    translation
        (3,) float, metres: the centre in the cloud frame.
    """

    scale: NDArray[np.float64]
    exponents: NDArray[np.float64]
    rotation: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))
    translation: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        scale = as_vector(self.scale, "scale", ravel=True)
        exponents = as_vector(self.exponents, "exponents", size=2, ravel=True)
        rotation = np.array(self.rotation, dtype=np.float64)
        translation = as_vector(self.translation, "translation", ravel=True)
        if np.any(scale < LIMITS.scale_min_m):
            raise InputError(f"expected semi-axes >= {LIMITS.scale_min_m} m, got {scale.tolist()}")
        if np.any(exponents < LIMITS.exponent_min - 1e-12) or np.any(
            exponents > LIMITS.exponent_max + 1e-12
        ):
            raise InputError(
                f"expected exponents in [{LIMITS.exponent_min}, {LIMITS.exponent_max}], "
                f"got {exponents.tolist()}"
            )
        if rotation.shape != (3, 3) or not np.all(np.isfinite(rotation)):
            raise InputError(f"expected a finite (3, 3) rotation, got shape {rotation.shape}")
        if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6) or np.linalg.det(rotation) < 0:
            raise InputError("expected a proper rotation matrix (orthonormal, det +1)")
        for name, value in (
            ("scale", scale),
            ("exponents", exponents),
            ("rotation", rotation),
            ("translation", translation),
        ):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ conversions
    @classmethod
    def from_parameters(cls, parameters: ArrayLike) -> Superquadric:
        """Build from the thesis's 11-vector ``(a1, a2, a3, e1, e2, tx, ty, tz, phi, theta, psi)``.

        Semi-axes and translation in metres, angles in radians (intrinsic Z-Y-X).
        """
        lam = as_vector(parameters, "parameters", size=11, ravel=True)
        rotation = Rotation.from_euler("ZYX", lam[8:11]).as_matrix()
        return cls(scale=lam[0:3], exponents=lam[3:5], rotation=rotation, translation=lam[5:8])

    @classmethod
    def from_pose(cls, scale: ArrayLike, exponents: ArrayLike, obj2cloud: ArrayLike) -> Superquadric:
        """Build from shape parameters and a 4x4 homogeneous transform object -> cloud frame."""
        pose = np.asarray(obj2cloud, dtype=np.float64)
        if pose.shape != (4, 4) or not np.allclose(pose[3], [0, 0, 0, 1]):
            raise InputError(f"expected a (4, 4) homogeneous transform, got shape {pose.shape}")
        return cls(scale=scale, exponents=exponents, rotation=pose[:3, :3], translation=pose[:3, 3])

    @property
    def parameters(self) -> NDArray[np.float64]:
        """The 11-vector ``(a1, a2, a3, e1, e2, tx, ty, tz, phi, theta, psi)``."""
        return np.concatenate([self.scale, self.exponents, self.translation, self.euler_zyx])

    @property
    def euler_zyx(self) -> NDArray[np.float64]:
        """(3,) radians: ``(phi, theta, psi)``, intrinsic rotations about z, y', x''."""
        return Rotation.from_matrix(self.rotation).as_euler("ZYX")

    @property
    def quaternion_xyzw(self) -> NDArray[np.float64]:
        """(4,) unit quaternion of ``rotation``, scalar last (ROS order)."""
        return Rotation.from_matrix(self.rotation).as_quat()

    @property
    def obj2cloud(self) -> NDArray[np.float64]:
        """(4, 4) homogeneous transform from the object frame to the cloud frame."""
        pose = np.eye(4)
        pose[:3, :3] = self.rotation
        pose[:3, 3] = self.translation
        return pose

    def cloud_from_obj(self, points_obj: ArrayLike) -> NDArray[np.float64]:
        """(n, 3) points in the object frame -> (n, 3) points in the cloud frame."""
        return np.asarray(points_obj, dtype=np.float64) @ self.rotation.T + self.translation

    def obj_from_cloud(self, points_cloud: ArrayLike) -> NDArray[np.float64]:
        """(n, 3) points in the cloud frame -> (n, 3) points in the object frame."""
        return (np.asarray(points_cloud, dtype=np.float64) - self.translation) @ self.rotation

    # ------------------------------------------------------------------ geometry
    @cached_property
    def volume(self) -> float:
        """Enclosed volume, cubic metres (Jaklič et al., eq. 2.60)."""
        a1, a2, a3 = self.scale
        e1, e2 = self.exponents
        return float(2.0 * a1 * a2 * a3 * e1 * e2 * beta(e1 / 2 + 1, e1) * beta(e2 / 2, e2 / 2))

    def inside_outside(self, points_cloud: ArrayLike) -> NDArray[np.float64]:
        """Thesis eq. 3.1 at (n, 3) points in the cloud frame: < 1 inside, 1 on, > 1 outside.

        Evaluated in the log domain, so far points and small exponents do not overflow.
        """
        return np.exp(self._log_inside_outside(self.obj_from_cloud(points_cloud)))

    def contains(self, points_cloud: ArrayLike) -> NDArray[np.bool_]:
        """(n,) bool: which points lie inside or on the surface."""
        return self._log_inside_outside(self.obj_from_cloud(points_cloud)) <= 0.0

    def radial_distance(self, points_cloud: ArrayLike) -> NDArray[np.float64]:
        """(n,) metres: distance from each point to the surface along the ray from the centre.

        A close approximation of the Euclidean distance for points near the surface
        (Whaite & Ferrie); signed, positive outside.
        """
        points_obj = self.obj_from_cloud(points_cloud)
        log_f = self._log_inside_outside(points_obj)
        norm = np.linalg.norm(points_obj, axis=-1)
        return norm * (1.0 - np.exp(-0.5 * self.exponents[0] * log_f))

    def normals(self, points_cloud: ArrayLike) -> NDArray[np.float64]:
        """(n, 3) outward unit normals, cloud frame, of the level sets of F through the points.

        On the surface these are the surface normals; elsewhere the normal of the scaled copy
        of the surface through the point. Analytic gradient of eq. 3.1.
        """
        return unit_normals(self.obj_from_cloud(points_cloud), self.scale, self.exponents) @ self.rotation.T

    def _log_inside_outside(self, points_obj: NDArray[np.float64]) -> NDArray[np.float64]:
        return log_inside_outside(points_obj, self.scale, self.exponents)

    # ------------------------------------------------------------------ surfaces
    def surface_grid(self, spacing_m: float) -> tuple[NDArray[np.float64], list[NDArray[np.int64]]]:
        """Rings of surface points, object frame: the structure of :meth:`to_mesh`.

        Rings run around z at heights placed at equal arc length of the z profile (measured at
        the x-y section's mean radius); each ring holds points at equal arc length of its
        section, as many as its perimeter allows at ``spacing_m``. Parametric sampling at equal
        angles would crowd the curved parts.

        Returns the (n, 3) points (metres) and, per ring from bottom to top, the indices of its
        points (the first and last ring are the poles, one point each).
        """
        grid = self._rings(spacing_m, widest=False)
        starts = np.concatenate([[0], np.cumsum(grid.counts)[:-1]])
        rings = [np.arange(s, s + c) for s, c in zip(starts, grid.counts, strict=True)]
        return grid.points_obj, rings

    def sample_surface(self, spacing_m: float) -> NDArray[np.float64]:
        """(n, 3) near equal-distance surface points about ``spacing_m`` apart, cloud frame.

        Along each ring the spacing is exact. Across rings, the rings are laid out for the
        section's widest direction; elsewhere, where rings crowd, a point is kept only where
        the distance between rings *at that point* (the profile's arc length there) crosses
        the next multiple of ``spacing_m`` since the ring below. That keeps a near-constant
        spacing on elongated sections too, where one profile for all directions cannot.
        """
        grid = self._rings(spacing_m, widest=True)
        a1, a2, a3 = self.scale
        power = 2.0 / self.exponents[1] - 1.0
        # Consecutive rings are scaled copies of the section: at a point q of it they lie
        # (q . n) * d_rho apart in the section plane, n the section's unit normal at q.
        normal = np.column_stack(
            [
                np.sign(grid.section_x) * np.abs(grid.section_x) ** power / a1,
                np.sign(grid.section_y) * np.abs(grid.section_y) ** power / a2,
            ]
        )
        support = (a1 * grid.section_x * normal[:, 0] + a2 * grid.section_y * normal[:, 1]) / np.linalg.norm(
            normal, axis=1
        )
        d_rho, d_height = np.diff(grid.rho), np.diff(grid.height)
        # The (rings x points) table of arc lengths is the cost here: built in place, as a
        # square root of squares (np.hypot is several times slower on it), and summed down its
        # columns one row at a time (np.cumsum does not vectorise across them: 6x slower).
        arc = np.multiply.outer(d_rho, support)
        np.square(arc, out=arc)
        arc += np.square(a3 * d_height)[:, None]
        np.sqrt(arc, out=arc)
        for j in range(1, arc.shape[0]):  # row j: arc length from the bottom pole to ring j + 1
            np.add(arc[j - 1], arc[j], out=arc[j])
        columns = np.arange(grid.ring_of.size)
        ring = grid.ring_of
        level = np.floor(arc[np.maximum(ring - 1, 0), columns] * (ring > 0) / spacing_m + 0.5)
        below = np.floor(arc[np.maximum(ring - 2, 0), columns] * (ring > 1) / spacing_m + 0.5)
        keep = (level > below) | (ring == 0) | (ring == grid.counts.size - 1)
        return self.cloud_from_obj(grid.points_obj[keep])

    def _rings(self, spacing_m: float, *, widest: bool) -> _Rings:
        if not spacing_m > 0:
            raise InputError(f"expected a positive spacing in metres, got {spacing_m}")
        a1, a2, a3 = self.scale
        e1, e2 = self.exponents
        xy_table = _ArcTable(a1, a2, e2, full_turn=True)
        radius_xy = max(a1, a2) if widest else xy_table.length / (2 * np.pi)
        profile = _ArcTable(radius_xy, a3, e1, full_turn=False)
        n_rings = max(2, int(np.ceil(profile.length / spacing_m)))
        rho, height = profile.points_at(np.linspace(0.0, profile.length, n_rings + 1))
        rho[[0, -1]] = 0.0  # exact poles
        ring_len = np.abs(rho) * xy_table.length
        counts = np.where(ring_len > 0, np.maximum(3, np.ceil(ring_len / spacing_m)), 1).astype(int)
        ring_of = np.repeat(np.arange(counts.size), counts)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        slot = np.arange(ring_of.size) - starts[ring_of]
        # Alternate rings are offset by half a step so neighbours form triangles, not squares.
        fraction = (slot + 0.5 * (ring_of % 2)) / counts[ring_of]
        section_x, section_y = xy_table.points_at(fraction * xy_table.length)
        points_obj = np.column_stack(
            [a1 * rho[ring_of] * section_x, a2 * rho[ring_of] * section_y, a3 * height[ring_of]]
        )
        return _Rings(points_obj, ring_of, counts, rho, height, section_x, section_y)

    def to_mesh(self, spacing_m: float | None = None):  # -> trimesh.Trimesh
        """A closed, outward-oriented triangle mesh of the surface in the cloud frame.

        ``spacing_m`` defaults to 1/40 of the largest semi-axis, or 1/8 of the smallest if that
        is finer, so thin shapes keep their volume.
        """
        import trimesh

        spacing = float(min(self.scale.max() / 40, self.scale.min() / 8)) if spacing_m is None else spacing_m
        points_obj, rings = self.surface_grid(spacing)
        faces = [_stitch(lower, upper) for lower, upper in zip(rings[:-1], rings[1:], strict=True)]
        mesh = trimesh.Trimesh(
            vertices=self.cloud_from_obj(points_obj), faces=np.concatenate(faces), process=False
        )
        mesh.fix_normals()
        return mesh


@dataclass(frozen=True)
class _Rings:
    """Ring samples: points (n, 3), ring index per point, points per ring, the rings' normalised
    profile coordinates (rho, height), and each point's normalised section coordinates."""

    points_obj: NDArray[np.float64]
    ring_of: NDArray[np.int64]
    counts: NDArray[np.int64]
    rho: NDArray[np.float64]
    height: NDArray[np.float64]
    section_x: NDArray[np.float64]
    section_y: NDArray[np.float64]


class _ArcTable:
    """Arc length along the superellipse ``|x/a|^(2/e) + |y/b|^(2/e) = 1``, inverted by interpolation.

    Tabulated over the polar angle of the normalised point rather than the parametric angle:
    the parametric form ``(cos^e t, sin^e t)`` races along flat sides when ``e`` is small, which
    defeats linear interpolation of the table.
    """

    _SAMPLES = 4097

    def __init__(self, a: float, b: float, exponent: float, *, full_turn: bool) -> None:
        lo, hi = (-np.pi, np.pi) if full_turn else (-np.pi / 2, np.pi / 2)
        self._exponent = exponent
        self._angles = np.linspace(lo, hi, self._SAMPLES)
        c, s = self.unit_point(self._angles)
        steps = np.hypot(a * np.diff(c), b * np.diff(s))
        self._arc = np.concatenate([[0.0], np.cumsum(steps)])
        self.length = float(self._arc[-1])

    def unit_point(self, angles: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Normalised coordinates ``(x/a, y/b)`` of the curve point at each polar angle."""
        cos, sin = np.cos(angles), np.sin(angles)
        power = 2.0 / self._exponent
        with np.errstate(divide="ignore"):
            log_norm = np.logaddexp(power * np.log(np.abs(cos)), power * np.log(np.abs(sin)))
        radius = np.exp(-log_norm / power)
        return radius * cos, radius * sin

    def points_at(self, arc_lengths: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Normalised coordinates of the points at the given arc lengths from the start."""
        return self.unit_point(np.interp(arc_lengths, self._arc, self._angles))


def _stitch(lower: NDArray[np.int64], upper: NDArray[np.int64]) -> NDArray[np.int64]:
    """Triangles joining two closed rings of any sizes (a pole is a ring of one point)."""
    n_lo, n_up = lower.size, upper.size
    # Walk both rings by normalised position, always advancing the one that lags behind.
    pos_lo = (np.arange(n_lo + 1)) / n_lo
    pos_up = (np.arange(n_up + 1) + 0.5) / n_up
    order = np.argsort(np.concatenate([pos_lo[1:], pos_up[1:]]), kind="stable")
    advance_lo = order < n_lo
    i = np.concatenate([[0], np.cumsum(advance_lo)])
    j = np.concatenate([[0], np.cumsum(~advance_lo)])
    a = lower[i[:-1] % n_lo]
    b = upper[j[:-1] % n_up]
    # Each step's third vertex is the next point of whichever ring advances.
    c = np.where(advance_lo, lower[i[1:] % n_lo], upper[j[1:] % n_up])
    tris_arr = np.column_stack([a, c, b]).astype(np.int64)
    keep = (tris_arr[:, 0] != tris_arr[:, 1]) & (tris_arr[:, 1] != tris_arr[:, 2])
    return tris_arr[keep & (tris_arr[:, 0] != tris_arr[:, 2])]
