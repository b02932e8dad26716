"""Writers of small data sets in their exact published on-disk formats, with known values.

Each ``write_*`` function writes into a directory (a pytest ``tmp_path``) and returns what
it wrote, so tests can check that a reader gives back exactly those values.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

# --------------------------------------------------------------------------- images


def write_png(path: Path, array: np.ndarray) -> Path:
    """PNG via Pillow: (h, w, 3) uint8 RGB, (h, w) uint8 grey or (h, w) uint16 grey."""
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(array).save(path, format="PNG")
    return path


def write_jpeg(path: Path, array: np.ndarray) -> Path:
    """JPEG via Pillow (lossy: compare shapes, not pixel values)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(array).save(path, format="JPEG", quality=95)
    return path


def truncate(path: Path, *, keep_fraction: float = 0.5) -> Path:
    """Cut a file to a fraction of its length, as an interrupted copy would."""
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep_fraction)])
    return path


def packed_rgb_float(rgb: np.ndarray) -> np.ndarray:
    """PCL's packed color: 0x00RRGGBB reinterpreted as float32, (n,) from (n, 3) uint8."""
    rgb = rgb.astype(np.uint32)
    return ((rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]).view(np.float32)


def _f32(value: float) -> str:
    return np.format_float_scientific(np.float32(value), unique=True, trim="-")


# --------------------------------------------------------------------------- Washington


@dataclass(frozen=True)
class WashingtonFrame:
    """What was written for one frame."""

    category: str
    instance: int
    video: int
    frame: int
    rgb: np.ndarray
    depth_mm: np.ndarray
    mask: np.ndarray
    loc_xy: tuple[int, int]
    points: np.ndarray | None


def write_washington_pcd(path: Path, points: np.ndarray, rgb: np.ndarray,
                         im_xy: np.ndarray) -> Path:
    """ASCII PCD with the data set's header (``x y z rgb imX imY``, all F)."""
    n = len(points)
    header = [
        "# .PCD v.7 - Point Cloud Data file format",
        "FIELDS x y z rgb imX imY",
        "SIZE 4 4 4 4 4 4",
        "TYPE F F F F F F",
        "COUNT 1 1 1 1 1 1",
        f"WIDTH {n}",
        "HEIGHT 1",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {n}",
        "DATA ascii",
    ]
    colors = packed_rgb_float(rgb)
    rows = [" ".join([*(_f32(v) for v in p), _f32(c), str(int(x)), str(int(y))])
            for p, c, (x, y) in zip(points, colors, im_xy)]
    path.write_text("\n".join(header + rows) + "\n", encoding="ascii")
    return path


def write_washington(root: Path, *, rng: np.random.Generator,
                     categories: tuple[str, ...] = ("apple", "coffee_mug"),
                     instances: int = 2, videos: tuple[int, ...] = (1, 2, 4), frames: int = 2,
                     shape: tuple[int, int] = (5, 7), with_pcd: bool = True) -> list[WashingtonFrame]:
    """``root/rgbd-dataset/<cat>/<cat>_<inst>/...`` with every frame's four files (+ .pcd)."""
    written = []
    top = root / "rgbd-dataset"
    for category in categories:
        for instance in range(1, instances + 1):
            folder = top / category / f"{category}_{instance}"
            folder.mkdir(parents=True, exist_ok=True)
            for video in videos:
                for frame in range(1, frames + 1):
                    stem = folder / f"{category}_{instance}_{video}_{frame}"
                    rgb = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
                    depth = rng.integers(0, 3000, shape, dtype=np.uint16)
                    mask = rng.random(shape) > 0.5
                    loc = (int(rng.integers(0, 600)), int(rng.integers(0, 440)))
                    write_png(Path(f"{stem}_crop.png"), rgb)
                    write_png(Path(f"{stem}_depthcrop.png"), depth)
                    write_png(Path(f"{stem}_maskcrop.png"), mask.astype(np.uint8) * 255)
                    Path(f"{stem}_loc.txt").write_text(f"{loc[0]},{loc[1]}\n", encoding="ascii")
                    points = None
                    if with_pcd:
                        points = rng.uniform(-0.3, 1.2, (4, 3)).astype(np.float32)
                        colors = rng.integers(0, 256, (4, 3), dtype=np.uint8)
                        im_xy = rng.integers(0, 640, (4, 2))
                        write_washington_pcd(Path(f"{stem}.pcd"), points, colors, im_xy)
                    written.append(WashingtonFrame(category, instance, video, frame, rgb, depth,
                                                   mask, loc, points))
    return written


# --------------------------------------------------------------------------- MIT Indoor-67


