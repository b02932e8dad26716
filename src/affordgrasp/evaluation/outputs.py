"""The files ``affordgrasp evaluate kb`` writes: tables as Markdown and CSV, figures as PNG, the JSON."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from affordgrasp.evaluation.knowledge import KBEvaluation
from affordgrasp.evaluation.loo_results import LOOEvaluation
from affordgrasp.evaluation.loo_tables import (
    ablation_table,
    confusion_table,
    folds_table,
    headline_table,
    per_object_table,
)
from affordgrasp.evaluation.tables import affordance_table, attribute_table, write_table, zero_shot_table
from affordgrasp.evaluation.thesis_figures import (
    affordance_boxplots,
    confusion_matrices,
    parallel_coordinates,
    posterior_boxplots,
)
from affordgrasp.io.files import atomic_write_bytes, make_dirs

__all__ = ["JSON_NAME", "write_json", "write_kb_outputs", "write_loo_outputs"]

#: The JSON file of either protocol's results.
JSON_NAME = "evaluation.json"


def write_json(data: Mapping[str, Any], path: Path) -> Path:
    """``data`` as indented UTF-8 JSON (keys in order), atomically; returns the path."""
    atomic_write_bytes(path, (json.dumps(data, indent=2) + "\n").encode("utf-8"))
    return path


def write_kb_outputs(evaluation: KBEvaluation, out_dir: str | Path) -> dict[str, Path]:
    """Table 4.2, the figure 4.8 numbers and the 5.2 zero-shot table (``.md`` + ``.csv``),
    figures 4.7-4.10 (``.png``)
    into ``out_dir`` (created); returns name -> path."""
    out = make_dirs(Path(out_dir))
    written: dict[str, Path] = {}
    for name, table in (("table_4_2_attributes", attribute_table(evaluation)),
                        ("figure_4_8_affordances", affordance_table(evaluation)),
                        ("table_5_2_zero_shot", zero_shot_table(evaluation))):
        written.update(write_table(table, out, name))
    for name, draw in (("figure_4_7_posteriors", posterior_boxplots), ("figure_4_8_confusion", confusion_matrices),
                       ("figure_4_9_affordance_posteriors", affordance_boxplots),
                       ("figure_4_10_parallel_coordinates", parallel_coordinates)):
        written[f"{name}.png"] = draw(evaluation, out / f"{name}.png")
    return written


def write_loo_outputs(evaluation: LOOEvaluation, out_dir: str | Path) -> dict[str, Path]:
    """The leave-one-object-out tables (headline, per object, ablation, confusion, folds; ``.md``
    + ``.csv``), :data:`JSON_NAME` (:meth:`LOOEvaluation.to_dict`), and the split protocol's
    tables and figures over every held-out view, into ``out_dir`` (created); returns name -> path."""
    out = make_dirs(Path(out_dir))
    written: dict[str, Path] = {}
    for name, table in (("loo_headline", headline_table(evaluation)), ("loo_per_object", per_object_table(evaluation)),
                        ("loo_ablation", ablation_table(evaluation)), ("loo_confusion", confusion_table(evaluation)),
                        ("loo_folds", folds_table(evaluation))):
        written.update(write_table(table, out, name))
    written.update(write_kb_outputs(evaluation.thesis, out))
    written[JSON_NAME] = write_json(evaluation.to_dict(), out / JSON_NAME)
    return written
