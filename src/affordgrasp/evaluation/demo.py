"""The demo job: the whole pipeline on the built-in data set's held-out objects, as a report.

1. Attribute heads are trained on the views of the ``train`` objects (features cached) and a
   knowledge base is learnt from the train objects' annotations; both are saved beside the
   data (``models/attributes.npz``, ``models/kb.ttl``) and reused while the data set is the
   same build.
2. The pipeline runs on view 0 of every ``test`` object at each camera elevation, told the
   room (the object's first annotated environment), and again without it.
3. ``index.html`` shows, per object at 45 degrees, the crop, a 3-D view (cloud, superquadric,
   candidates, regions before and after the affordance constraint, the hand at its pose),
   the attributes with their sources and the knowledge base's explanation; summary tables
   give affordance accuracy with and without the environment and where containers are held.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from affordgrasp.batch.jobs import predict_builtin_view
from affordgrasp.datasets.annotations import observations_from_annotations
from affordgrasp.datasets.builtin import BuiltinDataset
from affordgrasp.datasets.labelled import labelled_images
from affordgrasp.errors import DatasetError
from affordgrasp.evaluation.tables import MISSING, format_percent
from affordgrasp.geometry.hand import HandProfile
from affordgrasp.geometry.poses import hand_superquadric
from affordgrasp.geometry.scoring import RankedRegion
from affordgrasp.geometry.slabs import central_slabs
from affordgrasp.io.files import make_dirs
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.schema import default_schema
from affordgrasp.knowledge.store import load_kb, save_kb
from affordgrasp.perception.backbone import Backbone, EfficientNetLite0
from affordgrasp.perception.cache import CachedBackbone, FeatureCache
from affordgrasp.perception.heads import AttributeModel
from affordgrasp.perception.training import extract_features, train_attribute_model
from affordgrasp.pipeline.core import Pipeline
from affordgrasp.pipeline.result import PredictionResult
from affordgrasp.progress import Progress
from affordgrasp.report.html import write_report
from affordgrasp.report.model import Mesh, ReportObject, ReportRegion, ReportTable

__all__ = ["DemoObject", "DemoSummary", "run_demo", "report_object"]

logger = logging.getLogger(__name__)

#: Elevation of the views shown in the report, degrees.
REPORT_ELEVATION_DEG = 45.0
# Regions per list drawn in the report; hands drawn for the best few after the constraint.
_REPORT_REGIONS = 5
_REPORT_HANDS = 3


@dataclass(frozen=True)
class DemoObject:
    """One held-out view's outcome."""

    name: str
    view: str
    elevation_deg: float
    shape: str
    truth: tuple[str, ...]
    best_with_room: str
    best_without_room: str
    contain: bool
    top_slabs: tuple[int, ...]
    in_band: bool | None
    timings_s: dict[str, float]


@dataclass(frozen=True)
class DemoSummary:
    report: Path
    objects: tuple[DemoObject, ...]
    model: Path
    kb: Path
    trained: bool

    def accuracy(self, *, with_room: bool) -> float:
        hits = [(o.best_with_room if with_room else o.best_without_room) in o.truth for o in self.objects]
        return float(np.mean(hits))

    def containers_in_band(self) -> tuple[int, int]:
        """(held in the central band, objects meant to contain)."""
        meant = [o for o in self.objects if "to_contain" in o.truth]
        return sum(bool(o.in_band) for o in meant), len(meant)

    def to_dict(self) -> dict[str, Any]:
        return {"report": str(self.report), "model": str(self.model), "kb": str(self.kb), "trained": self.trained,
                "accuracy_with_room": self.accuracy(with_room=True),
                "accuracy_without_room": self.accuracy(with_room=False),
                "containers_in_band": list(self.containers_in_band()),
                "objects": [o.__dict__ | {"truth": list(o.truth), "top_slabs": list(o.top_slabs)} for o in self.objects]}


def _build_digest(dataset: BuiltinDataset) -> str:
    return hashlib.sha256(json.dumps(dict(dataset.build), sort_keys=True, default=str).encode()).hexdigest()[:16]


