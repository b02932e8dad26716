"""affordgrasp: what an object is for, where to grasp it given that purpose, and with what pose."""

from __future__ import annotations

import importlib
import logging
from typing import TYPE_CHECKING, Any

from affordgrasp.errors import (
    AffordGraspError,
    CloudFormatError,
    DatasetError,
    DegenerateCloudError,
    FitError,
    InputError,
    UnitsError,
    UnknownLabelError,
)

if TYPE_CHECKING:
    from affordgrasp.geometry.fitting import FitOptions, SuperquadricFit, SuperquadricFitter, fit_superquadric
    from affordgrasp.geometry.superquadric import Superquadric

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())

# The fitting API loads on first use (PEP 562): every ``affordgrasp.*`` import runs this file
# first, and SciPy alone takes a second, which the command line spends before it can handle Ctrl-C.
_LAZY = {"FitOptions": "affordgrasp.geometry.fitting", "SuperquadricFit": "affordgrasp.geometry.fitting",
         "SuperquadricFitter": "affordgrasp.geometry.fitting", "fit_superquadric": "affordgrasp.geometry.fitting",
         "Superquadric": "affordgrasp.geometry.superquadric"}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value = getattr(importlib.import_module(_LAZY[name]), name)
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))

__all__ = [
    "AffordGraspError",
    "CloudFormatError",
    "DatasetError",
    "DegenerateCloudError",
    "FitError",
    "FitOptions",
    "InputError",
    "Superquadric",
    "SuperquadricFit",
    "SuperquadricFitter",
    "UnitsError",
    "UnknownLabelError",
    "__version__",
    "fit_superquadric",
]