@dataclass(frozen=True)
class Mit67Written:
    """What was written: every image's (class, file, shape) and the two split lists."""

    images: dict[str, tuple[int, int, int]]  # "<class>/<file>.jpg" -> (h, w, 3)
    train: tuple[str, ...]
    test: tuple[str, ...]


def write_mit67(root: Path, *, rng: np.random.Generator,
                classes: tuple[str, ...] = ("kitchen", "children_room", "bowling", "office"),
                per_class: int = 5, test_per_class: int = 2) -> Mit67Written:
    """``Images/<class>/*.jpg`` plus TrainImages.txt / TestImages.txt (CRLF, as published)."""
    images: dict[str, tuple[int, int, int]] = {}
    train: list[str] = []
    test: list[str] = []
    for class_name in classes:
        for k in range(per_class):
            shape = (int(rng.integers(8, 20)), int(rng.integers(8, 20)), 3)
            name = f"{class_name}/int{k:03d}.jpg"
            write_jpeg(root / "Images" / name, rng.integers(0, 256, shape, dtype=np.uint8))
            images[name] = shape
            (test if k < test_per_class else train).append(name)
    (root / "TrainImages.txt").write_bytes(("\r\n".join(train) + "\r\n").encode())
    (root / "TestImages.txt").write_bytes(("\r\n".join(test) + "\r\n").encode())
    return Mit67Written(images, tuple(train), tuple(test))


# --------------------------------------------------------------------------- Cornell


@dataclass(frozen=True)
class CornellRect:
    """A rectangle as written: its vertex lines and the geometry it was built from."""

    vertices_px: tuple[tuple[float, float], ...]
    center_px: tuple[float, float]
    angle_rad: float
    width_px: float
    height_px: float


@dataclass(frozen=True)
class CornellWritten:
    number: int
    rgb: np.ndarray
    points_mm: np.ndarray
    colors_rgb: np.ndarray
    index: np.ndarray
    positives: tuple[CornellRect, ...]
    negatives: tuple[CornellRect, ...]
    object_id: int
    object_label: str


CORNELL_PCD_HEADER = (
    "# .PCD v.7 - Point Cloud Data file format\n"
    "FIELDS x y z rgb index\n"
    "SIZE 4 4 4 4 4\n"
    "TYPE F F F F U\n"
    "COUNT 1 1 1 1 1\n"
    "WIDTH {n}\n"
    "HEIGHT 1\n"
    "VIEWPOINT 0 0 0 1 0 0 0\n"
    "POINTS {n}\n"
    "DATA ascii\n"
)


