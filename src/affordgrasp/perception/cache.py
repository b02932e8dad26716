"""What perception keeps on disk between runs: backbone features and a backbone's runtime graph.

:class:`FeatureCache` is a directory of backbone outputs, one ``.npz`` per image, keyed by the
backbone's name and the image's bytes; :class:`CachedBackbone` wraps any
:class:`~affordgrasp.perception.backbone.Backbone` so a data set's features are computed once.

A backbone that runs a graph it must first write (EfficientNet-Lite0's ONNX graph, which takes
torch and onnx to write) keeps it in a folder, by default :func:`user_cache_dir`:
:func:`kept_graph_path` names it by what it is written from, :func:`read_kept_graph` and
:func:`keep_graph` read and write it. Failing to keep it is logged, never raised: the graph is
then written again by every process.
"""

from __future__ import annotations

import hashlib
import logging
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import InputError
from affordgrasp.io.files import atomic_write, atomic_write_bytes, make_dirs, user_cache_dir
from affordgrasp.perception.backbone import Backbone, BackboneOutput, check_images
from affordgrasp.perception.imagenet import N_CLASSES

__all__ = [
    "CachedBackbone",
    "FeatureCache",
    "keep_graph",
    "kept_graph_path",
    "read_kept_graph",
    "runtime_graph_dir",
]

_LOG = logging.getLogger(__name__)


def runtime_graph_dir(graph_dir: str | Path | None) -> Path | None:
    """``graph_dir`` as a path; for None, :func:`user_cache_dir` (None when there is none)."""
    return user_cache_dir() if graph_dir is None else Path(graph_dir)


def kept_graph_path(graph_dir: Path | None, stem: str, *, packages: Sequence[str], recipe: Path) -> Path | None:
    """Where a runtime graph is kept: ``<stem>-<versions>-<digest>.onnx`` in ``graph_dir``.

    ``<versions>`` are the installed versions of ``packages`` (the distributions it is written
    from), joined by ``-``; ``<digest>`` is the first 16 hex digits of the SHA-256 of the file
    ``recipe`` (the code that writes it). Either changing gives another file, so a kept graph is
    never one of other weights or another recipe. None without a folder.
    """
    from importlib.metadata import version

    if graph_dir is None:
        return None
    digest = hashlib.sha256(recipe.read_bytes()).hexdigest()[:16]
    versions = "-".join(version(package) for package in packages)
    return graph_dir / f"{stem}-{versions}-{digest}.onnx"


def read_kept_graph(path: Path) -> bytes | None:
    """The graph kept at ``path``; None if there is none or it cannot be read (logged)."""
    try:
        return path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        _LOG.warning("the kept runtime graph %s cannot be read (%s); writing it again", path, exc)
        return None


def keep_graph(path: Path | None, graph: bytes) -> None:
    """Write ``graph`` to ``path`` atomically, creating its folder; a failure, or no ``path``
    (no folder to keep it in), is logged and the graph is not kept."""
    if path is None:
        _LOG.warning("no folder to keep the runtime graph in (no home folder; set "
                     "AFFORDGRASP_CACHE_DIR); every process will write it again")
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, graph)
    except OSError as exc:
        _LOG.warning("could not keep the runtime graph in %s (%s); every process will "
                     "write it again", path.parent, exc)


class FeatureCache:
    """A directory of backbone outputs, one ``<key>.npz`` per image.

    The key is the SHA-256 of the backbone's name, the image's shape and dtype and its bytes, so
    it changes with the backbone (or its version) and with any pixel. A file holds ``backbone``
    (the name), ``features`` (d,) float32 and, for backbones with an ImageNet head,
    ``imagenet_probs`` (1000,) float32. Files are written atomically; an unreadable or
    inconsistent one is reported as a warning and treated as missing.

    Parameters
    ----------
    directory
        Where the files live; created if absent.
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        if self.directory.exists() and not self.directory.is_dir():
            raise InputError(f"expected a directory for the feature cache, got the file {self.directory}")
        make_dirs(self.directory)

    def __repr__(self) -> str:
        return f"FeatureCache({str(self.directory)!r})"

    @staticmethod
    def key(backbone_name: str, image: NDArray[np.uint8]) -> str:
        """Hex SHA-256 of ``backbone_name``, the image's shape, dtype and C-order bytes."""
        digest = hashlib.sha256()
        # Length-prefixed fields, so no two (name, shape, dtype, bytes) share a byte stream.
        for field in (backbone_name.encode(), repr(image.shape).encode(), image.dtype.str.encode()):
            digest.update(len(field).to_bytes(8, "little"))
            digest.update(field)
        digest.update(np.ascontiguousarray(image).data)
        return digest.hexdigest()

    def path(self, key: str) -> Path:
        """The file of ``key``."""
        return self.directory / f"{key}.npz"

    def load(self, key: str, backbone: Backbone) -> BackboneOutput | None:
        """The one-row output stored under ``key``, or None if absent or not one of ``backbone``'s."""
        path = self.path(key)
        try:
            with np.load(path, allow_pickle=False) as stored:
                name, features = str(stored["backbone"]), stored["features"]
                probs = stored["imagenet_probs"] if "imagenet_probs" in stored.files else None
        except FileNotFoundError:
            return None
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
            _LOG.warning("%s: unreadable feature cache file (%s: %s); recomputing", path, type(exc).__name__, exc)
            return None
        problem = _cache_entry_problem(backbone, name, features, probs)
        if problem:
            _LOG.warning("%s: %s; recomputing", path, problem)
            return None
        return BackboneOutput(features[None], None if probs is None else probs[None])

    def store(self, key: str, backbone: Backbone, output: BackboneOutput) -> None:
        """Store ``output``, a one-row output of ``backbone``, under ``key``."""
        if len(output.features) != 1:
            raise InputError(f"expected a one-row output to cache, got {len(output.features)} rows")
        arrays = {"backbone": np.asarray(backbone.name), "features": output.features[0]}
        if output.imagenet_probs is not None:
            arrays["imagenet_probs"] = output.imagenet_probs[0]

        def write(stream: BinaryIO) -> None:
            np.savez(stream, **arrays)

        atomic_write(self.path(key), write)


