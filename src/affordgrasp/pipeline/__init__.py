"""The pipeline of thesis figure 5.1: cloud (and crop, scene or room) in; affordances and ranked grasp poses out."""

from affordgrasp.geometry.scoring import ConstrainedGrasps, RankedRegion, ScoringOptions, constrained_grasps
from affordgrasp.pipeline.core import FittedCloud, GraspPlan, Pipeline, PipelineOptions, fit_cloud, plan_grasps
from affordgrasp.pipeline.result import PredictionResult, TrackingInfo

__all__ = ["ConstrainedGrasps", "FittedCloud", "GraspPlan", "Pipeline", "PipelineOptions", "PredictionResult",
           "RankedRegion", "ScoringOptions", "TrackOptions", "Tracker", "TrackingInfo", "constrained_grasps", "fit_cloud",
           "plan_grasps"]


def __getattr__(name: str):
    # The tracker loads on first use: a one-shot command line run never pays for its import.
    if name in ("TrackOptions", "Tracker"):
        from affordgrasp.pipeline import tracking

        return getattr(tracking, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
