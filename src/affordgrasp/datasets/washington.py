"""Washington RGB-D Object data set (Lai, Bo, Ren and Fox, ICRA 2011), read in place.

Published layout (the "cropped" download, optionally with the ``.pcd`` clouds)::

    rgbd-dataset/<cat>/<cat>_<inst>/<cat>_<inst>_<video>_<frame>_crop.png       RGB crop
                                    <cat>_<inst>_<video>_<frame>_depthcrop.png  uint16, mm
                                    <cat>_<inst>_<video>_<frame>_maskcrop.png   object mask
                                    <cat>_<inst>_<video>_<frame>_loc.txt        "x,y"
                                    <cat>_<inst>_<video>_<frame>.pcd            ASCII cloud

Category names may contain underscores (``coffee_mug``); they are taken from the
directory name, never split out of the file name. ``_loc.txt`` holds the top-left
pixel of the crop in the full 640x480 Kinect frame. Each object was filmed on a
turntable from three camera heights; the videos are numbered 1, 2 and 4 and are the
30, 45 and 60 degree elevations (:data:`ELEVATION_DEG_BY_VIDEO`).

Images are never decoded while scanning (the full set has about 250 000 frames): records
hold paths and ``load_*`` methods decode on demand.
"""

from __future__ import annotations

import logging
import os
import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from typing import TYPE_CHECKING

import numpy as np

from affordgrasp.datasets._inspect import (
    InspectReport,
    Skipped,
    Split,
    list_folder,
)
from affordgrasp.errors import DatasetError, InputError
from affordgrasp.io.images import image_problem, load_image_array

__all__ = [
    "ELEVATION_DEG_BY_VIDEO",
    "WashingtonDataset",
    "WashingtonView",
    "inspect_washington",
    "leave_one_instance_out",
    "read_washington",
    "split_by_video",
]

if TYPE_CHECKING:
    from affordgrasp.io.clouds import Cloud

logger = logging.getLogger(__name__)

#: Camera elevation above the turntable plane (degrees) of each published video number.
ELEVATION_DEG_BY_VIDEO: Mapping[int, int] = MappingProxyType({1: 30, 2: 45, 4: 60})

# Name of the data set's top directory, accepted one level below the given root.
_TOP_DIR = "rgbd-dataset"
_KINDS = ("crop", "depthcrop", "maskcrop")


@dataclass(frozen=True)
class WashingtonView:
    """One frame of one object instance.

    Attributes
    ----------
    category, instance, video, frame
        From ``<category>_<instance>_<video>_<frame>``; ``instance``, ``video`` and
        ``frame`` are the integers of the file name (video 1, 2 or 4).
    crop_path : Path
        RGB crop (8-bit, 3 channels).
    depth_path, mask_path : Path or None
        Depth crop (uint16, millimetres, 0 = no reading) and object mask, if present.
    loc_xy : (int, int) or None
        Top-left pixel (column, row) of the crop in the full 640x480 frame, if present.
    pcd_path : Path or None
        The frame's ASCII point cloud, if present.
    """

    category: str
    instance: int
    video: int
    frame: int
    crop_path: Path
    depth_path: Path | None
    mask_path: Path | None
    loc_xy: tuple[int, int] | None
    pcd_path: Path | None

    @property
    def instance_name(self) -> str:
        """``<category>_<instance>``, the object's name in the data set."""
        return f"{self.category}_{self.instance}"

    @property
    def elevation_deg(self) -> int | None:
        """Camera elevation of the view's video in degrees (None for an unknown video)."""
        return ELEVATION_DEG_BY_VIDEO.get(self.video)

    def load_rgb(self) -> np.ndarray:
        """(h, w, 3) uint8 RGB crop. Raises CloudFormatError for an unreadable file."""
        return load_image_array(self.crop_path)

    def load_depth_mm(self) -> np.ndarray:
        """(h, w) uint16 depth crop in millimetres (0 where the sensor gave no reading)."""
        if self.depth_path is None:
            raise DatasetError(f"{self.crop_path}: expected a matching _depthcrop.png, got none")
        return load_image_array(self.depth_path)

    def load_mask(self) -> np.ndarray:
        """(h, w) bool object mask (True on the object)."""
        if self.mask_path is None:
            raise DatasetError(f"{self.crop_path}: expected a matching _maskcrop.png, got none")
        mask = load_image_array(self.mask_path)
        return (mask if mask.ndim == 2 else mask[..., 0]) > 0

    def load_cloud(self, *, units: str = "m") -> Cloud:
        """The frame's cloud (fields ``imX``, ``imY``: its pixel in the full frame).

        ``units`` names the unit the file's coordinates are in ("m", "cm" or "mm").
        """
        if self.pcd_path is None:
            raise DatasetError(f"{self.crop_path}: expected a matching .pcd cloud, got none")
        from affordgrasp.io.clouds import read_cloud

        return read_cloud(self.pcd_path, units=units)


