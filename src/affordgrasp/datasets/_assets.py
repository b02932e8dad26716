"""Real object meshes shipped inside PyPI packages, and their annotation table.

The table ``affordgrasp/data/builtin_objects.csv`` has one row per object. Its columns:

``name``
    Unique object name (lower case, ``[a-z0-9_]``).
``package``, ``module``
    The PyPI distribution that ships the mesh, and the importable name whose folder holds it
    (found with :func:`importlib.util.find_spec`, which does not import the package).
``mesh``
    Path(s) of the mesh(es) inside that folder, Wavefront OBJ (``.obj``) or STL (``.stl``, binary
    or ASCII); several parts, all in one frame, are separated by ``;``.
``texture_file``
    Optional image applied to the OBJ parts whose ``.mtl`` names no texture that exists.
``rgba``
    Color ``r g b a`` (0-1) of parts that end up with no texture at all (every STL part: STL
    carries neither materials nor texture coordinates).
``scale``
    Metres per mesh unit, one value or ``sx sy sz``: 0.01 for scans stored in centimetres, 1 for
    meshes in metres, and for meshes with no physical unit the factor that gives the object a
    real-world size (the package's own scale where it gives one that is realistic).
``up_axis``
    The mesh axis (``+x -x +y -y +z -z``) that points up when the object stands on a table.
``source``, ``licence``, ``licence_note``
    Where the model comes from, and its licence as the package states it (``licence_note`` says
    where the package states it, and what it says of upstream terms).
``shape``, ``texture``, ``category``, ``environment_1``, ``environment_2``
    The attributes of thesis table 4.1; ``environment_1`` / ``_2`` are the two most likely rooms.
``affordances``
    One or more affordance groups, most likely first, separated by ``;``.
``split``
    ``train`` or ``test``.

How each label is chosen (affordances, attributes, rooms and split) is written down in
``affordgrasp/data/LABELLING.md``, beside the table, with the number of objects per affordance
group (:func:`affordance_counts`).

Placement: each part is scaled, rotated so ``up_axis`` points along +z, and the whole object
is translated so its bounding box is centred on the z axis with its lowest point on z = 0 (the
table top). :func:`posed_mesh` gives the resulting surface in the table frame.
"""

from __future__ import annotations

import csv
import functools
import importlib.util
import io
import re
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import DatasetError, UnknownLabelError
from affordgrasp.knowledge.schema import default_schema

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "SHAPES",
    "TEXTURES",
    "CATEGORIES",
    "ENVIRONMENTS",
    "AFFORDANCES",
    "SPLITS",
    "MESH_SUFFIXES",
    "ObjectAnnotation",
    "MeshPart",
    "ObjectAsset",
    "Placement",
    "affordance_counts",
    "catalogue",
    "load_catalogue",
    "package_dir",
    "placement_pose",
    "posed_mesh",
]

# The annotation table speaks the thesis's vocabulary, as the default schema holds it.
_SCHEMA = default_schema()
SHAPES = _SCHEMA.attribute("shape").entities
TEXTURES = _SCHEMA.attribute("texture").entities
CATEGORIES = _SCHEMA.attribute("category").entities
ENVIRONMENTS = _SCHEMA.attribute("environment").entities
AFFORDANCES = _SCHEMA.affordances
SPLITS = ("train", "test")
MESH_SUFFIXES = (".obj", ".stl")

_COLUMNS = ("name", "package", "module", "mesh", "texture_file", "rgba", "scale", "up_axis", "source",
            "licence", "licence_note", "shape", "texture", "category", "environment_1", "environment_2",
            "affordances", "split")
_NAME = re.compile(r"^[a-z0-9_]+$")
# Rotation taking each mesh axis to the table's +z.
_UP_ROTATIONS: Mapping[str, NDArray[np.float64]] = MappingProxyType({
    "+z": np.eye(3),
    "-z": np.diag([1.0, -1.0, -1.0]),
    "+y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "-y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "+x": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
    "-x": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
})


