"""Attribute accuracy and knowledge-base affordance accuracy on held-out objects.

The experiment of thesis 4.3 (table 4.2, figure 4.8), on the views of a data set turned into
:class:`EvaluationItem` records: the built-in set (:func:`items_from_builtin`, its annotated
``train`` / ``test`` objects) or Washington RGB-D Object (:func:`items_from_washington`, one
instance of every category held out, the leave-one-instance-out protocol of the thesis):

1. Backbone features of every view's RGB crop; one head per attribute trained on the views
   of the ``train`` objects (folds grouped by object).
2. Each view's attributes: head posteriors fused with the label-free sources (shape from the
   superquadric fitted to the view's cloud where there is one, category from the ImageNet
   classes).
3. The knowledge base learns from the training views' posteriors -- out-of-fold, from heads
   that never saw the object, so that it learns what held-out posteriors look like -- and
   their annotated affordances, then predicts the ``test`` views.
4. Environment conditions (thesis figure 4.8, without / with environment): ``none`` (the
   attribute is left out, in training and test), ``head`` (the rooms the crop's head says
   the object is typical of) and ``room`` (the robot is told the room: the object's first
   annotated environment).

Accuracy: an attribute is right when its most likely entity is the annotated one (for the
environment: one of the object's two annotated rooms); an affordance prediction is top-1
right when its best affordance is one of the object's affordances, top-3 when one of those
is among its three best.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.datasets._assets import ObjectAnnotation
from affordgrasp.datasets.builtin import BuiltinDataset
from affordgrasp.datasets.labelled import LabelledImage, LabelledImageSet, washington_attributes
from affordgrasp.errors import AffordGraspError, DatasetError
from affordgrasp.geometry.fitting import SuperquadricFit
from affordgrasp.knowledge.evidence import AttributePosterior, LabelledObservation, Observation
from affordgrasp.knowledge.kb import REASONERS, KnowledgeBase
from affordgrasp.knowledge.schema import Schema
from affordgrasp.perception.fusion import fuse
from affordgrasp.perception.heads import HeadOptions
from affordgrasp.perception.perceiver import AttributePerceiver, PerceptionOptions
from affordgrasp.perception.sources import environment_from_room
from affordgrasp.perception.training import train_attribute_model
from affordgrasp.progress import Progress

__all__ = ["ENVIRONMENT_CONDITIONS", "EvaluationItem", "KBEvaluation", "AffordanceScore", "ViewResult", "evaluate_kb",
           "items_from_builtin", "items_from_washington", "superquadric_fits"]

logger = logging.getLogger(__name__)

ENVIRONMENT_CONDITIONS = ("none", "head", "room")
#: The thesis's figures (table 4.2; figure 4.8 without / with environment), for reports.
THESIS_ATTRIBUTE_ACCURACY = {"shape": 0.9571, "texture": 0.9883, "category": 0.9991, "environment": 0.7650}
THESIS_AFFORDANCE_ACCURACY = {"none": 0.9257, "with": 0.9681}
#: The attributes an object's annotation names (besides its two environments).
_ANNOTATED = frozenset(f.name for f in fields(ObjectAnnotation))


@dataclass(frozen=True)
class EvaluationItem:
    """One view to evaluate: its name, its object, and what a person says about the object.

    Attributes
    ----------
    name : str
        The view's image file name (``"mug_e30_00_crop.png"``, ``"apple_1_1_1_crop.png"``).
    group : str
        The object the view shows; folds never split an object's views.
    truth : ObjectAnnotation
        The object's annotation; its ``split`` (``"train"`` or ``"test"``) is the view's.
    """

    name: str
    group: str
    truth: ObjectAnnotation

    @property
    def split(self) -> str:
        return self.truth.split


def items_from_builtin(dataset: BuiltinDataset) -> tuple[EvaluationItem, ...]:
    """One item per view of ``dataset`` (in its order), with the object's annotation and split."""
    return tuple(EvaluationItem(v.rgb_path.name, v.object_name, v.annotation) for v in dataset.views)


