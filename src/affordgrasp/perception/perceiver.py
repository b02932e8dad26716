"""From an RGB crop, a scene and the object's geometry to one posterior per attribute.

:class:`AttributePerceiver` runs the backbone once on the crop (and once on the scene's
tiles), asks every source that has something to say, and fuses what they say per
attribute. Sources by attribute (where the schema has the attribute):

============  ===============================================================
shape         trained head; superquadric exponents and axis ratios
texture       trained head
category      trained head; ImageNet classes through WordNet hypernyms
environment   trained head (rooms the object is typical of); ImageNet objects
              in a scene image; a room the caller names
cavity        the cloud's open cavity (share of the view seen through an opening)
proportion    the cloud's flatness and elongation
size          the cloud's largest extent
meaning       ImageNet classes through what WordNet says they are for
other         trained head, if the model has one
============  ===============================================================

An attribute no source speaks of is left missing: the knowledge base treats it as missing
evidence rather than guessing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from affordgrasp._checks import check_count
from affordgrasp.errors import InputError
from affordgrasp.geometry.cues import CloudCues
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.knowledge.evidence import AttributePosterior, Observation
from affordgrasp.knowledge.schema import Schema
from affordgrasp.perception.backbone import Backbone, check_images
from affordgrasp.perception.cues import CueRules, cavity_from_cues, proportion_from_cues, size_from_cues
from affordgrasp.perception.fusion import FusionOptions, fuse
from affordgrasp.perception.imagenet import imagenet_table
from affordgrasp.perception.sources import (
    ShapeRules,
    SourceOptions,
    category_from_imagenet,
    check_room,
    environment_from_imagenet,
    environment_from_room,
    meaning_from_imagenet,
    shape_from_superquadric,
)

if TYPE_CHECKING:  # the heads import scikit-learn, which costs a second at start-up
    from affordgrasp.perception.heads import AttributeModel

__all__ = ["AttributePerceiver", "PerceptionOptions", "scene_tiles"]


@dataclass(frozen=True)
class PerceptionOptions:
    """Attributes
    ----------
    scene_grid : int
        A scene image is seen whole and as ``scene_grid`` x ``scene_grid`` tiles, so that
        small objects in it reach the backbone at a size it recognises.
    use_label_free : bool
        Use the superquadric, ImageNet, scene and cloud-cue sources (False: trained heads and
        named rooms only, as the thesis did).
    shape_rules, cue_rules
        Settings of the superquadric's shape source and of the cloud-cue sources.
    """

    scene_grid: int = 2
    use_label_free: bool = True
    shape_rules: ShapeRules = field(default_factory=ShapeRules)
    cue_rules: CueRules = field(default_factory=CueRules)
    sources: SourceOptions = field(default_factory=SourceOptions)
    fusion: FusionOptions = field(default_factory=FusionOptions)

    def __post_init__(self) -> None:
        check_count(self.scene_grid, "scene_grid")


def scene_tiles(image: NDArray[np.uint8], grid: int) -> list[NDArray[np.uint8]]:
    """The whole image and its ``grid`` x ``grid`` tiles (row-major)."""
    h, w = image.shape[:2]
    rows = np.linspace(0, h, grid + 1).astype(int)
    cols = np.linspace(0, w, grid + 1).astype(int)
    tiles = [image[rows[i]:rows[i + 1], cols[j]:cols[j + 1]] for i in range(grid) for j in range(grid)]
    return [image, *[t for t in tiles if t.shape[0] > 0 and t.shape[1] > 0]]


class AttributePerceiver:
    """Attribute posteriors for one object.

    Parameters
    ----------
    schema : Schema
    model : AttributeModel, optional
        Trained heads; without it only label-free sources and named rooms are used.
    backbone : Backbone, optional
        Needed for images (crop or scene); must be the backbone the model was trained on.
    options : PerceptionOptions
    """

    def __init__(self, schema: Schema, *, model: AttributeModel | None = None, backbone: Backbone | None = None,
                 options: PerceptionOptions = PerceptionOptions()) -> None:
        if model is not None and backbone is not None and model.backbone != backbone.name:
            raise InputError(f"expected the backbone the heads were trained on ({model.backbone}), "
                             f"got {backbone.name}")
        if model is not None and model.schema != schema:
            raise InputError(f"expected heads trained on schema {schema.name!r}, got {model.schema.name!r}")
        self.schema = schema
        self.model = model
        self.backbone = backbone
        self.options = options

    def perceive(self, *, image: NDArray[np.uint8] | None = None, superquadric: Superquadric | None = None,
                 residual_m: float | None = None, scene: NDArray[np.uint8] | None = None, room: str | None = None,
                 name: str = "", cues: CloudCues | None = None) -> Observation:
        """Posteriors from whatever is given: ``image`` (h, w, 3) uint8 RGB crop of the object,
        its fitted ``superquadric`` (and fit ``residual_m``), a ``scene`` image, a ``room`` name,
        the measures of its cloud (``cues``, :func:`~affordgrasp.geometry.cues.cloud_cues`)."""
        self.check_inputs(image=image, scene=scene, room=room)
        features = crop_probs = scene_probs = None
        if image is not None:
            output = self.backbone([image])
            features = output.features[0]
            crop_probs = None if output.imagenet_probs is None else output.imagenet_probs[0]
        if scene is not None:
            (scene,) = check_images([scene])
            output = self.backbone(scene_tiles(scene, self.options.scene_grid))
            scene_probs = None if output.imagenet_probs is None else output.imagenet_probs.mean(axis=0)
        found = self.sources(features=features, imagenet_probs=crop_probs, superquadric=superquadric,
                             residual_m=residual_m, scene_probs=scene_probs, room=room, cues=cues)
        return Observation({k: fuse(v, options=self.options.fusion) for k, v in found.items() if v}, name)

    def check_inputs(self, *, image: NDArray[np.uint8] | None = None, scene: NDArray[np.uint8] | None = None,
                     room: str | None = None) -> None:
        """Raise :class:`InputError` (or :class:`UnknownLabelError` for a room) if :meth:`perceive`
        cannot use these inputs; cheap, so a caller can check before costly work."""
        if scene is not None and room is not None:
            raise InputError("expected a scene image or a room name, got both")
        if scene is not None and not self.options.use_label_free:
            raise InputError("expected use_label_free=True to read a scene image (only the label-free sources "
                             "look at scenes), got use_label_free=False")
        if (image is not None or scene is not None) and self.backbone is None:
            raise InputError("expected a backbone to look at images, got none")
        check_room(self.schema, room)

    def sources(self, *, features: NDArray[np.floating] | None = None,
                imagenet_probs: NDArray[np.floating] | None = None, superquadric: Superquadric | None = None,
                residual_m: float | None = None, scene_probs: NDArray[np.floating] | None = None,
                room: str | None = None, cues: CloudCues | None = None) -> dict[str, list[AttributePosterior]]:
        """What each source says, attribute by attribute, before fusion: from the crop's backbone
        ``features`` (d,) and ``imagenet_probs`` (1000,), the superquadric, the scene's mean
        ImageNet probabilities (1000,), a room name and the measures of the object's cloud
        (``cues``: the cavity, proportion and size sources, where the schema has those
        attributes and the measure is known)."""
        found: dict[str, list[AttributePosterior]] = {a.name: [] for a in self.schema.attributes}
        label_free = self.options.use_label_free
        if features is not None and self.model is not None:
            for attribute in self.model.heads:
                if attribute in found:
                    found[attribute].append(self.model.posterior(attribute, features))
        table = imagenet_table() if label_free else None
        if "shape" in found and superquadric is not None and label_free:
            self._add(found, shape_from_superquadric(self.schema.attribute("shape"), superquadric,
                                                     residual_m=residual_m, rules=self.options.shape_rules))
        if "category" in found and imagenet_probs is not None and label_free:
            self._add(found, category_from_imagenet(self.schema.attribute("category"), imagenet_probs, table,
                                                    options=self.options.sources))
        if "meaning" in found and imagenet_probs is not None and label_free:
            self._add(found, meaning_from_imagenet(self.schema.attribute("meaning"), imagenet_probs, table,
                                                   options=self.options.sources))
        if "environment" in found:
            environment = self.schema.attribute("environment")
            if room is not None:
                found["environment"].append(environment_from_room(environment, room, options=self.options.sources))
            if scene_probs is not None and label_free:
                self._add(found, environment_from_imagenet(environment, scene_probs, table,
                                                           options=self.options.sources))
        if cues is not None and label_free:
            for attribute, source in (("cavity", cavity_from_cues), ("proportion", proportion_from_cues),
                                      ("size", size_from_cues)):
                if attribute in found:
                    self._add(found, source(self.schema.attribute(attribute), cues, rules=self.options.cue_rules))
        return found

    @staticmethod
    def _add(found: dict[str, list[AttributePosterior]], posterior: AttributePosterior | None) -> None:
        if posterior is not None:
            found[posterior.attribute].append(posterior)

