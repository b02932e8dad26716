"""Data-set-scale work on any :mod:`~affordgrasp.batch.executors` executor, with the same results on each.

:func:`predict_views` runs the pipeline on every view of a built-in-format data set, and
:func:`image_features` runs the backbone on a list of images. Each worker builds its heavy
state once from a small picklable spec (:class:`PipelineSpec`, :class:`BackboneSpec`), and
every item carries what makes it deterministic: a view's random choices come from a stream
seeded by ``(seed, view index)``, so no result depends on which worker ran it or in which
order. The backbone runs on one thread everywhere (a network's results can change in the last
bits with the thread count), so local, process and Ray runs give equal numbers::

    from affordgrasp.batch.jobs import PipelineSpec, predict_views
    from affordgrasp.batch.executors import ProcessExecutor

    results = predict_views("affordgrasp-data/builtin", PipelineSpec(), executor=ProcessExecutor(2))
    lines = [r.value for r in results if r.ok]          # JSON-ready dicts
    failed = [(r.item.view.rgb_path.name, r.error) for r in results if not r.ok]
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.datasets.builtin import BuiltinView, load_builtin
from affordgrasp.errors import DatasetError, InputError, UnknownLabelError
from affordgrasp.batch.executors import Executor, ItemResult
from affordgrasp.knowledge.kb import REASONERS
from affordgrasp.perception.backbone import Backbone, BackboneOutput, EfficientNetLite0
from affordgrasp.pipeline.core import Pipeline, PipelineOptions
from affordgrasp.pipeline.result import PredictionResult
from affordgrasp.progress import Progress

__all__ = ["BackboneSpec", "PipelineSpec", "ViewItem", "image_features", "predict_builtin_view", "predict_view",
           "predict_views", "view_rng"]


def _absolute(path: str | Path | None) -> Path | None:
    # Workers may run elsewhere (another working directory, another node with the same files).
    return None if path is None else Path(path).absolute()


@dataclass(frozen=True)
class PipelineSpec:
    """What a worker needs to build a :class:`~affordgrasp.pipeline.Pipeline`: small and picklable.

    Attributes
    ----------
    kb_path
        A knowledge-base file (:func:`~affordgrasp.knowledge.store.save_kb`), or None for the
        one learnt from the built-in annotations. Made absolute.
    model_path
        Attribute heads (:meth:`~affordgrasp.perception.heads.AttributeModel.save`), or None.
        Made absolute.
    reasoner
        ``"bayes"`` or ``"tree"``; it replaces ``options.reasoner``.
    hand
        A packaged hand profile's name or a JSON file (as :func:`~affordgrasp.geometry.hand.load_hand`
        takes it).
    options
        Settings of every stage.
    """

    kb_path: Path | None = None
    model_path: Path | None = None
    reasoner: str = "bayes"
    hand: str = "icub"
    options: PipelineOptions = field(default_factory=PipelineOptions)

    def __post_init__(self) -> None:
        if self.reasoner not in REASONERS:
            raise UnknownLabelError(f"expected a reasoner in {', '.join(REASONERS)}, got {self.reasoner!r}")
        object.__setattr__(self, "kb_path", _absolute(self.kb_path))
        object.__setattr__(self, "model_path", _absolute(self.model_path))

    def build(self) -> Pipeline:
        """The pipeline, with a one-thread EfficientNet-Lite0 (its results do not depend on the
        thread count, so neither do the pipeline's)."""
        from affordgrasp.datasets.annotations import builtin_knowledge_base
        from affordgrasp.knowledge.store import load_kb
        from affordgrasp.perception.heads import AttributeModel

        kb = builtin_knowledge_base() if self.kb_path is None else load_kb(self.kb_path)
        model = None if self.model_path is None else AttributeModel.load(self.model_path)
        return Pipeline(kb, model=model, backbone=EfficientNetLite0(num_threads=1), hand=self.hand,
                        options=dataclasses.replace(self.options, reasoner=self.reasoner))


@dataclass(frozen=True)
class ViewItem:
    """One view of a data set and its position in the data set's view list (seeds its stream)."""

    index: int
    view: BuiltinView


def view_rng(seed: int, index: int) -> np.random.Generator:
    """The random stream of view ``index`` of a batch seeded with ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))


def predict_builtin_view(pipeline: Pipeline, view: BuiltinView, *, room: str | None, name: str,
                         rng: np.random.Generator) -> PredictionResult:
    """The pipeline on one built-in view: its cloud in the camera frame (the camera at the
    origin), its crop, its table plane; poses in frame ``"camera"``."""
    cloud = view.load_cloud(frame="camera")
    return pipeline.predict(cloud.points_m, colors_rgb=cloud.colors_rgb, image=view.load_rgb(), room=room,
                            viewpoint=np.zeros(3), support_plane=view.table_plane(), frame_id="camera",
                            name=name, rng=rng)


def predict_view(pipeline: Pipeline, item: ViewItem, *, room: str | None = None, seed: int = 0) -> dict[str, Any]:
    """:func:`predict_builtin_view` on one item, named by its crop's file name.

    Returns the JSON-ready :meth:`~affordgrasp.pipeline.PredictionResult.to_dict` with
    ``"view"`` (the crop's file name) and ``"object"`` in front.
    """
    view = item.view
    result = predict_builtin_view(pipeline, view, room=room, name=view.rgb_path.name, rng=view_rng(seed, item.index))
    return {"view": view.rgb_path.name, "object": view.object_name, **result.to_dict()}


def _check_room(spec: PipelineSpec, room: str) -> None:
    """Fail once for an unknown room rather than once per view (the schema is read, the
    knowledge base is not relearnt: every worker does that)."""
    from affordgrasp.knowledge.schema import default_schema
    from affordgrasp.knowledge.store import load_schema
    from affordgrasp.perception.sources import check_room

    check_room(default_schema() if spec.kb_path is None else load_schema(spec.kb_path), room)


def predict_views(dataset_root: str | Path, spec: PipelineSpec, *, executor: Executor, room: str | None = None,
                  seed: int = 0, progress: Progress | None = None) -> list[ItemResult[ViewItem, dict[str, Any]]]:
    """:func:`predict_view` on every view of the built-in-format data set at ``dataset_root``.

    One :class:`~affordgrasp.batch.executors.ItemResult` per view, in the data set's view order; its
    ``item`` is the :class:`ViewItem`, its ``value`` the JSON-ready dict. A view that cannot be
    predicted (a damaged or missing file, a degenerate cloud) is reported with its error and the
    others still run. ``room`` is named to every view; view ``i`` draws from ``view_rng(seed, i)``.
    ``progress("predicting", done, total)`` is called after each finished view.

    Raises
    ------
    DatasetError
        No data set at ``dataset_root`` (no index, or a malformed one).
    UnknownLabelError
        ``room`` is not one of the knowledge base's environments.
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError(f"expected seed as an integer >= 0, got {seed!r}")
    dataset = load_builtin(Path(dataset_root).absolute(), allow_missing=True)  # a view without its files fails alone
    if room is not None:
        _check_room(spec, room)
    items = [ViewItem(index, view) for index, view in enumerate(dataset.views)]
    return executor.map(functools.partial(predict_view, room=room, seed=seed), items, setup=spec, progress=progress,
                        stage="predicting")


@dataclass(frozen=True)
class BackboneSpec:
    """What a worker needs to build the backbone: a one-thread EfficientNet-Lite0, behind a
    :class:`~affordgrasp.perception.cache.FeatureCache` in ``cache_dir`` if one is given."""

    cache_dir: Path | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "cache_dir", _absolute(self.cache_dir))

    @property
    def name(self) -> str:
        """The backbone's name (it identifies the features)."""
        return EfficientNetLite0().name

    def build(self) -> Backbone:
        """The backbone; its runtime graph loads on its first image."""
        from affordgrasp.perception.cache import CachedBackbone, FeatureCache

        backbone = EfficientNetLite0(num_threads=1)
        return backbone if self.cache_dir is None else CachedBackbone(backbone, FeatureCache(self.cache_dir))


def _image_output(backbone: Backbone, path: Path) -> BackboneOutput:
    from affordgrasp.io.images import load_image_array

    return backbone([load_image_array(path, mode="RGB")])


def image_features(image_paths: Sequence[str | Path], spec: BackboneSpec, *, executor: Executor,
                   progress: Progress | None = None) -> tuple[NDArray[np.float32], NDArray[np.float32] | None]:
    """(n, d) features and (n, 1000) ImageNet probabilities (None without an ImageNet head) of
    the images at ``image_paths``, row ``i`` for image ``i``; one image per item.
    ``progress("extracting features", done, total)`` is called after each finished image.

    Raises
    ------
    DatasetError
        An image could not be read (the message names the first such file).
    """
    if spec.cache_dir is not None:
        from affordgrasp.perception.cache import FeatureCache

        FeatureCache(spec.cache_dir)  # a bad cache folder fails here, once, not in every worker
    paths = [Path(p).absolute() for p in image_paths]
    results = executor.map(_image_output, paths, setup=spec, progress=progress, stage="extracting features")
    failed = [r for r in results if not r.ok]
    if failed:
        raise DatasetError(f"expected backbone features of every image, got {len(failed)} failed "
                           f"(first {failed[0].item}: {failed[0].error})")
    if not results:
        return np.zeros((0, EfficientNetLite0.feature_dim), np.float32), None
    outputs = [r.value for r in results]
    features = np.vstack([o.features for o in outputs])
    has_probs = outputs[0].imagenet_probs is not None
    return features, (np.vstack([o.imagenet_probs for o in outputs]) if has_probs else None)
