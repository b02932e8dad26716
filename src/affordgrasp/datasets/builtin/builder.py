"""Building the built-in data set: every object of the annotation table, rendered and written.

Every object of the annotation table (``affordgrasp/data/builtin_objects.csv``, see
:mod:`affordgrasp.datasets._assets`) stands upright on a table and is rendered like the
Washington RGB-D Object turntable: from 30, 45 and 60 degrees of elevation and ``views``
azimuths per elevation (evenly spaced, starting at an offset drawn per object). The camera is a
Kinect v1 (640 x 480, fx = fy = 525 px, cx = 319.5, cy = 239.5) with Kinect depth noise; see
:mod:`affordgrasp.datasets._render` for the camera, the noise model and the frames. The files
written are those of the layout :mod:`affordgrasp.datasets.builtin.reader` reads.

Every file is written to a temporary file in its directory and renamed into place, so a file is
either complete or absent. An interrupted build leaves no ``index.json``; running
:func:`build_builtin` again with the same parameters keeps the views already written and renders
the rest. With other parameters the old views are discarded.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import re
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp._checks import check_count
from affordgrasp.datasets._assets import ObjectAsset, catalogue, placement_pose
from affordgrasp.datasets._render import KINECT_V1, DepthNoiseModel, viewing_distance_m
from affordgrasp.datasets.builtin.reader import (
    _BUILD,
    _FILE_KINDS,
    _INDEX,
    DEFAULT_DIR,
    FORMAT,
    FORMAT_VERSION,
    BuiltinDataset,
    _read_json,
    load_builtin,
)
from affordgrasp.errors import CloudFormatError, DatasetError, InputError, UnknownLabelError
from affordgrasp.geometry.camera import CameraIntrinsics, backproject, look_at_cam2table
from affordgrasp.io.clouds import write_cloud
from affordgrasp.io.files import atomic_write_bytes
from affordgrasp.progress import Progress

__all__ = ["ELEVATIONS_DEG", "build_builtin"]

logger = logging.getLogger(__name__)

ELEVATIONS_DEG = (30.0, 45.0, 60.0)
"""Camera elevations of the Washington RGB-D Object turntable recordings, degrees."""

_STAGE = "rendering views"
_PLAIN_NAME = re.compile(r"[a-z0-9_]+")
_SUFFIXES = {"rgb": "_crop.png", "mask": "_maskcrop.png", "depth": "_depthcrop.npy", "cloud": "_cloud.ply"}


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
        Called as ``progress("rendering views", done, total)`` in views: after each view, or
        after each object with an executor (views already on disk included).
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
            progress(_STAGE, total, total)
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
                progress(_STAGE, count, total)

        with TabletopScene() as scene:
            for asset in selected:
                records += job(scene, asset, one_more)
                objects_out[asset.name] = _object_entry(asset)
    else:
        def advance(_stage: str, done: int, _total: int) -> None:
            if progress is not None:
                progress(_STAGE, done * per_object, total)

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
