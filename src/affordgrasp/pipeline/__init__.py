"""The pipeline of thesis figure 5.1: cloud (and crop, scene or room) in; affordances and ranked grasp poses out."""

from affordgrasp.geometry.scoring import ConstrainedGrasps, RankedRegion, ScoringOptions, constrained_grasps
from affordgrasp.pipeline.core import FittedCloud, GraspPlan, Pipeline, PipelineOptions, fit_cloud, plan_grasps
from affordgrasp.pipeline.result import PredictionResult

__all__ = ["ConstrainedGrasps", "FittedCloud", "GraspPlan", "Pipeline", "PipelineOptions", "PredictionResult",
           "RankedRegion", "ScoringOptions", "constrained_grasps", "fit_cloud", "plan_grasps"]
