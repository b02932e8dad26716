"""Trained attribute heads on frozen image features, and the versioned file that holds them.

Each attribute (shape, texture, category, environment, ...) gets one
:class:`AttributeHead`: standardised features, a multinomial logistic regression, and a
temperature fitted on out-of-fold predictions so that its probabilities are calibrated.
Folds are grouped (by object instance when groups are given): views of one object are
nearly duplicates, and calibrating on them would teach the head to be overconfident on
objects it has never seen.

A model file (``.npz``) holds every head's arrays and a JSON header with the format
version, the schema, the backbone and the feature size; nothing is pickled, so loading a
file cannot run code. The file is written byte for byte the same for the same heads (fixed
member dates and order), so a model regenerated from the same data is the same file. A file
that is not a model, or a damaged one, raises :class:`~affordgrasp.errors.ModelError`; heads
asked for with another backbone or schema than they were trained with raise
:class:`~affordgrasp.errors.ModelMismatchError`.

The package ships one model in ``affordgrasp/data/model/`` (:func:`load_shipped_model`, its
record :func:`shipped_manifest`), regenerated with ``affordgrasp train shipped``.
"""

from __future__ import annotations

import functools
import io
import json
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray
from sklearn.base import BaseEstimator, ClassifierMixin

from affordgrasp.errors import (
    AffordGraspError,
    DatasetError,
    InputError,
    ModelError,
    ModelMismatchError,
    UnknownLabelError,
)
from affordgrasp.io.files import atomic_write
from affordgrasp.knowledge.evidence import AttributePosterior
from affordgrasp.knowledge.schema import Attribute, Schema
from affordgrasp.knowledge.store import schema_digest

__all__ = ["AttributeHead", "AttributeModel", "HeadOptions", "MODEL_FORMAT", "MODEL_VERSION", "SHIPPED_FILES",
           "load_shipped_model", "shipped_file", "shipped_manifest", "write_npz"]

MODEL_FORMAT = "affordgrasp-attribute-model"
MODEL_VERSION = 1
#: The shipped model's files in ``affordgrasp/data/model/``: heads, knowledge base, manifest.
SHIPPED_FILES = {"model": "attributes.npz", "kb": "kb.ttl", "manifest": "manifest.json"}
SHIPPED_MANIFEST_FORMAT = "affordgrasp-shipped-model"
# Every member of a model file gets this date, so the same arrays make the same bytes.
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


@dataclass(frozen=True)
class HeadOptions:
    """Settings of every head.

    Attributes
    ----------
    C : float
        Inverse L2 regularisation of the logistic regression (scikit-learn's ``C``).
    folds : int
        Grouped cross-validation folds for the temperature (fewer if there are fewer groups).
    temperature_bounds : (float, float)
        Search interval of the temperature (dimensionless; 1 = uncalibrated).
    max_iter : int
        Iteration cap of the logistic-regression solver.
    """

    C: float = 0.5
    folds: int = 5
    temperature_bounds: tuple[float, float] = (0.05, 20.0)
    max_iter: int = 2000


def _softmax(logits: NDArray[np.float64]) -> NDArray[np.float64]:
    z = logits - logits.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def _logits(model: Any, Z: NDArray[np.float64]) -> NDArray[np.float64]:
    """(n, k) logits of a fitted LogisticRegression, also for k = 2 (one decision value)."""
    d = model.decision_function(Z)
    return np.column_stack([-d / 2, d / 2]) if d.ndim == 1 else d


def _check_features(X: Any, n_features: int | None = None) -> NDArray[np.float64]:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[0] == 0:
        raise InputError(f"expected features of shape (n, d) with n >= 1, got shape {X.shape}")
    if n_features is not None and X.shape[1] != n_features:
        raise InputError(f"expected {n_features} features per row, got {X.shape[1]}")
    if not np.all(np.isfinite(X)):
        raise InputError("expected finite features, got NaN or inf")
    return X


