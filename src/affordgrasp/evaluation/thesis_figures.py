"""The figures of the knowledge-base experiment (Ardón 2018 thesis, section 4.3), as PNG files.

Each figure has a function returning its numbers and one drawing them:

- figure 4.7, posteriors per attribute entity: :func:`annotated_posteriors`, :func:`posterior_boxplots`;
- figure 4.8, confusion matrices: :func:`confusion_rates`, :func:`confusion_matrices`;
- figure 4.9, affordance probabilities: :func:`true_affordance_probs`, :func:`affordance_boxplots`;
- figure 4.10, parallel coordinates: :func:`standardised_posteriors`, :func:`parallel_coordinates`.

The evaluation is a :class:`~affordgrasp.evaluation.knowledge.KBEvaluation`. The attribute
posteriors are those of each view's :attr:`~affordgrasp.evaluation.knowledge.ViewResult.observation`:
the fused shape, texture and category posteriors and the environment head's. A view's
annotation (:attr:`~affordgrasp.evaluation.knowledge.ViewResult.truth`, the layout of the
built-in annotation table) names one entity per attribute, and two rooms (``environments``,
most likely first) and one or more affordances (``affordances``, most likely first).

Drawing uses matplotlib's Agg canvas on a figure of its own (pyplot and the global backend are
left alone), so the same evaluation gives the same bytes. Files are written atomically.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import InputError
from affordgrasp.report.figures import write_png
from affordgrasp.report.model import annotated_value

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from affordgrasp.evaluation.knowledge import KBEvaluation, ViewResult
    from affordgrasp.knowledge.schema import Attribute

__all__ = [
    "FigureOptions",
    "PARALLEL_AXES",
    "affordance_boxplots",
    "annotated_posteriors",
    "confusion_matrices",
    "confusion_rates",
    "parallel_coordinates",
    "posterior_boxplots",
    "standardised_posteriors",
    "true_affordance_probs",
]

#: Axes of the parallel-coordinates plot (thesis figure 4.10): (label, attribute, context).
PARALLEL_AXES: tuple[tuple[str, str, int], ...] = (
    ("shape", "shape", 0), ("texture", "texture", 0), ("category", "category", 0),
    ("context_1", "environment", 0), ("context_2", "environment", 1),
)
_OBJECT_AXES = 3  # the first three of PARALLEL_AXES describe the object alone


@dataclass(frozen=True)
class FigureOptions:
    """Sizes and colors of the figures.

    Attributes
    ----------
    dpi
        Resolution of the PNG files.
    panel_in
        (width, height) of one panel, inches.
    affordance_colormap
        Matplotlib color map giving each affordance (schema order) its color.
    matrix_colormap
        Color map of the confusion matrices (0 to 1).
    conditions_colors
        Box colors of the two environment conditions in :func:`affordance_boxplots`.
    """

    dpi: int = 120
    panel_in: tuple[float, float] = (4.8, 3.6)
    affordance_colormap: str = "tab10"
    matrix_colormap: str = "Blues"
    conditions_colors: tuple[str, str] = ("#9ecae1", "#fdae6b")


# ------------------------------------------------------------------------------------ numbers

def _annotated(truth: Mapping[str, Any], attribute: Attribute) -> tuple[str, ...]:
    """The entities a view's annotation gives ``attribute`` (``environment`` -> ``environments``)."""
    value = annotated_value(truth, attribute.name)
    if value is None:
        return ()
    return (value,) if isinstance(value, str) else tuple(value)


def _affordances(view: ViewResult) -> tuple[str, ...]:
    affordances = tuple(view.truth.get("affordances", ()))
    if not affordances:
        raise InputError(f"{view.view}: expected annotated affordances, got none")
    return affordances


def _views(evaluation: KBEvaluation) -> tuple[ViewResult, ...]:
    if not evaluation.views:
        raise InputError("expected an evaluation with held-out views, got none")
    return evaluation.views


def _ranked(view: ViewResult, condition: str, reasoner: str) -> tuple[tuple[str, float], ...]:
    try:
        return view.ranked[(condition, reasoner)]
    except KeyError:
        known = ", ".join(f"{c}/{r}" for c, r in view.ranked)
        raise InputError(f"{view.view}: expected predictions for {condition}/{reasoner}, got only {known}") from None


