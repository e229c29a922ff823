import math

import pytest

from lapctl.decision import DEFAULT_BAND, DEFAULT_TOLERANCE, Thresholds
from lapctl.errors import ConfigurationError

FAILURE = (1.8, 1.8, 0.2)  # the env's failure box, full widths


def test_defaults_are_from_tolerance_with_the_default_band() -> None:
    th = Thresholds()
    ref = Thresholds.from_tolerance()
    for name in ("T_l", "T_h", "T_x", "T_y"):
        assert getattr(th, name) == pytest.approx(getattr(ref, name), abs=1e-12)
    assert th.tolerance == DEFAULT_TOLERANCE and DEFAULT_BAND == 1.5
    assert th.target == (0.0, 0.0, 0.15)


def test_defaults_lie_between_tolerance_and_failure_borders() -> None:
    th = Thresholds()
    hx, hy, hs = th.half_tolerance
    assert hx < th.T_x < FAILURE[0] / 2
    assert hy < th.T_y < FAILURE[1] / 2
    assert th.size_target - FAILURE[2] / 2 < th.T_l < th.size_target - hs
    assert th.size_target + hs < th.T_h < th.size_target + FAILURE[2] / 2


@pytest.mark.parametrize(
    "kwargs",
    [
        {"T_x": 0.05},  # inside the tolerance half-width 0.1: no hysteresis
        {"T_y": 0.0999},
        {"T_l": 0.13},
        {"T_h": 0.17},
        {"T_l": 0.2},
        {"T_l": -0.1},
        {"T_x": math.nan},
        {"T_h": math.inf},
        {"T_x": "a"},
        {"tolerance": (0.1, 0.1)},
        {"tolerance": (0.1, -0.1, 0.06)},
        {"tolerance": 3},
    ],
)
def test_invalid_thresholds(kwargs: dict) -> None:
    with pytest.raises(ConfigurationError):
        Thresholds(**kwargs)


def test_threshold_equal_to_tolerance_border_is_allowed() -> None:
    th = Thresholds.from_tolerance((0.2, 0.2, 0.06), band=1.0)
    assert th.T_x == pytest.approx(0.1)


def test_from_tolerance_validation() -> None:
    with pytest.raises(ConfigurationError):
        Thresholds.from_tolerance(band=0.9)
    with pytest.raises(ConfigurationError):
        Thresholds.from_tolerance((0.1, 0.1))  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError):
        Thresholds.from_tolerance(size_target=0.01)  # T_l would be negative


def test_thresholds_are_frozen() -> None:
    th = Thresholds()
    with pytest.raises(AttributeError):
        th.T_x = 0.3  # type: ignore[misc]


def test_defaults_are_derived_from_the_task_spec_and_keep_their_values() -> None:
    from lapctl.task import TaskSpec

    th = Thresholds()
    # the values the decision used before they were derived from the task spec, exactly
    assert (th.T_l, th.T_h, th.T_x, th.T_y) == (0.105, 0.195, 0.15, 0.15)
    assert th.target == (0.0, 0.0, 0.15) and th.tolerance == (0.2, 0.2, 0.06)
    spec = TaskSpec()
    assert th == Thresholds.from_task(spec)
    assert th.target == tuple(spec.target.tolist())
    assert th.tolerance == tuple(spec.tolerance.tolist())
    wider = Thresholds.from_task(TaskSpec(tolerance=(0.4, 0.2, 0.08)), band=2.0)
    assert (wider.T_x, wider.T_y, wider.T_l, wider.T_h) == (0.4, 0.2, 0.07, 0.23)
    with pytest.raises(ConfigurationError):
        Thresholds.from_task((0.2, 0.2, 0.06))  # type: ignore[arg-type]


def test_band_one_puts_the_thresholds_on_the_border() -> None:
    th = Thresholds.from_tolerance((0.2, 0.2, 0.04), band=1.0)
    assert (th.T_x, th.T_l, th.T_h) == (0.1, 0.13, 0.17)


@pytest.mark.parametrize(
    "kwargs",
    [  # each was read as a number: "0.2" as 0.2, True as 1.0, a dict's keys as widths
        {"T_x": "0.2"},
        {"T_x": True},
        {"tolerance": ("0.2", 0.2, 0.06)},
        {"tolerance": {0.2: 1, 0.3: 2, 0.06: 3}},
        {"tolerance": {0.2, 0.3, 0.06}},
    ],
)
def test_thresholds_take_numbers_only(kwargs: dict) -> None:
    with pytest.raises(ConfigurationError):
        Thresholds(**kwargs)
    with pytest.raises(ConfigurationError):
        Thresholds.from_tolerance(band="2")
    import numpy as np

    assert Thresholds(T_x=np.float64(0.2)).T_x == 0.2
