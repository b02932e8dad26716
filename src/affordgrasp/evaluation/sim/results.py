"""Scores of physics-checked grasps: per method, per object, per affordance and overall.

``success@k`` of a method is the share of views where at least one of its first ``k`` grasps
held (a view where the method proposes fewer grasps, or none, counts what it has; a view whose
prediction failed counts as a miss). ``first feasible`` is the share of views whose first grasp
with a collision-free approach (among the first ``k``) held, as a robot that checks the approach
before moving would find. The infeasible share is of the grasps the method proposed. For
containers (objects that list ``to_contain``), of the grasps that held: the share
whose fingers stayed out of the opening, the share that stayed upright (tilt under the
check's limit), and the tilts.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from affordgrasp.evaluation.sim.run import ViewRecord
from affordgrasp.evaluation.tables import MISSING, Table, format_percent

__all__ = ["SIM_FIGURE", "SIM_JSON", "SIM_TABLES", "container_table", "feasibility_table", "group_table",
           "method_scores", "part_table", "scores_table", "success_figure", "summary", "write_sim_outputs"]


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if len(values) else None


def method_scores(views: Sequence[ViewRecord], method: str, k: int) -> dict[str, Any]:
    """success@1, success@k, success@r for r = 1..k, the infeasible share and counts."""
    n = len(views)
    cumulative = []
    for r in range(1, k + 1):
        cumulative.append(_mean([any(g.outcome.held for g in v.of(method)[:r]) for v in views]))
    grasps = [g for v in views for g in v.of(method)]
    # As a robot that checks the approach for collisions first would do: the first grasp that is not infeasible.
    first_feasible = []
    for v in views:
        tried = [g for g in v.of(method)[:k] if g.outcome.status not in ("infeasible", "error")]
        first_feasible.append(bool(tried) and tried[0].outcome.held)
    infeasible = sum(g.outcome.status == "infeasible" for g in grasps)
    errors = sum(g.outcome.status == "error" for g in grasps)
    return {"views": n, "success_at_1": cumulative[0] if cumulative else None,
            f"success_at_{k}": cumulative[-1] if cumulative else None, "success_at": cumulative,
            "success_first_feasible": _mean(first_feasible),
            "grasps": len(grasps), "held": sum(g.outcome.held for g in grasps), "infeasible": infeasible,
            "infeasible_share": infeasible / len(grasps) if grasps else None, "errors": errors,
            "views_without_grasps": sum(not v.of(method) for v in views)}


def _containers(views: Sequence[ViewRecord], method: str, max_tilt_deg: float) -> dict[str, Any]:
    held = [g for v in views if "to_contain" in v.affordances for g in v.of(method) if g.outcome.held]
    first = [v.of(method)[0] for v in views if "to_contain" in v.affordances and v.of(method)
             and v.of(method)[0].outcome.held]
    tilts = [g.outcome.tilt_deg for g in held if g.outcome.tilt_deg is not None]
    free = [g.check.free for g in held if g.check is not None and g.check.free is not None]
    upright = [t < max_tilt_deg for t in tilts]
    both = [bool(g.check.free) and (g.outcome.tilt_deg or 0.0) < max_tilt_deg for g in held
            if g.check is not None and g.check.free is not None]
    return {"held": len(held), "held_at_1": len(first), "opening_free": _mean(free), "upright": _mean(upright),
            "opening_free_and_upright": _mean(both), "tilt_mean_deg": _mean(tilts),
            "tilt_max_deg": float(max(tilts)) if tilts else None}


def _parts(views: Sequence[ViewRecord], method: str) -> dict[str, Any]:
    by: dict[str, list[bool]] = {}
    for v in views:
        for g in v.of(method):
            if g.outcome.held and g.check is not None and g.check.free is not None:
                by.setdefault(g.check.affordance, []).append(bool(g.check.free))
    return {a: {"held": len(f), "part_free": _mean(f)} for a, f in sorted(by.items())}


def _feasibility(views: Sequence[ViewRecord], method: str) -> dict[str, int]:
    counts = {"flag_true_sim_feasible": 0, "flag_true_sim_infeasible": 0, "flag_false_sim_feasible": 0,
              "flag_false_sim_infeasible": 0}
    for v in views:
        for g in v.of(method):
            if g.grasp.feasible is None or g.outcome.status == "error":
                continue
            flag = "true" if g.grasp.feasible else "false"
            sim = "infeasible" if g.outcome.status == "infeasible" else "feasible"
            counts[f"flag_{flag}_sim_{sim}"] += 1
    return counts


def summary(views: Sequence[ViewRecord], methods: Sequence[str], k: int, *, max_tilt_deg: float = 15.0,
            settings: Any = None) -> dict[str, Any]:
    """Every score of the run, JSON-ready; ``settings`` (a dataclass such as
    :class:`~affordgrasp.evaluation.sim.run.SimEvaluationOptions`) is recorded beside them."""
    objects = sorted({v.object_name for v in views})
    affordances = sorted({v.affordances[0] for v in views})
    return {
        "views": len(views), "views_failed": [{"view": v.name, "error": v.error} for v in views if v.error],
        "top_k": k, "methods": list(methods),
        "settings": None if settings is None else dataclasses.asdict(settings),
        "overall": {m: method_scores(views, m, k) for m in methods},
        "per_object": {o: {m: method_scores([v for v in views if v.object_name == o], m, k) for m in methods}
                       for o in objects},
        "per_affordance": {a: {m: method_scores([v for v in views if v.affordances[0] == a], m, k) for m in methods}
                           for a in affordances},
        "containers": {m: _containers(views, m, max_tilt_deg) for m in methods},
        "parts": {m: _parts(views, m) for m in methods},
        "feasibility": {m: _feasibility(views, m) for m in methods
                        if any(g.grasp.feasible is not None for v in views for g in v.of(m))},
        "grasp_errors": [{"view": v.name, "method": g.method, "rank": g.rank, "reason": g.outcome.reason}
                         for v in views for g in v.grasps if g.outcome.status == "error"],
    }


def scores_table(result: dict[str, Any]) -> Table:
    """One row per method: success@1, success@k, the infeasible share and the counts."""
    k = result["top_k"]
    rows = tuple((m, format_percent(s["success_at_1"]), format_percent(s[f"success_at_{k}"]),
                  format_percent(s["success_first_feasible"]), format_percent(s["infeasible_share"]),
                  str(s["grasps"]), str(s["held"]), str(s["errors"]),
                  str(s["views_without_grasps"]))
                 for m, s in result["overall"].items())
    return Table(f"Grasps executed in PyBullet on {result['views']} views (Franka hand, top {k} per method)",
                 ("method", "success@1", f"success@{k}", "first feasible", "infeasible", "grasps", "held", "errors",
                  "views without grasps"), rows)


def group_table(result: dict[str, Any], key: str) -> Table:
    """success@1 (and success@k) of every method per object (``key="per_object"``) or per
    primary affordance (``"per_affordance"``)."""
    k, methods = result["top_k"], result["methods"]
    rows = []
    for group, by in result[key].items():
        views = next(iter(by.values()))["views"]
        rows.append((group, str(views), *(f"{format_percent(by[m]['success_at_1'])} / "
                                          f"{format_percent(by[m][f'success_at_{k}'])}" for m in methods)))
    label = "object" if key == "per_object" else "affordance"
    return Table(f"success@1 / success@{k} per {label}", (label, "views", *methods), tuple(rows))


def container_table(result: dict[str, Any]) -> Table:
    """Of the held grasps on containers: fingers out of the opening, upright, tilt."""
    def cell(value: float | None) -> str:
        return MISSING if value is None else f"{value:.1f}"

    rows = tuple((m, str(c["held"]), format_percent(c["opening_free"]), format_percent(c["upright"]),
                  format_percent(c["opening_free_and_upright"]), cell(c["tilt_mean_deg"]), cell(c["tilt_max_deg"]))
                 for m, c in result["containers"].items())
    return Table("Containers: held grasps that leave the opening free and stay upright",
                 ("method", "held", "opening free", "upright", "both", "tilt mean (deg)", "tilt max (deg)"), rows)


def part_table(result: dict[str, Any]) -> Table:
    """Of the held grasps, per method and affordance checked: the share that left its part free."""
    affordances = sorted({a for by in result["parts"].values() for a in by})
    rows = tuple((m, *(f"{format_percent(by[a]['part_free'])} of {by[a]['held']}" if a in by else MISSING
                       for a in affordances))
                 for m, by in result["parts"].items())
    return Table("Held grasps that leave free the part the affordance needs (LABELLING.md, section 10)",
                 ("method", *affordances), rows)


def feasibility_table(result: dict[str, Any]) -> Table:
    """The product's feasibility flag against the simulated approach."""
    rows = tuple((m, str(c["flag_true_sim_feasible"]), str(c["flag_true_sim_infeasible"]),
                  str(c["flag_false_sim_feasible"]), str(c["flag_false_sim_infeasible"]))
                 for m, c in result["feasibility"].items())
    return Table("The product's feasibility flag against the simulated approach",
                 ("method", "flag yes, sim feasible", "flag yes, sim infeasible", "flag no, sim feasible",
                  "flag no, sim infeasible"), rows)


