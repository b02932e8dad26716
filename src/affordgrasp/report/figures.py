"""Figures of one object: an interactive 3-D view (plotly) and static PNGs (matplotlib).

The 3-D view shows, in the cloud frame and in metres with equal axis scales: the point
cloud, the fitted superquadric, the grasp candidates, the grasp regions ranked by geometry
alone ("before" affordance reasoning, hidden until its legend entry is clicked) and after
it, one marker per hand pose (the palm centre) with an arrow along the approach, and the
posed hand of the best regions.

The PNGs are drawn on a matplotlib ``Figure`` with the Agg canvas, without pyplot, so the
caller's matplotlib backend is never changed.
"""

from __future__ import annotations

import html
import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import plotly.graph_objects as go
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from affordgrasp.errors import InputError
from affordgrasp.io.files import atomic_write_bytes
from affordgrasp.report.model import Mesh, ReportObject, ReportRegion

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["FigureOptions", "object_figure", "object_png", "write_png"]

# Regions after affordance reasoning in strong colors, before it in pale ones.
_AFTER_COLORS = ("#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")
_BEFORE_COLORS = ("#f2a7a7", "#a9c7ec", "#b4e0a8", "#d2bfe8", "#fdd0a2", "#d8c0b6", "#f3c3e3", "#a6e3eb")
_CLOUD_COLOR = "#7f7f7f"
_CANDIDATE_COLOR = "#b0b0b0"
_SUPERQUADRIC_COLOR = "#5b8fd6"
_HAND_COLOR = "#e0a030"
_GROUPS = (("before", "regions before affordances", _BEFORE_COLORS, "legendonly"),
           ("after", "regions after affordances", _AFTER_COLORS, True))


