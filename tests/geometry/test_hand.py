"""Hand profiles: the packaged JSON data, and the checks on a user's file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from affordgrasp.errors import InputError
from affordgrasp.geometry.hand import available_hands, load_hand

ICUB = load_hand("icub")


def test_builtin_profiles_load_and_name_their_sources() -> None:
    assert {"icub", "franka_hand"} <= set(available_hands())
    for name in available_hands():
        hand = load_hand(name)
        assert hand.name == name
        assert hand.source.strip()
        assert 0 <= hand.min_opening_m < hand.max_opening_m
        assert 0 < hand.grasp_depth_m <= hand.finger_depth_m
        assert hand.semi_axes_m.shape == (3,) and hand.exponents.shape == (2,)
    assert load_hand().name == "icub"
    assert "iCub" in ICUB.source and "Metta" in ICUB.source
    assert set(ICUB.estimated) <= {"min_opening_m", "max_opening_m", "finger_depth_m", "grasp_depth_m"}


def test_unknown_profile_lists_the_available_ones() -> None:
    with pytest.raises(InputError) as error:
        load_hand("shadow_hand")
    assert "shadow_hand" in str(error.value)
    for name in available_hands():
        assert name in str(error.value)


def valid_profile() -> dict:
    return {
        "name": "test_gripper",
        "semi_axes_m": [0.04, 0.01, 0.02],
        "exponents": [0.5, 0.5],
        "min_opening_m": 0.0,
        "max_opening_m": 0.1,
        "finger_depth_m": 0.06,
        "grasp_depth_m": 0.05,
        "source": "test",
    }


def test_profiles_load_from_a_path(tmp_path: Path) -> None:
    path = tmp_path / "gripper.json"
    path.write_text(json.dumps(valid_profile()))
    assert load_hand(path).name == "test_gripper"
    assert load_hand(str(path)).max_opening_m == 0.1


def test_malformed_json_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text('{"name": "x",')
    with pytest.raises(InputError, match="not valid JSON") as error:
        load_hand(path)
    assert str(path) in str(error.value)
    path.write_text("[1, 2]")
    with pytest.raises(InputError, match="expected a JSON object"):
        load_hand(path)


def test_missing_file_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found") as error:
        load_hand(tmp_path / "nope.json")
    assert "nope.json" in str(error.value)


@pytest.mark.parametrize("key", list(valid_profile()))
def test_missing_key_names_the_file_and_key(tmp_path: Path, key: str) -> None:
    data = valid_profile()
    del data[key]
    path = tmp_path / "hand.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=f"missing key '{key}'") as error:
        load_hand(path)
    assert str(path) in str(error.value)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("semi_axes_m", [0.1, 0.1]),
        ("semi_axes_m", "large"),
        ("semi_axes_m", [0.1, 0.0, 0.1]),
        ("exponents", [3.0, 1.0]),
        ("exponents", [1.0, None]),
        ("min_opening_m", -0.01),
        ("max_opening_m", 0.0),
        ("max_opening_m", True),
        ("min_opening_m", 0.2),
        ("grasp_depth_m", 0.07),
        ("finger_depth_m", "6 cm"),
        ("name", ""),
        ("source", 3),
        ("estimated", ["wingspan_m"]),
        ("description", ["not", "text"]),
    ],
)
def test_invalid_values_name_the_file_and_key(tmp_path: Path, key: str, value) -> None:
    data = valid_profile() | {key: value}
    path = tmp_path / "hand.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=key) as error:
        load_hand(path)
    assert str(path) in str(error.value)
