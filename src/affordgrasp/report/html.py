"""The report page: one self-contained folder that a browser opens offline.

Layout of ``out_dir``::

    index.html              summary tables, figures, then one section per object
    plotly.min.js           plotly.js, copied from the installed plotly package
    objects/<stem>.png      static view of each object (cloud, regions, RGB crop)
    objects/<stem>_crop.png the object's RGB crop, when it has one
    figures/<stem>.png      the figures handed to :func:`write_report`

``<stem>`` is the object's name reduced to letters, digits, ``.``, ``_`` and ``-`` (made
unique). Nothing on the page comes from the network: no CDN, fonts or remote scripts.

Once every 3-D view has been drawn (or ``ReportOptions.render_wait_s`` after the page has
loaded) the page sets ``document.body.dataset.rendered`` to the number of views whose
WebGL scenes exist; the test suite's headless-browser check reads it.
"""

from __future__ import annotations

import html
import logging
import numbers
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from affordgrasp.errors import InputError
from affordgrasp.io.files import atomic_write_bytes, make_dirs
from affordgrasp.progress import Progress
from affordgrasp.report.figures import FigureOptions, object_figure, object_png
from affordgrasp.report.model import ReportObject, ReportRegion, ReportTable, annotated_value

__all__ = ["ReportOptions", "write_report"]

logger = logging.getLogger(__name__)

_PLOTLY_JS = ("package_data", "plotly.min.js")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")

_CSS = """
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: #1d2330;
       margin: 0 auto; padding: 0 1.5rem 3rem; max-width: 1200px; background: #fafbfc; }
h1 { margin: 1.2rem 0 0.4rem; } h2 { margin: 2.2rem 0 0.3rem; border-bottom: 2px solid #d9dee7; }
h3 { margin: 1.2rem 0 0.3rem; font-size: 1.02rem; color: #39445a; }
nav a { margin-right: 0.8rem; } .muted { color: #667085; font-size: 0.9rem; }
table { border-collapse: collapse; margin: 0.3rem 0 0.8rem; font-size: 0.9rem; background: #fff; }
caption { text-align: left; font-weight: 600; padding: 0.2rem 0; }
th, td { border: 1px solid #d9dee7; padding: 0.2rem 0.55rem; text-align: left; vertical-align: top; }
th { background: #eef1f6; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
.row { display: flex; flex-wrap: wrap; gap: 1rem; align-items: flex-start; }
.row > .view { flex: 1 1 640px; min-width: 320px; background: #fff; border: 1px solid #d9dee7; }
.crop { width: 280px; max-width: 100%; border: 1px solid #d9dee7; background: #fff; }
figure { margin: 0.8rem 0; } figure img { max-width: 100%; border: 1px solid #d9dee7; background: #fff; }
.grid { display: flex; flex-wrap: wrap; gap: 0 1.5rem; }
"""

# Counts the 3-D views whose every scene holds a WebGL plot, once all have one or the wait is over.
_RENDER_SCRIPT = """
(function () {
  var waitMs = %(wait_ms)d, pollMs = %(poll_ms)d;
  function drawn(gd) {
    var layout = gd._fullLayout;
    var scenes = layout && layout._subplots ? layout._subplots.gl3d : null;
    return !!(scenes && scenes.length) && scenes.every(function (id) {
      return !!(layout[id] && layout[id]._scene && layout[id]._scene.glplot);
    });
  }
  window.addEventListener("load", function () {
    var views = Array.prototype.slice.call(document.querySelectorAll(".plotly-graph-div"));
    var start = Date.now();
    (function check() {
      var count = views.filter(drawn).length;
      if (count === views.length || Date.now() - start > waitMs) {
        document.body.dataset.rendered = String(count);
      } else {
        setTimeout(check, pollMs);
      }
    })();
  });
})();
"""


@dataclass(frozen=True)
class ReportOptions:
    """Settings of the report page.

    Attributes
    ----------
    figures
        Sizes of the 3-D views and PNGs.
    render_wait_s
        After the page has loaded, the longest wait for the 3-D views to be drawn before
        the page reports how many were.
    render_poll_s
        Interval between two looks at the 3-D views, seconds.
    """

    figures: FigureOptions = field(default_factory=FigureOptions)
    render_wait_s: float = 10.0
    render_poll_s: float = 0.05

    def __post_init__(self) -> None:
        if not 0 < self.render_poll_s <= self.render_wait_s:
            raise InputError(f"expected 0 < render_poll_s <= render_wait_s, "
                             f"got {self.render_poll_s!r} and {self.render_wait_s!r}")


