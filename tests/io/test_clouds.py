"""Cloud files through read_cloud and write_cloud: round trips, units, the Cloud type, extensions, atomic writes."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import plyfile
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pypcd4 import PointCloud
from tests.io.helpers import assert_format_error, pcd_header

from affordgrasp.errors import CloudFormatError, InputError, OutputError
from affordgrasp.io.clouds import READ_EXTENSIONS, Cloud, read_cloud, write_cloud

ENCODINGS = [
    (".pcd", "binary"), (".pcd", "ascii"), (".pcd", "binary_compressed"),
    (".ply", "binary"), (".ply", "ascii"),
]


def _as_float32(points: np.ndarray) -> np.ndarray:
    return points.astype(np.float32).astype(np.float64)


@pytest.mark.parametrize(("suffix", "encoding"), ENCODINGS)
def test_round_trip_keeps_points_to_float32_and_colors_exactly(tmp_path, cloud, suffix, encoding):
    points, colors = cloud
    path = write_cloud(tmp_path / f"c{suffix}", points, colors_rgb=colors, encoding=encoding)
    back = read_cloud(path)
    np.testing.assert_array_equal(back.points_m, _as_float32(points))
    np.testing.assert_array_equal(back.colors_rgb, colors)
    assert (back.width, back.height) == (len(points), 1)
    assert dict(back.fields) == {}


@pytest.mark.parametrize(("suffix", "encoding"), ENCODINGS)
def test_round_trip_without_colors(tmp_path, cloud, suffix, encoding):
    points, _ = cloud
    back = read_cloud(write_cloud(tmp_path / f"c{suffix}", points, encoding=encoding))
    np.testing.assert_array_equal(back.points_m, _as_float32(points))
    assert back.colors_rgb is None


@settings(max_examples=30, deadline=None)
@given(
    points=arrays(np.float64, st.tuples(st.integers(0, 40), st.just(3)),
                  elements=st.floats(-1e4, 1e4, width=32) | st.just(np.nan)),
    encoding=st.sampled_from(ENCODINGS),
)
def test_round_trip_property(tmp_path_factory, points, encoding):
    suffix, name = encoding
    path = write_cloud(tmp_path_factory.mktemp("rt") / f"c{suffix}", points, encoding=name)
    np.testing.assert_array_equal(read_cloud(path).points_m, _as_float32(points))


def test_units_scale_coordinates_and_viewpoint(tmp_path):
    body = pcd_header("x y z", "4 4 4", "F F F", 1, "ascii").replace(
        b"VIEWPOINT 0 0 0 1 0 0 0", b"VIEWPOINT 100 -200 300 0.7071068 0 0 0.7071068"
    ) + b"1000 0 -500\n"
    (tmp_path / "v.pcd").write_bytes(body)
    back = read_cloud(tmp_path / "v.pcd", units="mm")
    np.testing.assert_allclose(back.points_m, [[1.0, 0.0, -0.5]])
    expected = np.eye(4)
    expected[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90 degrees about z
    expected[:3, 3] = [0.1, -0.2, 0.3]
    np.testing.assert_allclose(back.sensor2cloud, expected, atol=1e-6)
    with pytest.raises(InputError, match="expected units in"):
        read_cloud(tmp_path / "v.pcd", units="km")


def test_no_viewpoint_header_means_no_sensor_pose(tmp_path, cloud):
    (tmp_path / "v.pcd").write_bytes(
        b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n"
    )
    back = read_cloud(tmp_path / "v.pcd")
    assert back.sensor2cloud is None  # also: COUNT and HEIGHT are optional
    assert back.points_m.tolist() == [[1.0, 2.0, 3.0]]
    assert read_cloud(write_cloud(tmp_path / "p.ply", cloud[0])).sensor2cloud is None


def test_cloud_is_frozen_and_read_only(tmp_path, cloud):
    back = read_cloud(write_cloud(tmp_path / "c.pcd", cloud[0], colors_rgb=cloud[1]))
    with pytest.raises(dataclasses.FrozenInstanceError):
        back.width = 3  # type: ignore[misc]
    for array in (back.points_m, back.colors_rgb):
        with pytest.raises(ValueError, match="read-only"):
            array[0, 0] = 0
    with pytest.raises(InputError, match=r"expected points as an \(n, 3\) array"):
        Cloud(points_m=np.zeros((2, 2)), colors_rgb=None, fields={}, width=2, height=1)


def test_ragged_points_are_an_input_error() -> None:
    with pytest.raises(InputError, match="ragged"):
        Cloud(points_m=[[0, 0, 0], [1, 2]], colors_rgb=None, fields={}, width=2, height=1)


def test_missing_file_and_unknown_extension(tmp_path):
    assert_format_error(tmp_path / "none.pcd", "no such file")
    (tmp_path / "c.las").write_bytes(b"LASF")
    assert_format_error(tmp_path / "c.las", r"unknown extension '.las'; expected one of .pcd")
    assert set(READ_EXTENSIONS) == {".pcd", ".ply", ".npy", ".npz", ".xyz", ".txt"}


def test_write_rejects_bad_arguments(tmp_path, cloud):
    points, colors = cloud
    with pytest.raises(InputError, match=r"expected points as a numeric \(n, 3\) array, got shape \(5, 2\)"):
        write_cloud(tmp_path / "a.pcd", np.zeros((5, 2)))
    with pytest.raises(InputError, match=r"expected colors as an \(257, 3\) uint8 array"):
        write_cloud(tmp_path / "a.pcd", points, colors_rgb=colors.astype(np.int64))
    with pytest.raises(InputError, match=r"expected encoding in \['binary', 'ascii'\] for .ply"):
        write_cloud(tmp_path / "a.ply", points, encoding="binary_compressed")
    with pytest.raises(CloudFormatError, match="unknown extension '.xyz' for writing"):
        write_cloud(tmp_path / "a.xyz", points)
    with pytest.raises(OutputError, match="cannot write .*a.pcd: No such file or directory"):
        write_cloud(tmp_path / "missing" / "a.pcd", points)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("suffix", "target"), [(".ply", (plyfile.PlyData, "write")), (".pcd", (PointCloud, "save"))]
)
def test_failed_write_leaves_no_partial_file(tmp_path, monkeypatch, cloud, suffix, target):
    points, _ = cloud
    path = write_cloud(tmp_path / f"c{suffix}", points)
    before = path.read_bytes()

    def fail_midway(self, stream, *args, **kwargs):
        stream.write(b"half a header")
        raise OSError("No space left on device")

    monkeypatch.setattr(*target, fail_midway)
    with pytest.raises(OutputError, match="cannot write .*: No space left on device"):
        write_cloud(path, points[:10])
    with pytest.raises(OutputError, match="cannot write"):
        write_cloud(tmp_path / f"new{suffix}", points)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary or partial files
    assert path.read_bytes() == before


def test_written_file_respects_umask(tmp_path, cloud):
    umask = os.umask(0o022)
    try:
        path = write_cloud(tmp_path / "c.pcd", cloud[0])
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o644
