"""The report writer: value checks, figures, the offline page, and a headless-Chromium render check."""

from __future__ import annotations

import html
from html.parser import HTMLParser
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

from affordgrasp.errors import InputError
from tests.report.browser import check_report, find_chromium
from affordgrasp.report import (
    Mesh,
    ReportObject,
    ReportOptions,
    ReportRegion,
    ReportTable,
    annotated_value,
    object_figure,
    object_png,
    write_png,
    write_report,
)

HALF_EXTENTS_M = np.array([0.04, 0.03, 0.05])
ODD_NAME = 'mug <&> "1"'


def box_cloud(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` points on the surface of a box centred on the origin."""
    points = rng.uniform(-1.0, 1.0, size=(n, 3))
    face = rng.integers(0, 3, size=n)
    points[np.arange(n), face] = np.sign(points[np.arange(n), face])
    return points * HALF_EXTENTS_M


def region(rng: np.random.Generator, cloud: np.ndarray, centre: np.ndarray, rank: int, *, hand: bool) -> ReportRegion:
    """The cloud points near ``centre``, with a hand approaching the centre from outside."""
    points = cloud[np.linalg.norm(cloud - centre, axis=1) < 0.02]
    centroid = points.mean(axis=0)
    approach = -centroid / np.linalg.norm(centroid)
    rotation, _ = Rotation.align_vectors([approach], [[0.0, 0.0, 1.0]])
    position = centroid - 0.03 * approach
    hand_mesh = None
    if hand:
        box = trimesh.creation.box(extents=[0.08, 0.02, 0.04])
        matrix = np.eye(4)
        matrix[:3, :3] = rotation.as_matrix()
        matrix[:3, 3] = position
        box.apply_transform(matrix)
        hand_mesh = Mesh(box.vertices, box.faces)
    return ReportRegion(rank=rank, points_m=points, centroid_m=centroid, score=1.0 / rank, position_m=position,
                        quaternion_xyzw=rotation.as_quat(), width_m=0.05 + 0.01 * rng.random(),
                        feasible=rank != 3, hand_mesh=hand_mesh)


def bar_chart(path: Path) -> Path:
    """A small matplotlib bar chart, written with :func:`write_png`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(3.0, 2.0))
    FigureCanvasAgg(figure)
    figure.add_subplot().barh([0, 1], [0.9, 0.55])
    return write_png(figure, path, dpi=80)


def report_object(name: str, seed: int, *, n_points: int, with_images: bool) -> ReportObject:
    rng = np.random.default_rng(seed)
    cloud = box_cloud(rng, n_points)
    sphere = trimesh.creation.icosphere(subdivisions=2)
    centres = HALF_EXTENTS_M * np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    before = tuple(region(rng, cloud, centre, rank, hand=False) for rank, centre in enumerate(centres, start=1))
    after = tuple(region(rng, cloud, centre, rank, hand=True) for rank, centre in enumerate(centres[::-1], start=1))
    return ReportObject(
        name=name,
        rgb=rng.integers(0, 256, size=(24, 32, 3), dtype=np.uint8) if with_images else None,
        points_m=cloud,
        colors_rgb=rng.integers(0, 256, size=(n_points, 3), dtype=np.uint8) if with_images else None,
        superquadric_mesh=Mesh(sphere.vertices * HALF_EXTENTS_M, sphere.faces),
        candidates_m=cloud[::3] * 1.01,
        regions_before=before,
        regions_after=after,
        affordances=(("to_contain", 0.7), ("to_hand_over", 0.2), ("to_eat", 0.1)),
        truth={"shape": "box", "texture": "cardboard", "environments": ["kitchen", "office"],
               "affordances": ["to_contain"]},
        attributes={"shape": {"best": "box", "probability": 0.81, "source": "superquadric", "reason": "e1, e2 < 0.4"},
                    "environment": {"best": "kitchen", "probability": 0.6, "source": "scene", "reason": "<given>"}},
        explanation={"path": [{"attribute": "shape", "entities": ["box"], "observed": True}],
                     "decided_by": "shape",
                     "contributions": [{"attribute": "shape", "value": 0.42, "evidence": "box"}]},
        timings_s={"fit": 0.12, "regions": 0.03},
        frame_id="camera_depth_optical_frame",
        notes=("synthetic box",),
    )


@pytest.fixture(scope="module")
def objects() -> tuple[ReportObject, ReportObject]:
    return (report_object(ODD_NAME, 1, n_points=9000, with_images=True),
            report_object("box/2", 2, n_points=600, with_images=False))


@pytest.fixture(scope="module")
def report(objects, tmp_path_factory) -> tuple[Path, list[tuple[int, int]]]:
    out_dir = tmp_path_factory.mktemp("report")
    chart = bar_chart(out_dir.parent / "accuracy.png")
    table = ReportTable("accuracy & coverage", ("attribute", "accuracy"), (("shape", "0.90"), ("texture", "<0.6>")))
    calls: list[tuple[int, int]] = []
    index = write_report(out_dir, objects, title="demo <report>", tables=[table],
                         figures=[("accuracy per attribute", chart)],
                         progress=lambda stage, done, total: calls.append((done, total)))
    return index, calls


class _Sources(HTMLParser):
    """Every script/link/img/iframe address on a page."""

    def __init__(self) -> None:
        super().__init__()
        self.scripts: list[str | None] = []
        self.addresses: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        values = dict(attrs)
        if tag == "script":
            self.scripts.append(values.get("src"))
        for key in ("src", "href"):
            if tag in ("script", "link", "img", "iframe", "source") and values.get(key):
                self.addresses.append(values[key])


# ---------------------------------------------------------------------------- values
def test_values_are_normalised_and_read_only(objects) -> None:
    obj = objects[0]
    assert obj.points_m.dtype == np.float64 and not obj.points_m.flags.writeable
    assert obj.superquadric_mesh.faces.dtype == np.int64
    assert isinstance(obj.regions_after, tuple) and obj.regions_after[0].rank == 1
    with pytest.raises(TypeError):
        obj.truth["shape"] = "round"  # type: ignore[index]


def test_value_checks() -> None:
    vertices = np.zeros((4, 3))
    with pytest.raises(InputError, match="indices"):
        Mesh(vertices, [[0, 1, 4]])
    with pytest.raises(InputError, match="integer"):
        Mesh(vertices, [[0.0, 1.0, 2.0]])
    good = {"rank": 1, "points_m": np.zeros((2, 3)), "centroid_m": np.zeros(3), "score": 0.5,
            "position_m": np.zeros(3), "quaternion_xyzw": [0, 0, 0, 1], "width_m": 0.05, "feasible": True}
    ReportRegion(**good)
    for key, bad in (("quaternion_xyzw", [0, 0, 1]), ("quaternion_xyzw", [0, 0, 0, 0]), ("rank", 0),
                     ("width_m", -0.01), ("points_m", np.zeros((2, 2))), ("score", float("nan")), ("feasible", 1)):
        with pytest.raises(InputError):
            ReportRegion(**{**good, key: bad})
    with pytest.raises(InputError, match="2 cells in row 0"):
        ReportTable("t", ("a", "b"), (("1",),))
    with pytest.raises(InputError, match="string"):
        ReportTable("t", ("a",), ((1,),))


def test_object_checks(objects) -> None:
    obj = objects[1]
    fields = {name: getattr(obj, name) for name in obj.__dataclass_fields__}
    for key, bad, message in (
            ("colors_rgb", np.zeros((5, 3), dtype=np.uint8), "colors_rgb"),
            ("rgb", np.zeros((4, 4, 3), dtype=np.float32), "uint8 image"),
            ("points_m", np.zeros((0, 3)), "n >= 1"),
            ("affordances", (("to_eat", 0.1), ("to_contain", 0.7)), "best first"),
            ("timings_s", {"fit": -1.0}, "non-negative"),
            ("regions_after", ("not a region",), "ReportRegion"),
            ("name", "", "non-empty")):
        with pytest.raises(InputError, match=message):
            ReportObject(**{**fields, key: bad})


# ---------------------------------------------------------------------------- figures
def test_object_figure_layers(objects) -> None:
    obj = objects[0]
    figure = object_figure(obj)
    traces = list(figure.data)
    assert figure.layout.scene.aspectmode == "data"
    assert len(traces[0].x) <= 4000 < len(obj.points_m)
    before = [trace for trace in traces if trace.legendgroup == "before"]
    after = [trace for trace in traces if trace.legendgroup == "after"]
    assert before and all(trace.visible == "legendonly" for trace in before)
    assert after and all(trace.visible is not False and trace.visible != "legendonly" for trace in after)
    assert {trace.type for trace in after} == {"scatter3d", "cone", "mesh3d"}
    hands = [trace for trace in after if trace.type == "mesh3d"]
    assert [trace.name for trace in hands] == ["hand #1", "hand #2", "hand #3"]
    # The approach arrow leaves the palm towards the object's centre.
    pose = next(trace for trace in after if trace.name == "pose #1")
    palm, tip = np.column_stack([pose.x, pose.y, pose.z])
    assert np.linalg.norm(tip) < np.linalg.norm(palm)
    assert 'mug &lt;&amp;&gt; "1"' in figure.layout.title.text


def test_pngs(objects, tmp_path: Path) -> None:
    object_png(objects[0], tmp_path / "object.png")
    with Image.open(tmp_path / "object.png") as image:
        assert image.format == "PNG" and min(image.size) > 100
    assert [path.name for path in tmp_path.iterdir()] == ["object.png"]  # no temporary left


def test_pngs_are_byte_identical_for_identical_figures(objects, tmp_path: Path) -> None:
    object_png(objects[0], tmp_path / "a.png")
    object_png(objects[0], tmp_path / "b.png")
    data = (tmp_path / "a.png").read_bytes()
    assert data == (tmp_path / "b.png").read_bytes()
    assert b"Software" not in data and b"matplotlib" not in data  # no version stamp
    assert bar_chart(tmp_path / "c.png").read_bytes() == bar_chart(tmp_path / "d.png").read_bytes()


def test_annotated_value_falls_back_to_the_plural() -> None:
    truth = {"shape": "box", "environments": ["kitchen", "office"]}
    assert annotated_value(truth, "shape") == "box"
    assert annotated_value(truth, "environment") == ["kitchen", "office"]
    assert annotated_value({"environment": "kitchen", "environments": ["office"]}, "environment") == "kitchen"
    assert annotated_value(truth, "texture") is None


# ---------------------------------------------------------------------------- page
def test_report_files(report, objects) -> None:
    index, calls = report
    out_dir = index.parent
    assert calls == [(1, 2), (2, 2)]
    plotly_js = resources.files("plotly").joinpath("package_data", "plotly.min.js").read_bytes()
    assert (out_dir / "plotly.min.js").read_bytes() == plotly_js
    pngs = ["objects/mug_1.png", "objects/mug_1_crop.png", "objects/box_2.png", "figures/accuracy.png"]
    for name in pngs:
        with Image.open(out_dir / name) as image:
            image.verify()
    assert not (out_dir / "objects" / "box_2_crop.png").exists()  # that object has no RGB crop
    with Image.open(out_dir / "objects" / "mug_1_crop.png") as crop:
        assert np.array_equal(np.asarray(crop), objects[0].rgb)


def test_page_text_is_escaped(report) -> None:
    page = report[0].read_text(encoding="utf-8")
    assert html.escape(ODD_NAME) in page and ODD_NAME not in page
    assert "demo &lt;report&gt;" in page and "&lt;0.6&gt;" in page and "&lt;given&gt;" in page
    assert "accuracy &amp; coverage" in page
    assert page.count('class="plotly-graph-div"') == 2


def test_page_is_offline(report) -> None:
    page = report[0].read_text(encoding="utf-8")
    sources = _Sources()
    sources.feed(page)
    assert [src for src in sources.scripts if src is not None] == ["plotly.min.js"]
    assert sources.addresses and not [a for a in sources.addresses if a.startswith(("http:", "https:", "//"))]
    for address in sources.addresses:
        assert (report[0].parent / address).is_file(), address


def test_report_rejects_bad_figures(tmp_path: Path, objects) -> None:
    not_png = tmp_path / "chart.png"
    not_png.write_text("not a picture")
    with pytest.raises(InputError, match="PNG"):
        write_report(tmp_path / "out", objects, title="t", figures=[("chart", not_png)])
    with pytest.raises(InputError, match="existing PNG"):
        write_report(tmp_path / "out", objects, title="t", figures=[("chart", tmp_path / "missing.png")])


# ---------------------------------------------------------------------------- browser
def test_check_report_arguments(tmp_path: Path, report) -> None:
    with pytest.raises(InputError, match="existing report page"):
        check_report(tmp_path / "missing.html")
    with pytest.raises(InputError, match=r"expected Chromium at .*chromium package"):
        check_report(report[0], chromium=tmp_path / "no-chromium")


def _require_chromium() -> None:
    if find_chromium() is None:
        pytest.skip("Chromium is not installed (apt-get install chromium)")


def test_page_renders_in_chromium(report) -> None:
    _require_chromium()
    result = check_report(report[0])
    assert result.console_errors == ()
    assert result.rendered_views == 2


def test_chromium_sees_a_broken_page(tmp_path: Path, objects) -> None:
    _require_chromium()
    index = write_report(tmp_path, objects[1:], title="broken", options=ReportOptions(render_wait_s=0.5))
    (tmp_path / "plotly.min.js").unlink()
    result = check_report(index)
    assert result.rendered_views == 0
    assert any("Plotly is not defined" in error for error in result.console_errors), result.console_errors
