"""Reading a built-in data set: its on-disk layout, objects and views.

On-disk layout
--------------
::

    <root>/
      index.json                       written last: present = the build is complete
      build.json                       only while a build runs: its parameters
      <object>/
        <object>_e<elev>_<k>_crop.png       RGB crop around the object, 8-bit
        <object>_e<elev>_<k>_maskcrop.png   object mask of the crop, 8-bit, 255 = object
        <object>_e<elev>_<k>_depthcrop.npy  (h, w) float32 depth of the crop, metres along the
                                            optical axis, 0 = no reading
        <object>_e<elev>_<k>_cloud.ply      the object's points, float32 metres, camera frame
                                            (OpenCV: x right, y down, z forward), RGB colors
        <object>_e<elev>_<k>_view.json      the view's record (written last for the view)

``<elev>`` is the elevation in degrees, ``<k>`` the azimuth index (two digits). ``index.json``
holds ``build`` (the parameters, package versions and camera), ``objects`` (per object: its
source package and files, licence, annotations and ``obj2table``, the 4 x 4 pose of the scaled
mesh on the table) and ``views`` (per view: object, ``elevation_deg``, ``azimuth_deg``,
``view_index``, ``files`` relative to the root, ``crop`` ``[u0, v0, width, height]`` in the
full camera image, ``intrinsics`` of the crop, ``cam2table`` and ``n_points``).

Frames: the table frame has z up and the table top at z = 0; ``cam2table`` maps camera-frame
points to it (``p_table = R @ p_cam + t``). Clouds are stored once, in the camera frame, as a
sensor gives them; :meth:`BuiltinView.load_cloud` returns them in either frame. The cloud holds
the mask's pixels with a depth reading, back-projected from the (noisy) depth crop.

An interrupted build leaves no ``index.json``: :func:`load_builtin` refuses it.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.datasets._assets import ObjectAnnotation, catalogue, posed_mesh
from affordgrasp.datasets._inspect import InspectReport, Skipped
from affordgrasp.errors import CloudFormatError, DatasetError, InputError, UnknownLabelError
from affordgrasp.geometry.camera import CameraIntrinsics, backproject
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.io.clouds import Cloud, read_cloud
from affordgrasp.io.images import load_image_array

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "DEFAULT_DIR",
    "BuiltinObject",
    "BuiltinView",
    "BuiltinDataset",
    "is_built",
    "load_builtin",
    "inspect_builtin",
    "disk_size_bytes",
]

FORMAT = "affordgrasp-builtin"
FORMAT_VERSION = 1
DEFAULT_DIR = Path("affordgrasp-data") / "builtin"
"""Where ``affordgrasp data build`` writes when given no ``--out`` (relative to the working directory)."""

_INDEX = "index.json"
_BUILD = "build.json"
_FILE_KINDS = ("rgb", "mask", "depth", "cloud")


def _readonly(array: Any, shape: tuple[int, ...], what: str) -> NDArray[np.float64]:
    out = np.array(array, dtype=np.float64)
    if out.shape != shape or not np.all(np.isfinite(out)):
        raise ValueError(f"expected {what} as a finite {shape} array, got shape {out.shape}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class BuiltinObject:
    """One object of a built data set.

    Attributes
    ----------
    name
        Object name (its folder under the root).
    annotation
        Attributes, affordances and split.
    package, module, mesh_files
        The PyPI distribution, its module folder and the mesh paths inside it.
    source, licence, licence_note
        Provenance and licence as the package states it.
    obj2table
        (4, 4) float: pose of the scaled mesh in the table frame (metres).
    """

    name: str
    annotation: ObjectAnnotation
    package: str
    module: str
    mesh_files: tuple[str, ...]
    source: str
    licence: str
    licence_note: str
    obj2table: NDArray[np.float64]

    def mesh(self) -> Any:
        """The object's surface in the table frame as a ``trimesh.Trimesh`` (metres), read from
        the installed package; shared between calls, copy it before changing it."""
        assets = {a.name: a for a in catalogue()}
        if self.name not in assets:
            raise UnknownLabelError(f"expected an object of the annotation table, got {self.name!r}")
        return posed_mesh(assets[self.name])


@dataclass(frozen=True)
class BuiltinView:
    """One rendered view of one object.

    Attributes
    ----------
    object_name
        Name of the object seen.
    elevation_deg, azimuth_deg
        Camera elevation above the table and azimuth about its z axis, degrees.
    view_index
        Azimuth index within the elevation (0 .. views - 1).
    rgb_path, mask_path, depth_path, cloud_path
        The view's files.
    crop_origin_px
        ``(u0, v0)``: the crop's top-left pixel in the full camera image.
    intrinsics
        Intrinsics of the crop (OpenCV pixel convention).
    cam2table
        (4, 4) float: camera pose in the table frame, OpenCV camera axes, metres.
    annotation
        The object's attributes, affordances and split.
    n_points
        Number of points in the cloud.
    """

    object_name: str
    elevation_deg: float
    azimuth_deg: float
    view_index: int
    rgb_path: Path
    mask_path: Path
    depth_path: Path
    cloud_path: Path
    crop_origin_px: tuple[int, int]
    intrinsics: CameraIntrinsics
    cam2table: NDArray[np.float64]
    annotation: ObjectAnnotation
    n_points: int

    def load_rgb(self) -> NDArray[np.uint8]:
        """(h, w, 3) uint8 RGB crop."""
        return _read_png(self.rgb_path, 3, self._crop_shape)

    def load_mask(self) -> NDArray[np.bool_]:
        """(h, w) bool, True on the object."""
        return _read_png(self.mask_path, 1, self._crop_shape) > 127

    def load_depth(self) -> NDArray[np.float32]:
        """(h, w) float32, metres along the optical axis, 0 = no reading."""
        try:
            depth = np.load(self.depth_path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise CloudFormatError(f"{self.depth_path}: expected a float32 depth array, got {exc}") from None
        if depth.shape != self._crop_shape or depth.dtype != np.float32:
            raise CloudFormatError(f"{self.depth_path}: expected a float32 array of shape {self._crop_shape}, "
                                   f"got {depth.dtype} {depth.shape}")
        return depth

    def load_cloud(self, *, frame: str = "camera") -> Cloud:
        """The object's points with colors, in the ``"camera"`` or ``"table"`` frame.

        Returns an :class:`~affordgrasp.io.clouds.Cloud` whose ``points_m`` are (n, 3) metres and
        whose ``sensor2cloud`` is the camera pose in that frame (identity for ``"camera"``,
        ``cam2table`` for ``"table"``).
        """
        if frame not in ("camera", "table"):
            raise InputError(f"expected frame 'camera' or 'table', got {frame!r}")
        cloud = read_cloud(self.cloud_path)
        if len(cloud) != self.n_points:
            raise CloudFormatError(f"{self.cloud_path}: expected {self.n_points} points as indexed, got {len(cloud)}")
        pose = self.cam2table if frame == "table" else np.eye(4)
        points = cloud.points_m @ pose[:3, :3].T + pose[:3, 3]
        return Cloud(points_m=points, colors_rgb=cloud.colors_rgb, fields={}, width=len(points), height=1,
                     sensor2cloud=pose)

    def load_scene_cloud(self) -> Cloud:
        """Every pixel of the crop with a depth reading, with its color, in the camera frame: the
        object and the table around it, as a robot's camera sees the object's box (the
        ``load_cloud`` points are the object's pixels of it)."""
        depth, rgb = self.load_depth(), self.load_rgb()
        points = backproject(depth, np.ones(depth.shape, dtype=bool), self.intrinsics)
        return Cloud(points_m=points, colors_rgb=np.ascontiguousarray(rgb[depth > 0]), fields={}, width=len(points),
                     height=1, sensor2cloud=np.eye(4))

    def table_plane(self) -> SupportPlane:
        """The table top (z = 0 of the table frame) in the camera frame, normal towards the object."""
        rotation, translation = self.cam2table[:3, :3], self.cam2table[:3, 3]
        # p_table = R p_cam + t, so z_table = R[2] . p_cam + t_z.
        return SupportPlane(normal=rotation[2], offset_m=float(translation[2]))

    @property
    def _crop_shape(self) -> tuple[int, int]:
        return (self.intrinsics.height, self.intrinsics.width)

    def files(self) -> tuple[Path, ...]:
        """The view's data files."""
        return (self.rgb_path, self.mask_path, self.depth_path, self.cloud_path)


@dataclass(frozen=True)
class BuiltinDataset:
    """A complete built data set.

    Attributes
    ----------
    root
        Its directory.
    build
        The build parameters, package versions and camera, as in ``index.json``.
    objects
        Objects by name.
    views
        Every view, in build order (object, elevation, azimuth).
    """

    root: Path
    build: Mapping[str, Any]
    objects: Mapping[str, BuiltinObject]
    views: tuple[BuiltinView, ...]

    def views_in_split(self, split: str) -> tuple[BuiltinView, ...]:
        """The views of the objects in ``split`` (``"train"`` or ``"test"``)."""
        if split not in ("train", "test"):
            raise UnknownLabelError(f"expected split 'train' or 'test', got {split!r}")
        return tuple(v for v in self.views if v.annotation.split == split)


def _read_png(path: Path, channels: int, shape: tuple[int, int]) -> NDArray[np.uint8]:
    array = load_image_array(path, mode="RGB" if channels == 3 else "L")
    if array.shape[:2] != shape:
        raise CloudFormatError(f"{path}: expected an image of {shape[1]}x{shape[0]} pixels, "
                               f"got {array.shape[1]}x{array.shape[0]}")
    return array


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise DatasetError(f"{path}: expected a readable JSON file, got {exc.strerror}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: expected valid JSON, got {exc}") from None


def is_built(root: str | Path = DEFAULT_DIR) -> bool:
    """Whether ``root`` holds a complete built-in data set (its index is written last)."""
    return (Path(root) / _INDEX).is_file()


def _index_path(root: Path) -> Path:
    index = root / _INDEX
    if not index.is_file():
        if (root / _BUILD).is_file():
            raise DatasetError(f"{root}: expected a complete built-in data set, got an interrupted build "
                               f"(no {_INDEX}); run `affordgrasp data build --out {root}` to finish it")
        raise DatasetError(f"{root}: expected a built-in data set with {_INDEX}, got none "
                           f"(run `affordgrasp data build --out {root}`)")
    return index


def _parse_index(root: Path) -> tuple[Mapping[str, Any], dict[str, BuiltinObject], list[BuiltinView]]:
    path = _index_path(root)
    index = _read_json(path)
    try:
        build = index["build"]
        if build.get("format") != FORMAT or build.get("version") != FORMAT_VERSION:
            raise DatasetError(f"{path}: expected format {FORMAT} version {FORMAT_VERSION}, "
                               f"got {build.get('format')} version {build.get('version')}")
        objects = {}
        for name, obj in index["objects"].items():
            objects[name] = BuiltinObject(
                name=name, annotation=ObjectAnnotation.from_dict(obj["annotation"], where=f"{path}: {name}"),
                package=obj["package"],
                module=obj["module"], mesh_files=tuple(obj["mesh_files"]), source=obj["source"],
                licence=obj["licence"], licence_note=obj["licence_note"],
                obj2table=_readonly(obj["obj2table"], (4, 4), f"obj2table of {name}"))
        views = []
        for record in index["views"]:
            name = record["object"]
            files = {kind: root / record["files"][kind] for kind in _FILE_KINDS}
            views.append(BuiltinView(
                object_name=name, elevation_deg=float(record["elevation_deg"]),
                azimuth_deg=float(record["azimuth_deg"]), view_index=int(record["view_index"]),
                rgb_path=files["rgb"], mask_path=files["mask"], depth_path=files["depth"],
                cloud_path=files["cloud"], crop_origin_px=(int(record["crop"][0]), int(record["crop"][1])),
                intrinsics=CameraIntrinsics(**record["intrinsics"]),
                cam2table=_readonly(record["cam2table"], (4, 4), "cam2table"),
                annotation=objects[name].annotation, n_points=int(record["n_points"])))
    except (DatasetError, UnknownLabelError):
        raise
    except (KeyError, TypeError, AttributeError, ValueError, IndexError) as exc:
        raise DatasetError(f"{path}: expected the {FORMAT} index layout, got a malformed entry ({exc!r})") from None
    return MappingProxyType(build), objects, views


def load_builtin(root: str | Path = DEFAULT_DIR, *, allow_missing: bool = False) -> BuiltinDataset:
    """Read a complete built-in data set (its index; files are read by the view's ``load_*``).

    With ``allow_missing``, views whose files are missing are kept (each fails when its files
    are read), for work that reports bad views one by one.

    Raises
    ------
    DatasetError
        No index (never built, or an interrupted build), a malformed index, or files missing
        (unless ``allow_missing``).
    """
    root = Path(root)
    build, objects, views = _parse_index(root)
    missing = [] if allow_missing else [path for view in views for path in view.files() if not path.is_file()]
    if missing:
        raise DatasetError(f"{root}: expected every file listed in {_INDEX}, got {len(missing)} missing "
                           f"(e.g. {missing[0]})")
    return BuiltinDataset(root=root, build=build, objects=MappingProxyType(objects), views=tuple(views))


def inspect_builtin(path: str | Path, *, verify: bool = False) -> InspectReport:
    """Count the objects, views and points of a built data set and the views per affordance,
    and report every indexed file that is missing (with ``verify``, also every file that cannot
    be decoded)."""
    root = Path(path)
    _, objects, views = _parse_index(root)
    skipped: list[Skipped] = []
    for view in views:
        missing = [p for p in view.files() if not p.is_file()]
        skipped += [Skipped(str(p), f"expected the file listed in {_INDEX}, got none") for p in missing]
        if verify and not missing:
            loads = ((view.rgb_path, view.load_rgb), (view.mask_path, view.load_mask),
                     (view.depth_path, view.load_depth), (view.cloud_path, view.load_cloud))
            for file, load in loads:
                try:
                    load()
                except CloudFormatError as exc:
                    skipped.append(Skipped(str(file), str(exc)))
    labels: dict[str, int] = {}
    for view in views:
        for affordance in view.annotation.affordances:
            labels[affordance] = labels.get(affordance, 0) + 1
    counts = {
        "objects": len(objects),
        "views": len(views),
        "views_train": sum(v.annotation.split == "train" for v in views),
        "views_test": sum(v.annotation.split == "test" for v in views),
        "points": sum(v.n_points for v in views),
    }
    return InspectReport(format="builtin", counts=counts, labels=labels, skipped=tuple(skipped))


def disk_size_bytes(root: str | Path) -> int:
    """Total size of the files under ``root``, bytes."""
    return sum(path.stat().st_size for path in Path(root).rglob("*") if path.is_file())
