"""What the pipeline found for one observation, and its published JSON form.

:meth:`PredictionResult.to_dict` follows ``affordgrasp/data/prediction.schema.json``; a change
to the form of the JSON changes :data:`PREDICTION_VERSION` and the schema together.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from affordgrasp.errors import InputError
from affordgrasp.geometry.cues import CloudCues
from affordgrasp.geometry.scoring import ConstrainedGrasps
from affordgrasp.geometry.triangulation import GraspCandidates
from affordgrasp.knowledge.evidence import Observation
from affordgrasp.knowledge.prediction import Prediction

if TYPE_CHECKING:  # core makes the fit and builds this result from it, so it imports this module
    from affordgrasp.pipeline.core import FittedCloud

__all__ = ["PREDICTION_FORMAT", "PREDICTION_VERSION", "PredictionResult", "TrackingInfo", "jsonable"]

PREDICTION_FORMAT = "affordgrasp-prediction"
#: Version of the JSON written by :meth:`PredictionResult.to_dict` (``affordgrasp/data/prediction.schema.json``).
PREDICTION_VERSION = 1


#: How a tracked frame was solved: ``"cold"`` from nothing (the first frame, or the previous
#: model no longer explained the cloud), ``"warm"`` from the previous frame's model.
TRACKING_PATHS = ("cold", "warm")


@dataclass(frozen=True)
class TrackingInfo:
    """How :class:`~affordgrasp.pipeline.tracking.Tracker` solved one frame.

    Attributes
    ----------
    frame
        Index of the frame in its sequence, from 0.
    path
        ``"cold"`` (fitted from nothing: the first frame, or a fallback) or ``"warm"`` (the
        previous model refined).
    reason
        Why that path: what the previous model showed on this cloud.
    reused
        Stages whose results were carried from an earlier frame instead of recomputed:
        ``"candidates"``, ``"cues"`` and ``"regions"`` (moved with the object's frame),
        ``"features"`` (the crop's image features).
    """

    frame: int
    path: str
    reason: str
    reused: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.path not in TRACKING_PATHS:
            raise InputError(f"expected a tracking path in {TRACKING_PATHS}, got {self.path!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"frame": self.frame, "path": self.path, "reason": self.reason, "reused": list(self.reused)}


@dataclass(frozen=True, eq=False)
class PredictionResult:
    """Everything the pipeline found for one observation (see :meth:`to_dict` for the JSON).

    Attributes
    ----------
    name
        The object's name, as given to :meth:`~affordgrasp.pipeline.core.Pipeline.predict`.
    frame_id
        Name of the cloud frame; the poses are in it.
    fitted
        The pre-processed cloud and its superquadric.
    candidates
        The grasp candidates on the superquadric.
    observation
        The perceived attributes.
    prediction
        The knowledge base's affordances and explanation.
    grasps
        Grasp regions before and after the affordance constraint.
    timings_s
        Wall time per stage, seconds.
    cues
        The measures of the pre-processed cloud (open cavity, extents, flatness, elongation),
        or None when they could not be taken.
    tracking
        For a frame of a tracked sequence, which path solved it and what was carried over
        (:class:`TrackingInfo`); None for a single observation.
    """

    name: str
    frame_id: str
    fitted: FittedCloud
    candidates: GraspCandidates
    observation: Observation
    prediction: Prediction
    grasps: ConstrainedGrasps
    timings_s: Mapping[str, float]
    cues: CloudCues | None = None
    tracking: TrackingInfo | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready result following ``affordgrasp/data/prediction.schema.json``."""
        fitted = self.fitted.to_dict()
        explanation = self.prediction.to_dict()["explanation"]
        return {
            "format": PREDICTION_FORMAT,
            "version": PREDICTION_VERSION,
            "name": self.name,
            "frame_id": self.frame_id,
            "points": fitted["points"],
            "preprocessing": fitted["preprocessing"],
            "support_plane": fitted["support_plane"],
            "superquadric": fitted["superquadric"],
            "fit": fitted["fit"],
            "cues": None if self.cues is None else self.cues.to_dict(),
            "attributes": {
                name: {"best": p.best, "probability": float(p.probabilities.max()), "source": p.source,
                       "reason": p.reason,
                       "probabilities": {e: float(v) for e, v in zip(p.entities, p.probabilities)}}
                for name, p in self.observation.posteriors.items()},
            "missing_attributes": list(self.prediction.missing),
            "affordances": [{"name": a, "probability": float(p)} for a, p in self.prediction.affordances],
            "holds": list(self.prediction.holds),
            "reasoner": self.prediction.reasoner,
            "margin": float(self.prediction.margin),
            "entropy": float(self.prediction.entropy),
            "unsure": bool(self.prediction.unsure),
            "explanation": explanation,
            "grasps": {
                "contain": self.grasps.contain,
                "reason": self.grasps.reason,
                "vertical": self.grasps.vertical.tolist(),
                "band": list(self.grasps.band),
                "candidates": len(self.candidates),
                "before": [r.to_dict(k) for k, r in enumerate(self.grasps.before, start=1)],
                "after": [r.to_dict(k) for k, r in enumerate(self.grasps.after, start=1)],
            },
            "timings_s": dict(self.timings_s),
            "tracking": None if self.tracking is None else self.tracking.to_dict(),
        }


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON types: numpy values converted, non-finite floats as None (the
    form every JSON writer of a result uses, the command line and the service alike)."""
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value
