"""The built-in data set: real object meshes from PyPI packages seen by a simulated RGB-D camera.

Every object of the annotation table (``affordgrasp/data/builtin_objects.csv``, see
:mod:`affordgrasp.datasets._assets`) stands upright on a table and is rendered like the
Washington RGB-D Object turntable: from 30, 45 and 60 degrees of elevation and ``views``
azimuths per elevation (evenly spaced, starting at an offset drawn per object). The camera is a
Kinect v1 (640 x 480, fx = fy = 525 px, cx = 319.5, cy = 239.5) with Kinect depth noise; see
:mod:`affordgrasp.datasets._render` for the camera, the noise model and the frames.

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

Reading::

    dataset = load_builtin("affordgrasp-data/builtin")
    for view in dataset.views_in_split("train"):
        cloud = view.load_cloud(frame="table")   # (n, 3) metres + colors
        rgb, mask = view.load_rgb(), view.load_mask()

Every file is written to a temporary file in its directory and renamed into place, so a file is
either complete or absent. An interrupted build leaves no ``index.json``: :func:`load_builtin`
refuses it, and running :func:`build_builtin` again with the same parameters keeps the views
already written and renders the rest. With other parameters the old views are discarded.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import re
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp._checks import check_count
from affordgrasp.datasets._assets import ObjectAnnotation, ObjectAsset, catalogue, placement_pose, posed_mesh
from affordgrasp.datasets._inspect import InspectReport, Skipped, load_image_array
from affordgrasp.datasets._render import (
    KINECT_V1,
    CameraIntrinsics,
    DepthNoiseModel,
    look_at_cam2table,
    viewing_distance_m,
)
from affordgrasp.errors import CloudFormatError, DatasetError, InputError, UnknownLabelError
from affordgrasp.io.clouds import Cloud, read_cloud, write_cloud
from affordgrasp.io.files import atomic_write_bytes
from affordgrasp.geometry.plane import SupportPlane

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "DEFAULT_DIR",
    "ELEVATIONS_DEG",
    "BuiltinObject",
    "BuiltinView",
    "BuiltinDataset",
    "build_builtin",
    "load_builtin",
    "inspect_builtin",
    "disk_size_bytes",
]

logger = logging.getLogger(__name__)

FORMAT = "affordgrasp-builtin"
FORMAT_VERSION = 1
DEFAULT_DIR = Path("affordgrasp-data") / "builtin"
"""Where ``affordgrasp data build`` writes when given no ``--out`` (relative to the working directory)."""
ELEVATIONS_DEG = (30.0, 45.0, 60.0)
"""Camera elevations of the Washington RGB-D Object turntable recordings, degrees."""

_INDEX = "index.json"
_PLAIN_NAME = re.compile(r"[a-z0-9_]+")
_BUILD = "build.json"
_FILE_KINDS = ("rgb", "mask", "depth", "cloud")
_SUFFIXES = {"rgb": "_crop.png", "mask": "_maskcrop.png", "depth": "_depthcrop.npy", "cloud": "_cloud.ply"}

Progress = Callable[[int, int], None]
"""Called as ``progress(done, total)`` after each view (views already on disk included)."""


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
        from affordgrasp.datasets._render import backproject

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


def _make_dir(path: Path, *, parents: bool) -> None:
    try:
        path.mkdir(parents=parents, exist_ok=True)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot create the folder: {exc.strerror or exc}") from None


def _write_bytes(path: Path, data: bytes) -> None:
    try:
        atomic_write_bytes(path, data)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot write: {exc.strerror or exc}") from None


def _png_bytes(array: NDArray[np.uint8]) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


def _npy_bytes(array: NDArray[Any]) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def _json_bytes(payload: Any) -> bytes:
    return (json.dumps(payload, indent=1, sort_keys=True) + "\n").encode("utf-8")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise DatasetError(f"{path}: expected a readable JSON file, got {exc.strerror}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: expected valid JSON, got {exc}") from None


def _package_versions(assets: Sequence[ObjectAsset]) -> dict[str, str]:
    versions = {}
    for package in sorted({a.package for a in assets} | {"pybullet"}):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            raise DatasetError(f"expected the package {package} installed (pip install {package}), got none") from None
    return versions


def _select_assets(objects: Sequence[str] | None) -> list[ObjectAsset]:
    """The requested objects, in the annotation table's order."""
    assets = list(catalogue())
    if objects is None:
        return assets
    known = {a.name for a in assets}
    unknown = [name for name in objects if name not in known]
    if unknown:
        raise UnknownLabelError(f"expected object names from the annotation table ({', '.join(sorted(known))}), "
                                f"got {', '.join(unknown)}")
    if not objects:
        raise InputError("expected at least one object name, got none")
    wanted = set(objects)
    return [a for a in assets if a.name in wanted]


