"""A grasp-region ranking learnt from the robot's own grasps (Ardón, appendix A: grasp success
as the reward).

The thesis ranks the regions after the affordance constraint by
``density x affordance_fit x clearance x opening`` (:mod:`affordgrasp.geometry.scoring`).
:class:`GraspRanker` is a logistic regression over what the pipeline already knows of a region
(:data:`FEATURE_NAMES`, :func:`region_features`) fitted to whether its grasp held; it re-orders
the policy's first ``pool`` regions by the learnt chance of holding and leaves the rest after
them, in the policy's order. The outcomes come from executed grasps (e.g. PyBullet,
:mod:`affordgrasp.evaluation.sim.learn`).

The file (:meth:`GraspRanker.save`, :func:`load_grasp_ranker`) is JSON: a format name, a
version, the feature names, the standardisation, the coefficients and what it was trained on.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.errors import FitError, InputError, ModelError
from affordgrasp.geometry.hand import HandProfile
from affordgrasp.geometry.scoring import ConstrainedGrasps, RankedRegion
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.io.files import atomic_write_bytes

__all__ = ["FEATURE_NAMES", "RANKER_FORMAT", "RANKER_VERSION", "GraspRanker", "load_grasp_ranker",
           "region_features"]

RANKER_FORMAT = "affordgrasp-grasp-ranker"
RANKER_VERSION = 1

#: The columns of :func:`region_features`, each dimensionless unless its name says otherwise.
FEATURE_NAMES = (
    "density",  # the region's geometric score, [0, 1]
    "density_share",  # density over the densest region of the list, [0, 1]
    "affordance_fit",  # share of the region's candidates in the allowed slabs, [0, 1]
    "clearance",  # height above the support over ScoringOptions.clearance_m, at most 1
    "feasible",  # the pose's own feasibility flag, 0 or 1
    "height_share",  # the centroid's place along the vertical, 0 lowest candidate, 1 highest
    "off_centre",  # |2 height_share - 1|: 0 at the middle slab, 1 at the base or the top
    "height_m",  # the centroid's height above the support, metres (0 without one)
    "approach_normal",  # cosine of the approach with the inward surface normal at the contact
    "approach_down",  # cosine of the approach with the downward vertical (1: from above)
    "closing_vertical",  # |cosine| of the closing axis with the vertical (1: fingers close vertically)
    "opening_share",  # the width to span over the hand's largest opening
    "region_share",  # the region's candidates over all candidates
)


def region_features(regions: Sequence[RankedRegion], *, superquadric: Superquadric, hand: HandProfile,
                    vertical: ArrayLike, candidates_m: ArrayLike) -> NDArray[np.float64]:
    """(r, f) float: the :data:`FEATURE_NAMES` of each region of one ranked list.

    ``regions`` are one list of :class:`~affordgrasp.geometry.scoring.ConstrainedGrasps`
    (``density_share`` is relative to it), ``superquadric`` the object model and ``vertical``
    ((3,) unit, pointing up) the slabs' axis, both in the cloud frame, ``candidates_m`` the
    (n, 3) grasp candidates (metres, cloud frame) the regions index into.
    """
    up = np.asarray(vertical, dtype=np.float64).reshape(3)
    up = up / np.linalg.norm(up)
    points = np.asarray(candidates_m, dtype=np.float64).reshape(-1, 3)
    if not regions:
        return np.zeros((0, len(FEATURE_NAMES)))
    heights_c = points @ up
    low, span = float(heights_c.min()), max(float(np.ptp(heights_c)), 1e-9)
    centroids = np.array([r.region.centroid_m for r in regions])
    anchors = np.array([r.region.anchor_m for r in regions])
    # The anchor projected radially onto the surface, as the pose was placed (geometry.poses).
    anchors_obj = superquadric.obj_from_cloud(anchors)
    norms = np.linalg.norm(anchors_obj, axis=1)
    shrink = 1.0 - superquadric.radial_distance(anchors) / np.where(norms > 0, norms, 1.0)
    contacts = superquadric.cloud_from_obj(shrink[:, None] * anchors_obj)
    inward = -superquadric.normals(contacts)
    approach = np.array([r.pose.approach for r in regions])
    closing = np.array([r.pose.closing_axis for r in regions])
    density = np.array([r.density for r in regions])
    share = np.clip((centroids @ up - low) / span, 0.0, 1.0)
    columns = {
        "density": density,
        "density_share": density / max(float(density.max()), 1e-12),
        "affordance_fit": np.array([r.affordance_fit for r in regions]),
        "clearance": np.array([r.clearance for r in regions]),
        "feasible": np.array([float(r.pose.feasible) for r in regions]),
        "height_share": share,
        "off_centre": np.abs(2.0 * share - 1.0),
        "height_m": np.array([0.0 if r.height_m is None else r.height_m for r in regions]),
        "approach_normal": np.einsum("ij,ij->i", approach, inward),
        "approach_down": -(approach @ up),
        "closing_vertical": np.abs(closing @ up),
        "opening_share": np.array([r.pose.width_m for r in regions]) / hand.max_opening_m,
        "region_share": np.array([r.region.n_points for r in regions]) / max(len(points), 1),
    }
    out = np.column_stack([columns[name] for name in FEATURE_NAMES])
    return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)


def _sigmoid(z: NDArray[np.float64]) -> NDArray[np.float64]:
    return 0.5 * (1.0 + np.tanh(0.5 * z))


class GraspRanker:
    """Logistic regression of a grasp's success on its region's features (module docstring).

    Parameters
    ----------
    C : float
        Inverse L2 regularisation strength on the standardised features (scikit-learn's ``C``).
    pool : int
        How many of the policy's first regions the ranker re-orders (the number of regions per
        view whose grasps were executed to learn it).

    Attributes (after :meth:`fit`)
    ------------------------------
    mean_, scale_ : (f,) the features' standardisation.
    coef_ : (f,) weights of the standardised features; ``intercept_`` the bias.
    n_samples_, n_held_ : int, what it was fitted on.
    training_ : dict, a JSON-ready note of where the outcomes came from.
    """

    def __init__(self, *, C: float = 1.0, pool: int = 5) -> None:
        self.C = C
        self.pool = pool

    def _check_settings(self) -> None:
        if not (isinstance(self.C, int | float) and math.isfinite(self.C) and self.C > 0):
            raise InputError(f"expected C as a positive number, got {self.C!r}")
        if not (isinstance(self.pool, int) and not isinstance(self.pool, bool) and self.pool >= 1):
            raise InputError(f"expected pool as a positive integer, got {self.pool!r}")

    def fit(self, features: ArrayLike, held: ArrayLike, *, training: Mapping[str, Any] | None = None) -> GraspRanker:
        """Fit on (n, f) ``features`` (columns :data:`FEATURE_NAMES`) and (n,) ``held`` (bool).

        Raises
        ------
        InputError
            Wrong shapes or non-finite features.
        FitError
            The outcomes are all of one kind (nothing to learn a ranking from).
        """
        from sklearn.linear_model import LogisticRegression

        self._check_settings()
        x = self._check_features(features)
        y = np.asarray(held)
        if y.shape != (len(x),) or not (y.dtype == bool or np.isin(y, (0, 1)).all()):
            raise InputError(f"expected held as {len(x)} booleans, got shape {y.shape} of {y.dtype}")
        y = y.astype(bool)
        if y.all() or not y.any():
            raise FitError(f"expected both held and failed grasps to learn from, got {int(y.sum())} held of {len(y)}")
        mean = x.mean(axis=0)
        scale = x.std(axis=0)
        scale = np.where(scale > 1e-9, scale, 1.0)
        model = LogisticRegression(C=float(self.C), max_iter=1000).fit((x - mean) / scale, y)
        self.mean_, self.scale_ = mean, scale
        self.coef_ = model.coef_[0].astype(np.float64)
        self.intercept_ = float(model.intercept_[0])
        self.n_samples_, self.n_held_ = int(len(y)), int(y.sum())
        self.training_ = dict(training or {})
        return self

    def _check_features(self, features: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(features, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != len(FEATURE_NAMES) or len(x) == 0:
            raise InputError(f"expected features as (n >= 1, {len(FEATURE_NAMES)}) numbers, got shape {x.shape}")
        if not np.isfinite(x).all():
            raise InputError("expected finite features, got NaN or infinity")
        return x

    def _check_fitted(self) -> None:
        if not hasattr(self, "coef_"):
            raise InputError("expected a fitted grasp ranker, got one that was never fitted")

    def predict_proba(self, features: ArrayLike) -> NDArray[np.float64]:
        """(n,) the learnt chance that each region's grasp holds."""
        self._check_fitted()
        x = np.asarray(features, dtype=np.float64)
        if x.ndim == 2 and len(x) == 0 and x.shape[1] == len(FEATURE_NAMES):
            return np.zeros(0)
        x = self._check_features(x)
        return _sigmoid(((x - self.mean_) / self.scale_) @ self.coef_ + self.intercept_)

    def order(self, features: ArrayLike) -> NDArray[np.int64]:
        """Indices of the regions whose (r, f) ``features`` are given in the policy's order: the
        first ``pool`` by the learnt chance (ties keep the policy's order), then the others."""
        x = np.asarray(features, dtype=np.float64)
        head = min(self.pool, len(x))
        if head == 0:
            return np.zeros(0, dtype=np.int64)
        chance = self.predict_proba(x[:head])
        return np.concatenate([np.argsort(-chance, kind="stable"), np.arange(head, len(x))]).astype(np.int64)

    def rerank(self, grasps: ConstrainedGrasps, *, superquadric: Superquadric, hand: HandProfile,
               candidates_m: ArrayLike) -> ConstrainedGrasps:
        """``grasps`` with its ``after`` list re-ordered (:meth:`order`); the policy's order is
        taken from the regions' scores, so re-ranking twice changes nothing."""
        self._check_fitted()
        policy = tuple(sorted(grasps.after, key=lambda r: -r.score))
        if not policy:
            return grasps
        x = region_features(policy, superquadric=superquadric, hand=hand, vertical=grasps.vertical,
                            candidates_m=candidates_m)
        after = tuple(policy[i] for i in self.order(x))
        reason = f"{grasps.reason}; the first {min(self.pool, len(after))} re-ranked by the learnt grasp ranker"
        return replace(grasps, after=after, reason=reason)

    # -- the file ---------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (see the module docstring)."""
        self._check_fitted()
        return {"format": RANKER_FORMAT, "version": RANKER_VERSION, "features": list(FEATURE_NAMES),
                "settings": {"C": float(self.C), "pool": int(self.pool)},
                "mean": self.mean_.tolist(), "scale": self.scale_.tolist(), "coef": self.coef_.tolist(),
                "intercept": self.intercept_, "n_samples": self.n_samples_, "n_held": self.n_held_,
                "training": self.training_}

    @classmethod
    def from_dict(cls, payload: Any, *, source: str = "the grasp ranker") -> GraspRanker:
        """The ranker of :meth:`to_dict`'s form.

        Raises
        ------
        ModelError
            Another format or version, other features, or missing or non-finite values.
        """
        if not isinstance(payload, dict) or payload.get("format") != RANKER_FORMAT:
            got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
            raise ModelError(f"{source}: expected a grasp ranker file ({RANKER_FORMAT}), got {got!r}")
        if payload.get("version") != RANKER_VERSION:
            raise ModelError(f"{source}: expected version {RANKER_VERSION}, got {payload.get('version')!r}")
        if payload.get("features") != list(FEATURE_NAMES):
            raise ModelError(f"{source}: expected the features {', '.join(FEATURE_NAMES)}, got {payload.get('features')!r}")
        try:
            settings = payload["settings"]
            ranker = cls(C=float(settings["C"]), pool=settings["pool"])
            ranker._check_settings()
            arrays = {key: np.asarray(payload[key], dtype=np.float64) for key in ("mean", "scale", "coef")}
            intercept = float(payload["intercept"])
            n_samples, n_held = int(payload["n_samples"]), int(payload["n_held"])
            training = dict(payload.get("training") or {})
        except (KeyError, TypeError, ValueError, InputError) as exc:
            raise ModelError(f"{source}: expected settings, mean, scale, coef and intercept, got "
                             f"{type(exc).__name__}: {exc}") from None
        for key, value in arrays.items():
            if value.shape != (len(FEATURE_NAMES),) or not np.isfinite(value).all():
                raise ModelError(f"{source}: expected {key} as {len(FEATURE_NAMES)} finite numbers, got {value.tolist()}")
        if not (arrays["scale"] > 0).all() or not math.isfinite(intercept):
            raise ModelError(f"{source}: expected positive scales and a finite intercept")
        ranker.mean_, ranker.scale_, ranker.coef_ = arrays["mean"], arrays["scale"], arrays["coef"]
        ranker.intercept_, ranker.n_samples_, ranker.n_held_, ranker.training_ = intercept, n_samples, n_held, training
        return ranker

    def save(self, path: str | Path) -> Path:
        """Write the ranker as JSON (atomically); returns the path."""
        path = Path(path)
        atomic_write_bytes(path, (json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n").encode())
        return path


def load_grasp_ranker(path: str | Path) -> GraspRanker:
    """Read a ranker written by :meth:`GraspRanker.save`.

    Raises
    ------
    ModelError
        No such file, not JSON, or not a grasp ranker of this version and these features.
    """
    path = Path(path)
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ModelError(f"{path}: expected a grasp ranker file, got no such file") from None
    except IsADirectoryError:
        raise ModelError(f"{path}: expected a grasp ranker file, got a folder") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ModelError(f"{path}: expected a grasp ranker (JSON), got {type(exc).__name__}: {exc}") from None
    return GraspRanker.from_dict(payload, source=str(path))
