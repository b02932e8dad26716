"""What runs in a pool worker: the models, loaded once and kept warm, and the two jobs.

Each worker (a process, or a thread with ``pool="thread"``) holds its own pipelines, so no
two requests ever share a model's state. :func:`load_models` is the pool's initializer; it
runs one prediction on a made-up cloud and crop, so that every lazily loaded part (the image
backbone's runtime graph) is loaded before the first request. :func:`run` answers one
:class:`~affordgrasp.service.inputs.Job` with the bytes of its JSON, or raises
:class:`~affordgrasp.service.errors.ServiceError`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import signal
import threading
from typing import Any

import numpy as np

from affordgrasp.errors import AffordGraspError, InputError
from affordgrasp.service.errors import ServiceError, library_error
from affordgrasp.service.inputs import Inputs, Job, parse_job

__all__ = ["load_models", "ping", "run", "warm_cloud"]

logger = logging.getLogger(__name__)

_LOCAL = threading.local()


def warm_cloud(seed: int = 0) -> np.ndarray:
    """(n, 3) metres, camera frame: a 4 cm-radius, 10 cm-tall cylinder standing on a table
    60 cm in front of the camera (z forward, y down), 1 mm noise; about 4,000 points."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0.0, 2.0 * np.pi, 2500)
    height = rng.uniform(0.0, 0.1, 2500)
    side = np.column_stack([0.04 * np.cos(angle), 0.04 * np.sin(angle), height])
    table = np.column_stack([rng.uniform(-0.12, 0.12, (1500, 2)), np.zeros(1500)])
    upright_to_camera = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    points = np.concatenate([side, table]) @ upright_to_camera.T + np.array([0.0, 0.1, 0.6])
    return points + rng.normal(scale=0.001, size=points.shape)


class _Models:
    """The knowledge base, heads and backbone of one worker, and a pipeline per hand, unit and
    plane setting (they share the models)."""

    def __init__(self, model: str, reasoner: str, hand: str) -> None:
        from affordgrasp.geometry.hand import available_hands, load_hand
        from affordgrasp.perception.backbone import EfficientNetLite0

        if model == "shipped":
            from affordgrasp.knowledge.store import load_shipped_kb
            from affordgrasp.perception.heads import load_shipped_model

            self.kb, self.heads = load_shipped_kb(), load_shipped_model()
        else:
            from affordgrasp.datasets.annotations import builtin_knowledge_base

            self.kb, self.heads = builtin_knowledge_base(), None
        self.backbone = EfficientNetLite0(num_threads=1)  # one thread per worker: the pool is the parallelism
        self.reasoner = reasoner
        default = load_hand(hand)
        self.hands: dict[str, Any] = {name: None for name in available_hands()}
        self.hands[default.name] = default
        self.default_hand = default.name
        self._pipelines: dict[tuple[str, str, bool], Any] = {}

    def hand(self, name: str | None) -> Any:
        from affordgrasp.geometry.hand import load_hand

        name = self.default_hand if name is None else name
        if name not in self.hands:  # by name only: a request never names a server-side file
            raise ServiceError(422, "unknown_hand", f"expected hand among {', '.join(sorted(self.hands))}, got {name!r}")
        if self.hands[name] is None:
            self.hands[name] = load_hand(name)
        return self.hands[name]

    def pipeline(self, hand: str | None, units: str, find_plane: bool) -> Any:
        from affordgrasp.pipeline.core import Pipeline, PipelineOptions

        key = (self.default_hand if hand is None else hand, units, find_plane)
        if key not in self._pipelines:
            defaults = PipelineOptions()
            options = dataclasses.replace(defaults, reasoner=self.reasoner,
                                          preprocess=dataclasses.replace(defaults.preprocess, units=units,
                                                                         remove_plane=find_plane))
            self._pipelines[key] = Pipeline(self.kb, model=self.heads, backbone=self.backbone, hand=self.hand(hand),
                                            options=options)
        return self._pipelines[key]

    def warm(self) -> None:
        crop = np.random.default_rng(0).integers(0, 256, size=(64, 64, 3), dtype=np.uint8)
        self.pipeline(None, "auto", True).predict(warm_cloud(), image=crop, room=None, frame_id="camera")

    def predict(self, inputs: Inputs) -> dict[str, Any]:
        from affordgrasp.geometry.plane import SupportPlane
        from affordgrasp.service.formats import grasps_payload

        o = inputs.options
        pipeline = self.pipeline(o.hand, o.units, not o.no_plane)
        plane = None if o.plane is None else SupportPlane(normal=np.array(o.plane[:3]), offset_m=o.plane[3])
        result = pipeline.predict(inputs.points, colors_rgb=inputs.colors_rgb, image=inputs.image, scene=inputs.scene,
                                  room=o.room, viewpoint=_viewpoint(inputs, 1.0), support_plane=plane, up=o.up,
                                  frame_id=o.frame, name=o.name, rng=np.random.default_rng(o.seed))
        return grasps_payload(result, o.format, hand=pipeline.hand)

    def fit(self, inputs: Inputs) -> dict[str, Any]:
        from affordgrasp.io.clouds import UNIT_TO_METRES
        from affordgrasp.pipeline.core import fit_cloud
        from affordgrasp.preprocess import PreprocessOptions

        o = inputs.options
        if o.raw and o.units == "auto":
            raise InputError("expected an explicit units with raw (auto detection is a pre-processing step)")
        scale = UNIT_TO_METRES[o.units] if o.raw else 1.0
        fitted = fit_cloud(inputs.points, colors_rgb=inputs.colors_rgb, viewpoint=_viewpoint(inputs, scale),
                           complete=o.complete, preprocess_options=None if o.raw else PreprocessOptions(units=o.units),
                           rng=np.random.default_rng(o.seed))
        return {"cloud": o.name, **fitted.to_dict()}


