"""The pair's interaction matrix (midpoint and spread) against finite differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from lapctl.errors import ConfigurationError
from lapctl.kinematics import CameraIntrinsics
from lapctl.policies.ibvs.interaction import MARKER_DIAMETER_M, MIN_SPREAD, PairInteraction

CAM = CameraIntrinsics(128, 128)


def marker_features(p_cam: np.ndarray) -> np.ndarray:
    """(x, y, size) of a disc centred at p_cam (optical frame), by projection."""
    uv = CAM.project(p_cam[None, :])[0]
    x, y = CAM.pixels_to_features(uv)
    return np.array([x, y, CAM.fx * MARKER_DIAMETER_M / (CAM.width * p_cam[2])])


def pair_of(pl: np.ndarray, pr: np.ndarray) -> np.ndarray:
    """(m_x, m_y, spread) of two projected markers, computed from the pixels."""
    a, b = marker_features(pl), marker_features(pr)
    return np.array([*(0.5 * (a[:2] + b[:2])), 0.5 * np.linalg.norm(a[:2] - b[:2])])


def _points(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    pl = np.array([*rng.uniform(-0.03, 0.0, 2), rng.uniform(0.04, 0.1)])
    pr = np.array([*rng.uniform(0.0, 0.03, 2), rng.uniform(0.04, 0.1)])
    return pl, pr


@pytest.mark.parametrize("seed", range(6))
def test_pair_interaction_matches_finite_differences_of_a_projected_pair(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pi = PairInteraction(CAM)
    pl, pr = _points(rng)
    fl, fr = marker_features(pl), marker_features(pr)
    s0 = pair_of(pl, pr)
    np.testing.assert_allclose(PairInteraction.features(fl, fr), s0, atol=1e-12)
    L = pi.pair_matrix(fl, fr)
    L_log = pi.log_pair_matrix(fl, fr)
    h = 1e-6
    for k in range(6):
        twist = np.zeros(6)
        twist[k] = h
        c_T_c1 = pin.exp6(pin.Motion(twist[:3], twist[3:])).homogeneous
        moved = [np.linalg.solve(c_T_c1, np.append(p, 1.0))[:3] for p in (pl, pr)]
        s1 = pair_of(*moved)
        np.testing.assert_allclose(L[:, k], (s1 - s0) / h, rtol=1e-4, atol=1e-4)
        d_log = (np.log(s1[2]) - np.log(s0[2])) / h
        np.testing.assert_allclose(L_log[2, k], d_log, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(L_log[:2], L[:2])


def test_midpoint_rows_are_the_mean_of_the_point_rows() -> None:
    pi = PairInteraction(CAM)
    fl, fr = [-0.4, 0.1, 0.12], [0.3, -0.2, 0.2]
    mean = 0.5 * (pi.point.matrix(fl)[:2] + pi.point.matrix(fr)[:2])
    np.testing.assert_allclose(pi.pair_matrix(fl, fr)[:2], mean, atol=0.0)


def test_bound_pair_serves_the_controller_and_refuses_another() -> None:
    pi = PairInteraction(CAM)
    with pytest.raises(ConfigurationError, match="bind"):
        pi.matrix_unchecked(0.0, 0.0, 0.5)
    fl, fr = [-0.5, 0.0, 0.15], [0.5, 0.0, 0.15]
    f = pi.bind(fl, fr)
    np.testing.assert_allclose(f, [0.0, 0.0, 0.5])
    np.testing.assert_allclose(pi.matrix_unchecked(*f), pi.log_pair_matrix(fl, fr))
    np.testing.assert_allclose(pi.matrix(f), pi.log_pair_matrix(fl, fr))
    f1 = pi.bind_one(fl)  # one marker: its own (x, y, log size) rows
    np.testing.assert_allclose(pi.matrix(f1), pi.point.matrix(fl))
    with pytest.raises(ConfigurationError, match="bound"):
        pi.matrix_unchecked(0.1, 0.0, 0.5)
    # coincident markers: spread floored, no zoom row (the spread has no direction)
    f = pi.bind([0.2, 0.1, 0.15], [0.2, 0.1, 0.15])
    assert f[2] == MIN_SPREAD
    assert not pi.matrix_unchecked(*f)[2].any()


def test_pair_interaction_rejects_bad_features() -> None:
    pi = PairInteraction(CAM)
    with pytest.raises(ConfigurationError):
        pi.pair_matrix([0.0, 0.0, 0.0], [0.1, 0.0, 0.15])  # size 0: no depth
    with pytest.raises(ConfigurationError):
        pi.pair_matrix([0.0, np.nan, 0.1], [0.1, 0.0, 0.15])