def items_from_washington(labelled: LabelledImageSet, *, test_instance: int = 1) -> tuple[EvaluationItem, ...]:
    """One item per Washington image of ``labelled`` (in its order), leave-one-instance-out.

    The views of instance ``test_instance`` of every category (``"apple_1"`` for the default)
    are ``test``, the other instances ``train``. The annotation is the category's row of
    :func:`~affordgrasp.datasets.labelled.washington_attributes`.

    Raises
    ------
    DatasetError
        An image whose group is not ``<category>_<instance>`` of a category of the table.
    """
    table = washington_attributes()
    items = []
    for image in labelled.images:
        category, _, instance = image.group.rpartition("_")
        row = table.get(category)
        if row is None or not instance.isdigit():
            raise DatasetError(f"{image.image_path}: expected the group <category>_<instance> of a category of "
                               f"the Washington attribute table, got {image.group!r}")
        truth = ObjectAnnotation(shape=row["shape"], texture=row["texture"], category=row["category"],
                                 environments=(row["environment_1"], row["environment_2"]),
                                 affordances=tuple(row["affordances"].split(";")),
                                 split="test" if int(instance) == test_instance else "train")
        items.append(EvaluationItem(image.image_path.name, image.group, truth))
    return tuple(items)


@dataclass(frozen=True)
class AffordanceScore:
    condition: str
    reasoner: str
    top1: float
    top3: float
    n: int


@dataclass(frozen=True)
class ViewResult:
    """One held-out view: its posteriors, and per (condition, reasoner) the ranked affordances."""

    view: str
    object_name: str
    truth: Mapping[str, Any]
    observation: Observation
    ranked: Mapping[tuple[str, str], tuple[tuple[str, float], ...]]


@dataclass(frozen=True)
class KBEvaluation:
    """Attributes
    ----------
    attribute_accuracy : Mapping[str, Mapping[str, float]]
        attribute -> source (``head``, ``superquadric``, ``imagenet``, ``fused``) -> accuracy.
    affordance : tuple of AffordanceScore
        One per environment condition and reasoner.
    confusion : Mapping[(condition, reasoner), (n_aff, n_aff) int]
        Rows: the object's first affordance; columns: the predicted best one (schema order).
    views : tuple of ViewResult
        The held-out views, in item order.
    n_train_objects, n_test_objects, n_test_views : int
    """

    schema: Schema
    attribute_accuracy: Mapping[str, Mapping[str, float]]
    affordance: tuple[AffordanceScore, ...]
    confusion: Mapping[tuple[str, str], NDArray[np.int64]]
    views: tuple[ViewResult, ...] = field(repr=False)
    n_train_objects: int = 0
    n_test_objects: int = 0
    n_test_views: int = 0

    def score(self, condition: str, reasoner: str) -> AffordanceScore:
        return next(s for s in self.affordance if s.condition == condition and s.reasoner == reasoner)

    def to_dict(self) -> dict[str, Any]:
        return {
            "objects": {"train": self.n_train_objects, "test": self.n_test_objects},
            "held_out": sorted({v.object_name for v in self.views}),
            "test_views": self.n_test_views,
            "attribute_accuracy": {a: {s: round(v, 4) for s, v in by.items()} for a, by in self.attribute_accuracy.items()},
            "thesis_attribute_accuracy": THESIS_ATTRIBUTE_ACCURACY,
            "affordance": [{"environment": s.condition, "reasoner": s.reasoner, "top1": round(s.top1, 4),
                            "top3": round(s.top3, 4), "n": s.n} for s in self.affordance],
            "thesis_affordance_accuracy": THESIS_AFFORDANCE_ACCURACY,
            "affordances": list(self.schema.affordances),
            "confusion": {f"{c}/{r}": m.tolist() for (c, r), m in self.confusion.items()},
        }


def _view_posteriors(perceiver: AttributePerceiver, features: NDArray[np.floating],
                     probs: NDArray[np.floating] | None, fit: SuperquadricFit | None,
                     cues: Any = None) -> dict[str, dict[str, AttributePosterior]]:
    """attribute -> source -> posterior for one view (``fused`` included); ``cues`` are the
    measures of the view's cloud (a :class:`~affordgrasp.geometry.cues.CloudCues`, from
    :func:`superquadric_fits` with ``with_cues=True``), or None."""
    found = perceiver.sources(features=features, imagenet_probs=probs, superquadric=fit,
                              residual_m=None if fit is None else fit.residual_m, cues=cues)
    out: dict[str, dict[str, AttributePosterior]] = {}
    for name, posteriors in found.items():
        if posteriors:
            out[name] = {p.source: p for p in posteriors}
            out[name]["fused"] = fuse(posteriors, options=perceiver.options.fusion)
    return out