def write_report(out_dir: Path, objects: Sequence[ReportObject], *, title: str,
                 tables: Sequence[ReportTable] = (), figures: Sequence[tuple[str, Path]] = (),
                 progress: Progress | None = None,
                 options: ReportOptions = ReportOptions()) -> Path:
    """Write the report folder (layout in the module docstring) and return ``out_dir/index.html``.

    Parameters
    ----------
    out_dir
        Folder to write into; created if missing. Files already there are replaced.
    objects
        One section each, in this order.
    title
        Page title.
    tables
        Summary tables, shown at the top.
    figures
        ``(caption, png_path)`` pairs: existing PNG files, copied in and shown below the
        tables.
    progress
        Called as ``progress("writing the report", done, total)`` after each object.

    Raises
    ------
    InputError
        A value is not a ReportObject / ReportTable, or a figure is not an existing PNG.
    """
    out_dir = Path(out_dir)
    if not isinstance(title, str):
        raise InputError(f"expected the report title as a string, got {title!r}")
    for obj in objects:
        if not isinstance(obj, ReportObject):
            raise InputError(f"expected ReportObject values, got {type(obj).__name__}")
    for table in tables:
        if not isinstance(table, ReportTable):
            raise InputError(f"expected ReportTable values, got {type(table).__name__}")
    figure_data = [(caption, _png_bytes(Path(path))) for caption, path in figures]

    make_dirs(out_dir / "objects")
    plotly_js = resources.files("plotly").joinpath(*_PLOTLY_JS).read_bytes()
    atomic_write_bytes(out_dir / "plotly.min.js", plotly_js)

    figure_parts = []
    if figure_data:
        make_dirs(out_dir / "figures")
    for stem, (caption, data) in zip(_stems(Path(path).stem for _, path in figures), figure_data, strict=True):
        atomic_write_bytes(out_dir / "figures" / f"{stem}.png", data)
        figure_parts.append(f'<figure><img src="figures/{_e(stem)}.png" alt="{_e(caption)}">'
                            f"<figcaption>{_e(caption)}</figcaption></figure>")

    sections = []
    stems = _stems(obj.name for obj in objects)
    for index, (obj, stem) in enumerate(zip(objects, stems, strict=True)):
        sections.append(_object_section(obj, stem, index, out_dir, options))
        if progress is not None:
            progress("writing the report", index + 1, len(objects))

    nav = " ".join(f'<a href="#object-{index}">{_e(obj.name)}</a>' for index, obj in enumerate(objects))
    script = _RENDER_SCRIPT % {"wait_ms": round(options.render_wait_s * 1000),
                               "poll_ms": round(options.render_poll_s * 1000)}
    page = "\n".join([
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title>",
        f"<style>{_CSS}</style>",
        '<script src="plotly.min.js"></script>',
        "</head>",
        "<body>",
        f"<h1>{_e(title)}</h1>",
        f'<p class="muted">{len(objects)} object(s). Lengths in metres, in each object\'s cloud frame; '
        "quaternions x y z w. In a 3-D view, click a legend entry to show or hide its group "
        "(the regions before affordance reasoning start hidden).</p>",
        f"<nav>{nav}</nav>" if objects else "",
        *(_table(table.columns, table.rows, caption=table.title) for table in tables),
        *figure_parts,
        *sections,
        f"<script>{script}</script>",
        "</body>",
        "</html>",
        "",
    ])
    index_html = out_dir / "index.html"
    atomic_write_bytes(index_html, page.encode("utf-8"))
    logger.info("wrote report %s (%d objects, %d tables, %d figures)", index_html, len(objects), len(tables),
                len(figure_data))
    return index_html


# ---------------------------------------------------------------------------- one object
def _object_section(obj: ReportObject, stem: str, index: int, out_dir: Path, options: ReportOptions) -> str:
    object_png(obj, out_dir / "objects" / f"{stem}.png", options.figures)
    crop = ""
    if obj.rgb is not None:
        buffer = BytesIO()
        Image.fromarray(obj.rgb).save(buffer, format="PNG")
        atomic_write_bytes(out_dir / "objects" / f"{stem}_crop.png", buffer.getvalue())
        crop = f'<img class="crop" src="objects/{_e(stem)}_crop.png" alt="RGB crop of {_e(obj.name)}">'
    view = object_figure(obj, options.figures).to_html(full_html=False, include_plotlyjs=False,
                                                       div_id=f"view-{index}", config={"displaylogo": False})
    parts = [
        f'<section id="object-{index}">',
        f"<h2>{_e(obj.name)}</h2>",
        f'<p class="muted">frame {_e(obj.frame_id)}; {len(obj.points_m)} points, {len(obj.candidates_m)} '
        f'grasp candidates; <a href="objects/{_e(stem)}.png">static figure</a></p>',
        *(f'<p class="muted">{_e(note)}</p>' for note in obj.notes),
        f'<div class="row"><div>{crop}</div><div class="view">{view}</div></div>',
        '<div class="grid">',
        _attributes_table(obj),
        _affordances_table(obj),
        "</div>",
        _explanation(obj.explanation),
        '<div class="grid">',
        _regions_table("regions before affordance reasoning", obj.regions_before),
        _regions_table("regions after affordance reasoning", obj.regions_after),
        "</div>",
        _table(("stage", "time (s)"), [(stage, f"{seconds:.3f}") for stage, seconds in obj.timings_s.items()],
               caption="timings", numeric=(1,)) if obj.timings_s else "",
        "</section>",
    ]
    return "\n".join(parts)