def write_cornell_cloud(path: Path, points_mm: np.ndarray, colors_rgb: np.ndarray,
                        index: np.ndarray) -> Path:
    """``pcdNNNN.txt`` as published: the header above, then ``x y z rgb index`` rows."""
    colors = packed_rgb_float(colors_rgb)
    rows = [f"{_f32(x)} {_f32(y)} {_f32(z)} {_f32(c)} {int(i)}"
            for (x, y, z), c, i in zip(points_mm, colors, index)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(CORNELL_PCD_HEADER.format(n=len(rows)) + "\n".join(rows) + "\n",
                    encoding="ascii")
    return path


def cornell_rectangle(center_px: tuple[float, float], angle_rad: float, width_px: float,
                      height_px: float) -> CornellRect:
    """Vertices in the data set's order: v0->v1 along a gripper plate, v1->v2 the opening."""
    c = np.asarray(center_px)
    u = np.array([np.cos(angle_rad), np.sin(angle_rad)])  # closing direction
    p = np.array([-np.sin(angle_rad), np.cos(angle_rad)])  # along the plates
    v0 = c - width_px / 2 * u - height_px / 2 * p
    v1 = v0 + height_px * p
    v2 = v1 + width_px * u
    v3 = v0 + width_px * u
    # What the file will hold: three decimals, as the published files.
    vertices = tuple((float(f"{x:.3f}"), float(f"{y:.3f}")) for x, y in (v0, v1, v2, v3))
    return CornellRect(vertices, (float(c[0]), float(c[1])), angle_rad, width_px, height_px)


def write_rectangles(path: Path, rectangles: list[CornellRect] | tuple[CornellRect, ...],
                     *, nan_rectangles: int = 0) -> Path:
    """``cpos`` / ``cneg``: four ``x y`` lines per rectangle; NaN rectangles appended."""
    lines = [f"{x:.3f} {y:.3f}" for r in rectangles for x, y in r.vertices_px]
    for _ in range(nan_rectangles):
        lines += ["253.000 319.700", "NaN NaN", "307.000 350.000", "251.000 345.700"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + ("\n" if lines else ""), encoding="ascii")
    return path


def write_cornell(root: Path, *, rng: np.random.Generator,
                  numbers: tuple[int, ...] = (100, 101, 102, 203, 204, 205),
                  objects: dict[int, tuple[int, str]] | None = None, n_points: int = 6,
                  image_shape: tuple[int, int] = (480, 640)) -> list[CornellWritten]:
    """Images, clouds, rectangles in folders ``01``, ``02`` ... (by hundreds) and z.txt."""
    if objects is None:
        objects = {100: (1, "mug"), 101: (1, "mug"), 102: (2, "shoe"), 203: (2, "shoe"),
                   204: (3, "stapler"), 205: (4, "scissors")}
    written = []
    for number in numbers:
        folder = root / f"{number // 100:02d}"
        rgb = rng.integers(0, 256, (*image_shape, 3), dtype=np.uint8)
        write_png(folder / f"pcd{number:04d}r.png", rgb)
        points = rng.uniform(-700, 2000, (n_points, 3)).astype(np.float32)
        colors = rng.integers(0, 256, (n_points, 3), dtype=np.uint8)
        index = np.sort(rng.choice(image_shape[0] * image_shape[1], n_points, replace=False))
        write_cornell_cloud(folder / f"pcd{number:04d}.txt", points, colors, index)
        pos = tuple(cornell_rectangle((float(rng.uniform(200, 400)), float(rng.uniform(150, 300))),
                                      float(rng.uniform(-1.5, 1.5)), float(rng.uniform(20, 60)),
                                      float(rng.uniform(10, 25))) for _ in range(3))
        neg = tuple(cornell_rectangle((float(rng.uniform(200, 400)), float(rng.uniform(150, 300))),
                                      float(rng.uniform(-1.5, 1.5)), float(rng.uniform(20, 60)),
                                      float(rng.uniform(10, 25))) for _ in range(2))
        write_rectangles(folder / f"pcd{number:04d}cpos.txt", pos, nan_rectangles=1)
        write_rectangles(folder / f"pcd{number:04d}cneg.txt", neg)
        object_id, label = objects[number]
        written.append(CornellWritten(number, rgb, points, colors, index, pos, neg, object_id, label))
    (root / "z.txt").write_text(
        "".join(f"{w.number:04d} {w.object_id} {w.object_label}\n" for w in written), encoding="ascii")
    return written


# --------------------------------------------------------------------------- pracmln


@dataclass(frozen=True)
class EvidenceLine:
    """One ground literal: ``[truth ][!]predicate(entity,value)``."""

    predicate: str
    entity: str
    value: str
    negated: bool = False
    soft: float | None = None

    def text(self) -> str:
        prefix = "" if self.soft is None else f"{self.soft} "
        return f"{prefix}{'!' if self.negated else ''}{self.predicate}({self.entity},{self.value})"

    @property
    def truth(self) -> float:
        base = 1.0 if self.soft is None else self.soft
        return 1.0 - base if self.negated else base


def write_evidence(path: Path, databases: list[list[EvidenceLine]], *,
                   header_comment: str | None = "evidence written by the test suite") -> Path:
    """A pracmln ``.db`` file: one literal per line, databases separated by ``---``."""
    lines: list[str] = []
    if header_comment:
        lines.append(f"// {header_comment}")
    for i, database in enumerate(databases):
        if i:
            lines += ["", "---", ""]
        lines += [line.text() for line in database]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def thesis_evidence() -> list[list[EvidenceLine]]:
    """Three objects in the follow-up work's style, with negated and soft evidence."""
    return [
        [EvidenceLine("hasShape", "cup1", "cylinder"), EvidenceLine("hasTexture", "cup1", "plastic"),
         EvidenceLine("hasCategory", "cup1", "container"),
         EvidenceLine("hasShape", "cup1", "box", negated=True),
         EvidenceLine("inEnvironment", "cup1", "kitchen", soft=0.7),
         EvidenceLine("inEnvironment", "cup1", "office", soft=0.2),
         EvidenceLine("hasAffordance", "cup1", "contain")],
        [EvidenceLine("hasShape", "knife1", "long"), EvidenceLine("hasTexture", "knife1", "smooth"),
         EvidenceLine("hasCategory", "knife1", "utensils"),
         EvidenceLine("hasAffordance", "knife1", "cut", negated=True, soft=0.25)],
        [EvidenceLine("hasShape", "ball1", "round"), EvidenceLine("hasTexture", "ball1", "rubber"),
         EvidenceLine("inEnvironment", "ball1", "play-room"),
         EvidenceLine("hasAffordance", "ball1", "squeeze")],
    ]
