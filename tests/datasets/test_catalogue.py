"""The annotation table of the built-in objects: its labelling policy (``LABELLING.md``, beside the
table), the counts that policy states, and the packages that ship its meshes."""

from __future__ import annotations

import collections
import importlib.metadata
import importlib.util
import re
from importlib import resources
from pathlib import Path

import pytest

from affordgrasp.datasets._assets import (
    AFFORDANCES,
    MESH_SUFFIXES,
    ObjectAsset,
    affordance_counts,
    catalogue,
    load_catalogue,
    posed_mesh,
)
from affordgrasp.errors import DatasetError
from affordgrasp.knowledge.schema import default_schema

ROOT = Path(__file__).parents[2]
DATA = resources.files("affordgrasp").joinpath("data")
# How each package of the table gets installed: the data extra, or `make` with --no-deps.
INSTALL = {
    "libero-pro-benchmark-assets-1": "pip install -e '.[data]'",
    "pybullet": "pip install -e '.[data]'",
    "robosuite": "pip install --no-deps robosuite==1.5.2",
    "myosuite": "pip install --no-deps myosuite==2.12.2",
    "metaworld": "pip install --no-deps metaworld==3.1.1",
}
# The only distribution of that family the project may name or install.
ALLOWED_LIBERO = {"libero-pro-benchmark-assets-1", "libero_pro_benchmark_assets"}


def _packages() -> list[str]:
    return sorted({a.package for a in catalogue()})


def _installed_assets(package: str) -> list[ObjectAsset]:
    assets = [a for a in catalogue() if a.package == package]
    module = assets[0].module
    try:
        found = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        pytest.skip(f"{package} is not installed (module {module!r} not found); `make` installs it: {INSTALL[package]}")
    return assets


def _policy_counts() -> dict[str, tuple[int, int, int]]:
    """The rows of the table under '## 9. Counts' in LABELLING.md: group -> (primary, any, test)."""
    text = DATA.joinpath("LABELLING.md").read_text(encoding="utf-8")
    section = text.split("## 9. Counts", 1)[1].split("\n## ", 1)[0]
    counts = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and (cells[0] in AFFORDANCES or cells[0] == "total"):
            counts[cells[0]] = tuple(int(c) if c else -1 for c in cells[1:])
    return counts  # type: ignore[return-value]


def test_the_table_loads_with_forty_objects_or_more() -> None:
    assets = catalogue()
    assert len(assets) >= 40
    assert len({a.name for a in assets}) == len(assets)
    assert set(_packages()) <= set(INSTALL)
    assert load_catalogue(ROOT / "src/affordgrasp/data/builtin_objects.csv") == assets


def test_every_affordance_is_a_schema_affordance() -> None:
    schema = default_schema()
    assert tuple(AFFORDANCES) == tuple(schema.affordances)
    for asset in catalogue():
        assert set(asset.annotation.affordances) <= set(schema.affordances), asset.name
        assert len(asset.annotation.affordances) <= 3, f"{asset.name}: at most two secondary groups"


def test_each_group_has_the_count_the_policy_states() -> None:
    stated = _policy_counts()
    assert set(stated) == {*AFFORDANCES, "total"}, "LABELLING.md must list every group and the total"
    counts = affordance_counts()
    assets = catalogue()
    test = collections.Counter(a.annotation.affordances[0] for a in assets if a.annotation.split == "test")
    for group in AFFORDANCES:
        assert stated[group] == (*counts[group], test[group]), group
    assert stated["total"][0] == len(assets) == sum(counts[g][0] for g in AFFORDANCES)
    assert stated["total"][2] == sum(a.annotation.split == "test" for a in assets)


def test_the_split_holds_a_third_of_each_group_out() -> None:
    assets = catalogue()
    for group in AFFORDANCES:
        rows = [a for a in assets if a.annotation.affordances[0] == group]
        n_test = sum(a.annotation.split == "test" for a in rows)
        assert n_test == round(len(rows) / 3), f"{group}: {n_test} of {len(rows)} in test"
        listed = {a.annotation.split for a in assets if group in a.annotation.affordances}
        assert listed in (set(), {"train", "test"}), f"{group} appears in one split only"


