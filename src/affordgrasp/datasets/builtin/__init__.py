"""The built-in data set: real object meshes from PyPI packages seen by a simulated RGB-D camera.

:func:`build_builtin` renders it (:mod:`~affordgrasp.datasets.builtin.builder`: the views, the
camera and the resumable build); :func:`load_builtin` reads it back
(:mod:`~affordgrasp.datasets.builtin.reader`: the on-disk layout and the frames). Reading needs
no renderer.

Reading::

    dataset = load_builtin("affordgrasp-data/builtin")
    for view in dataset.views_in_split("train"):
        cloud = view.load_cloud(frame="table")   # (n, 3) metres + colors
        rgb, mask = view.load_rgb(), view.load_mask()
"""

from affordgrasp.datasets.builtin.builder import ELEVATIONS_DEG, build_builtin
from affordgrasp.datasets.builtin.reader import (
    DEFAULT_DIR,
    FORMAT,
    FORMAT_VERSION,
    BuiltinDataset,
    BuiltinObject,
    BuiltinView,
    disk_size_bytes,
    inspect_builtin,
    is_built,
    load_builtin,
)

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "DEFAULT_DIR",
    "ELEVATIONS_DEG",
    "BuiltinObject",
    "BuiltinView",
    "BuiltinDataset",
    "build_builtin",
    "is_built",
    "load_builtin",
    "inspect_builtin",
    "disk_size_bytes",
]
