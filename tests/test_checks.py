"""The shared argument checks: vectors, unit vectors, random generators and point arrays."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from affordgrasp._checks import as_points, as_unit_vector, as_vector, check_rng
from affordgrasp.errors import DegenerateCloudError, InputError

FINITE = st.floats(allow_nan=False, allow_infinity=False)
NON_FINITE = st.sampled_from([np.nan, np.inf, -np.inf])


def vectors(size: int) -> st.SearchStrategy[np.ndarray]:
    """(size,) float64 arrays of any finite values, subnormal and huge ones included."""
    return hnp.arrays(np.float64, size, elements=FINITE)


@given(st.integers(1, 12).flatmap(vectors))
def test_a_finite_vector_comes_back_equal_and_new(vector: np.ndarray) -> None:
    checked = as_vector(vector, "v", size=len(vector))
    assert checked.dtype == np.float64 and checked.shape == vector.shape
    np.testing.assert_array_equal(checked, vector)
    assert not np.shares_memory(checked, vector)


@given(st.integers(1, 12).flatmap(vectors), st.data())
def test_a_non_finite_entry_raises(vector: np.ndarray, data: st.DataObject) -> None:
    vector[data.draw(st.integers(0, len(vector) - 1))] = data.draw(NON_FINITE)
    with pytest.raises(InputError, match=f"expected v as {len(vector)} finite numbers, got "):
        as_vector(vector, "v", size=len(vector))
    with pytest.raises(InputError, match="expected v as"):
        as_unit_vector(vector, "v", size=len(vector))


@given(st.integers(0, 6), st.integers(1, 6))
def test_the_wrong_size_raises(size: int, expected: int) -> None:
    assume(size != expected)
    with pytest.raises(InputError, match=rf"expected v as {expected} finite numbers, got shape \({size},\)"):
        as_vector(np.ones(size), "v", size=expected)
    with pytest.raises(InputError, match=rf"got shape \({size},\)"):
        as_unit_vector(np.ones(size), "v", size=expected)


def test_a_row_is_a_vector_only_when_raveled() -> None:
    row = [[1.0, 2.0, 3.0]]
    np.testing.assert_array_equal(as_vector(row, "v", ravel=True), [1.0, 2.0, 3.0])
    with pytest.raises(InputError, match=r"got shape \(1, 3\)"):
        as_vector(row, "v")
    with pytest.raises(InputError, match="expected v as 3 finite numbers, got 'up'"):
        as_vector("up", "v")


@given(st.integers(1, 6).flatmap(vectors))
def test_a_unit_vector_has_norm_one_and_the_same_direction(vector: np.ndarray) -> None:
    assume(np.any(vector))
    unit = as_unit_vector(vector, "v", size=len(vector))
    assert np.linalg.norm(unit) == pytest.approx(1.0, abs=1e-12)
    # Compared on the vector scaled to a largest entry of 1, so huge and subnormal ones count too.
    scaled = vector / np.max(np.abs(vector))
    np.testing.assert_allclose(unit * np.linalg.norm(scaled), scaled, rtol=0, atol=1e-12)


@given(vectors(3))
def test_normalising_twice_changes_nothing_more(vector: np.ndarray) -> None:
    assume(np.any(vector))
    unit = as_unit_vector(vector, "v")
    np.testing.assert_allclose(as_unit_vector(unit, "v"), unit, rtol=0, atol=1e-15)


@pytest.mark.parametrize("size", [1, 2, 3, 7])
def test_the_zero_vector_raises(size: int) -> None:
    with pytest.raises(InputError, match="expected up as a non-zero vector, got "):
        as_unit_vector(np.zeros(size), "up", size=size)
    with pytest.raises(InputError, match="non-zero"):
        as_unit_vector(-np.zeros(size), "up", size=size)


@pytest.mark.parametrize("rng", [None, 0, np.random.RandomState(0), np.random.default_rng(0).bit_generator])
def test_only_a_generator_is_an_rng(rng) -> None:
    with pytest.raises(InputError, match=f"expected seed as a numpy.random.Generator, got {type(rng).__name__}"):
        check_rng(rng, "seed")
    check_rng(np.random.default_rng(0))


@given(hnp.arrays(np.float64, st.tuples(st.integers(1, 20), st.just(3)), elements=FINITE))
def test_finite_points_come_back_equal(points: np.ndarray) -> None:
    np.testing.assert_array_equal(as_points(points, min_points=1, finite=True), points)


@given(hnp.arrays(np.float64, st.tuples(st.integers(1, 20), st.just(3)), elements=FINITE), st.data())
def test_non_finite_points_raise_when_refused(points: np.ndarray, data: st.DataObject) -> None:
    row = data.draw(st.integers(0, len(points) - 1))
    points[row, data.draw(st.integers(0, 2))] = data.draw(NON_FINITE)
    with pytest.raises(InputError, match=f"expected centroids to be finite, got 1 of {len(points)} points with NaN"):
        as_points(points, min_points=1, name="centroids", finite=True)
    assert not np.all(np.isfinite(as_points(points, min_points=1)))  # kept unless refused


def test_empty_points_are_none_only_when_allowed() -> None:
    for empty in ([], np.empty((0, 3)), np.empty((0, 2))):
        assert as_points(empty, min_points=0).shape == (0, 3)
    with pytest.raises(DegenerateCloudError, match="expected at least 4 points, got 0"):
        as_points([], min_points=4)
    with pytest.raises(InputError, match=r"expected observed points as an \(n, 3\) array, got shape \(2, 2\)"):
        as_points(np.zeros((2, 2)), min_points=0, name="observed points")
    with pytest.raises(InputError, match="expected numeric observed points, got dtype <U1"):
        as_points([["a", "b", "c"]], min_points=0, name="observed points")