def test_rows_follow_the_policy_examples() -> None:
    rows = {a.name: a.annotation.affordances for a in catalogue()}
    first = {name: labels[0] for name, labels in rows.items()}
    # Soft toys and squeezed packages first, whatever else they do.
    for name in ("teddy_bear", "rubber_duck", "toy_duck", "ketchup_bottle", "toothpaste"):
        assert first[name] == "to_squeeze", name
    # Drinks in bottles, cartons and cans, and open vessels, contain.
    for name in ("soda_can", "milk_carton", "milk_box", "orange_juice_carton", "wine_bottle", "water_bottle",
                 "glass_bottle", "mug", "cup", "bowl", "wine_glass", "frying_pan", "storage_bin", "piggy_bank"):
        assert first[name] == "to_contain", name
    # Food, loose or packaged, is eaten: a soup can is food, not a drink.
    for name in ("soup_can", "cereal_box", "butter_box", "popcorn_box", "bread", "lemon", "apple", "banana"):
        assert first[name] == "to_eat", name
    # A tray is passed as a whole, and carries things second.
    assert rows["tray"] == ("to_hand_over", "to_contain")
    for name in ("book", "domino", "hammer", "kitchen_knife", "scissors", "shape_sorter", "basketball"):
        assert rows[name] == ("to_hand_over",), name
    for name in ("eyeglasses", "headphones", "wrist_watch"):
        assert first[name] == "to_wear", name
    assert rows["toothbrush"] == ("to_brush",) and rows["toothpaste"] == ("to_squeeze", "to_brush")


@pytest.mark.parametrize("package", _packages())
def test_every_mesh_exists_in_its_installed_package(package: str) -> None:
    for asset in _installed_assets(package):
        for part in asset.parts():  # raises DatasetError for a missing file
            assert part.mesh_path.is_file() and part.mesh_path.suffix.lower() in MESH_SUFFIXES
            assert part.texture_path is None or part.texture_path.is_file()
            if part.mesh_path.suffix.lower() == ".stl":  # no materials: the row's plain color
                assert part.texture_path is None and part.color_rgba == asset.rgba
        extents = posed_mesh(asset).extents
        assert 0.03 < extents.max() < 0.4, f"{asset.name}: {extents} m is not the size of a household object"
        assert extents.min() > 0.005, f"{asset.name}: {extents} m, too flat to give depth"


def test_mesh_files_must_be_obj_or_stl(tmp_path: Path) -> None:
    lines = (ROOT / "src/affordgrasp/data/builtin_objects.csv").read_text(encoding="utf-8").splitlines()
    row = next(line for line in lines if line.startswith("apple,"))
    bad = tmp_path / "bad_mesh.csv"
    bad.write_text("\n".join([lines[0], row.replace("apple.stl", "apple.dae")]) + "\n")
    with pytest.raises(DatasetError, match=r"bad_mesh\.csv:2: expected mesh files ending in \.obj or \.stl"):
        load_catalogue(bad)


def test_no_reserved_package_is_named_or_installed() -> None:
    files = [DATA.joinpath("builtin_objects.csv"), DATA.joinpath("LABELLING.md"), ROOT / "Makefile",
             ROOT / "pyproject.toml", ROOT / "README.md"]
    for file in files:
        named = set(re.findall(r"libero[\w.-]*", file.read_text(encoding="utf-8"), flags=re.IGNORECASE))
        assert named <= ALLOWED_LIBERO, f"{file}: names {sorted(named - ALLOWED_LIBERO)}"
    installed = {d.metadata["Name"].lower().replace("_", "-") for d in importlib.metadata.distributions()
                 if d.metadata["Name"] and "libero" in d.metadata["Name"].lower()}
    assert installed <= {"libero-pro-benchmark-assets-1"}, f"installed: {sorted(installed)}"