def _stem(name: str, elevation_deg: float, k: int) -> str:
    return f"{name}_e{elevation_deg:g}_{k:02d}"


def _view_files(name: str, stem: str) -> dict[str, str]:
    return {kind: f"{name}/{stem}{_SUFFIXES[kind]}" for kind in _FILE_KINDS}


def _name_key(name: str) -> int:
    """A stable 64-bit integer for ``name`` (seeds its random streams)."""
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little")


def _read_view_record(path: Path) -> Any:
    """A view's record, or None when it is absent or unreadable (the view is then rendered)."""
    if not path.is_file():
        return None
    try:
        return _read_json(path)
    except DatasetError:
        return None


def _canonical_digest(payload: Any) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode("utf-8")).hexdigest()


def _discard(root: Path, previous: Any) -> None:
    """Remove the object folders recorded by a previous build's parameters ``previous``."""
    names = previous.get("objects", []) if isinstance(previous, dict) else []
    for name in names if isinstance(names, list) else []:
        # Only plain names of this layout are removed, never a path outside the root.
        if isinstance(name, str) and _PLAIN_NAME.fullmatch(name) and (root / name).is_dir():
            shutil.rmtree(root / name)


def _check_ours(path: Path, build: Any) -> None:
    """Refuse to touch a directory whose index or build file another program wrote."""
    if not (isinstance(build, dict) and build.get("format") == FORMAT):
        raise DatasetError(f"{path}: expected the parameters of an {FORMAT} build, got another file "
                           "(choose an empty directory)")


def _prepare_root(root: Path, build: dict[str, Any]) -> BuiltinDataset | None:
    """Make ``root`` ready for ``build``; return the data set if it is already complete.

    A complete data set with the same parameters is returned as it is (or, if files have gone
    missing, resumed); one with other parameters, or an interrupted build with other
    parameters, is discarded; an interrupted build with the same parameters is resumed.
    """
    index_path, build_path = root / _INDEX, root / _BUILD
    if root.exists() and not root.is_dir():
        raise DatasetError(f"{root}: expected a directory, got a file")
    if index_path.exists():
        index = _read_json(index_path)
        previous = index.get("build") if isinstance(index, dict) else None
        _check_ours(index_path, previous)
        if previous == build:
            try:
                dataset = load_builtin(root)
            except (DatasetError, CloudFormatError) as exc:
                logger.warning("resuming %s: %s", root, exc)
            else:
                logger.info("%s is already built with these parameters", root)
                return dataset
        else:
            _discard(root, previous)
        index_path.unlink()
    elif build_path.exists():
        previous = _read_json(build_path)
        _check_ours(build_path, previous)
        if previous != build:
            logger.info("%s holds an interrupted build with other parameters: discarding it", root)
            _discard(root, previous)
        else:
            logger.info("resuming the interrupted build in %s", root)
    elif root.exists():
        others = [p.name for p in root.iterdir()]
        if others:
            raise DatasetError(f"{root}: expected an empty directory or a built-in data set, "
                               f"got {len(others)} other entries (e.g. {sorted(others)[0]!r})")
    _make_dir(root, parents=True)
    _write_bytes(build_path, _json_bytes(build))
    return None


def _view_done(root: Path, record: Any, digest: str) -> bool:
    """Whether a view record on disk belongs to this build and all its files exist."""
    if not isinstance(record, dict) or record.get("digest") != digest or not isinstance(record.get("files"), dict):
        return False
    return all(isinstance(rel, str) and (root / rel).is_file() for rel in record["files"].values())


class _SceneSetup:
    """Per worker: one PyBullet scene, kept open for every object the worker renders."""

    def build(self) -> Any:
        from affordgrasp.datasets._render import TabletopScene  # needs pybullet

        return TabletopScene().__enter__()