def _cache_entry_problem(backbone: Backbone, name: str, features: NDArray[Any], probs: NDArray[Any] | None) -> str:
    """Why a stored entry does not fit ``backbone`` ("" if it does)."""
    if name != backbone.name:
        return f"expected backbone {backbone.name!r}, got {name!r}"
    if features.dtype != np.float32 or features.shape != (backbone.feature_dim,):
        return f"expected float32 features of shape ({backbone.feature_dim},), got {features.dtype} {features.shape}"
    if (probs is not None) != backbone.has_imagenet_head:
        return f"expected ImageNet probabilities {'' if backbone.has_imagenet_head else 'not '}to be stored"
    if probs is not None and (probs.dtype != np.float32 or probs.shape != (N_CLASSES,)):
        return f"expected float32 probabilities of shape ({N_CLASSES},), got {probs.dtype} {probs.shape}"
    if not (np.isfinite(features).all() and (probs is None or np.isfinite(probs).all())):
        return "expected finite values, got NaN or infinity"
    return ""


class CachedBackbone:
    """A backbone whose outputs are kept in a :class:`FeatureCache`.

    Each call looks every image up, runs ``backbone`` once on the misses (an image repeated
    within the call is computed once), stores their outputs and returns all outputs in input
    order. It has the wrapped backbone's name, feature width and head, so it meets
    :class:`Backbone` itself.
    """

    def __init__(self, backbone: Backbone, cache: FeatureCache) -> None:
        if not isinstance(backbone, Backbone):
            raise InputError(f"expected a Backbone (name, feature_dim, has_imagenet_head, __call__), "
                             f"got {type(backbone).__name__}")
        self.backbone = backbone
        self.cache = cache

    def __repr__(self) -> str:
        return f"CachedBackbone({self.backbone!r}, {self.cache!r})"

    @property
    def name(self) -> str:
        return self.backbone.name

    @property
    def feature_dim(self) -> int:
        return self.backbone.feature_dim

    @property
    def has_imagenet_head(self) -> bool:
        return self.backbone.has_imagenet_head

    def __call__(self, images: Sequence[NDArray[np.uint8]]) -> BackboneOutput:
        """Outputs for ``images``, each (h, w, 3) uint8 RGB of any size, in input order."""
        checked = check_images(images)
        features = np.empty((len(checked), self.feature_dim), dtype=np.float32)
        probs = np.empty((len(checked), N_CLASSES), dtype=np.float32) if self.has_imagenet_head else None
        misses: dict[str, list[int]] = {}
        for i, image in enumerate(checked):
            key = self.cache.key(self.name, image)
            stored = None if key in misses else self.cache.load(key, self.backbone)
            if stored is None:
                misses.setdefault(key, []).append(i)
            else:
                _put(features, probs, [i], stored, 0)
        if misses:
            computed = self.backbone([checked[rows[0]] for rows in misses.values()])
            self._check_computed(computed, len(misses))
            for j, (key, rows) in enumerate(misses.items()):
                row = BackboneOutput(computed.features[j:j + 1],
                                     None if computed.imagenet_probs is None else computed.imagenet_probs[j:j + 1])
                self.cache.store(key, self.backbone, row)
                _put(features, probs, rows, computed, j)
        return BackboneOutput(features, probs)

    def _check_computed(self, output: BackboneOutput, n: int) -> None:
        expected = (n, self.feature_dim)
        if output.features.shape != expected or (output.imagenet_probs is not None) != self.has_imagenet_head:
            head = "with" if self.has_imagenet_head else "without"
            raise InputError(f"{self.name}: expected features of shape {expected} {head} ImageNet probabilities, "
                             f"got shape {output.features.shape} "
                             f"{'without' if output.imagenet_probs is None else 'with'} them")


def _put(features: NDArray[np.float32], probs: NDArray[np.float32] | None, rows: list[int],
         source: BackboneOutput, j: int) -> None:
    """Copy row ``j`` of ``source`` into ``rows`` of the output arrays."""
    features[rows] = source.features[j]
    if probs is not None:
        probs[rows] = source.imagenet_probs[j]