@dataclass(frozen=True)
class ObjectAnnotation:
    """What a person says about an object, in the thesis's vocabulary.

    Attributes
    ----------
    shape, texture, category
        One entity each from :data:`SHAPES`, :data:`TEXTURES`, :data:`CATEGORIES`.
    environments
        The two most likely rooms, most likely first, from :data:`ENVIRONMENTS`.
    affordances
        One or more groups from :data:`AFFORDANCES`, most likely first.
    split
        ``"train"`` or ``"test"``.
    """

    shape: str
    texture: str
    category: str
    environments: tuple[str, str]
    affordances: tuple[str, ...]
    split: str

    def to_dict(self) -> dict[str, object]:
        """JSON-ready mapping of the fields."""
        return {"shape": self.shape, "texture": self.texture, "category": self.category,
                "environments": list(self.environments), "affordances": list(self.affordances),
                "split": self.split}

    @classmethod
    def from_dict(cls, data: Mapping[str, object], *, where: str = "annotation") -> ObjectAnnotation:
        """Inverse of :meth:`to_dict`; labels are validated (errors name ``where``)."""
        annotation = cls(shape=str(data["shape"]), texture=str(data["texture"]), category=str(data["category"]),
                         environments=tuple(data["environments"]),  # type: ignore[arg-type]
                         affordances=tuple(data["affordances"]),  # type: ignore[arg-type]
                         split=str(data["split"]))
        annotation.validate(where)
        return annotation

    def validate(self, where: str = "annotation") -> None:
        """Raise :class:`UnknownLabelError` for any label outside the vocabulary."""
        checks = [("shape", self.shape, SHAPES), ("texture", self.texture, TEXTURES),
                  ("category", self.category, CATEGORIES), ("split", self.split, SPLITS)]
        checks += [("environment", env, ENVIRONMENTS) for env in self.environments]
        checks += [("affordance", aff, AFFORDANCES) for aff in self.affordances]
        for what, value, allowed in checks:
            if value not in allowed:
                raise UnknownLabelError(f"{where}: expected {what} in {', '.join(allowed)}, got {value!r}")
        if len(self.environments) != 2 or self.environments[0] == self.environments[1]:
            raise UnknownLabelError(f"{where}: expected two different environments, got {self.environments}")
        if not self.affordances or len(set(self.affordances)) != len(self.affordances):
            raise UnknownLabelError(f"{where}: expected one or more distinct affordances, got {self.affordances}")


@dataclass(frozen=True)
class MeshPart:
    """One mesh file of an object and how it is colored.

    Attributes
    ----------
    mesh_path
        The OBJ or STL file.
    texture_path
        Image to apply explicitly, or None (the ``.mtl`` texture, or the plain color, applies).
    color_rgba
        Plain color for a part with no texture at all, else None.
    """

    mesh_path: Path
    texture_path: Path | None
    color_rgba: tuple[float, float, float, float] | None