@dataclass(frozen=True)
class _ObjectJob:
    """Renders every view of one object into ``root``; views already done are kept."""

    root: Path
    seed: int
    views: int
    elevations: tuple[float, ...]
    intrinsics: CameraIntrinsics
    noise: DepthNoiseModel
    digest: str

    def __call__(self, scene: Any, asset: ObjectAsset,
                 on_view: Callable[[], None] | None = None) -> list[dict[str, Any]]:
        folder = self.root / asset.name
        _make_dir(folder, parents=False)
        # Streams keyed by the object's name: its views do not depend on the other objects.
        key = _name_key(asset.name)
        object_rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(key,)))
        step = 360.0 / self.views
        offset = float(object_rng.uniform(0.0, step))
        placed = None
        records = []
        try:
            for e_index, elevation in enumerate(self.elevations):
                for k in range(self.views):
                    stem = _stem(asset.name, elevation, k)
                    view_json = folder / f"{stem}_view.json"
                    record = _read_view_record(view_json)
                    if not _view_done(self.root, record, self.digest):
                        if placed is None:
                            placed = scene.place(asset)
                        view_rng = np.random.default_rng(
                            np.random.SeedSequence(self.seed, spawn_key=(key, e_index * self.views + k)))
                        record = _render_view(scene, placed, asset, self.root, stem, elevation, k,
                                              offset + k * step, self.intrinsics, self.noise, view_rng)
                        record["digest"] = self.digest
                        _write_bytes(view_json, _json_bytes(record))
                    records.append(record)
                    if on_view is not None:
                        on_view()
        finally:
            if placed is not None:
                scene.remove(placed)
        return records


def _object_entry(asset: ObjectAsset) -> dict[str, Any]:
    return {**asset.to_dict(), "obj2table": placement_pose(asset).obj2table.tolist()}


def build_builtin(
    out_dir: str | Path = DEFAULT_DIR,
    *,
    views: int = 8,
    seed: int = 0,
    depth_noise: float = 1.0,
    elevations_deg: Sequence[float] = ELEVATIONS_DEG,
    objects: Sequence[str] | None = None,
    resolution_scale: float = 1.0,
    progress: Progress | None = None,
    executor: Any | None = None,
) -> BuiltinDataset:
    """Render the built-in data set into ``out_dir`` (see the module docstring for the layout).

    Parameters
    ----------
    out_dir
        Target directory: empty, absent, or a (complete or interrupted) built-in data set.
    views
        Azimuths per elevation (>= 1), evenly spaced over 360 degrees.
    seed
        Seeds every random choice: the per-object azimuth offset and the depth noise. The same
        parameters give byte-identical files.
    depth_noise
        Scale of the Kinect depth-noise model (0 = exact depth, 1 = the published model).
    elevations_deg
        Camera elevations, degrees, each in (0, 90).
    objects
        Names from the annotation table to render (default: all). A view's images, depth and
        cloud do not depend on which other objects are built.
    resolution_scale
        Image resolution relative to 640 x 480 (intrinsics scale with it).
    progress
        Called as ``progress(done, total)`` in views: after each view, or after each object
        with an executor.
    executor
        An :mod:`affordgrasp.batch.executors` executor that renders the objects in parallel, one
        PyBullet scene per worker; None renders them here, one after the other. The files do
        not depend on it.

    Returns
    -------
    BuiltinDataset
        The data set as :func:`load_builtin` reads it back.
    """
    from affordgrasp.datasets._render import TabletopScene  # needs pybullet

    check_count(views, "views")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError(f"expected seed as an integer >= 0, got {seed!r}")
    elevations = tuple(float(e) for e in elevations_deg)
    # Distinct as written in file names (``{:g}``), not only as floats.
    labels = {f"{e:g}" for e in elevations}
    if not elevations or not all(0 < e < 90 for e in elevations) or len(labels) != len(elevations):
        raise InputError(f"expected distinct elevations in (0, 90) degrees, got {list(elevations_deg)}")
    if not (math.isfinite(resolution_scale) and 0.1 <= resolution_scale <= 4):
        raise InputError(f"expected resolution_scale in [0.1, 4], got {resolution_scale}")
    noise = DepthNoiseModel(scale=float(depth_noise))
    intrinsics = KINECT_V1 if resolution_scale == 1.0 else KINECT_V1.scaled(resolution_scale)
    selected = _select_assets(objects)
    root = Path(out_dir)
    build = {
        "format": FORMAT, "version": FORMAT_VERSION, "seed": seed, "views": views,
        "elevations_deg": list(elevations), "depth_noise": noise.to_dict(),
        "intrinsics": intrinsics.to_dict(), "camera": "Kinect v1 (ROS openni / TUM RGB-D defaults)",
        "objects": [a.name for a in selected], "packages": _package_versions(selected),
    }
    done = _prepare_root(root, build)
    total = len(selected) * len(elevations) * views
    if done is not None:
        if progress is not None:
            progress(total, total)
        return done
    digest = _canonical_digest(build)
    job = _ObjectJob(root, seed, views, elevations, intrinsics, noise, digest)
    records: list[dict[str, Any]] = []
    objects_out: dict[str, Any] = {}
    per_object = len(elevations) * views
    if executor is None:
        count = 0

        def one_more() -> None:
            nonlocal count
            count += 1
            if progress is not None:
                progress(count, total)

        with TabletopScene() as scene:
            for asset in selected:
                records += job(scene, asset, one_more)
                objects_out[asset.name] = _object_entry(asset)
    else:
        def advance(done: int, _: int) -> None:
            if progress is not None:
                progress(done * per_object, total)

        for result in executor.map(job, selected, setup=_SceneSetup(), progress=advance):
            if result.error is not None:
                raise DatasetError(f"{result.item.name}: expected its views rendered, got {result.error}")
            records += result.value
            objects_out[result.item.name] = _object_entry(result.item)
    index = {"build": build, "objects": objects_out, "views": records}
    _write_bytes(root / _INDEX, _json_bytes(index))
    (root / _BUILD).unlink(missing_ok=True)
    return load_builtin(root)