class AttributeHead(ClassifierMixin, BaseEstimator):
    """Calibrated multinomial logistic regression over frozen features.

    Parameters
    ----------
    options : HeadOptions
    random_state : int
        Seed of the fold assignment when no groups are given.

    Attributes (after :meth:`fit`)
    ------------------------------
    classes_ : (k,) str
    mean_, scale_ : (d,) float
        Feature standardisation.
    coef_ : (k, d) float, intercept_ : (k,) float
        The regression, on standardised features.
    temperature_ : float
        Logits are divided by it before the softmax.
    """

    def __init__(self, *, options: HeadOptions = HeadOptions(), random_state: int = 0) -> None:
        self.options = options
        self.random_state = random_state

    def _regression(self):
        from sklearn.linear_model import LogisticRegression
        return LogisticRegression(C=self.options.C, max_iter=self.options.max_iter)

    def fit(self, X: Any, y: Sequence[str], *, groups: Sequence[str] | None = None) -> AttributeHead:
        from scipy.optimize import minimize_scalar
        from sklearn.model_selection import GroupKFold, StratifiedKFold

        X = _check_features(X)
        y = np.asarray(y, dtype=str)
        if y.shape != (X.shape[0],):
            raise InputError(f"expected one label per feature row ({X.shape[0]}), got {y.shape}")
        self.classes_ = np.unique(y)
        if len(self.classes_) < 2:
            raise InputError(f"expected at least two classes to learn, got {self.classes_.tolist()}")
        self.mean_ = X.mean(axis=0)
        std = X.std(axis=0)
        self.scale_ = np.where(std > 0.0, std, 1.0)
        Z = (X - self.mean_) / self.scale_

        # Out-of-fold logits for the temperature.
        codes = np.searchsorted(self.classes_, y)
        if groups is not None:
            groups = np.asarray(groups, dtype=str)
            n_splits = min(self.options.folds, len(np.unique(groups)))
            splits = GroupKFold(n_splits=n_splits).split(Z, codes, groups) if n_splits >= 2 else []
        else:
            n_splits = min(self.options.folds, int(np.bincount(codes).min()))
            splits = (StratifiedKFold(n_splits=n_splits, shuffle=True, random_state=self.random_state).split(Z, codes)
                      if n_splits >= 2 else [])
        held_logits, held_codes = [], []
        for train, test in splits:
            present = np.unique(codes[train])
            if len(present) < 2:
                continue
            # A held-out row whose class the fold never saw says nothing about the temperature.
            test = test[np.isin(codes[test], present)]
            if len(test) == 0:
                continue
            model = self._regression().fit(Z[train], codes[train])
            logits = np.full((len(test), len(self.classes_)), -np.inf)
            logits[:, present] = _logits(model, Z[test])
            held_logits.append(logits)
            held_codes.append(codes[test])
        if held_logits:
            logits = np.vstack(held_logits)
            truth = np.concatenate(held_codes)

            def log_loss(t: float) -> float:
                p = _softmax(logits / t)[np.arange(len(truth)), truth]
                return float(-np.mean(np.log(np.clip(p, 1e-300, None))))

            lo, hi = self.options.temperature_bounds
            self.temperature_ = float(minimize_scalar(log_loss, bounds=(lo, hi), method="bounded").x)
        else:
            self.temperature_ = 1.0

        final = self._regression().fit(Z, codes)
        if len(self.classes_) == 2:  # scikit-learn keeps one row for two classes: split it symmetrically
            self.coef_ = np.vstack([-final.coef_[0] / 2, final.coef_[0] / 2])
            self.intercept_ = np.array([-final.intercept_[0] / 2, final.intercept_[0] / 2])
        else:
            self.coef_, self.intercept_ = final.coef_.copy(), final.intercept_.copy()
        return self

    def decision_function(self, X: Any) -> NDArray[np.float64]:
        X = _check_features(X, len(self.mean_))
        return ((X - self.mean_) / self.scale_) @ self.coef_.T + self.intercept_

    def predict_proba(self, X: Any) -> NDArray[np.float64]:
        """(n, k) calibrated probabilities, columns in :attr:`classes_` order."""
        return _softmax(self.decision_function(X) / self.temperature_)

    def predict(self, X: Any) -> NDArray[np.str_]:
        return self.classes_[np.argmax(self.decision_function(X), axis=1)]

    def arrays(self) -> dict[str, NDArray[Any]]:
        return {"classes": self.classes_, "mean": self.mean_, "scale": self.scale_, "coef": self.coef_,
                "intercept": self.intercept_, "temperature": np.array(self.temperature_)}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, NDArray[Any]]) -> AttributeHead:
        head = cls()
        head.classes_ = np.asarray(arrays["classes"], dtype=str)
        head.mean_, head.scale_ = np.asarray(arrays["mean"], float), np.asarray(arrays["scale"], float)
        head.coef_, head.intercept_ = np.asarray(arrays["coef"], float), np.asarray(arrays["intercept"], float)
        head.temperature_ = float(arrays["temperature"])
        k, d = head.coef_.shape
        if head.classes_.shape != (k,) or head.mean_.shape != (d,) or head.scale_.shape != (d,) \
                or head.intercept_.shape != (k,) or not head.temperature_ > 0.0:
            raise DatasetError(f"expected consistent head arrays, got coef {head.coef_.shape}, "
                               f"{head.classes_.shape[0]} classes, mean {head.mean_.shape}")
        return head


