"""Batch work: many views through one pipeline per worker, on a local, process-pool or Ray executor."""

from affordgrasp.batch.executors import (
    EXECUTORS,
    Executor,
    ItemResult,
    LocalExecutor,
    ProcessExecutor,
    Setup,
    make_executor,
)
from affordgrasp.batch.jobs import (
    BackboneSpec,
    PipelineSpec,
    ViewItem,
    image_features,
    predict_builtin_view,
    predict_view,
    predict_views,
    view_rng,
)
from affordgrasp.batch.ray_executor import RayExecutor
from affordgrasp.progress import Progress

__all__ = ["EXECUTORS", "BackboneSpec", "Executor", "ItemResult", "LocalExecutor", "PipelineSpec", "ProcessExecutor",
           "Progress", "RayExecutor", "Setup", "ViewItem", "image_features", "make_executor", "predict_builtin_view",
           "predict_view", "predict_views", "view_rng"]