def _render_view(scene: Any, placed: Any, asset: ObjectAsset, root: Path, stem: str, elevation_deg: float,
                 view_index: int, azimuth_deg: float, intrinsics: CameraIntrinsics, noise: DepthNoiseModel,
                 rng: np.random.Generator) -> dict[str, Any]:
    """Render one view, write its four data files, and return its record."""
    from affordgrasp.datasets._render import backproject

    settings = scene.settings
    # Framed for the full-resolution camera, so the geometry does not change with the resolution.
    distance = viewing_distance_m(placed.radius_m, KINECT_V1, settings=settings)
    cam2table = look_at_cam2table(placed.centre_table, distance, math.radians(elevation_deg),
                                  math.radians(azimuth_deg))
    image = scene.render(placed, cam2table, intrinsics)
    rows, cols = np.nonzero(image.object_mask)
    if len(rows) < settings.min_object_pixels:
        raise DatasetError(f"expected {asset.name!r} in view at elevation {elevation_deg:g} and azimuth "
                           f"{azimuth_deg:.1f} degrees, got {len(rows)} object pixels")
    margin = settings.crop_margin_px
    u0, v0 = max(int(cols.min()) - margin, 0), max(int(rows.min()) - margin, 0)
    u1 = min(int(cols.max()) + margin + 1, intrinsics.width)
    v1 = min(int(rows.max()) + margin + 1, intrinsics.height)
    crop = intrinsics.cropped(u0, v0, u1 - u0, v1 - v0)
    rgb = image.rgb[v0:v1, u0:u1]
    mask = image.object_mask[v0:v1, u0:u1]
    depth = noise.measure(image.depth_m[v0:v1, u0:u1], crop, rng=rng)
    points_cam = backproject(depth, mask, crop)
    colors = rgb[mask & (depth > 0)]
    files = _view_files(asset.name, stem)
    _write_bytes(root / files["rgb"], _png_bytes(rgb))
    _write_bytes(root / files["mask"], _png_bytes(mask.astype(np.uint8) * 255))
    _write_bytes(root / files["depth"], _npy_bytes(depth))
    write_cloud(root / files["cloud"], points_cam, colors_rgb=np.ascontiguousarray(colors))
    return {
        "object": asset.name, "elevation_deg": elevation_deg, "azimuth_deg": azimuth_deg,
        "view_index": view_index, "files": files, "crop": [u0, v0, u1 - u0, v1 - v0],
        "intrinsics": crop.to_dict(), "cam2table": cam2table.tolist(), "n_points": int(len(points_cam)),
    }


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


def load_builtin(root: str | Path = DEFAULT_DIR) -> BuiltinDataset:
    """Read a complete built-in data set (its index; files are read by the view's ``load_*``).

    Raises
    ------
    DatasetError
        No index (never built, or an interrupted build), a malformed index, or files missing.
    """
    root = Path(root)
    build, objects, views = _parse_index(root)
    missing = [path for view in views for path in view.files() if not path.is_file()]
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
