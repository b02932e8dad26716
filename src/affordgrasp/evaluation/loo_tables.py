"""The tables of the leave-one-object-out protocol: headline, per object, ablation, confusion, folds.

Each is a :class:`~affordgrasp.evaluation.tables.Table` of formatted cells (written as Markdown
and CSV by :func:`~affordgrasp.evaluation.tables.write_table`); a metric with its interval
reads ``"61.5 % [48.2, 74.0]"`` (95 % bootstrap interval over objects, percent).
"""

from __future__ import annotations

import math

from affordgrasp.evaluation.loo_results import LOOEvaluation
from affordgrasp.evaluation.metrics import METRIC_LABELS, METRICS, Interval
from affordgrasp.evaluation.tables import Table, format_percent

__all__ = ["ablation_table", "confusion_table", "folds_table", "format_interval", "headline_table",
           "per_object_table"]


def format_interval(interval: Interval) -> str:
    """``"61.5 % [48.2, 74.0]"``: the value and its interval, percent with one decimal."""
    return f"{format_percent(interval.value)} [{100 * interval.low:.1f}, {100 * interval.high:.1f}]"


def _title(evaluation: LOOEvaluation, what: str) -> str:
    setting, reasoner = evaluation.headline
    return (f"{what}: leave-one-object-out over {evaluation.n_objects} objects ({evaluation.n_views} views); "
            f"{evaluation.setting(setting).label}, {reasoner}")


def headline_table(evaluation: LOOEvaluation) -> Table:
    """Every environment condition and reasoner: each metric with its interval."""
    rows = []
    for setting in evaluation.conditions:
        for reasoner in sorted({r for _, r in evaluation.metrics}):
            scores = evaluation.scores(setting.name, reasoner)
            mark = " (headline)" if (setting.name, reasoner) == evaluation.headline else ""
            rows.append((setting.label + mark, reasoner, *(format_interval(scores.metric(m)) for m in METRICS)))
    return Table(f"Affordances of objects never seen in training: leave-one-object-out over {evaluation.n_objects} "
                 f"objects ({evaluation.n_views} views), 95 % bootstrap intervals over objects",
                 ("environment", "reasoner", *(METRIC_LABELS[m] for m in METRICS)), tuple(rows))


def per_object_table(evaluation: LOOEvaluation) -> Table:
    """The headline's metrics per object (means over its views)."""
    scores = evaluation.scores()
    rows = tuple((o.name, ", ".join(o.affordances), o.predicted, str(o.views), format_percent(o.top1_primary),
                  format_percent(o.top1), format_percent(o.top3), format_percent(o.ap)) for o in scores.objects)
    return Table(_title(evaluation, "Per object"),
                 ("object", "annotated", "most frequent best", "views", "primary top-1", "top-1", "top-3", "AP"), rows)


def ablation_table(evaluation: LOOEvaluation) -> Table:
    """The headline's reasoner under every source setting: each source alone, each removed, the
    room added, beside the reference (every perceived source, the headline's setting)."""
    setting, reasoner = evaluation.headline
    reference = evaluation.scores(setting, reasoner)
    rows = []
    for item in (evaluation.setting(setting), *evaluation.ablation):
        scores = evaluation.scores(item.name, reasoner)
        sources = ", ".join(sorted(evaluation.perceived if item.sources is None else item.sources)) or "none"
        label = f"{item.label} (reference)" if item.name == setting else item.label
        delta = 100 * (scores.balanced_top1.value - reference.balanced_top1.value)
        rows.append((label, sources, format_interval(scores.balanced_top1), format_interval(scores.top3),
                     format_percent(scores.top1_primary.value), format_percent(scores.mean_ap.value),
                     f"{delta:+.1f}"))
    speaks = "; ".join(f"{s} ({', '.join(evaluation.source_attributes.get(s, ())) or '-'})" for s in evaluation.perceived)
    return Table(f"Source ablation ({reasoner}): leave-one-object-out over {evaluation.n_objects} objects; "
                 f"perceived sources {speaks}",
                 ("setting", "sources", "balanced top-1", "top-3", "primary top-1", "mAP", "balanced vs reference (points)"),
                 tuple(rows))


def confusion_table(evaluation: LOOEvaluation) -> Table:
    """The headline's confusion: views per primary affordance (rows with views) and best one."""
    scores = evaluation.scores()
    names = scores.affordances
    rows = tuple((names[k], *(str(int(c)) for c in row), str(int(row.sum())))
                 for k, row in enumerate(scores.confusion) if row.sum())
    return Table(_title(evaluation, "Confusion (views; rows: primary affordance, columns: predicted best)"),
                 ("primary", *names, "views"), rows)


def folds_table(evaluation: LOOEvaluation) -> Table:
    """Per fold: the settings chosen by its inner cross-validation, and its time."""
    rows = tuple((f.held_out, f"{f.tuning.chosen.label_free_weight:g}", f"{f.tuning.chosen.irregular_residual:g}",
                  f.tuning.chosen.class_prior, format_percent(None if math.isnan(f.tuning.score) else f.tuning.score),
                  str(f.train_objects), str(f.train_views), f"{f.seconds:.2f}") for f in evaluation.folds)
    return Table(f"Settings tuned per fold (inner {len(evaluation.folds[0].tuning.candidates)}-candidate grid; "
                 f"head models: {evaluation.timing.head_fits} in {evaluation.timing.heads_s:.1f} s)",
                 ("held out", "label-free weight", "irregular residual", "class prior", "inner balanced top-1", "training objects",
                  "training views", "seconds"), rows)
