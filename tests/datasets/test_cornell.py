from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from affordgrasp.datasets.cornell import (
    LabelledRectangle,
    image_wise_folds,
    index_to_row_col,
    inspect_cornell,
    object_wise_folds,
    read_cornell,
    read_rectangles,
)
from affordgrasp.errors import CloudFormatError, DatasetError, InputError
from tests.datasets.fixtures import cornell_rectangle, truncate, write_cornell, write_rectangles


@pytest.fixture()
def tree(tmp_path: Path):
    return tmp_path, write_cornell(tmp_path, rng=np.random.default_rng(0))


def test_round_trip_rectangles_objects_and_image(tree) -> None:
    root, written = tree
    dataset = read_cornell(root)
    assert dataset.skipped == ()
    assert dataset.rectangles_nan == len(written)  # one NaN rectangle per cpos file
    assert [s.number for s in dataset.samples] == [w.number for w in written]
    for sample, w in zip(dataset.samples, written):
        assert [r.vertices_px for r in sample.positives] == [r.vertices_px for r in w.positives]
        assert [r.vertices_px for r in sample.negatives] == [r.vertices_px for r in w.negatives]
        assert (sample.object_id, sample.object_label) == (w.object_id, w.object_label)
        np.testing.assert_array_equal(sample.load_rgb(), w.rgb)


def test_cloud_round_trip_in_metres_with_pixel_index(tree) -> None:
    root, written = tree
    sample = read_cornell(root).samples[0]
    cloud = sample.load_cloud()
    np.testing.assert_allclose(cloud.points_m, written[0].points_mm.astype(np.float64) / 1000.0,
                               rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(cloud.fields["index"]).astype(np.int64),
                                  written[0].index)
    np.testing.assert_array_equal(cloud.colors_rgb, written[0].colors_rgb)
    rows, cols = index_to_row_col(np.asarray(cloud.fields["index"]))
    np.testing.assert_array_equal(rows * 640 + cols, written[0].index)


def test_index_to_row_col_matches_the_readme_formula() -> None:
    rows, cols = index_to_row_col(np.array([0, 639, 640, 25547, 307199]))
    assert rows.tolist() == [0, 0, 1, 39, 479]
    assert cols.tolist() == [0, 639, 0, 587, 639]
    with pytest.raises(InputError, match="expected pixel indices"):
        index_to_row_col(np.array([307200]))


def test_rectangle_rejects_non_finite_vertices() -> None:
    with pytest.raises(InputError, match="4 finite"):
        LabelledRectangle(((0.0, 0.0), (1.0, 0.0), (1.0, float("nan")), (0.0, 1.0)))


def test_damaged_rectangle_files(tmp_path: Path) -> None:
    good = [cornell_rectangle((100.0, 100.0), 0.3, 40.0, 15.0) for _ in range(2)]
    path = write_rectangles(tmp_path / "pcd0100cpos.txt", good)
    # A non-numeric line inside the second rectangle and two stray lines at the end.
    lines = path.read_text().splitlines()
    lines[5] = "12.0 abc"
    path.write_text("\n".join(lines + ["1 2", "3 4"]) + "\n")
    rects, n_nan, problems = read_rectangles(path)
    assert [r.vertices_px for r in rects] == [good[0].vertices_px]
    assert n_nan == 0
    assert any(p.startswith("line 6: expected 'x y'") for p in problems)
    assert any("multiple of 4" in p and "got 10" in p for p in problems)