def _models(dataset: BuiltinDataset, models_dir: Path, backbone: Backbone,
            progress: Progress | None) -> tuple[AttributeModel, KnowledgeBase, Path, Path, bool]:
    """Heads and knowledge base for this build of the data set: loaded if saved, else trained."""
    schema = default_schema()
    digest = _build_digest(dataset)
    model_path, kb_path = models_dir / "attributes.npz", models_dir / "kb.ttl"
    if model_path.is_file() and kb_path.is_file():
        try:
            model = AttributeModel.load(model_path)
            if model.training.get("data_digest") == digest and model.backbone == backbone.name:
                return model, load_kb(kb_path), model_path, kb_path, False
        except DatasetError as exc:
            logger.warning("retraining: %s", exc)
    images = [i for i in labelled_images("builtin", dataset.root).images if i.split == "train"]
    features, _ = extract_features(backbone, images,
                                   progress=progress)
    model = train_attribute_model(schema, images, features, backbone_name=backbone.name,
                                  training={"format": "builtin", "split": "train", "data_digest": digest})
    kb = KnowledgeBase(schema).fit(observations_from_annotations(schema, split="train"))
    make_dirs(models_dir)
    model.save(model_path)
    save_kb(kb, kb_path)
    return model, kb, model_path, kb_path, True


def _mesh(trimesh_mesh: Any) -> Mesh:
    return Mesh(vertices_m=np.asarray(trimesh_mesh.vertices), faces=np.asarray(trimesh_mesh.faces))


def _report_regions(regions: Sequence[RankedRegion], result: PredictionResult, hand: HandProfile,
                    *, hands: int) -> tuple[ReportRegion, ...]:
    points = result.candidates.points_m
    return tuple(
        ReportRegion(rank=k + 1, points_m=points[r.region.point_indices], centroid_m=r.region.centroid_m,
                     score=r.score, position_m=r.pose.position_m, quaternion_xyzw=r.pose.quaternion_xyzw,
                     width_m=r.pose.width_m, feasible=r.pose.feasible,
                     hand_mesh=_mesh(hand_superquadric(r.pose, hand).to_mesh()) if k < hands else None)
        for k, r in enumerate(regions[:_REPORT_REGIONS]))


def report_object(result: PredictionResult, *, rgb: np.ndarray | None, hand: HandProfile,
                  truth: dict[str, Any] | None = None, notes: Sequence[str] = ()) -> ReportObject:
    """What the report shows of one prediction."""
    payload = result.to_dict()
    fitted = result.fitted
    colors = None if fitted.preprocessed is None else fitted.preprocessed.colors_rgb
    return ReportObject(
        name=result.name, rgb=rgb, points_m=fitted.points_m, colors_rgb=colors,
        superquadric_mesh=_mesh(fitted.superquadric.to_mesh()), candidates_m=result.candidates.points_m,
        regions_before=_report_regions(result.grasps.before, result, hand, hands=0),
        regions_after=_report_regions(result.grasps.after, result, hand, hands=_REPORT_HANDS),
        affordances=tuple(result.prediction.affordances), truth=truth or {},
        attributes={k: {key: v[key] for key in ("best", "probability", "source", "reason")}
                    for k, v in payload["attributes"].items()},
        explanation=payload["explanation"], timings_s=dict(result.timings_s), frame_id=result.frame_id,
        notes=(result.grasps.reason, *notes))


