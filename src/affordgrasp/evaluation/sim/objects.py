"""The object in PyBullet: its mesh at its true pose on the table, with a mass and a friction.

Mass and friction come from the object's annotated texture (``builtin_objects.csv``, thesis
table 4.1), as :data:`MATERIALS` lists them:

============  =====================  ==================
texture       bulk density, kg/m^3   friction (Coulomb)
============  =====================  ==================
aluminium     400                    0.40
cardboard     300                    0.50
coarse        600                    0.60
fabric        120                    0.80
glass         600                    0.35
plastic       400                    0.45
rubber        250                    0.90
smooth        700                    0.40
============  =====================  ==================

The density is a *bulk* one, of the whole object over the volume of its convex hull (a can
partly full, a box of cereal, a hollow rubber toy), so ``mass = density x hull volume``,
clipped to ``[min_mass_kg, max_mass_kg]`` of :class:`ObjectPhysics` (defaults 0.02 and 1.5 kg).
An unknown texture takes :data:`DEFAULT_MATERIAL` (400 kg/m^3, 0.5). The finger pads of
pybullet_data's Panda have a friction of 1.0 and PyBullet multiplies the two, so the grasp's
friction coefficient is the object's.

Collision shape: PyBullet simulates a moving mesh as its convex hull, so the object is the
convex hull of its surface (a mug's opening is closed over; the opening check of
:mod:`affordgrasp.evaluation.sim.checks` uses the real mesh).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import DatasetError, InputError

__all__ = ["DEFAULT_MATERIAL", "MATERIALS", "Material", "ObjectPhysics", "SimObject", "sim_object"]


@dataclass(frozen=True)
class Material:
    """Bulk density (kg/m^3, over the convex hull's volume) and Coulomb friction coefficient."""

    density_kg_m3: float
    friction: float


MATERIALS: Mapping[str, Material] = MappingProxyType({
    "aluminium": Material(400.0, 0.40),
    "cardboard": Material(300.0, 0.50),
    "coarse": Material(600.0, 0.60),
    "fabric": Material(120.0, 0.80),
    "glass": Material(600.0, 0.35),
    "plastic": Material(400.0, 0.45),
    "rubber": Material(250.0, 0.90),
    "smooth": Material(700.0, 0.40),
})
DEFAULT_MATERIAL = Material(400.0, 0.5)


@dataclass(frozen=True)
class ObjectPhysics:
    """Bounds of the object's mass, kilograms."""

    min_mass_kg: float = 0.02
    max_mass_kg: float = 1.5

    def __post_init__(self) -> None:
        if not (0 < self.min_mass_kg <= self.max_mass_kg and np.isfinite(self.max_mass_kg)):
            raise InputError(f"expected 0 < min_mass_kg <= max_mass_kg, got {self.min_mass_kg} and {self.max_mass_kg}")


@dataclass(frozen=True, eq=False)
class SimObject:
    """An object ready for PyBullet, table frame (z up, the table top at z = 0), metres.

    Attributes
    ----------
    name
        The object's name.
    vertices_m, faces
        (v, 3) float and (f, 3) int: the real surface, table frame (for the checks).
    hull_vertices_m
        (h, 3) float: the convex hull's vertices relative to ``com_m`` (the collision shape).
    com_m
        (3,) the hull's centre of mass, table frame.
    mass_kg, friction
        As :data:`MATERIALS` gives them for ``texture``.
    texture
        The annotated texture the material came from.
    height_m
        Top of the object above the table, metres.
    """

    name: str
    vertices_m: NDArray[np.float64]
    faces: NDArray[np.int64]
    hull_vertices_m: NDArray[np.float64]
    com_m: NDArray[np.float64]
    mass_kg: float
    friction: float
    texture: str
    height_m: float

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "mass_kg": self.mass_kg, "friction": self.friction, "texture": self.texture,
                "height_m": self.height_m, "hull_vertices": int(len(self.hull_vertices_m))}


def sim_object(name: str, mesh: Any, texture: str, *, physics: ObjectPhysics = ObjectPhysics()) -> SimObject:
    """The object of ``mesh`` (a ``trimesh.Trimesh`` in the table frame, metres) with the
    material of ``texture``.

    Raises
    ------
    DatasetError
        The mesh has no volume (fewer than four points off one plane) or non-finite vertices.
    """
    vertices = np.asarray(getattr(mesh, "vertices", ()), dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(getattr(mesh, "faces", ()), dtype=np.int64).reshape(-1, 3)
    if len(vertices) < 4 or not np.all(np.isfinite(vertices)):
        raise DatasetError(f"{name}: expected a mesh of finite vertices with a volume, got {len(vertices)} vertices")
    hull = _hull(vertices)
    if hull.volume <= 0:
        raise DatasetError(f"{name}: expected a mesh with a volume, got a flat one")
    material = MATERIALS.get(texture, DEFAULT_MATERIAL)
    mass = float(np.clip(material.density_kg_m3 * hull.volume, physics.min_mass_kg, physics.max_mass_kg))
    com = np.asarray(hull.center_mass, dtype=np.float64)
    return SimObject(name=name, vertices_m=vertices, faces=faces,
                     hull_vertices_m=np.asarray(hull.vertices, dtype=np.float64) - com, com_m=com, mass_kg=mass,
                     friction=material.friction, texture=texture, height_m=float(vertices[:, 2].max()))


def _hull(vertices: NDArray[np.float64]) -> Any:
    import trimesh

    try:
        return trimesh.convex.convex_hull(vertices)
    except Exception as exc:  # qhull raises its own types on degenerate input
        raise DatasetError(f"expected a mesh with a volume, got one whose hull fails ({exc})") from None
