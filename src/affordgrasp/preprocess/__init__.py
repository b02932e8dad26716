"""Stage 1, the observation: a raw cloud made ready for modelling (units, support plane, outliers, voxels)."""

from affordgrasp.preprocess.steps import Preprocessed, PreprocessOptions, StepReport, preprocess

__all__ = ["PreprocessOptions", "Preprocessed", "StepReport", "preprocess"]