def run_demo(dataset: BuiltinDataset, out_dir: Path, *, models_dir: Path, cache_dir: Path, seed: int = 0,
             progress: Progress | None = None) -> DemoSummary:
    """Train (or reuse) the models, run the pipeline on the held-out views, write the report.

    ``progress`` is called with the stages ``"features"`` (per training image, only when the
    heads are trained), ``"predicting"`` (per held-out view) and ``"report"`` (per object shown).
    """
    backbone = CachedBackbone(EfficientNetLite0(), FeatureCache(cache_dir))
    model, kb, model_path, kb_path, trained = _models(dataset, models_dir, backbone, progress)
    pipeline = Pipeline(kb, model=model, backbone=backbone)
    hand = pipeline.hand
    central = set(central_slabs(pipeline.options.slabs))
    views = [v for v in dataset.views_in_split("test") if v.view_index == 0]
    if not views:
        raise DatasetError(f"expected held-out views in {dataset.root}, found none")
    outcomes, shown = [], []
    for k, view in enumerate(views):
        room = view.annotation.environments[0]
        with_room = predict_builtin_view(pipeline, view, room=room, name=view.object_name,
                                         rng=np.random.default_rng(seed))
        without = pipeline.reconsider(with_room, image=view.load_rgb())
        top = with_room.grasps.after[0] if with_room.grasps.after else None
        # Judged against the annotation: a container the reasoner missed is held wherever.
        meant = "to_contain" in view.annotation.affordances
        in_band = None if top is None or not meant else set(top.slabs) <= central

        outcomes.append(DemoObject(view.object_name, view.rgb_path.name, view.elevation_deg, view.annotation.shape,
                                   view.annotation.affordances,
                                   with_room.prediction.best, without.prediction.best, with_room.grasps.contain,
                                   () if top is None else top.slabs, in_band, dict(with_room.timings_s)))
        if view.elevation_deg == REPORT_ELEVATION_DEG:
            note = f"room named: {room}; without it the best affordance is {without.prediction.best}"
            shown.append(report_object(with_room, rgb=view.load_rgb(), hand=hand, truth=view.annotation.to_dict(),
                                       notes=(note,)))
        if progress is not None:
            progress("predicting", k + 1, len(views))
    summary = DemoSummary(out_dir / "index.html", tuple(outcomes), model_path, kb_path, trained)
    tables = _tables(summary)
    write_report(out_dir, shown, title="affordgrasp: held-out objects of the built-in data set", tables=tables,
                 progress=progress)
    return summary


def _tables(summary: DemoSummary) -> list[ReportTable]:
    held, meant = summary.containers_in_band()
    accuracy = ReportTable(
        "Affordance top-1 accuracy on the held-out views (view 0, three elevations)",
        ("environment", "top-1", "views"),
        (("without (no room)", format_percent(summary.accuracy(with_room=False)), str(len(summary.objects))),
         ("with (room named)", format_percent(summary.accuracy(with_room=True)), str(len(summary.objects))),
         ("containers held on the central band", f"{held} of {meant}", str(meant))))
    rows = tuple((o.name, f"{o.elevation_deg:g}", ", ".join(o.truth), o.best_with_room, o.best_without_room,
                  "yes" if o.contain else "no", _slab_range(o),
                  MISSING if o.in_band is None else ("yes" if o.in_band else "no"), f"{1e3 * o.timings_s['total']:.0f}")
                 for o in summary.objects)
    per_view = ReportTable("Per view", ("object", "elevation deg", "annotated", "best (room named)", "best (no room)",
                                        "contain", "top slabs", "in band", "ms"), rows)
    return [accuracy, _same_shape(summary), per_view]


def _slab_range(o: DemoObject) -> str:
    """Lowest to highest slab of the best region after the constraint, ``MISSING`` without one."""
    return MISSING if not o.top_slabs else f"{min(o.top_slabs)}-{max(o.top_slabs)}"


def _same_shape(summary: DemoSummary) -> ReportTable:
    """Thesis 5.3: objects of one shape with different affordances, and where each is held."""
    by_shape: dict[str, list[DemoObject]] = {}
    for o in summary.objects:
        if o.elevation_deg == REPORT_ELEVATION_DEG:
            by_shape.setdefault(o.shape, []).append(o)
    rows = []
    for shape, objects in sorted(by_shape.items()):
        if len({o.truth[0] for o in objects}) < 2:
            continue
        for o in objects:
            rows.append((shape, o.name, ", ".join(o.truth), o.best_with_room, _slab_range(o)))
    return ReportTable("Same shape, different affordance (thesis 5.3; 45 degree views)",
                       ("annotated shape", "object", "annotated", "best (room named)", "top region slabs"), tuple(rows))