def annotated_posteriors(evaluation: KBEvaluation) -> dict[str, dict[str, NDArray[np.float64]]]:
    """attribute -> entity -> (n,) probability the view's posterior gives the entity, over
    the held-out views annotated with it (a view counts for each of its rooms). Schema order;
    attributes without posteriors and entities without views are left out."""
    out: dict[str, dict[str, NDArray[np.float64]]] = {}
    for attribute in evaluation.schema.attributes:
        groups: dict[str, list[float]] = {}
        for view in _views(evaluation):
            posterior = view.observation.posteriors.get(attribute.name)
            if posterior is None:
                continue
            for entity in _annotated(view.truth, attribute):
                groups.setdefault(entity, []).append(float(posterior.probabilities[attribute.index(entity)]))
        if groups:
            out[attribute.name] = {e: np.array(groups[e]) for e in attribute.entities if e in groups}
    return out


def true_affordance_probs(evaluation: KBEvaluation, condition: str, reasoner: str = "bayes"
                          ) -> dict[str, NDArray[np.float64]]:
    """affordance -> (n,) probability the knowledge base gives it, over the held-out views
    annotated with it (a view counts for each of its affordances). Schema order."""
    groups: dict[str, list[float]] = {}
    for view in _views(evaluation):
        predicted = dict(_ranked(view, condition, reasoner))
        for affordance in _affordances(view):
            groups.setdefault(affordance, []).append(predicted[affordance])
    return {z: np.array(groups[z]) for z in evaluation.schema.affordances if z in groups}


def confusion_rates(counts: NDArray[np.integer]) -> tuple[NDArray[np.float64], float]:
    """Row-normalised confusion matrix (rows without views stay 0) and the mean of its
    diagonal over the rows that have views (the thesis's "diagonal average")."""
    counts = np.asarray(counts, dtype=np.float64)
    if counts.ndim != 2 or counts.shape[0] != counts.shape[1]:
        raise InputError(f"expected a square confusion matrix, got shape {counts.shape}")
    totals = counts.sum(axis=1, keepdims=True)
    rates = np.divide(counts, totals, out=np.zeros_like(counts), where=totals > 0)
    filled = totals[:, 0] > 0
    if not filled.any():
        raise InputError("expected a confusion matrix with at least one view, got an empty one")
    return rates, float(np.mean(np.diag(rates)[filled]))


def _confusion(evaluation: KBEvaluation, condition: str, reasoner: str) -> NDArray[np.int64]:
    try:
        return np.asarray(evaluation.confusion[(condition, reasoner)])
    except KeyError:
        known = ", ".join(f"{c}/{r}" for c, r in evaluation.confusion)
        raise InputError(f"expected a confusion matrix for {condition}/{reasoner}, got only {known}") from None


def _is_wrong(view: ViewResult, condition: str, reasoner: str) -> bool:
    """Top-1 wrong: the best affordance is none of the view's (the accuracy's criterion)."""
    return _ranked(view, condition, reasoner)[0][0] not in _affordances(view)


def standardised_posteriors(evaluation: KBEvaluation,
                            axes: Sequence[tuple[str, str, int]] = PARALLEL_AXES) -> NDArray[np.float64]:
    """(n_views, n_axes) posterior probability of the annotated entity (for an axis
    ``(label, attribute, context)``: the ``context``-th annotated entity), standardised per
    axis over the views: (p - mean) / std, 0 where all views agree, NaN where a view has no
    posterior for the attribute."""
    views = _views(evaluation)
    values = np.full((len(views), len(axes)), np.nan)
    for j, (_, name, context) in enumerate(axes):
        attribute = evaluation.schema.attribute(name)
        for i, view in enumerate(views):
            posterior = view.observation.posteriors.get(name)
            entities = _annotated(view.truth, attribute)
            if posterior is not None and context < len(entities):
                values[i, j] = posterior.probabilities[attribute.index(entities[context])]
    for j in range(len(axes)):
        known = np.isfinite(values[:, j])
        if known.any():
            column = values[known, j]
            spread = column.std()
            values[known, j] = (column - column.mean()) / spread if spread > 0 else 0.0
    return values


# ------------------------------------------------------------------------------------ drawing