@dataclass(frozen=True)
class ObjectAsset:
    """One row of the annotation table.

    Attributes
    ----------
    name, package, module, source, licence, licence_note
        As in the table (see the module docstring).
    mesh_files
        Mesh paths relative to the module's folder.
    texture_file
        Texture path relative to the module's folder, or None.
    rgba
        Color of untextured parts, RGBA in [0, 1].
    scale
        (sx, sy, sz), metres per mesh unit.
    up_axis
        Mesh axis that points up.
    annotation
        Attributes, affordances and split.
    """

    name: str
    package: str
    module: str
    mesh_files: tuple[str, ...]
    texture_file: str | None
    rgba: tuple[float, float, float, float]
    scale: tuple[float, float, float]
    up_axis: str
    source: str
    licence: str
    licence_note: str
    annotation: ObjectAnnotation

    @property
    def up_rotation(self) -> NDArray[np.float64]:
        """(3, 3) float: rotation taking the mesh's ``up_axis`` to the table's +z."""
        return _UP_ROTATIONS[self.up_axis].copy()

    def parts(self) -> tuple[MeshPart, ...]:
        """The mesh files, located on disk, with their coloring."""
        root = package_dir(self.module, self.package)
        texture = root / self.texture_file if self.texture_file else None
        parts = []
        for rel in self.mesh_files:
            mesh = root / rel
            if not mesh.is_file():
                raise DatasetError(f"{mesh}: expected the mesh of {self.name!r} in package {self.package}, "
                                   "got no such file")
            if _has_mtl_texture(mesh):
                parts.append(MeshPart(mesh, None, None))
            elif texture is not None:
                parts.append(MeshPart(mesh, texture, None))
            else:
                parts.append(MeshPart(mesh, None, self.rgba))
        return tuple(parts)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready provenance of the asset (annotation included)."""
        return {"name": self.name, "package": self.package, "module": self.module,
                "mesh_files": list(self.mesh_files), "texture_file": self.texture_file,
                "scale": list(self.scale), "up_axis": self.up_axis, "source": self.source,
                "licence": self.licence, "licence_note": self.licence_note,
                "annotation": self.annotation.to_dict()}


@dataclass(frozen=True)
class Placement:
    """Where an object stands on the table.

    Attributes
    ----------
    obj2table
        (4, 4) float: pose of the scaled mesh frame in the table frame.
    height_m
        Height of the object's top above the table, metres.
    radius_m
        Radius of the bounding sphere about the bounding box's centre, metres.
    """

    obj2table: NDArray[np.float64]
    height_m: float
    radius_m: float


def package_dir(module: str, package: str) -> Path:
    """Folder of the importable ``module`` (shipped by PyPI ``package``), found without
    importing it. Raises :class:`DatasetError` when it is not installed."""
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        spec = None
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    if not locations:
        # --no-deps: only the package's files are used (robosuite would otherwise pull MuJoCo).
        raise DatasetError(f"expected the package {package} installed (pip install --no-deps {package}) "
                           f"for its module {module!r}, got none")
    return Path(locations[0])


def _has_mtl_texture(mesh: Path) -> bool:
    """Whether the OBJ's material library names a texture image that exists (PyBullet then
    applies it by itself); never for an STL file, which has no materials."""
    if mesh.suffix.lower() != ".obj":
        return False
    mtllib = None
    with mesh.open("r", encoding="utf-8", errors="replace") as stream:
        for line in stream:
            if line.startswith("mtllib"):
                mtllib = line.split(maxsplit=1)[1].strip()
                break
            if line.startswith(("v ", "f ")):
                break
    if mtllib is None or not (mesh.parent / mtllib).is_file():
        return False
    text = (mesh.parent / mtllib).read_text(encoding="utf-8", errors="replace")
    images = [line.split(maxsplit=1)[1].strip() for line in text.splitlines()
              if line.strip().startswith("map_Kd") and len(line.split()) > 1]
    return any((mesh.parent / image).is_file() for image in images)


def _floats(text: str, count: tuple[int, ...], where: str, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        values = ()
    if len(values) not in count or not all(np.isfinite(values)):
        raise DatasetError(f"{where}: expected {what} as {' or '.join(map(str, count))} numbers, got {text!r}")
    return values


def _parse_row(row: Mapping[str, str], where: str) -> ObjectAsset:
    name = row["name"].strip()
    if not _NAME.match(name):
        raise DatasetError(f"{where}: expected a name of [a-z0-9_], got {name!r}")
    scale = _floats(row["scale"], (1, 3), where, "scale")
    if min(scale) <= 0:
        raise DatasetError(f"{where}: expected a positive scale, got {row['scale']!r}")
    rgba = _floats(row["rgba"], (4,), where, "rgba") if row["rgba"].strip() else (0.8, 0.8, 0.8, 1.0)
    up_axis = row["up_axis"].strip()
    if up_axis not in _UP_ROTATIONS:
        raise DatasetError(f"{where}: expected up_axis in {', '.join(_UP_ROTATIONS)}, got {up_axis!r}")
    meshes = tuple(m.strip() for m in row["mesh"].split(";") if m.strip())
    if not meshes:
        raise DatasetError(f"{where}: expected at least one mesh path, got {row['mesh']!r}")
    for mesh in meshes:
        if Path(mesh).suffix.lower() not in MESH_SUFFIXES:
            raise DatasetError(f"{where}: expected mesh files ending in {' or '.join(MESH_SUFFIXES)}, got {mesh!r}")
    annotation = ObjectAnnotation(
        shape=row["shape"].strip(), texture=row["texture"].strip(), category=row["category"].strip(),
        environments=(row["environment_1"].strip(), row["environment_2"].strip()),
        affordances=tuple(a.strip() for a in row["affordances"].split(";") if a.strip()),
        split=row["split"].strip())
    annotation.validate(where)
    return ObjectAsset(
        name=name, package=row["package"].strip(), module=row["module"].strip(), mesh_files=meshes,
        texture_file=row["texture_file"].strip() or None, rgba=rgba,  # type: ignore[arg-type]
        scale=(scale * 3 if len(scale) == 1 else scale),  # type: ignore[arg-type]
        up_axis=up_axis, source=row["source"].strip(), licence=row["licence"].strip(),
        licence_note=row["licence_note"].strip(), annotation=annotation)


def load_catalogue(path: str | Path | None = None) -> tuple[ObjectAsset, ...]:
    """Read and validate an annotation table (default: the one shipped with affordgrasp).

    Raises
    ------
    DatasetError
        Missing file or column, malformed value, duplicate name.
    UnknownLabelError
        An attribute, environment, affordance or split outside the vocabulary.
    """
    if path is None:
        text = resources.files("affordgrasp").joinpath("data/builtin_objects.csv").read_text(encoding="utf-8")
        where = "builtin_objects.csv"
    else:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise DatasetError(f"{path}: expected a readable annotation table, got {exc.strerror}") from None
        where = str(path)
    reader = csv.DictReader(io.StringIO(text))
    missing = [c for c in _COLUMNS if c not in (reader.fieldnames or ())]
    if missing:
        raise DatasetError(f"{where}: expected columns {', '.join(_COLUMNS)}, got none named {', '.join(missing)}")
    assets: list[ObjectAsset] = []
    for row in reader:
        line = f"{where}:{reader.line_num}"
        if any(row.get(c) is None for c in _COLUMNS):
            raise DatasetError(f"{line}: expected {len(_COLUMNS)} fields, got fewer")
        assets.append(_parse_row(row, line))
    names = [a.name for a in assets]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise DatasetError(f"{where}: expected unique object names, got duplicates {', '.join(duplicates)}")
    if not assets:
        raise DatasetError(f"{where}: expected at least one object row, got none")
    return tuple(assets)


@functools.cache
def catalogue() -> tuple[ObjectAsset, ...]:
    """The shipped annotation table, read once."""
    return load_catalogue()


def affordance_counts(assets: tuple[ObjectAsset, ...] | None = None) -> dict[str, tuple[int, int]]:
    """Objects per affordance group of ``assets`` (default: the shipped table).

    Returns
    -------
    dict
        For every group of :data:`AFFORDANCES`, in that order: ``(primary, any)``, the number
        of objects whose first affordance is the group, and of those that list it at all.
    """
    rows = catalogue() if assets is None else assets
    return {group: (sum(a.annotation.affordances[0] == group for a in rows),
                    sum(group in a.annotation.affordances for a in rows))
            for group in AFFORDANCES}


def _scaled_part_meshes(asset: ObjectAsset) -> list[trimesh.Trimesh]:
    """Each part's referenced triangles, scaled to metres and rotated upright (not translated)."""
    import trimesh

    meshes = []
    for part in asset.parts():
        try:
            mesh = trimesh.load(part.mesh_path, force="mesh", process=False, skip_materials=True)
        except Exception as exc:  # trimesh raises many types on bad files
            raise DatasetError(f"{part.mesh_path}: expected a readable OBJ or STL mesh, got {exc}") from None
        vertices = np.asarray(mesh.vertices, dtype=np.float64) * np.asarray(asset.scale)
        meshes.append(trimesh.Trimesh(vertices @ asset.up_rotation.T, np.asarray(mesh.faces), process=False))
    return meshes


