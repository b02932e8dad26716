"""The files ``affordgrasp evaluate kb`` writes: tables as Markdown and CSV, figures as PNG."""

from __future__ import annotations

from pathlib import Path

from affordgrasp.evaluation.thesis_figures import (
    affordance_boxplots,
    confusion_matrices,
    parallel_coordinates,
    posterior_boxplots,
)
from affordgrasp.evaluation.knowledge import KBEvaluation
from affordgrasp.evaluation.tables import affordance_table, attribute_table, write_table, zero_shot_table
from affordgrasp.io.files import make_dirs

__all__ = ["write_kb_outputs"]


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