def _viewpoint(inputs: Inputs, scale: float) -> np.ndarray:
    """The camera centre: as given (times ``scale``, file unit to the cloud's), else the PCD
    VIEWPOINT (already in the cloud's unit), else the origin."""
    if inputs.options.viewpoint is not None:
        return inputs.options.viewpoint * scale
    if inputs.sensor_viewpoint is not None:
        return inputs.sensor_viewpoint
    return np.zeros(3)


def load_models(model: str, reasoner: str, hand: str, in_process: bool) -> None:
    """The pool's initializer: load this worker's models and warm them up."""
    if in_process:
        # Stopping is the server's to decide: a worker finishes its request and then exits with
        # the pool, even when a SIGTERM or Ctrl-C reached the whole process group.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    models = _Models(model, reasoner, hand)
    models.warm()
    _LOCAL.models = models
    logger.info("worker %s: models loaded", worker_id())


def worker_id() -> str:
    """This worker's process and thread."""
    return f"{os.getpid()}:{threading.get_ident()}"


def ping() -> str:
    """The worker's id, once its models are loaded (the initializer runs first)."""
    if getattr(_LOCAL, "models", None) is None:
        raise ServiceError(503, "not_ready", "the worker has no models loaded")
    return worker_id()


def run(job: Job) -> bytes:
    """One request's answer: the JSON bytes of the prediction or fit."""
    from affordgrasp.pipeline.result import jsonable

    models = getattr(_LOCAL, "models", None)
    if models is None:
        raise ServiceError(503, "not_ready", "the worker has no models loaded")
    try:
        inputs = parse_job(job)
        payload = models.predict(inputs) if job.route == "predict" else models.fit(inputs)
        return json.dumps(jsonable(payload), allow_nan=False, separators=(",", ":")).encode("utf-8")
    except ServiceError:
        raise
    except AffordGraspError as exc:
        raise library_error(exc) from None
    except Exception:  # a bug, not the request's fault: logged with its traceback, answered in one line
        logger.exception("unexpected error in /v1/%s", job.route)
        raise ServiceError(500, "internal", "internal error (logged by the server)") from None
