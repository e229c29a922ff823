"""The pair task's vocabulary (lapctl.task): pair features, PAIR_TASK, the rules' helpers."""

import numpy as np
import pytest

from lapctl.errors import ConfigurationError
from lapctl.task import (
    FOCUSES,
    INSTRUMENT_NAMES,
    PAIR_TASK,
    PAIR_TRAJECTORIES,
    TRAJECTORIES,
    TaskSpec,
    markers_in_box,
    pair_features,
)


@pytest.mark.parametrize(
    ("left", "right", "expected"),
    [
        ((-0.5, 0.0, 0.15), (0.5, 0.0, 0.15), (0.0, 0.0, 0.5)),
        ((0.2, -0.4, 0.1), (0.2, 0.4, 0.3), (0.2, 0.0, 0.4)),  # sizes play no part
        ((0.1, 0.2), (0.4, 0.6), (0.25, 0.4, 0.25)),  # a 3-4-5 triangle: distance 0.5
        ((0.3, 0.3, 0.2), (0.3, 0.3, 0.2), (0.3, 0.3, 0.0)),  # one on the other
    ],
)
def test_pair_features_by_hand(left, right, expected):
    f = pair_features(left, right)
    assert f.shape == (3,)
    np.testing.assert_allclose(f, expected, atol=1e-15)
    np.testing.assert_allclose(pair_features(right, left), expected, atol=1e-15)  # symmetric


def test_non_finite_pair_features_are_out_of_bounds_and_short_inputs_refused():
    f = pair_features((np.nan, 0.0, 0.1), (0.5, 0.0, 0.15))
    assert not np.isfinite(f).all() and PAIR_TASK.out_of_bounds(f)
    with pytest.raises(ConfigurationError, match=r"f_right must be \(x, y\) or"):
        pair_features((0.0, 0.0), (1.0,))


def test_pair_task_boxes_and_rules():
    np.testing.assert_array_equal(PAIR_TASK.target, (0.0, 0.0, 0.5))
    np.testing.assert_array_equal(PAIR_TASK.tolerance, (0.2, 0.2, 0.2))
    np.testing.assert_array_equal(PAIR_TASK.max_error, (1.8, 1.8, 0.9))
    assert PAIR_TASK.in_tolerance([0.1, -0.1, 0.6]) and not PAIR_TASK.in_tolerance([0.0, 0.0, 0.61])
    assert PAIR_TASK.out_of_bounds([0.0, 0.0, 0.04]) and not PAIR_TASK.out_of_bounds([0, 0, 0.06])
    assert markers_in_box([[-0.9, 0.9, 0.1], [0.9, -0.9, 0.1]])
    assert not markers_in_box([[-0.5, 0.0], [0.5, 0.91]])
    assert not markers_in_box([[np.inf, 0.0], [0.5, 0.0]])
    assert markers_in_box([[0.5, 0.0]], TaskSpec(max_error=np.array([1.2, 1.2, 0.2])))
    assert not markers_in_box([[0.61, 0.0]], TaskSpec(max_error=np.array([1.2, 1.2, 0.2])))


def test_names_and_trajectories():
    assert INSTRUMENT_NAMES == ("left", "right") and FOCUSES == ("midpoint", "left", "right")
    assert PAIR_TRAJECTORIES == (*TRAJECTORIES, "bimanual") and "bimanual" not in TRAJECTORIES