@dataclass(frozen=True)
class WashingtonDataset:
    """The views found under ``root`` and the files that could not be used."""

    root: Path
    views: tuple[WashingtonView, ...]
    skipped: tuple[Skipped, ...]

    @property
    def categories(self) -> tuple[str, ...]:
        """Sorted category names that have at least one view."""
        return tuple(sorted({v.category for v in self.views}))


@dataclass
class _Frame:
    crop: Path | None = None
    depthcrop: Path | None = None
    maskcrop: Path | None = None
    loc: Path | None = None
    pcd: Path | None = None


@dataclass(frozen=True)
class _Scan:
    root: Path
    frames: dict[tuple[str, int, int, int], _Frame]
    instances: frozenset[tuple[str, int]]
    skipped: list[Skipped]


def _dataset_root(path: Path) -> Path:
    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"{path}: expected a directory holding the Washington RGB-D Object "
                           f"layout <category>/<category>_<instance>/..., got "
                           f"{'a file' if path.exists() else 'nothing (no such path)'}")
    return path / _TOP_DIR if (path / _TOP_DIR).is_dir() else path


def _instance_dirs(base: Path, skipped: list[Skipped]) -> list[tuple[str, int, os.DirEntry[str]]]:
    """(category, instance, directory) of every ``<cat>/<cat>_<inst>/`` under ``base``."""
    found = []
    for category_entry in (e for e in list_folder(base, None) if e.is_dir()):
        instance_re = re.compile(rf"{re.escape(category_entry.name)}_(\d+)")
        for entry in list_folder(category_entry.path, skipped):
            match = instance_re.fullmatch(entry.name)
            if match is not None and entry.is_dir():
                found.append((category_entry.name, int(match.group(1)), entry))
    return found


def _scan(path: Path, *, pcd_root: Path | None) -> _Scan:
    """List the tree (names and sizes only; no file is opened)."""
    root = _dataset_root(path)
    frames: dict[tuple[str, int, int, int], _Frame] = {}
    skipped: list[Skipped] = []
    instance_dirs = _instance_dirs(root, skipped)
    if not instance_dirs:
        raise DatasetError(f"{root}: expected <category>/<category>_<instance>/ directories of "
                           "the Washington RGB-D Object layout, got none")
    trees = [(instance_dirs, False)]
    if pcd_root is not None:
        trees.append((_instance_dirs(_dataset_root(Path(pcd_root)), skipped), True))
    for dirs, clouds_only in trees:
        for category, instance, directory in dirs:
            file_re = re.compile(rf"{re.escape(directory.name)}_(\d+)_(\d+)"
                                 r"(?:_(crop|depthcrop|maskcrop)\.png|_(loc)\.txt|\.(pcd))")
            for entry in list_folder(directory.path, skipped):
                if not entry.is_file():
                    continue
                m = file_re.fullmatch(entry.name)
                if m is None or (clouds_only and m.group(5) is None):
                    if not clouds_only:
                        skipped.append(Skipped(entry.path, (
                            f"expected a name {directory.name}_<video>_<frame>_"
                            "{crop,depthcrop,maskcrop}.png, _loc.txt or .pcd, "
                            f"got {entry.name!r}")))
                    continue
                if entry.stat().st_size == 0:
                    skipped.append(Skipped(entry.path, "expected a non-empty file, got 0 bytes"))
                    continue
                kind = m.group(3) or m.group(4) or m.group(5)
                key = (category, instance, int(m.group(1)), int(m.group(2)))
                setattr(frames.setdefault(key, _Frame()), kind, Path(entry.path))
    for frame in frames.values():
        if frame.crop is None:
            for companion in (frame.depthcrop, frame.maskcrop, frame.loc, frame.pcd):
                if companion is not None:
                    skipped.append(Skipped(str(companion),
                                           "expected a matching _crop.png for this frame, got none"))
    instances = frozenset((c, i) for c, i, _ in instance_dirs)
    return _Scan(root, frames, instances, skipped)


def _read_loc(path: Path) -> tuple[int, int] | str:
    """The crop offset, or the reason it cannot be read."""
    try:
        text = path.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as exc:
        return f"expected an ASCII 'x,y' line, got an unreadable file ({exc})"
    m = re.fullmatch(r"(-?\d+)\s*,\s*(-?\d+)", text)
    if m is None:
        return f"expected one line 'x,y' of integer pixel offsets, got {text[:40]!r}"
    return int(m.group(1)), int(m.group(2))