def success_figure(result: dict[str, Any], path: Path, *, dpi: int = 120) -> Path:
    """success@r against r for every method (PNG)."""
    from matplotlib.figure import Figure

    from affordgrasp.report.figures import write_png

    figure = Figure(figsize=(6.0, 4.0))
    axes = figure.add_subplot()
    k = result["top_k"]
    ranks = np.arange(1, k + 1)
    for method, scores in result["overall"].items():
        values = [np.nan if s is None else 100 * s for s in scores["success_at"]]
        axes.plot(ranks, values, marker="o", label=method)
    axes.set_xlabel("grasps tried (best first)")
    axes.set_ylabel("views with a grasp that held (%)")
    axes.set_xticks(ranks)
    axes.set_ylim(0, 100)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8)
    axes.set_title(f"Grasp success in PyBullet ({result['views']} views)", fontsize=10)
    figure.tight_layout()
    return write_png(figure, path, dpi)


#: File stems of what :func:`write_sim_outputs` writes.
SIM_TABLES = ("sim_grasps", "sim_per_object", "sim_per_affordance", "sim_containers", "sim_parts",
              "sim_feasibility")
SIM_FIGURE = "sim_success_by_rank.png"
SIM_JSON = "sim_grasps.json"


def write_sim_outputs(result: dict[str, Any], views: Sequence[ViewRecord], out_dir: Path) -> dict[str, Path]:
    """The tables (``.md`` + ``.csv``), the figure and the JSON (scores and every grasp) into
    ``out_dir`` (created); returns file name -> path."""
    from affordgrasp.evaluation.outputs import write_json
    from affordgrasp.evaluation.tables import write_table
    from affordgrasp.io.files import make_dirs

    out = make_dirs(Path(out_dir))
    tables = (scores_table(result), group_table(result, "per_object"), group_table(result, "per_affordance"),
              container_table(result), part_table(result), feasibility_table(result))
    written: dict[str, Path] = {}
    for name, table in zip(SIM_TABLES, tables, strict=True):
        written.update(write_table(table, out, name))
    written[SIM_FIGURE] = success_figure(result, out / SIM_FIGURE)
    written[SIM_JSON] = write_json({**result, "per_view": [v.to_dict() for v in views]}, out / SIM_JSON)
    return written