@dataclass(frozen=True)
class FigureOptions:
    """Sizes of the figures.

    Attributes
    ----------
    max_cloud_points, max_candidates, max_region_points
        At most this many points of the cloud, of the candidates and of each region are
        drawn, taken with a fixed stride (keeps the page small and deterministic).
    cloud_marker_px, candidate_marker_px, region_marker_px, pose_marker_px
        Marker diameters in the 3-D view, pixels.
    arrow_line_px
        Width of an approach arrow's shaft, pixels.
    arrow_fraction
        Length of an approach arrow, as a fraction of the cloud's bounding-box diagonal.
    arrow_head_fraction
        Length of the arrow head, as a fraction of the arrow.
    n_hands
        Hand meshes are drawn for this many best regions after affordance reasoning.
    superquadric_opacity, hand_opacity
        Opacity of the translucent meshes, in ``(0, 1]``.
    view_height_px
        Height of the 3-D view, pixels.
    png_size_in
        ``(width, height)`` of the object PNG, inches.
    png_dpi
        Resolution of the PNGs, dots per inch.
    """

    max_cloud_points: int = 4000
    max_candidates: int = 1500
    max_region_points: int = 500
    cloud_marker_px: float = 1.5
    candidate_marker_px: float = 1.0
    region_marker_px: float = 3.0
    pose_marker_px: float = 5.0
    arrow_line_px: float = 4.0
    arrow_fraction: float = 0.15
    arrow_head_fraction: float = 0.3
    n_hands: int = 3
    superquadric_opacity: float = 0.25
    hand_opacity: float = 0.35
    view_height_px: int = 560
    png_size_in: tuple[float, float] = (10.0, 4.5)
    png_dpi: int = 110

    def __post_init__(self) -> None:
        for name in ("max_cloud_points", "max_candidates", "max_region_points", "view_height_px", "png_dpi"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise InputError(f"expected {name} as a positive integer, got {value!r}")
        if not (isinstance(self.n_hands, int) and self.n_hands >= 0):
            raise InputError(f"expected n_hands as a non-negative integer, got {self.n_hands!r}")
        for name in ("superquadric_opacity", "hand_opacity", "arrow_head_fraction"):
            if not 0 < getattr(self, name) <= 1:
                raise InputError(f"expected {name} in (0, 1], got {getattr(self, name)!r}")
        for name in ("cloud_marker_px", "candidate_marker_px", "region_marker_px", "pose_marker_px",
                     "arrow_line_px", "arrow_fraction"):
            if not getattr(self, name) > 0:
                raise InputError(f"expected {name} > 0, got {getattr(self, name)!r}")
        if len(self.png_size_in) != 2 or min(self.png_size_in) <= 0:
            raise InputError(f"expected png_size_in as two positive inches, got {self.png_size_in!r}")


# ---------------------------------------------------------------------------- 3-D view
def object_figure(obj: ReportObject, options: FigureOptions = FigureOptions()) -> go.Figure:
    """The interactive 3-D view of one object.

    Text from the object (its name and frame) is escaped, since plotly reads tags in labels.
    Legend groups ``"before"`` and ``"after"`` hold the regions, their poses and (for
    ``"after"``) the hands; a click on a legend entry shows or hides its whole group.
    """
    figure = go.Figure()
    points_m = _strided(obj.points_m, options.max_cloud_points)
    cloud_color: str | list[str] = _CLOUD_COLOR
    if obj.colors_rgb is not None:
        cloud_color = [f"rgb({r},{g},{b})" for r, g, b in _strided(obj.colors_rgb, options.max_cloud_points)]
    figure.add_trace(_scatter(points_m, name=f"cloud ({len(obj.points_m)} points)", color=cloud_color,
                              size_px=options.cloud_marker_px, hoverinfo="skip"))
    if obj.superquadric_mesh is not None:
        figure.add_trace(_mesh(obj.superquadric_mesh, name="superquadric", color=_SUPERQUADRIC_COLOR,
                               opacity=options.superquadric_opacity))
    if len(obj.candidates_m):
        figure.add_trace(_scatter(_strided(obj.candidates_m, options.max_candidates),
                                  name=f"candidates ({len(obj.candidates_m)})", color=_CANDIDATE_COLOR,
                                  size_px=options.candidate_marker_px, hoverinfo="skip"))
    arrow_m = options.arrow_fraction * float(np.linalg.norm(np.ptp(obj.points_m, axis=0)))
    for (group, title, colors, visible), regions in zip(_GROUPS, (obj.regions_before, obj.regions_after), strict=True):
        for index, region in enumerate(regions):
            color = colors[index % len(colors)]
            for trace in _region_traces(region, group, color, arrow_m, options):
                trace.update(legendgroup=group, legendgrouptitle_text=title, visible=visible)
                figure.add_trace(trace)
    for region in sorted(obj.regions_after, key=lambda region: region.rank)[:options.n_hands]:
        if region.hand_mesh is not None:
            hand = _mesh(region.hand_mesh, name=f"hand #{region.rank}", color=_HAND_COLOR,
                         opacity=options.hand_opacity)
            hand.update(legendgroup="after", legendgrouptitle_text=_GROUPS[1][1])
            figure.add_trace(hand)
    axis = {"showspikes": False}
    figure.update_layout(
        template="plotly_white",
        title={"text": f"{_plotly_text(obj.name)} <sup>(frame {_plotly_text(obj.frame_id)}, metres)</sup>"},
        height=options.view_height_px,
        margin={"l": 0, "r": 0, "t": 40, "b": 0},
        legend={"groupclick": "togglegroup", "itemsizing": "constant"},
        scene={"aspectmode": "data",
               "xaxis": {"title": {"text": "x (m)"}, **axis},
               "yaxis": {"title": {"text": "y (m)"}, **axis},
               "zaxis": {"title": {"text": "z (m)"}, **axis}},
    )
    return figure


def _region_traces(region: ReportRegion, group: str, color: str, arrow_m: float,
                   options: FigureOptions) -> list[go.BaseTraceType]:
    """The region's candidates, and its pose: a palm marker with an approach arrow."""
    label = (f"{group} #{region.rank}<br>score {region.score:.3f}<br>width {region.width_m * 1000:.1f} mm"
             f"<br>{'feasible' if region.feasible else 'not feasible'}")
    points = _scatter(_strided(region.points_m, options.max_region_points), name=f"{group} #{region.rank}",
                      color=color, size_px=options.region_marker_px, hoverinfo=None)
    points.update(hovertemplate=f"{label}<extra></extra>")
    approach = Rotation.from_quat(region.quaternion_xyzw).as_matrix()[:, 2]
    tip_m = region.position_m + arrow_m * approach
    shaft = np.vstack([region.position_m, tip_m])
    pose = go.Scatter3d(x=shaft[:, 0], y=shaft[:, 1], z=shaft[:, 2], mode="lines+markers", showlegend=False,
                        name=f"pose #{region.rank}", line={"color": color, "width": options.arrow_line_px},
                        marker={"size": [options.pose_marker_px, 0], "color": color, "symbol": "diamond"},
                        hovertemplate=f"{label}<br>palm<extra></extra>")
    head = options.arrow_head_fraction * arrow_m * approach
    cone = go.Cone(x=[tip_m[0]], y=[tip_m[1]], z=[tip_m[2]], u=[head[0]], v=[head[1]], w=[head[2]],
                   anchor="tip", sizemode="raw", sizeref=1.0, showscale=False, showlegend=False,
                   colorscale=[[0.0, color], [1.0, color]], hoverinfo="skip", name=f"approach #{region.rank}")
    return [points, pose, cone]


def _scatter(points_m: NDArray[np.float64], *, name: str, color: str | list[str], size_px: float,
             hoverinfo: str | None) -> go.Scatter3d:
    x, y, z = _wire(points_m)
    return go.Scatter3d(x=x, y=y, z=z, mode="markers", name=name,
                        marker={"size": size_px, "color": color, "line": {"width": 0}}, hoverinfo=hoverinfo)


def _mesh(mesh: Mesh, *, name: str, color: str, opacity: float) -> go.Mesh3d:
    x, y, z = _wire(mesh.vertices_m)
    i, j, k = mesh.faces.T
    return go.Mesh3d(x=x, y=y, z=z, i=i, j=j, k=k, name=name, color=color, opacity=opacity, showlegend=True,
                     hoverinfo="name")


def _wire(points_m: NDArray[np.float64]) -> NDArray[np.float32]:
    """x, y, z rows as float32: plotly sends arrays as binary, and a float32 is a tenth of a
    micrometre at a metre from the origin, at half the page size of a float64."""
    return points_m.T.astype(np.float32)


def _plotly_text(text: str) -> str:
    # plotly reads tags in labels and decodes &lt; &gt; &amp;, but not &quot;.
    return html.escape(text, quote=False)


def _strided(array: np.ndarray, limit: int) -> np.ndarray:
    """Every k-th row, with the smallest k that keeps at most ``limit`` rows."""
    return array[::max(1, -(-len(array) // limit))]


# ---------------------------------------------------------------------------- PNGs
def object_png(obj: ReportObject, path: Path, options: FigureOptions = FigureOptions()) -> None:
    """Write a static PNG: the cloud with the regions after affordance reasoning, beside the RGB crop.

    Each region's candidates are drawn in its color (the same as in :func:`object_figure`)
    and its centroid as a black cross labelled with its rank.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=options.png_size_in, dpi=options.png_dpi, layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.add_subplot(1, 2, 1, projection="3d")
    cloud = _strided(obj.points_m, options.max_cloud_points)
    colors = _CLOUD_COLOR if obj.colors_rgb is None else _strided(obj.colors_rgb, options.max_cloud_points) / 255
    axes.scatter(*cloud.T, s=1, c=colors, depthshade=False, label="cloud")
    for index, region in enumerate(obj.regions_after):
        color = _AFTER_COLORS[index % len(_AFTER_COLORS)]
        axes.scatter(*_strided(region.points_m, options.max_region_points).T, s=4, c=color, depthshade=False,
                     label=f"#{region.rank} score {region.score:.2f}")
        axes.scatter(*region.centroid_m, s=40, c="black", marker="x", depthshade=False)
        axes.text(*region.centroid_m, f" {region.rank}", color="black")
    axes.set_aspect("equal")
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    axes.set_zlabel("z (m)")
    axes.tick_params(labelsize=7)
    if obj.regions_after:
        axes.legend(loc="upper left", fontsize=7, markerscale=3)
    image = figure.add_subplot(1, 2, 2)
    if obj.rgb is None:
        image.text(0.5, 0.5, "no image", ha="center", va="center")
    else:
        image.imshow(obj.rgb)
    image.set_axis_off()
    figure.suptitle(_plain(f"{obj.name} (frame {obj.frame_id})"))
    write_png(figure, path, options.png_dpi)


def _plain(text: str) -> str:
    # matplotlib reads text between dollar signs as mathtext.
    return text.replace("$", r"\$")


def write_png(figure: Figure, path: str | os.PathLike[str], dpi: int) -> Path:
    """Write ``figure`` to ``path`` as a PNG, atomically; identical figures give identical bytes."""
    buffer = io.BytesIO()
    # no "Software" entry (matplotlib's version): the bytes then depend on the drawing alone
    figure.savefig(buffer, format="png", dpi=dpi, metadata={"Software": None})
    target = Path(path)
    atomic_write_bytes(target, buffer.getvalue())
    return target
