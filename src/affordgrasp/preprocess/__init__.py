"""Stage 1, the observation: a raw cloud made ready for modelling (units, support plane, outliers, voxels)."""

from affordgrasp.preprocess.clean import preprocess
from affordgrasp.preprocess.options import Preprocessed, PreprocessOptions, StepReport

__all__ = ["PreprocessOptions", "Preprocessed", "StepReport", "preprocess"]