def _observation(schema: Schema, posteriors: Mapping[str, Mapping[str, AttributePosterior]], condition: str,
                 annotated_room: str, name: str) -> Observation:
    chosen = {a: by["fused"] for a, by in posteriors.items() if a != "environment"}
    if "environment" in {a.name for a in schema.attributes}:
        if condition == "head" and "environment" in posteriors:
            chosen["environment"] = posteriors["environment"]["head"]
        elif condition == "room":
            chosen["environment"] = environment_from_room(schema.attribute("environment"), annotated_room)
    return Observation(chosen, name)


def _truth_correct(attribute: str, best: str, item: EvaluationItem) -> bool:
    annotation = item.truth
    if attribute == "environment":
        return best in annotation.environments
    return best == getattr(annotation, attribute)


def evaluate_kb(schema: Schema, items: Sequence[EvaluationItem], images: Sequence[LabelledImage],
                features: NDArray[np.floating], imagenet_probs: NDArray[np.floating] | None,
                fits: Sequence[SuperquadricFit | None], *, folds: int = 3,
                head_options: HeadOptions = HeadOptions(), options: PerceptionOptions = PerceptionOptions(),
                cues: Sequence[Any] | None = None, progress: Progress | None = None) -> KBEvaluation:
    """Run the experiment above.

    ``images``, ``features``, ``imagenet_probs`` and ``fits`` (the superquadric fitted to each
    view's cloud, None where the fit failed or the view has no cloud: then shape has no
    superquadric source) are row for row over ``items``, and so are ``cues`` (the measures of
    each view's cloud, None where there are none) when given. ``progress`` is called with the
    stages ``"training heads"`` (per fold, then once for the heads on all of train) and
    ``"knowledge base"`` (per environment condition).
    """
    from sklearn.model_selection import GroupKFold

    if cues is not None and len(cues) != len(items):
        raise DatasetError(f"expected cloud cues per item ({len(items)}), got {len(cues)}")
    if not (len(images) == len(features) == len(fits) == len(items)):
        raise DatasetError(f"expected one image, feature row and fit per item ({len(items)}), got "
                           f"{len(images)}, {len(features)}, {len(fits)}")
    train = np.array([v.split == "train" for v in items], dtype=bool)
    test = ~train
    if not train.any() or not test.any():
        raise DatasetError("expected views of both train and test objects, got only one split")
    groups = np.array([v.group for v in items])

    def report(stage: str, done: int, total: int) -> None:
        if progress is not None:
            progress(stage, done, total)

    def perceiver(rows: NDArray[np.bool_]) -> AttributePerceiver:
        model = train_attribute_model(schema, [images[i] for i in np.flatnonzero(rows)], features[rows],
                                      backbone_name="evaluation", options=head_options)
        return AttributePerceiver(schema, model=model, options=options)

    def probs_of(i: int) -> NDArray[np.floating] | None:
        return None if imagenet_probs is None else imagenet_probs[i]

    def cues_of(i: int) -> Any:
        return None if cues is None else cues[i]

    # Out-of-fold posteriors for the training views, test posteriors from heads on all of train.
    posteriors: list[dict[str, dict[str, AttributePosterior]] | None] = [None] * len(items)
    train_idx = np.flatnonzero(train)
    n_folds = min(folds, len(set(groups[train])))
    splits = list(GroupKFold(n_splits=n_folds).split(train_idx, groups=groups[train_idx]))
    for k, (fit_rows, held_rows) in enumerate(splits):
        rows = np.zeros(len(items), bool)
        rows[train_idx[fit_rows]] = True
        fold_perceiver = perceiver(rows)
        for i in train_idx[held_rows]:
            posteriors[i] = _view_posteriors(fold_perceiver, features[i], probs_of(i), fits[i], cues=cues_of(i))
        report("training heads", k + 1, n_folds + 1)
    test_perceiver = perceiver(train)
    for i in np.flatnonzero(test):
        posteriors[i] = _view_posteriors(test_perceiver, features[i], probs_of(i), fits[i], cues=cues_of(i))
    report("training heads", n_folds + 1, n_folds + 1)

    test_idx = np.flatnonzero(test)
    accuracy: dict[str, dict[str, float]] = {}
    for attribute in schema.attributes:
        if attribute.name != "environment" and attribute.name not in _ANNOTATED:
            continue  # an attribute no annotation names (a cloud cue, a meaning) has no accuracy
        sources = sorted({s for i in test_idx for s in posteriors[i].get(attribute.name, {})})
        for source in sources:
            hits = [_truth_correct(attribute.name, posteriors[i][attribute.name][source].best, items[i])
                    for i in test_idx if source in posteriors[i].get(attribute.name, {})]
            accuracy.setdefault(attribute.name, {})[source] = float(np.mean(hits))

    scores, confusion = [], {}
    ranked: dict[int, dict[tuple[str, str], tuple[tuple[str, float], ...]]] = {int(i): {} for i in test_idx}
    observations: dict[int, Observation] = {}
    for c, condition in enumerate(ENVIRONMENT_CONDITIONS):
        training = [LabelledObservation(_observation(schema, posteriors[i], condition, items[i].truth.environments[0],
                                                     items[i].name),
                                        {z: 1.0 for z in items[i].truth.affordances}) for i in train_idx]
        kb = KnowledgeBase(schema).fit(training)
        tests = {int(i): _observation(schema, posteriors[i], condition, items[i].truth.environments[0], items[i].name)
                 for i in test_idx}
        if condition == "head":
            observations = tests
        for reasoner in REASONERS:
            top1, top3 = [], []
            matrix = np.zeros((len(schema.affordances),) * 2, dtype=np.int64)
            for i in test_idx:
                item = items[i]
                prediction = kb.predict(tests[int(i)], reasoner=reasoner)
                names = [a for a, _ in prediction.affordances]
                truth = set(item.truth.affordances)
                top1.append(names[0] in truth)
                top3.append(bool(truth & set(names[:3])))
                matrix[schema.affordance_index(item.truth.affordances[0]), schema.affordance_index(names[0])] += 1
                ranked[int(i)][(condition, reasoner)] = prediction.affordances
            scores.append(AffordanceScore(condition, reasoner, float(np.mean(top1)), float(np.mean(top3)), len(top1)))
            confusion[(condition, reasoner)] = matrix
        report("knowledge base", c + 1, len(ENVIRONMENT_CONDITIONS))

    results = tuple(
        ViewResult(items[i].name, items[i].group, items[i].truth.to_dict(), observations[int(i)], ranked[int(i)])
        for i in test_idx)
    return KBEvaluation(schema, accuracy, tuple(scores), confusion, results,
                        n_train_objects=len(set(groups[train])), n_test_objects=len(set(groups[test])),
                        n_test_views=len(test_idx))


