"""The pipeline of thesis figure 5.1: cloud (and crop, scene or room) in; affordances and ranked grasp poses out."""

from affordgrasp.pipeline.core import (
    ConstrainedGrasps,
    FittedCloud,
    GraspPlan,
    Pipeline,
    PipelineOptions,
    PredictionResult,
    RankedRegion,
    ScoringOptions,
    constrained_grasps,
    fit_cloud,
    plan_grasps,
)

__all__ = ["ConstrainedGrasps", "FittedCloud", "GraspPlan", "Pipeline", "PipelineOptions", "PredictionResult",
           "RankedRegion", "ScoringOptions", "constrained_grasps", "fit_cloud", "plan_grasps"]