def _attributes_table(obj: ReportObject) -> str:
    truth = {attribute: annotated_value(obj.truth, attribute) for attribute in obj.attributes}
    annotated = any(value is not None for value in truth.values())
    columns = ("attribute", "best", "p", "source", "reason") + (("annotated",) if annotated else ())
    rows = []
    for attribute, entry in obj.attributes.items():
        row = (attribute, _fmt(entry.get("best")), _fmt(entry.get("probability")), _fmt(entry.get("source")),
               _fmt(entry.get("reason")))
        rows.append(row + ((_fmt(truth[attribute]),) if annotated else ()))
    return _table(columns, rows, caption="attributes", numeric=(2,))


def _affordances_table(obj: ReportObject) -> str:
    truth = obj.truth.get("affordances")
    annotated = None if truth is None else {str(label) for label in _as_list(truth)}
    columns = ("rank", "affordance", "score") + (("annotated",) if annotated is not None else ())
    rows = []
    for rank, (label, score) in enumerate(obj.affordances, start=1):
        row = (str(rank), label, f"{score:.3f}")
        rows.append(row + (("yes" if label in annotated else "no",) if annotated is not None else ()))
    return _table(columns, rows, caption="affordances, best first", numeric=(0, 2))


def _explanation(explanation: Mapping[str, Any]) -> str:
    path = [(str(step), _fmt(entry.get("attribute")), _fmt(entry.get("entities")), _fmt(entry.get("observed")))
            for step, entry in enumerate(explanation.get("path") or (), start=1)]
    contributions = [(_fmt(entry.get("attribute")), _fmt(entry.get("value")), _fmt(entry.get("evidence")))
                     for entry in explanation.get("contributions") or ()]
    return "\n".join([
        "<h3>knowledge-base explanation</h3>",
        f"<p>decided by: <b>{_e(_fmt(explanation.get('decided_by')))}</b></p>",
        '<div class="grid">',
        _table(("step", "attribute", "entities", "observed"), path, caption="ranked path", numeric=(0,)),
        _table(("attribute", "value", "evidence"), contributions, caption="contributions", numeric=(1,)),
        "</div>",
    ])


def _regions_table(caption: str, regions: Sequence[ReportRegion]) -> str:
    rows = [(str(region.rank), f"{region.score:.3f}", _vector(region.position_m, 3), _vector(region.quaternion_xyzw, 4),
             f"{region.width_m:.3f}", "yes" if region.feasible else "no") for region in regions]
    return _table(("rank", "score", "position (m)", "quaternion x y z w", "width (m)", "feasible"), rows,
                  caption=caption, numeric=(0, 1, 4))


# ---------------------------------------------------------------------------- helpers
def _table(columns: Sequence[str], rows: Iterable[Sequence[str]], *, caption: str,
           numeric: tuple[int, ...] = ()) -> str:
    head = "".join(f"<th>{_e(column)}</th>" for column in columns)
    body = "".join(
        "<tr>" + "".join(f'<td class="num">{_e(cell)}</td>' if index in numeric else f"<td>{_e(cell)}</td>"
                         for index, cell in enumerate(row)) + "</tr>"
        for row in rows)
    if not body:
        body = f'<tr><td colspan="{len(columns)}" class="muted">none</td></tr>'
    return f"<table><caption>{_e(caption)}</caption><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _as_list(value: Any) -> list[Any]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, Mapping):
        return list(value)
    if isinstance(value, Iterable):
        return list(value)
    return [value]


def _fmt(value: Any) -> str:
    """Plain text of a value read from a mapping (numbers to 3 significant digits)."""
    if value is None:
        return "-"
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, numbers.Real) and not isinstance(value, numbers.Integral):
        return f"{value:.3g}"
    if isinstance(value, str):
        return value
    if isinstance(value, Mapping):
        return ", ".join(f"{key}: {_fmt(item)}" for key, item in value.items())
    if isinstance(value, Iterable):
        return ", ".join(_fmt(item) for item in value)
    return str(value)


def _vector(values: Iterable[float], decimals: int) -> str:
    return " ".join(f"{value:.{decimals}f}" for value in values)


def _e(text: str) -> str:
    return html.escape(text, quote=True)


def _stems(names: Iterable[str]) -> list[str]:
    """Safe file stems for ``names``, in order, unique even ignoring case and with ``_crop`` added."""
    stems: list[str] = []
    taken: set[str] = set()
    for name in names:
        base = _UNSAFE.sub("_", name).strip("._") or "object"
        stem, count = base, 1
        while {stem.lower(), f"{stem}_crop".lower()} & taken:
            count += 1
            stem = f"{base}-{count}"
        stems.append(stem)
        taken |= {stem.lower(), f"{stem}_crop".lower()}
    return stems


def _png_bytes(path: Path) -> bytes:
    if not path.is_file():
        raise InputError(f"expected an existing PNG file for a report figure, got {path}")
    data = path.read_bytes()
    if not data.startswith(_PNG_SIGNATURE):
        raise InputError(f"expected a PNG file for a report figure, got other bytes in {path}")
    return data