def superquadric_fits(dataset: BuiltinDataset, *, seed: int = 0, progress: Progress | None = None,
                      with_cues: bool = False
                      ) -> list[SuperquadricFit | None] | list[tuple[SuperquadricFit | None, Any]]:
    """The superquadric fitted to every view's cloud (None where the view cannot be fitted);
    ``progress("fitting superquadrics", done, total)`` after each view.

    With ``with_cues``, one ``(fit, cues)`` pair per view instead: ``cues`` the
    :class:`~affordgrasp.geometry.cues.CloudCues` of the view's pre-processed cloud, its fit and
    the table plane (``view.table_plane()``), seen from the camera at the origin of the
    view's frame; None where the view cannot be fitted or measured.
    """
    from affordgrasp.geometry.cues import cloud_cues
    from affordgrasp.pipeline.core import fit_cloud

    out: list[Any] = []
    for k, view in enumerate(dataset.views):
        cloud = view.load_cloud(frame="camera")
        fit = cues = None
        try:
            fitted = fit_cloud(cloud.points_m, viewpoint=np.zeros(3), support_plane=view.table_plane(),
                               rng=np.random.default_rng(seed))
            fit = fitted.superquadric
            if with_cues:
                cues = cloud_cues(fitted.points_m, fit, support_plane=fitted.support_plane,
                                  viewpoint_m=fitted.viewpoint_m)
        except AffordGraspError as exc:
            logger.warning("%s: no %s (%s)", view.cloud_path.name, "superquadric" if fit is None else "cloud cues", exc)
        out.append((fit, cues) if with_cues else fit)
        if progress is not None:
            progress("fitting superquadrics", k + 1, len(dataset.views))
    return out