def write_npz(stream: BinaryIO, arrays: Mapping[str, NDArray[Any]]) -> None:
    """``arrays`` as an ``.npz`` archive (what :func:`numpy.load` reads), members in the given
    order with one fixed date, uncompressed: the same arrays always make the same bytes
    (:func:`numpy.savez` stamps each member with the time of writing)."""
    with zipfile.ZipFile(stream, mode="w", compression=zipfile.ZIP_STORED) as archive:
        for name, value in arrays.items():
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.asanyarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.external_attr = 0o644 << 16
            archive.writestr(info, buffer.getvalue())


@dataclass(frozen=True)
class AttributeModel:
    """The heads of one schema's attributes, trained on one backbone's features.

    ``training`` records what they were trained on (data format, path, counts) for reports.
    """

    schema: Schema
    backbone: str
    feature_dim: int
    heads: Mapping[str, AttributeHead]
    training: Mapping[str, Any]

    def posterior(self, attribute: str, features: NDArray[np.float64]) -> AttributePosterior:
        """The head's posterior over all the attribute's entities for one (d,) feature vector
        (entities the head never saw in training get probability 0)."""
        spec: Attribute = self.schema.attribute(attribute)
        if attribute not in self.heads:
            raise UnknownLabelError(f"expected an attribute with a trained head ({', '.join(self.heads)}), "
                                    f"got {attribute!r}")
        head = self.heads[attribute]
        proba = head.predict_proba(np.asarray(features, float)[None, :])[0]
        full = np.zeros(len(spec.entities))
        full[[spec.index(c) for c in head.classes_]] = proba
        best = int(np.argmax(proba))
        return AttributePosterior(attribute, spec.entities, full, "head",
                                  f"image head ({self.backbone}): {head.classes_[best]} {proba[best]:.2f}")

    @property
    def schema_digest(self) -> str:
        """SHA-256 (hex) of the schema the heads were trained on (:func:`~affordgrasp.knowledge.store.schema_digest`)."""
        return schema_digest(self.schema)

    def check_compatible(self, *, backbone: str | None = None, schema: Schema | None = None,
                         where: str = "attribute model") -> None:
        """Raise :class:`~affordgrasp.errors.ModelMismatchError` unless the heads were trained on
        the backbone named ``backbone`` and on ``schema`` (each checked when given)."""
        if backbone is not None and backbone != self.backbone:
            raise ModelMismatchError(f"{where}: expected heads for backbone {backbone}, got heads trained on "
                                     f"{self.backbone}")
        if schema is not None and schema != self.schema:
            if schema.name == self.schema.name:
                raise ModelMismatchError(f"{where}: expected heads for schema {schema.name!r} (digest "
                                         f"{schema_digest(schema)[:12]}), got heads trained on another version of "
                                         f"it (digest {self.schema_digest[:12]})")
            raise ModelMismatchError(f"{where}: expected heads for schema {schema.name!r}, got heads trained on "
                                     f"schema {self.schema.name!r}")

    def save(self, path: str | Path) -> Path:
        """Write the model (atomically, the same bytes for the same heads); returns the path."""
        path = Path(path)
        header = {"format": MODEL_FORMAT, "version": MODEL_VERSION, "schema": self.schema.to_dict(),
                  "schema_digest": self.schema_digest, "backbone": self.backbone, "feature_dim": self.feature_dim,
                  "attributes": list(self.heads), "training": dict(self.training)}
        arrays: dict[str, NDArray[Any]] = {"header": np.array(json.dumps(header, sort_keys=True))}
        for name, head in self.heads.items():
            arrays.update({f"{name}/{key}": value for key, value in head.arrays().items()})
        atomic_write(path, lambda stream: write_npz(stream, arrays))
        return path

    @classmethod
    def load(cls, path: str | Path, *, backbone: str | None = None, schema: Schema | None = None) -> AttributeModel:
        """Read a model written by :meth:`save`.

        ``backbone`` (a backbone's name) and ``schema``, when given, are what the heads must have
        been trained on.

        Raises
        ------
        ModelError
            No such file, not a model file, or a damaged one.
        ModelMismatchError
            Heads for another backbone or schema than ``backbone`` or ``schema``.
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                if not hasattr(data, "files"):
                    raise ValueError(f"a single {type(data).__name__}, not an archive of arrays")
                header = json.loads(str(data["header"]))
                arrays = {key: data[key] for key in data.files if key != "header"}
        except FileNotFoundError:
            raise ModelError(f"{path}: expected an attribute model file, got no such file") from None
        except IsADirectoryError:
            raise ModelError(f"{path}: expected an attribute model file, got a folder") from None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise ModelError(f"{path}: expected an attribute model (.npz), got {type(exc).__name__}: {exc}") from None
        if not isinstance(header, dict):
            raise ModelError(f"{path}: expected a JSON object as the model's header, got {type(header).__name__}")
        if header.get("format") != MODEL_FORMAT or header.get("version") != MODEL_VERSION:
            raise ModelError(f"{path}: expected {MODEL_FORMAT} version {MODEL_VERSION}, "
                             f"got {header.get('format')!r} version {header.get('version')!r}")
        try:
            model_schema = Schema.from_dict(header["schema"], where=str(path))
            feature_dim, names = int(header["feature_dim"]), list(header["attributes"])
            heads = {}
            for name in names:
                try:
                    heads[name] = AttributeHead.from_arrays(
                        {key.split("/", 1)[1]: value for key, value in arrays.items() if key.startswith(f"{name}/")})
                except KeyError as exc:
                    raise ModelError(f"{path}: expected the arrays of head {name!r}, missing {exc}") from None
                model_schema.check_labels(name, heads[name].classes_.tolist())
                if heads[name].mean_.shape != (feature_dim,):
                    raise ModelError(f"{path}: expected head {name!r} on {feature_dim} features, "
                                     f"got {heads[name].mean_.shape[0]}")
            model = cls(model_schema, str(header["backbone"]), feature_dim, heads, dict(header.get("training", {})))
        except ModelError:
            raise
        except (AffordGraspError, KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{path}: expected an attribute model as documented, got {type(exc).__name__}: "
                             f"{exc}") from None
        model.check_compatible(backbone=backbone, schema=schema, where=str(path))
        return model


# -- the model that ships with the package ---------------------------------------------------------
def shipped_file(kind: str) -> Any:
    """The shipped model's file of ``kind`` (``"model"``, ``"kb"`` or ``"manifest"``, see
    :data:`SHIPPED_FILES`) as an :mod:`importlib.resources` traversable; read it with
    :func:`importlib.resources.as_file` for a path."""
    if kind not in SHIPPED_FILES:
        raise UnknownLabelError(f"expected a shipped file in {', '.join(SHIPPED_FILES)}, got {kind!r}")
    found = resources.files("affordgrasp").joinpath("data", "model", SHIPPED_FILES[kind])
    if not found.is_file():
        raise ModelError(f"expected the shipped model's {SHIPPED_FILES[kind]} in the installed package "
                         f"(affordgrasp/data/model), got none: regenerate it with 'affordgrasp train shipped'")
    return found


@functools.cache
def shipped_manifest() -> Mapping[str, Any]:
    """What the shipped model was made from: backbone, schema, data, package versions, seed."""
    text = shipped_file("manifest").read_text(encoding="utf-8")
    try:
        manifest = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ModelError(f"affordgrasp/data/model/{SHIPPED_FILES['manifest']}: expected JSON, got {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != SHIPPED_MANIFEST_FORMAT:
        raise ModelError(f"affordgrasp/data/model/{SHIPPED_FILES['manifest']}: expected format "
                         f"{SHIPPED_MANIFEST_FORMAT!r}, got {manifest.get('format') if isinstance(manifest, dict) else manifest!r}")
    return manifest


@functools.cache
def load_shipped_model(*, backbone: str | None = None) -> AttributeModel:
    """The attribute heads that ship with the package (one object per process, shared: do not
    change it); ``backbone`` as for :meth:`AttributeModel.load`.

    Raises
    ------
    ModelError
        The installed package lacks the shipped model, or its files are damaged or disagree.
    ModelMismatchError
        The heads are for another backbone than ``backbone``.
    """
    with resources.as_file(shipped_file("model")) as path:
        model = AttributeModel.load(path, backbone=backbone)
    recorded = shipped_manifest().get("backbone", {}).get("name")
    if recorded != model.backbone or shipped_manifest().get("schema", {}).get("digest") != model.schema_digest:
        raise ModelError(f"affordgrasp/data/model: expected the manifest to record the heads' backbone "
                         f"{model.backbone} and schema {model.schema.name!r}, got {recorded} and "
                         f"{shipped_manifest().get('schema', {}).get('name')!r}")
    return model