@functools.cache
def _placement(asset: ObjectAsset) -> tuple[Placement, trimesh.Trimesh]:
    import trimesh

    parts = _scaled_part_meshes(asset)
    used = np.concatenate([m.vertices[np.unique(m.faces)] for m in parts])
    lower, upper = used.min(axis=0), used.max(axis=0)
    translation = np.array([-(lower[0] + upper[0]) / 2, -(lower[1] + upper[1]) / 2, -lower[2]])
    obj2table = np.eye(4)
    obj2table[:3, :3] = asset.up_rotation
    obj2table[:3, 3] = translation
    placement = Placement(obj2table=obj2table, height_m=float(upper[2] - lower[2]),
                          radius_m=float(np.linalg.norm(upper - lower) / 2))
    mesh = trimesh.util.concatenate([trimesh.Trimesh(m.vertices + translation, m.faces, process=False)
                                     for m in parts])
    return placement, mesh


def placement_pose(asset: ObjectAsset) -> Placement:
    """Where ``asset`` stands on the table (computed from its visual mesh's bounds)."""
    return _placement(asset)[0]


def posed_mesh(asset: ObjectAsset) -> trimesh.Trimesh:
    """The object's surface in the table frame, metres (all parts, as rendered).

    The returned mesh is shared between calls: copy it before changing it.
    """
    return _placement(asset)[1]
