"""The tables of the knowledge-base experiment, beside the Ardón 2018 thesis's figures.

:func:`attribute_table` is thesis table 4.2 (accuracy of each attribute, per source);
:func:`affordance_table` the numbers of thesis figure 4.8 (affordance accuracy without and
with the environment). A :class:`~affordgrasp.report.model.ReportTable` (``Table`` here) holds formatted text
cells, so its Markdown (:func:`to_markdown`), CSV (:func:`write_csv`) and report forms say
the same thing.
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections.abc import Sequence
from pathlib import Path

from affordgrasp.evaluation.knowledge import THESIS_AFFORDANCE_ACCURACY, THESIS_ATTRIBUTE_ACCURACY, KBEvaluation
from affordgrasp.io.files import atomic_write_bytes
from affordgrasp.report.model import ReportTable as Table

__all__ = ["MISSING", "SOURCE_ORDER", "THESIS_ZERO_SHOT_ACCURACY", "Table", "affordance_table", "attribute_table",
           "format_percent", "to_markdown", "write_csv", "write_table", "zero_shot_table"]

#: Cell text where a table has no number.
MISSING = "-"
#: Column order of the attribute sources; sources not listed follow in name order.
SOURCE_ORDER = ("head", "superquadric", "imagenet", "fused")
# Cells right-aligned in Markdown: numbers, percentages, or missing.
_NUMERIC = re.compile(r"^(-?\d+(\.\d+)?( %)?|-)$")


def format_percent(value: float | None) -> str:
    """A fraction as a percentage with one decimal: 0.8283 -> ``"82.8 %"``; None -> ``"-"``."""
    return MISSING if value is None else f"{100.0 * value:.1f} %"


def _escape(cell: str) -> str:
    return cell.replace("|", "\\|").replace("\n", " ")


def to_markdown(table: Table) -> str:
    """The table as GitHub Markdown: the title in bold, then the table; columns whose cells
    are all numbers are right-aligned. Ends with a newline."""
    align = ["---:" if table.rows and all(_NUMERIC.match(row[j]) for row in table.rows) else ":---"
             for j in range(len(table.columns))]
    lines = [f"**{_escape(table.title)}**", "",
             "| " + " | ".join(_escape(c) for c in table.columns) + " |",
             "|" + "|".join(align) + "|"]
    lines += ["| " + " | ".join(_escape(cell) for cell in row) + " |" for row in table.rows]
    return "\n".join(lines) + "\n"


def write_csv(table: Table, path: str | os.PathLike[str]) -> Path:
    """The header and rows as UTF-8 CSV (the title is not written), atomically; returns the path."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(table.columns)
    writer.writerows(table.rows)
    data = buffer.getvalue().encode("utf-8")
    target = Path(path)
    atomic_write_bytes(target, data)
    return target


def write_table(table: Table, out_dir: str | os.PathLike[str], name: str) -> dict[str, Path]:
    """``name.md`` (:func:`to_markdown` and a blank line, UTF-8) then ``name.csv`` (:func:`write_csv`)
    in the existing folder ``out_dir``, each atomically; returns file name -> path."""
    out = Path(out_dir)
    markdown = (to_markdown(table) + "\n").encode("utf-8")
    atomic_write_bytes(out / f"{name}.md", markdown)
    return {f"{name}.md": out / f"{name}.md", f"{name}.csv": write_csv(table, out / f"{name}.csv")}


def _ordered(names: Sequence[str], order: Sequence[str]) -> list[str]:
    return [n for n in order if n in names] + sorted(set(names) - set(order))


def attribute_table(evaluation: KBEvaluation) -> Table:
    """Thesis table 4.2: per attribute, each source's accuracy on the held-out views and the
    thesis's accuracy of its classifier."""
    accuracy = evaluation.attribute_accuracy
    sources = _ordered({s for by in accuracy.values() for s in by}, SOURCE_ORDER)
    attributes = _ordered(list(accuracy), evaluation.schema.attribute_names)
    rows = tuple((name, *(format_percent(accuracy[name].get(s)) for s in sources),
                  format_percent(THESIS_ATTRIBUTE_ACCURACY.get(name))) for name in attributes)
    return Table(f"Attribute accuracy on {evaluation.n_test_views} held-out views of "
                 f"{evaluation.n_test_objects} objects (Ardón 2018, table 4.2)",
                 ("attribute", *sources, "thesis"), rows)


def affordance_table(evaluation: KBEvaluation) -> Table:
    """The numbers of thesis figure 4.8: per environment condition and reasoner, top-1 and
    top-3 affordance accuracy, the number of views, and the thesis's top-1 without (``none``)
    or with the environment (any other condition)."""
    rows = tuple((s.condition, s.reasoner, format_percent(s.top1), format_percent(s.top3), str(s.n),
                  format_percent(THESIS_AFFORDANCE_ACCURACY["none" if s.condition == "none" else "with"]))
                 for s in evaluation.affordance)
    return Table(f"Affordance accuracy on {evaluation.n_test_views} held-out views of "
                 f"{evaluation.n_test_objects} objects (Ardón 2018, figure 4.8)",
                 ("environment", "reasoner", "top-1", "top-3", "n", "thesis top-1"), rows)


#: Thesis 5.2: affordance accuracy on familiar objects absent from training.
THESIS_ZERO_SHOT_ACCURACY = 0.813


def zero_shot_table(evaluation: KBEvaluation, *, condition: str = "room", reasoner: str = "bayes") -> Table:
    """Thesis 5.2: every held-out object is one the heads and the knowledge base never saw;
    per object, its views' top-1 affordance accuracy and most frequent best affordance."""
    by_object: dict[str, list[tuple[str, bool]]] = {}
    for view in evaluation.views:
        best = view.ranked[(condition, reasoner)][0][0]
        by_object.setdefault(view.object_name, []).append((best, best in view.truth["affordances"]))
    rows = []
    for name, outcomes in sorted(by_object.items()):
        bests = [b for b, _ in outcomes]
        truth = next(v.truth["affordances"] for v in evaluation.views if v.object_name == name)
        rows.append((name, ", ".join(truth), max(set(bests), key=bests.count),
                     format_percent(sum(hit for _, hit in outcomes) / len(outcomes)), str(len(outcomes))))
    hits = [hit for outcomes in by_object.values() for _, hit in outcomes]
    rows.append(("all", "", "", format_percent(sum(hits) / max(len(hits), 1)), str(len(hits))))
    rows.append(("thesis (familiar objects)", "", "", format_percent(THESIS_ZERO_SHOT_ACCURACY), MISSING))
    return Table(f"Affordances of objects never seen in training (Ardón 2018, 5.2; environment {condition}, "
                 f"{reasoner})", ("object", "annotated", "most frequent best", "top-1", "views"), tuple(rows))
