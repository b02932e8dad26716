"""Stage 1, units: metres, millimetres and centimetres told apart by extent, implausible units refused."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tests.preprocess.scenes import object_on_table

from affordgrasp.errors import UnitsError
from affordgrasp.preprocess import PreprocessOptions, preprocess


def test_millimetres_detected_and_scaled():
    scene = object_on_table(np.random.default_rng(8), density_per_m2=100_000.0)
    metres = preprocess(scene.points_m, rng=np.random.default_rng(1))
    millimetres = preprocess(scene.points_m * 1000.0, rng=np.random.default_rng(1))
    assert millimetres.units_scale == 0.001
    assert "millimetres" in millimetres.steps[1].detail
    assert metres.units_scale == 1.0
    np.testing.assert_allclose(millimetres.support_plane.normal, metres.support_plane.normal, atol=1e-6)
    assert abs(millimetres.support_plane.offset_m - metres.support_plane.offset_m) < 1e-6
    options = PreprocessOptions(units="mm")
    explicit = preprocess(scene.points_m * 1000.0, options=options, rng=np.random.default_rng(1))
    assert explicit.units_scale == 0.001


@settings(max_examples=40, deadline=None)
@given(extent_m=st.floats(0.011, 1.5), unit=st.sampled_from(["m", "mm"]), seed=st.integers(0, 2**16))
def test_auto_units_tell_metres_from_millimetres_for_household_objects(extent_m, unit, seed):
    rng = np.random.default_rng(seed)
    points = rng.uniform(0.0, extent_m, size=(400, 3)) / {"m": 1.0, "mm": 0.001}[unit]
    options = PreprocessOptions(remove_plane=False, remove_outliers=False)
    result = preprocess(points, options=options, rng=rng)
    assert result.units_scale == {"m": 1.0, "mm": 0.001}[unit]
    assert np.ptp(result.points_m, axis=0).max() == pytest.approx(extent_m, rel=0.05)


def test_centimetres_detected_when_neither_metres_nor_millimetres_fit():
    points = np.random.default_rng(0).uniform(0.0, 6.0, size=(500, 3))  # 6 units: a 6 cm object
    result = preprocess(points, options=PreprocessOptions(remove_plane=False), rng=np.random.default_rng(0))
    assert result.units_scale == 0.01


def test_millimetres_given_as_metres_raise_units_error():
    points = np.random.default_rng(0).uniform(0.0, 300.0, size=(500, 3))
    pattern = r"cloud spans 29\d units.*looks like millimetres: pass units='mm' or 'auto'"
    with pytest.raises(UnitsError, match=pattern):
        preprocess(points, options=PreprocessOptions(units="m"), rng=np.random.default_rng(0))
    with pytest.raises(UnitsError, match="looks like metres"):
        preprocess(points / 1000.0, options=PreprocessOptions(units="mm"), rng=np.random.default_rng(0))
    with pytest.raises(UnitsError, match="pass units explicitly"):
        preprocess(points * 1e4, rng=np.random.default_rng(0))