def _figure(n_panels: int, n_cols: int, options: FigureOptions, *, width_scale: float = 1.0
            ) -> tuple[Figure, list[Axes]]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n_rows = -(-n_panels // n_cols)
    width, height = options.panel_in
    figure = Figure(figsize=(width * width_scale * n_cols, height * n_rows), layout="constrained")
    FigureCanvasAgg(figure)
    axes = list(np.atleast_1d(figure.subplots(n_rows, n_cols, squeeze=False)).ravel())
    for extra in axes[n_panels:]:
        extra.remove()
    return figure, axes[:n_panels]


def _panel_label(k: int) -> str:
    return f"({chr(ord('a') + k)})"


def _affordance_colors(evaluation: KBEvaluation, options: FigureOptions) -> dict[str, Any]:
    from matplotlib import colormaps

    cmap = colormaps[options.affordance_colormap]
    return {z: cmap(k % cmap.N) for k, z in enumerate(evaluation.schema.affordances)}


def posterior_boxplots(evaluation: KBEvaluation, path: str | os.PathLike[str], *,
                       options: FigureOptions = FigureOptions()) -> Path:
    """Thesis figure 4.7: one panel per attribute, one box per entity of the probability the
    held-out views annotated with that entity give it (:func:`annotated_posteriors`)."""
    groups = annotated_posteriors(evaluation)
    if not groups:
        raise InputError("expected attribute posteriors on the held-out views, got none")
    figure, axes = _figure(len(groups), min(2, len(groups)), options)
    for k, (ax, (name, by_entity)) in enumerate(zip(axes, groups.items())):
        positions = np.arange(1, len(by_entity) + 1)
        ax.boxplot(list(by_entity.values()), positions=positions, widths=0.6, showmeans=True)
        ax.set_xticks(positions, [f"{e}\n(n={len(v)})" for e, v in by_entity.items()], rotation=30, ha="right",
                      fontsize="small")
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel("P(annotated entity)")
        ax.set_title(f"{_panel_label(k)} {name}")
        ax.grid(axis="y", alpha=0.3)
    figure.suptitle(f"Posterior of the annotated entity, {len(evaluation.views)} held-out views")
    return write_png(figure, path, options.dpi)


def affordance_boxplots(evaluation: KBEvaluation, path: str | os.PathLike[str], *,
                        conditions: Sequence[str] = ("none", "room"), reasoner: str = "bayes",
                        options: FigureOptions = FigureOptions()) -> Path:
    """Thesis figure 4.9: per affordance, boxes of the probability the knowledge base gives it
    on the views annotated with it (:func:`true_affordance_probs`), (a) in the condition
    without the environment, ``conditions[0]``, and (b) with it, ``conditions[1]``."""
    if len(conditions) != 2:
        raise InputError(f"expected two environment conditions (without, with), got {len(conditions)}")
    groups = [true_affordance_probs(evaluation, c, reasoner) for c in conditions]
    figure, axes = _figure(2, 2, options, width_scale=1.15)
    for k, (ax, condition, by_affordance) in enumerate(zip(axes, conditions, groups)):
        positions = np.arange(1, len(by_affordance) + 1)
        boxes = ax.boxplot(list(by_affordance.values()), positions=positions, widths=0.6, showmeans=True,
                           patch_artist=True)
        for patch in boxes["boxes"]:
            patch.set_facecolor(options.conditions_colors[k])
        ax.set_xticks(positions, [f"{z}\n(n={len(v)})" for z, v in by_affordance.items()], rotation=30,
                      ha="right", fontsize="small")
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel("P(true affordance)")
        median = float(np.median(np.concatenate(list(by_affordance.values()))))
        ax.set_title(f"{_panel_label(k)} environment: {condition} ({reasoner}), median {median:.2f}",
                     fontsize="medium")
        ax.grid(axis="y", alpha=0.3)
    figure.suptitle("Probability of the annotated affordances, without and with the environment")
    return write_png(figure, path, options.dpi)


def confusion_matrices(evaluation: KBEvaluation, path: str | os.PathLike[str], *, reasoner: str = "bayes",
                       conditions: Sequence[str] = ("none", "room"), options: FigureOptions = FigureOptions()) -> Path:
    """Thesis figure 4.8: one row-normalised confusion matrix per condition (rows: the view's
    first affordance; columns: the predicted best one), the diagonal average
    (:func:`confusion_rates`) in each title. Affordances no view has and none is predicted as
    in any of the conditions are left out, the rest keep schema order."""
    if not conditions:
        raise InputError("expected at least one environment condition, got none")
    counts = [_confusion(evaluation, c, reasoner) for c in conditions]
    used = np.logical_or.reduce([(m.sum(axis=0) + m.sum(axis=1)) > 0 for m in counts])
    labels = [z for z, keep in zip(evaluation.schema.affordances, used) if keep]
    figure, axes = _figure(len(conditions), len(conditions), options, width_scale=1.1)
    image = None
    for k, (ax, condition, matrix) in enumerate(zip(axes, conditions, counts)):
        rates, diagonal = confusion_rates(matrix[np.ix_(used, used)])
        image = ax.imshow(rates, vmin=0.0, vmax=1.0, cmap=options.matrix_colormap)
        for (i, j), rate in np.ndenumerate(rates):
            if rate > 0:
                ax.text(j, i, f"{rate:.2f}", ha="center", va="center", fontsize="x-small",
                        color="white" if rate > 0.5 else "black")
        ticks = np.arange(len(labels))
        ax.set_xticks(ticks, labels, rotation=45, ha="right", fontsize="small")
        ax.set_yticks(ticks, labels, fontsize="small")
        ax.set_xlabel("predicted (best)")
        ax.set_ylabel("annotated (first)")
        ax.set_title(f"{_panel_label(k)} environment: {condition} ({reasoner})\n"
                     f"diagonal average {100 * diagonal:.1f} %, n = {int(matrix.sum())}", fontsize="medium")
    figure.colorbar(image, ax=axes, shrink=0.8, label="fraction of the row")
    return write_png(figure, path, options.dpi)


def parallel_coordinates(evaluation: KBEvaluation, path: str | os.PathLike[str], *,
                         conditions: Sequence[str] = ("none", "room"), reasoner: str = "bayes",
                         options: FigureOptions = FigureOptions()) -> Path:
    """Thesis figure 4.10: one line per held-out view through the standardised posteriors of
    its annotated entities (:func:`standardised_posteriors`), colored by its first affordance;
    (a) the object attributes, dashed where the prediction of ``conditions[0]`` is wrong;
    (b) with the environment's two contexts, dashed where that of ``conditions[1]`` is wrong."""
    from matplotlib.lines import Line2D

    if len(conditions) != 2:
        raise InputError(f"expected two environment conditions (without, with), got {len(conditions)}")
    views = _views(evaluation)
    values = standardised_posteriors(evaluation)
    colors = _affordance_colors(evaluation, options)
    panels = ((_OBJECT_AXES, conditions[0], "object attributes"), (len(PARALLEL_AXES), conditions[1],
                                                                    "with the environment"))
    figure, axes = _figure(2, 2, options, width_scale=1.1)
    for k, (ax, (n_axes, condition, what)) in enumerate(zip(axes, panels)):
        x = np.arange(n_axes)
        wrong = [_is_wrong(view, condition, reasoner) for view in views]
        # right predictions first, so the dashed lines of the errors stay visible on top
        for i in sorted(range(len(views)), key=lambda i: wrong[i]):
            ax.plot(x, values[i, :n_axes], color=colors[_affordances(views[i])[0]],
                    linestyle="--" if wrong[i] else "-", linewidth=1.0, alpha=0.8)
        for position in x:
            ax.axvline(position, color="0.4", linewidth=0.8)
        ax.set_xticks(x, [label for label, _, _ in PARALLEL_AXES[:n_axes]])
        ax.set_xlim(-0.2, n_axes - 0.8)
        ax.set_ylabel("standard deviations from the mean")
        ax.set_title(f"{_panel_label(k)} {what}: {sum(wrong)} of {len(views)} wrong ({condition}, {reasoner})",
                     fontsize="medium")
    present = [z for z in evaluation.schema.affordances if any(_affordances(v)[0] == z for v in views)]
    handles = [Line2D([], [], color=colors[z], label=z) for z in present]
    handles += [Line2D([], [], color="0.3", linestyle="-", label="right"),
                Line2D([], [], color="0.3", linestyle="--", label="wrong")]
    figure.legend(handles=handles, loc="outside right center", fontsize="small", title="first affordance")
    return write_png(figure, path, options.dpi)
