"""Attribute perception (thesis chapter 4): backbone features, trained heads, label-free sources.

ONNX Runtime is imported only when a backbone first looks at an image (torch and onnx only when
it first writes its runtime graph), and scikit-learn (which the heads build on) only when they
are first used: importing this package costs none of them.
"""

from importlib import import_module
from typing import Any

_EXPORTS = {
    "AttributeHead": "heads", "AttributeModel": "heads", "AttributePerceiver": "perceiver", "Backbone": "backbone",
    "BackboneOutput": "backbone", "CachedBackbone": "cache", "EfficientNetLite0": "backbone",
    "FeatureCache": "cache",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"{__name__}.{_EXPORTS[name]}"), name)
