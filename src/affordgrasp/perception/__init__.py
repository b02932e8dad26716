"""Attribute perception (thesis chapter 4): backbone features, trained heads, label-free sources.

torch is imported only when a backbone first looks at an image.
"""

from affordgrasp.perception.backbone import Backbone, BackboneOutput, CachedBackbone, EfficientNetLite0, FeatureCache
from affordgrasp.perception.heads import AttributeHead, AttributeModel
from affordgrasp.perception.perceiver import AttributePerceiver

__all__ = ["AttributeHead", "AttributeModel", "AttributePerceiver", "Backbone", "BackboneOutput", "CachedBackbone",
           "EfficientNetLite0", "FeatureCache"]
