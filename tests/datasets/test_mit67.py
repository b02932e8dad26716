from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from affordgrasp.datasets.mit67 import (
    ENVIRONMENT_BY_CLASS,
    inspect_mit67,
    read_mit67,
    standard_split,
)
from affordgrasp.errors import CloudFormatError, DatasetError
from tests.datasets.fixtures import truncate, write_mit67


@pytest.fixture()
def tree(tmp_path: Path):
    return tmp_path, write_mit67(tmp_path, rng=np.random.default_rng(0))


def test_round_trip_images_classes_and_split(tree) -> None:
    root, written = tree
    dataset = read_mit67(root)
    assert dataset.skipped == ()
    got = {f"{i.class_name}/{i.path.name}": i for i in dataset.images}
    assert set(got) == set(written.images)
    for name, image in got.items():
        assert image.load_rgb().shape == written.images[name]
        assert image.split == ("train" if name in written.train else "test")
    split = standard_split(dataset)
    assert sorted(f"{i.class_name}/{i.path.name}" for i in split.train) == sorted(written.train)
    assert sorted(f"{i.class_name}/{i.path.name}" for i in split.test) == sorted(written.test)


def test_seven_environments_mapped_others_kept_unmapped(tree) -> None:
    root, _ = tree
    dataset = read_mit67(root)
    env = {i.class_name: i.environment for i in dataset.images}
    assert env == {"kitchen": "kitchen", "children_room": "play-room", "bowling": None,
                   "office": "office"}
    assert sorted(ENVIRONMENT_BY_CLASS.values()) == sorted(
        ["bathroom", "bedroom", "play-room", "closet", "kitchen", "livingroom", "office"])


def test_without_split_lists_images_have_no_split(tree) -> None:
    root, written = tree
    (root / "TrainImages.txt").unlink()
    (root / "TestImages.txt").unlink()
    dataset = read_mit67(root)
    assert len(dataset.images) == len(written.images)
    assert {i.split for i in dataset.images} == {None}
    with pytest.raises(DatasetError, match="TrainImages.txt"):
        standard_split(dataset)


def test_damaged_files_and_list_lines_are_reported(tree) -> None:
    root, written = tree
    truncate(root / "Images" / "kitchen" / "int004.jpg", keep_fraction=0.3)
    (root / "Images" / "office" / "int001.jpg").write_bytes(b"")
    (root / "Images" / "office" / "Thumbs.db").write_bytes(b"\0\1")
    with (root / "TrainImages.txt").open("a") as f:
        f.write("no_slash_here.jpg\r\nkitchen/missing.jpg\r\n")
    dataset = read_mit67(root)
    reasons = {(Path(s.path).name, s.reason) for s in dataset.skipped}
    assert ("int001.jpg", "expected a non-empty file, got 0 bytes") in reasons
    assert any(name == "Thumbs.db" for name, _ in reasons)
    assert any(name == "TrainImages.txt" and reason.startswith(f"line {len(written.train) + 1}:")
               for name, reason in reasons)
    assert any(name == "missing.jpg" and "not on disk" in reason for name, reason in reasons)
    truncated = next(i for i in dataset.images if i.path.name == "int004.jpg"
                     and i.class_name == "kitchen")
    with pytest.raises(CloudFormatError, match="int004.jpg"):
        truncated.load_rgb()
    verified = read_mit67(root, verify_images=True)
    assert any(s.path.endswith("kitchen/int004.jpg") for s in verified.skipped)
    assert len(verified.images) == len(dataset.images) - 1


def test_inspect_counts(tree) -> None:
    root, written = tree
    report = inspect_mit67(root)
    assert dict(report.counts) == {"images": 20, "classes": 4, "train": len(written.train),
                                   "test": len(written.test), "environment_images": 15}
    assert dict(report.labels) == {"bowling": 5, "children_room": 5, "kitchen": 5, "office": 5}


def test_image_listed_in_both_splits_is_reported(tree) -> None:
    root, written = tree
    with (root / "TestImages.txt").open("a") as f:
        f.write(written.train[0] + "\r\n")
    dataset = read_mit67(root)
    assert any("got both" in s.reason for s in dataset.skipped)
    image = next(i for i in dataset.images if f"{i.class_name}/{i.path.name}" == written.train[0])
    assert image.split is None


@pytest.mark.parametrize("make", ["missing", "no_images_dir", "empty_images"])
def test_bad_root_raises_naming_the_path(tmp_path: Path, make: str) -> None:
    target = tmp_path / "mit"
    if make == "no_images_dir":
        target.mkdir()
    elif make == "empty_images":
        (target / "Images" / "kitchen").mkdir(parents=True)
    with pytest.raises(DatasetError, match="expected") as info:
        read_mit67(target)
    assert str(target) in str(info.value)


@pytest.mark.parametrize("mode", ["P", "L", "CMYK", "RGBA"])
def test_non_rgb_images_come_back_as_true_colors(tmp_path: Path, mode: str) -> None:
    from PIL import Image

    from affordgrasp.datasets.mit67 import Mit67Image

    color = (200, 10, 0)
    image = Image.new("RGB", (4, 3), color)
    stored = image.convert(mode, palette=Image.Palette.ADAPTIVE) if mode == "P" else image.convert(mode)
    path = tmp_path / ("pic.gif" if mode == "P" else "pic.png" if mode in ("L", "RGBA") else "pic.jpg")
    stored.save(path, quality=100) if mode == "CMYK" else stored.save(path)
    rgb = Mit67Image(path=path, class_name="kitchen", environment="kitchen", split=None).load_rgb()
    expected = np.asarray(Image.open(path).convert("RGB"))
    assert rgb.shape == (3, 4, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb, expected)
    if mode != "L":  # greyscale has lost the hue; the others keep it
        assert np.abs(rgb.astype(int) - color).max() <= 8
