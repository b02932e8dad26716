"""Labelled images for attribute heads: the Washington attribute table and the three formats."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from affordgrasp.datasets._assets import catalogue
from affordgrasp.datasets.builtin import BuiltinDataset, build_builtin
from affordgrasp.datasets.labelled import FORMATS, LabelledImage, labelled_images, washington_attributes
from affordgrasp.errors import DatasetError, UnknownLabelError
from affordgrasp.knowledge.schema import builtin_schema, default_schema
from affordgrasp.perception.imagenet import MEANING_OF_AFFORDANCE
from tests.datasets.fixtures import write_mit67, write_washington

# The 51 categories of the Washington RGB-D Object data set (Lai et al. 2011).
WASHINGTON_CATEGORIES = (
    "apple", "ball", "banana", "bell_pepper", "binder", "bowl", "calculator", "camera", "cap", "cell_phone",
    "cereal_box", "coffee_mug", "comb", "dry_battery", "flashlight", "food_bag", "food_box", "food_can",
    "food_cup", "food_jar", "garlic", "glue_stick", "greens", "hand_towel", "instant_noodles", "keyboard",
    "kleenex", "lemon", "lightbulb", "lime", "marker", "mushroom", "notebook", "onion", "orange", "peach",
    "pear", "pitcher", "plate", "pliers", "potato", "rubber_eraser", "scissors", "shampoo", "soda_can",
    "sponge", "stapler", "tomato", "toothbrush", "toothpaste", "water_bottle",
)
TINY = dict(views=1, elevations_deg=(45.0,), objects=["mug", "lemon"], resolution_scale=0.25, seed=1)
TABLE = Path(__file__).parents[2] / "src/affordgrasp/data/washington_attributes.csv"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> BuiltinDataset:
    return build_builtin(tmp_path_factory.mktemp("tiny"), **TINY)


def _assert_rgb(image: LabelledImage) -> np.ndarray:
    rgb = image.load_rgb()
    assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3 and min(rgb.shape[:2]) > 0
    return rgb


# --- the Washington attribute table --------------------------------------------------------


def test_table_covers_exactly_the_51_categories_in_the_thesis_vocabulary() -> None:
    table = washington_attributes()
    assert len(WASHINGTON_CATEGORIES) == 51
    assert sorted(table) == sorted(WASHINGTON_CATEGORIES)
    schema = default_schema()
    for name, row in table.items():
        for attribute in ("shape", "texture", "category"):
            assert row[attribute] in schema.attribute(attribute).entities, name
        environments = (row["environment_1"], row["environment_2"])
        assert set(environments) <= set(schema.attribute("environment").entities)
        assert environments[0] != environments[1], name
        affordances = row["affordances"].split(";")
        assert affordances and set(affordances) <= set(schema.affordances)
        assert len(set(affordances)) == len(affordances), name
    # Every entity is taught by at least one category.
    for attribute, column in (("shape", "shape"), ("texture", "texture"), ("category", "category"),
                              ("environment", "environment_1")):
        assert {row[column] for row in table.values()} == set(schema.attribute(attribute).entities), attribute
    assert {a for row in table.values() for a in row["affordances"].split(";")} == set(schema.affordances)


def test_table_agrees_with_common_sense() -> None:
    table = washington_attributes()

    def row(name: str) -> tuple[str, ...]:
        r = table[name]
        return (r["shape"], r["texture"], r["category"], r["environment_1"], r["environment_2"], r["affordances"])

    assert row("coffee_mug") == ("cylinder", "smooth", "container", "kitchen", "office", "to_contain")
    assert row("toothbrush")[:4] == ("long", "plastic", "personal", "bathroom")
    assert row("toothbrush")[5].split(";")[0] == "to_brush"
    assert table["sponge"]["affordances"].split(";")[0] == "to_clean"
    assert table["cap"]["affordances"].split(";")[0] == "to_wear"
    assert table["hand_towel"]["texture"] == "fabric"
    assert table["hand_towel"]["affordances"].split(";")[0] == "to_clean"
    for fruit in ("apple", "banana", "lemon", "lime", "orange", "peach", "pear", "tomato"):
        assert table[fruit]["category"] == "food" and "to_eat" in table[fruit]["affordances"], fruit
    for vessel in ("bowl", "pitcher", "water_bottle", "soda_can"):
        assert table[vessel]["affordances"].split(";")[0] == "to_contain", vessel


def test_classes_in_both_tables_are_annotated_alike() -> None:
    table = washington_attributes()
    shared = {asset.name: asset.annotation for asset in catalogue() if asset.name in table}
    assert set(shared) >= {"coffee_mug", "soda_can", "lemon", "cereal_box"}
    for name, annotation in shared.items():
        row = table[name]
        assert (row["shape"], row["texture"], row["category"]) == (
            annotation.shape, annotation.texture, annotation.category), name
        assert (row["environment_1"], row["environment_2"]) == annotation.environments, name
        assert tuple(row["affordances"].split(";")) == annotation.affordances, name


def test_shipped_table_is_read_once_and_read_only() -> None:
    table = washington_attributes()
    assert washington_attributes() is table
    with pytest.raises(TypeError):
        table["apple"]["shape"] = "box"  # type: ignore[index]
    assert washington_attributes(TABLE) == table


@pytest.mark.parametrize(("edit", "match"), [
    (lambda lines: [lines[0], lines[1].replace(",round,", ",cube,", 1)], r"bad\.csv:2 \(apple\): .*'cube'"),
    (lambda lines: [lines[0], lines[2].replace("to_squeeze", "to_bounce")], r"bad\.csv:2 \(ball\): .*'to_bounce'"),
    (lambda lines: [lines[0], lines[1], lines[2].replace("livingroom", "play-room")],
     r"bad\.csv:3 \(ball\): expected two different environments"),
    (lambda lines: [lines[0], lines[1], lines[1]], r"bad\.csv:3: expected each category once, got 'apple'"),
    (lambda lines: [lines[0], lines[1] + ",extra"], r"bad\.csv:2: expected 7 fields, got more"),
    (lambda lines: [lines[0], "apple,round,smooth"], r"bad\.csv:2: expected 7 fields, got fewer"),
    (lambda lines: [lines[0].replace(",texture", ""), "apple,round,food,kitchen,livingroom,to_eat"],
     r"bad\.csv: expected columns .*got none named texture"),
    (lambda lines: [lines[0]], r"bad\.csv: expected at least one category row"),
])
def test_malformed_tables_name_the_file_and_row(tmp_path: Path, edit, match: str) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(edit(TABLE.read_text(encoding="utf-8").splitlines())) + "\n", encoding="utf-8")
    with pytest.raises(DatasetError, match=match):
        washington_attributes(bad)


def test_missing_table_is_a_dataset_error(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="absent.csv: expected a readable"):
        washington_attributes(tmp_path / "absent.csv")


# --- the three formats ---------------------------------------------------------------------


def test_builtin_views_carry_their_objects_annotation(tiny: BuiltinDataset) -> None:
    result = labelled_images("builtin", tiny.root)
    assert result.skipped == ()
    assert [i.image_path for i in result.images] == [v.rgb_path for v in tiny.views]
    for image, view in zip(result.images, tiny.views):
        a = view.annotation
        assert dict(image.labels) == {"shape": a.shape, "texture": a.texture, "category": a.category,
                                      "environment": a.environments[0],
                                      "meaning": MEANING_OF_AFFORDANCE[a.affordances[0]]}
        assert image.mask_path == view.mask_path and image.load_mask().shape == image.load_rgb().shape[:2]
        assert image.group == view.object_name and image.split == a.split
        np.testing.assert_array_equal(_assert_rgb(image), view.load_rgb())
    assert {i.group: i.split for i in result.images} == {"mug": "train", "lemon": "test"}
    assert set(result.images[0].labels) - {"meaning"} <= set(default_schema().attribute_names)
    assert set(result.images[0].labels) <= set(builtin_schema("affordgrasp").attribute_names)


def test_washington_frames_are_labelled_by_category(tmp_path: Path) -> None:
    written = write_washington(tmp_path, rng=np.random.default_rng(4), categories=("apple", "coffee_mug"),
                               instances=2, videos=(1, 4), frames=1, with_pcd=False)
    result = labelled_images("washington", tmp_path)
    assert result.skipped == ()
    assert len(result.images) == len(written) == 8
    table = washington_attributes()
    by_name = {f"{w.category}_{w.instance}_{w.video}_{w.frame}_crop.png": w for w in written}
    for image in result.images:
        w = by_name[image.image_path.name]
        row = table[w.category]
        assert dict(image.labels) == {"shape": row["shape"], "texture": row["texture"],
                                      "category": row["category"], "environment": row["environment_1"],
                                      "meaning": MEANING_OF_AFFORDANCE[row["affordances"].split(";")[0]]}
        assert image.group == f"{w.category}_{w.instance}" and image.split is None
        np.testing.assert_array_equal(_assert_rgb(image), w.rgb)
    assert {i.group for i in result.images} == {"apple_1", "apple_2", "coffee_mug_1", "coffee_mug_2"}


def test_unknown_washington_category_is_skipped_with_a_reason(tmp_path: Path) -> None:
    write_washington(tmp_path, rng=np.random.default_rng(5), categories=("teapot", "bowl"), instances=2,
                     videos=(1,), frames=2, with_pcd=False)
    (tmp_path / "rgbd-dataset" / "bowl" / "bowl_1" / "notes.txt").write_text("stray")
    result = labelled_images("washington", tmp_path / "rgbd-dataset")
    assert {i.labels["category"] for i in result.images} == {"container"}
    assert len(result.images) == 4 and {i.group for i in result.images} == {"bowl_1", "bowl_2"}
    teapot = [s for s in result.skipped if Path(s.path).name == "teapot"]
    assert len(teapot) == 1
    assert teapot[0].path == str(tmp_path / "rgbd-dataset" / "teapot")
    assert "washington_attributes.csv" in teapot[0].reason and "'teapot'" in teapot[0].reason
    assert "4 views" in teapot[0].reason
    # The reader's own skipped files are passed on.
    assert any(Path(s.path).name == "notes.txt" for s in result.skipped)


def test_mit67_keeps_the_environment_classes_and_their_split(tmp_path: Path) -> None:
    written = write_mit67(tmp_path, rng=np.random.default_rng(6))
    result = labelled_images("mit67", tmp_path)
    assert result.skipped == ()
    entries = {f"{i.image_path.parent.name}/{i.image_path.name}": i for i in result.images}
    assert set(entries) == {name for name in written.images if not name.startswith("bowling/")}
    expected_env = {"kitchen": "kitchen", "children_room": "play-room", "office": "office"}
    for entry, image in entries.items():
        assert dict(image.labels) == {"environment": expected_env[entry.split("/")[0]]}
        assert image.split == ("train" if entry in written.train else "test")
        assert image.group == entry
        assert _assert_rgb(image).shape == written.images[entry]


def test_mit67_without_split_lists_has_no_split(tmp_path: Path) -> None:
    write_mit67(tmp_path, rng=np.random.default_rng(7), classes=("bedroom",), per_class=3)
    (tmp_path / "TrainImages.txt").unlink()
    (tmp_path / "TestImages.txt").unlink()
    result = labelled_images("mit67", tmp_path)
    assert len(result.images) == 3 and {i.split for i in result.images} == {None}


def test_unknown_format_lists_the_formats(tmp_path: Path) -> None:
    with pytest.raises(UnknownLabelError, match="expected a format in builtin, washington, mit67, got 'cornell'"):
        labelled_images("cornell", tmp_path)
    assert FORMATS == ("builtin", "washington", "mit67")


def test_reader_errors_pass_through(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="Images/"):
        labelled_images("mit67", tmp_path)
    with pytest.raises(DatasetError, match="built-in data set"):
        labelled_images("builtin", tmp_path)


def test_records_are_frozen_with_read_only_labels(tmp_path: Path) -> None:
    image = LabelledImage(tmp_path / "x.png", {"shape": "box"}, "x", None)
    with pytest.raises(AttributeError):
        image.group = "y"  # type: ignore[misc]
    with pytest.raises(TypeError):
        image.labels["shape"] = "round"  # type: ignore[index]
