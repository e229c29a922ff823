"""The shared argument checks of lapctl._validation: check_int and finite's bounds."""

import numpy as np
import pytest

from lapctl._validation import check_int, finite
from lapctl.errors import ConfigurationError, KinematicsError, VisionError


def test_check_int_takes_python_and_numpy_integers_and_returns_a_python_int() -> None:
    for value in (3, np.int64(3), np.int32(3), np.uint8(3)):
        out = check_int(value, "n", 0)
        assert out == 3 and type(out) is int
    assert check_int(2**64 - 1, "n", 0) == 2**64 - 1  # no fixed-width ceiling


@pytest.mark.parametrize(
    "value", [True, False, np.bool_(True), 3.0, np.float64(3.0), 2.5, "3", None]
)
def test_check_int_refuses_bools_floats_and_the_rest(value: object) -> None:
    with pytest.raises(ConfigurationError) as info:
        check_int(value, "n", 0)
    assert str(info.value) == f"n must be an integer >= 0, got {value!r}"


def test_check_int_bounds_are_inclusive_and_messages_exact() -> None:
    assert check_int(1, "n", 1, 8) == 1 and check_int(8, "n", 1, 8) == 8
    assert check_int(1, "n", 1) == 1
    for value in (0, 9):
        with pytest.raises(ConfigurationError) as info:
            check_int(value, "n", 1, 8)
        assert str(info.value) == f"n must be an integer in [1, 8], got {value}"
    with pytest.raises(ConfigurationError) as info:
        check_int(np.int64(-1), "count", 0)
    assert str(info.value) == f"count must be an integer >= 0, got {np.int64(-1)!r}"


@pytest.mark.parametrize("error", [KinematicsError, VisionError])
def test_check_int_raises_the_error_class_it_is_given(error: type[Exception]) -> None:
    with pytest.raises(error, match=r"^m must be an integer >= 1, got 0$") as info:
        check_int(0, "m", 1, error=error)
    assert type(info.value) is error
    with pytest.raises(error):
        check_int(True, "m", 0, error=error)


def test_finite_high_bound_and_its_messages() -> None:
    assert finite(1, "p", 0.0, high=1.0) == 1.0 and finite(0.0, "p", 0.0, high=1.0) == 0.0
    cases = [
        ({"low": 0.0, "high": 1.0}, 1.5, "p must be a finite number in [0, 1], got 1.5"),
        (
            {"low": 0.0, "high": 1.0, "strict": True},
            0.0,
            "p must be a finite number in (0, 1], got 0.0",
        ),
        ({"high": 2.0}, 3.0, "p must be a finite number <= 2, got 3.0"),
        ({"low": 0.0, "high": 1.0}, float("nan"), "p must be a finite number in [0, 1], got nan"),
        ({"low": 0.0}, -1, "p must be a finite number >= 0, got -1"),  # unchanged
        ({}, float("inf"), "p must be finite, got inf"),  # unchanged
    ]
    for kwargs, value, message in cases:
        with pytest.raises(ConfigurationError) as info:
            finite(value, "p", **kwargs)
        assert str(info.value) == message


def test_finite_numbers_only_refuses_what_float_would_take() -> None:
    assert finite("0.5", "p") == 0.5 and finite(True, "p") == 1.0  # the lenient default
    for value in ("0.5", True, None, [0.5]):
        with pytest.raises(ConfigurationError) as info:
            finite(value, "p", numbers_only=True)
        assert str(info.value) == f"p must be a number, got {value!r}"
    out = finite(np.float32(0.5), "p", 0.0, high=1.0, numbers_only=True)
    assert out == 0.5 and type(out) is float
    assert type(finite(np.int64(1), "p", numbers_only=True)) is float


def test_finite_refuses_an_integer_beyond_any_float() -> None:
    with pytest.raises(
        ConfigurationError, match="w must be a finite number, got an integer of 401 digits"
    ):
        finite(10**400, "w")


def test_as_real_array_refuses_complex_and_boolean_arrays():
    from lapctl._validation import as_finite_vector, as_real_array

    assert as_real_array(np.array([1, 2], np.int16), "v").dtype == np.float64
    for bad in (np.array([0.1 + 1j, 0.0, 0.0]), np.array([True, False, True]), [1j, 0, 0]):
        with pytest.raises(ConfigurationError, match="must be real numbers"):
            as_real_array(bad, "v")
        with pytest.raises(ConfigurationError, match="must be real numbers"):
            as_finite_vector(bad, 3, "v")  # was [0.1, 0, 0] / [1, 0, 1]
    with pytest.raises(ConfigurationError, match="v must be numeric, got list"):
        as_finite_vector([None, "a", 0], 3, "v")
    # a truth value among numbers (numpy casts the list to floats or ints), and strings, which
    # numpy would parse: each is refused, not read as 1.0 or 0.5
    for bad in ([True, 0.0, 0.05], (0, 1, False), [[0.0, True]], [1, True]):
        with pytest.raises(ConfigurationError, match="truth value in a list"):
            as_real_array(bad, "v")
    for bad in (["0.5", "1"], "0.5", [object(), 1.0], np.array(["1"], dtype=object)):
        with pytest.raises(ConfigurationError, match="v must be numeric"):
            as_real_array(bad, "v")
    assert np.isnan(as_real_array([None, 1.0], "v")[0])  # for the finiteness check to refuse
    assert as_real_array(np.array(2.0), "v") == 2.0 and as_real_array([np.int8(1)], "v") == [1]