def read_washington(path: Path, *, pcd_root: Path | None = None,
                    verify_images: bool = False) -> WashingtonDataset:
    """Read the views of a Washington RGB-D Object tree in place.

    Parameters
    ----------
    path : Path
        The ``rgbd-dataset`` directory, or a directory containing it.
    pcd_root : Path, optional
        A separate tree with the same ``<cat>/<cat>_<inst>/`` layout holding the ``.pcd``
        clouds (the data set ships them as a second download). Without it, clouds are
        looked for beside the images.
    verify_images : bool
        Decode every PNG now and move views with an unreadable crop to ``skipped``
        (slow on the full set; by default images are only decoded by ``load_*``).

    Returns
    -------
    WashingtonDataset
        Views sorted by (category, instance, video, frame), and the skipped files.

    Raises
    ------
    DatasetError
        ``path`` is missing or holds no ``<category>/<category>_<instance>/`` directories.
    """
    scan = _scan(path, pcd_root=pcd_root)
    skipped = list(scan.skipped)
    views: list[WashingtonView] = []
    for key in sorted(scan.frames):
        frame = scan.frames[key]
        if frame.crop is None:
            continue
        depth_path, mask_path = frame.depthcrop, frame.maskcrop
        if verify_images:
            problems = {p: image_problem(p) for p in (frame.crop, depth_path, mask_path) if p}
            bad = {p: why for p, why in problems.items() if why is not None}
            skipped.extend(Skipped(str(p), why) for p, why in bad.items())
            if frame.crop in bad:
                continue
            depth_path = None if depth_path in bad else depth_path
            mask_path = None if mask_path in bad else mask_path
        loc_xy: tuple[int, int] | None = None
        if frame.loc is not None:
            loc = _read_loc(frame.loc)
            if isinstance(loc, str):
                skipped.append(Skipped(str(frame.loc), loc))
            else:
                loc_xy = loc
        category, instance, video, frame_no = key
        views.append(WashingtonView(category, instance, video, frame_no, frame.crop,
                                    depth_path, mask_path, loc_xy, frame.pcd))
    logger.info("read %d Washington views under %s (%d files skipped)", len(views), scan.root,
                len(skipped))
    return WashingtonDataset(scan.root, tuple(views), tuple(skipped))


def inspect_washington(path: Path, *, verify: bool = False) -> InspectReport:
    """Count a Washington tree by listing it (no file is opened unless ``verify``).

    Counts ``classes`` (categories), ``objects`` (instances), ``views`` (frames with an RGB
    crop), ``images`` (PNG files) and ``clouds`` (``.pcd`` files); labels are categories
    with their view counts. ``verify`` also decodes every PNG and reports the bad ones.
    """
    scan = _scan(path, pcd_root=None)
    skipped = list(scan.skipped)
    views = [key for key, frame in scan.frames.items() if frame.crop is not None]
    pngs = [p for f in scan.frames.values() for p in (f.crop, f.depthcrop, f.maskcrop) if p]
    if verify:
        for png in sorted(pngs):
            why = image_problem(png)
            if why is not None:
                skipped.append(Skipped(str(png), why))
    counts = {
        "classes": len({c for c, _ in scan.instances}),
        "objects": len(scan.instances),
        "views": len(views),
        "images": len(pngs),
        "clouds": sum(f.pcd is not None for f in scan.frames.values()),
    }
    labels = Counter(category for category, _, _, _ in views)
    return InspectReport("washington", counts, dict(sorted(labels.items())), tuple(skipped))


def leave_one_instance_out(views: Sequence[WashingtonView], *,
                           rng: np.random.Generator) -> Split[WashingtonView]:
    """Category-recognition split of Lai et al.: one random instance per category is test.

    Parameters
    ----------
    views : sequence of WashingtonView
    rng : numpy Generator
        Draws the test instance of each category (categories in sorted order).

    Raises
    ------
    InputError
        A category has fewer than two instances, so none would be left for training.
    """
    by_category: dict[str, set[int]] = {}
    for view in views:
        by_category.setdefault(view.category, set()).add(view.instance)
    test_instances: set[tuple[str, int]] = set()
    for category in sorted(by_category):
        instances = sorted(by_category[category])
        if len(instances) < 2:
            raise InputError(f"category {category!r}: expected at least 2 instances to leave one "
                             f"out, got {len(instances)}")
        test_instances.add((category, int(rng.choice(instances))))
    return _partition(views, lambda v: (v.category, v.instance) in test_instances)


def split_by_video(views: Sequence[WashingtonView], *,
                   test_videos: Iterable[int] = (2,)) -> Split[WashingtonView]:
    """Split by camera elevation: views of ``test_videos`` are test, the rest train.

    The default is the leave-sequence-out instance-recognition split of Lai et al.:
    train on the 30 and 60 degree videos (1 and 4), test on the 45 degree video (2).
    """
    wanted = frozenset(int(v) for v in test_videos)
    unknown = wanted - set(ELEVATION_DEG_BY_VIDEO)
    if unknown:
        raise InputError(f"expected test videos among {sorted(ELEVATION_DEG_BY_VIDEO)}, "
                         f"got {sorted(unknown)}")
    return _partition(views, lambda v: v.video in wanted)


def _partition(views: Sequence[WashingtonView], is_test) -> Split[WashingtonView]:
    train = tuple(v for v in views if not is_test(v))
    test = tuple(v for v in views if is_test(v))
    return Split(train, test)