def test_damaged_files_are_reported_not_fatal(tree) -> None:
    root, written = tree
    folder = root / "01"
    (folder / "pcd0101.txt").write_text("# .PCD v.7\nFIELDS x y z\nSIZE 4 4 4\nDATA ascii\n1 2 3\n")
    truncate(folder / "pcd0102r.png")
    with (folder / "pcd0100cneg.txt").open("a") as f:
        f.write("10 20\n")  # line count no longer a multiple of 4
    (root / "z.txt").write_text((root / "z.txt").read_text() + "garbage\n")
    (folder / "pcd0199cpos.txt").write_text("1 2\n3 4\n5 6\n7 8\n")  # no image

    dataset = read_cornell(root)
    reasons = {(Path(s.path).name, s.reason.split(",")[0]) for s in dataset.skipped}
    assert ("pcd0101.txt", "expected FIELDS x y z rgb index") in reasons
    assert any(n == "pcd0100cneg.txt" and "multiple of 4" in r for n, r in reasons)
    assert any(n == "z.txt" and r.startswith(f"line {len(written) + 1}:") for n, r in reasons)
    assert any(n == "pcd0199cpos.txt" and "pcd0199r.png" in r for n, r in reasons)
    bad_cloud = next(s for s in dataset.samples if s.number == 101)
    assert bad_cloud.cloud_path is None
    with pytest.raises(DatasetError, match="pcd0101.txt"):
        bad_cloud.load_cloud()
    truncated = next(s for s in dataset.samples if s.number == 102)
    with pytest.raises(CloudFormatError, match="pcd0102r.png"):
        truncated.load_rgb()
    assert len(dataset.samples[0].negatives) == len(written[0].negatives)
    verified = read_cornell(root, verify_images=True)
    assert 102 not in {s.number for s in verified.samples}


def test_image_wise_folds_are_seeded_and_cover_each_image_once(tree) -> None:
    root, _ = tree
    samples = read_cornell(root).samples
    folds = image_wise_folds(samples, k=3, rng=np.random.default_rng(5))
    assert folds == image_wise_folds(samples, k=3, rng=np.random.default_rng(5))
    tested = sorted(s.number for f in folds for s in f.test)
    assert tested == sorted(s.number for s in samples)
    for fold in folds:
        assert len(fold.test) == 2 and len(fold.train) == 4
        assert not {s.number for s in fold.test} & {s.number for s in fold.train}
    with pytest.raises(InputError, match="expected 2 <= k"):
        image_wise_folds(samples, k=7, rng=np.random.default_rng(0))


def test_object_wise_folds_keep_objects_together(tree) -> None:
    root, _ = tree
    samples = read_cornell(root).samples
    folds = object_wise_folds(samples, k=2, rng=np.random.default_rng(1))
    assert folds == object_wise_folds(samples, k=2, rng=np.random.default_rng(1))
    for fold in folds:
        assert not {s.object_id for s in fold.test} & {s.object_id for s in fold.train}
    assert sorted(s.number for f in folds for s in f.test) == sorted(s.number for s in samples)


def test_object_wise_folds_need_object_ids(tree) -> None:
    root, _ = tree
    (root / "z.txt").unlink()
    samples = read_cornell(root).samples
    assert {s.object_id for s in samples} == {None}
    with pytest.raises(DatasetError, match="z.txt"):
        object_wise_folds(samples, k=2, rng=np.random.default_rng(0))


def test_inspect_counts(tree) -> None:
    root, written = tree
    report = inspect_cornell(root)
    assert dict(report.counts) == {"images": 6, "clouds": 6, "rectangles_pos": 18,
                                   "rectangles_neg": 12, "rectangles_nan": 6, "objects": 4}
    assert dict(report.labels) == {"mug": 2, "scissors": 1, "shoe": 2, "stapler": 1}


@pytest.mark.parametrize("make", ["missing", "file", "no_images"])
def test_bad_root_raises_naming_the_path(tmp_path: Path, make: str) -> None:
    target = tmp_path / "cornell"
    if make == "file":
        target.write_text("x")
    elif make == "no_images":
        target.mkdir()
        (target / "pcd0100cpos.txt").write_text("1 2\n")
    with pytest.raises(DatasetError, match="expected") as info:
        read_cornell(target)
    assert str(target) in str(info.value)
