"""Trained attribute heads on frozen image features, and the versioned file that holds them.

Each attribute (shape, texture, category, environment, ...) gets one
:class:`AttributeHead`: standardised features, a multinomial logistic regression, and a
temperature fitted on out-of-fold predictions so that its probabilities are calibrated.
Folds are grouped (by object instance when groups are given): views of one object are
nearly duplicates, and calibrating on them would teach the head to be overconfident on
objects it has never seen.

A model file (``.npz``) holds every head's arrays and a JSON header with the format
version, the schema, the backbone and the feature size; nothing is pickled, so loading a
file cannot run code.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sklearn.base import BaseEstimator, ClassifierMixin

from affordgrasp.errors import DatasetError, InputError, UnknownLabelError
from affordgrasp.io.files import atomic_write
from affordgrasp.knowledge.evidence import AttributePosterior
from affordgrasp.knowledge.schema import Attribute, Schema

__all__ = ["AttributeHead", "AttributeModel", "HeadOptions", "MODEL_FORMAT", "MODEL_VERSION"]

MODEL_FORMAT = "affordgrasp-attribute-model"
MODEL_VERSION = 1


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

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        header = {"format": MODEL_FORMAT, "version": MODEL_VERSION, "schema": self.schema.to_dict(),
                  "backbone": self.backbone, "feature_dim": self.feature_dim, "attributes": list(self.heads),
                  "training": dict(self.training)}
        arrays: dict[str, NDArray[Any]] = {"header": np.array(json.dumps(header, sort_keys=True))}
        for name, head in self.heads.items():
            arrays.update({f"{name}/{key}": value for key, value in head.arrays().items()})
        atomic_write(path, lambda stream: np.savez(stream, **arrays))
        return path

    @classmethod
    def load(cls, path: str | Path) -> AttributeModel:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                header = json.loads(str(data["header"]))
                arrays = {key: data[key] for key in data.files if key != "header"}
        except FileNotFoundError:
            raise DatasetError(f"{path}: expected an attribute model file, got no such file") from None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise DatasetError(f"{path}: expected an attribute model (.npz), got {exc}") from None
        if header.get("format") != MODEL_FORMAT or header.get("version") != MODEL_VERSION:
            raise DatasetError(f"{path}: expected {MODEL_FORMAT} version {MODEL_VERSION}, "
                               f"got {header.get('format')!r} version {header.get('version')!r}")
        schema = Schema.from_dict(header["schema"], where=str(path))
        heads = {}
        for name in header["attributes"]:
            try:
                heads[name] = AttributeHead.from_arrays(
                    {key.split("/", 1)[1]: value for key, value in arrays.items() if key.startswith(f"{name}/")})
            except KeyError as exc:
                raise DatasetError(f"{path}: expected the arrays of head {name!r}, missing {exc}") from None
            schema.check_labels(name, heads[name].classes_.tolist())
            if heads[name].mean_.shape != (header["feature_dim"],):
                raise DatasetError(f"{path}: expected head {name!r} on {header['feature_dim']} features, "
                                   f"got {heads[name].mean_.shape[0]}")
        return cls(schema, str(header["backbone"]), int(header["feature_dim"]), heads, header.get("training", {}))
