"""IBVS policies: inputs, lost marker, hold rule, tracker source, registry."""

from __future__ import annotations

import warnings
from typing import Any

import cv2
import numpy as np
import pytest

from lapctl.errors import (
    ConfigurationError,
    KinematicsError,
    LapctlError,
    LapctlWarning,
    VisionError,
)
from lapctl.policies import make_policy
from lapctl.policies.base import Policy
from lapctl.policies.ibvs import DiscreteIBVSPolicy, IBVSPolicy, OracleIBVSPolicy
from lapctl.policies.ibvs.clearance import InstrumentClearanceLimit
from lapctl.policies.ibvs.feature_source import TrackerFeatureSource
from lapctl.policies.random_policy import RandomPolicy
from lapctl.vision import InstrumentEstimate

FRAME = np.zeros((128, 128, 3), np.uint8)
Q = [0.0, 0.0, 0.0, 0.05]


class _Lost:
    def reset(self) -> None:
        pass

    def read(self, observation: np.ndarray, info: Any) -> InstrumentEstimate:
        return InstrumentEstimate.not_found()


def test_make_policy_builds_the_four_policies() -> None:
    expected = {
        "random": RandomPolicy,
        "ibvs": IBVSPolicy,
        "ibvs-discrete": DiscreteIBVSPolicy,
        "ibvs-oracle": OracleIBVSPolicy,
    }
    for name, cls in expected.items():
        policy = make_policy(name)
        assert isinstance(policy, cls)
        assert isinstance(policy, Policy)
    assert make_policy("ibvs", solver="quadprog").controller.solver == "quadprog"


def test_lost_marker_behaviour() -> None:
    assert np.all(IBVSPolicy(feature_source=_Lost()).act(FRAME, {"q": Q}) == 0.0)
    assert DiscreteIBVSPolicy(n_actions=7, feature_source=_Lost()).act(FRAME, {"q": Q}) == 6
    assert DiscreteIBVSPolicy(n_actions=6, feature_source=_Lost()).act(FRAME, {"q": Q}) == 5
    oracle = OracleIBVSPolicy()
    assert np.all(oracle.act(FRAME, {"q": Q, "features": [0.0, 0.0, 0.0]}) == 0.0)


def test_discrete_hold_only_in_tracking_and_inside_tolerance() -> None:
    info = {"q": Q, "features": [0.09, -0.09, 0.17], "tolerance": [0.2, 0.2, 0.06]}
    track = make_policy(
        "ibvs-discrete", n_actions=7, feature_source=OracleIBVSPolicy().feature_source
    )
    assert track.act(FRAME, info) == 6
    recover = DiscreteIBVSPolicy(feature_source=OracleIBVSPolicy().feature_source)
    assert recover.act(FRAME, info) in range(6)
    # Just outside the box in x: move, and move the right way (marker right -> joint6-).
    info["features"] = [0.3, 0.0, 0.15]
    assert track.act(FRAME, info) == 3
    with pytest.raises(ConfigurationError):
        DiscreteIBVSPolicy(n_actions=5)


def test_inputs_are_validated() -> None:
    policy = OracleIBVSPolicy()
    good = {"q": Q, "features": [0.1, 0.0, 0.15]}
    with pytest.raises(ConfigurationError, match="uint8 RGB"):
        policy.act(np.zeros((128, 128)), good)
    with pytest.raises(ConfigurationError, match="uint8 RGB"):
        policy.act(FRAME.astype(np.float32), good)
    with pytest.raises(ConfigurationError, match="'q'"):
        policy.act(FRAME, {"features": [0.1, 0.0, 0.15]})
    with pytest.raises(ConfigurationError, match="features"):
        policy.act(FRAME, {"q": Q})
    with pytest.raises(KinematicsError):
        policy.act(FRAME, {"q": [0.0, 0.0], "features": [0.1, 0.0, 0.15]})
    with pytest.raises(ConfigurationError):
        policy.act(FRAME, [("q", Q)])
    with pytest.raises(LapctlError):
        IBVSPolicy(feature_source=object())  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError):
        OracleIBVSPolicy(feature_source=_Lost())


def test_oracle_keeps_clear_of_the_instrument() -> None:
    oracle = OracleIBVSPolicy()
    assert any(isinstance(lim, InstrumentClearanceLimit) for lim in oracle.controller.limits)
    assert not any(
        isinstance(lim, InstrumentClearanceLimit) for lim in IBVSPolicy().controller.limits
    )
    with pytest.raises(ConfigurationError):
        oracle.act(FRAME, {"q": Q, "features": [0.1, 0.0, 0.15], "world_T_instrument": np.eye(3)})


def _marker_frame(center: tuple[int, int]) -> np.ndarray:
    frame = np.full((128, 128, 3), (190, 40, 35), np.uint8)
    cv2.circle(frame, center, 9, (13, 217, 64), -1)
    return frame


def test_tracker_source_feeds_the_law_from_frames() -> None:
    policy = IBVSPolicy()  # default: the vision tracker, built on the first frame
    a = policy.act(_marker_frame((100, 64)), {"q": Q})  # marker right of centre
    assert policy.last_solution is not None
    assert policy.last_solution.error[0] > 0.3
    assert a[1] < 0  # joint6- brings it back (as for the oracle)
    policy.reset()
    policy.act(_marker_frame((30, 64)), {"q": Q})
    assert policy.last_solution is not None and policy.last_solution.error[0] < -0.3


def test_tracker_source_retries_when_the_first_frame_has_no_marker() -> None:
    calls = []

    def factory(frame: np.ndarray) -> Any:
        calls.append(1)
        raise VisionError("no marker")

    src = TrackerFeatureSource(factory)
    assert not src.read(FRAME, {}).found
    assert not src.read(FRAME, {}).found
    assert len(calls) == 2
    with pytest.raises(ConfigurationError):
        TrackerFeatureSource(factory, vmin=3)


def _disc_frame(center: tuple[int, int], color: tuple[int, int, int]) -> np.ndarray:
    frame = np.full((128, 128, 3), (190, 40, 35), np.uint8)
    cv2.circle(frame, center, 9, color, -1)
    return frame


def test_tracker_source_learns_the_colour_again_when_it_no_longer_matches() -> None:
    # first seen washed out (close to the scope's light), then dark and saturated
    pale, dark = (150, 255, 225), (10, 120, 35)
    for relearn_after, expected in (
        (3, [True, False, False, True, True]),
        (None, [True] + [False] * 4),
    ):
        src = TrackerFeatureSource(relearn_after=relearn_after)
        found = [src.read(_disc_frame((40, 64), pale), {}).found]
        found += [src.read(_disc_frame((80, 64), dark), {}).found for _ in range(4)]
        assert found == expected
    src = TrackerFeatureSource(relearn_after=3)
    src.read(_disc_frame((40, 64), pale), {})
    for _ in range(3):
        src.read(_disc_frame((80, 64), dark), {})
    est = src.read(_disc_frame((80, 64), dark), {})
    assert est.found and abs(est.features[0] - (80 - 64) / 64) < 0.05


def test_tracker_source_keeps_its_tracker_where_nothing_is_found_or_the_region_is_doubted() -> None:
    made: list[Any] = []

    class _Tracker:
        lost_frames = 0

        def update(self, frame: np.ndarray) -> InstrumentEstimate:
            self.lost_frames += 1
            return InstrumentEstimate.not_found()

    def factory(frame: np.ndarray) -> Any:
        if made and frame[0, 0, 0] == 1:
            raise VisionError("no marker")
        if made and frame[0, 0, 0] == 2:
            warnings.warn("the marker region may be wrong", LapctlWarning, stacklevel=2)
        made.append(_Tracker())
        return made[-1]

    src = TrackerFeatureSource(factory, relearn_after=2)
    src.read(FRAME, {})
    first = src._tracker
    for value in (1, 2):  # no marker found; a doubted region
        frame = FRAME.copy()
        frame[0, 0, 0] = value
        for _ in range(3):
            assert not src.read(frame, {}).found
        assert src._tracker is first
    for bad in (0, 1.5, True, "3"):
        with pytest.raises(ConfigurationError, match="relearn_after"):
            TrackerFeatureSource(relearn_after=bad)  # type: ignore[arg-type]
    from lapctl.policies.ibvs.feature_source import PairTrackerFeatureSource

    assert PairTrackerFeatureSource().relearn_after is None
    with pytest.raises(ConfigurationError, match="relearn_after is for one instrument"):
        PairTrackerFeatureSource(relearn_after=3)  # type: ignore[arg-type]


def test_a_joint_reading_no_arm_can_have_is_refused() -> None:
    from lapctl.policies.ibvs.controller import IBVSController

    ctrl = IBVSController()
    for q in ([1e308, -1e308, 0.0, 0.0], [np.nan, 0.0, 0.0, 0.0], "abcd", [0.0, 0.0, 0.0]):
        with pytest.raises(KinematicsError, match="joint reading"):
            ctrl.step(q, (0.1, 0.0, 0.15), (0.0, 0.0, 0.15))


def test_a_frame_too_small_to_track_is_refused_not_lost() -> None:
    for name in ("ibvs", "ibvs-discrete"):
        with pytest.raises(ConfigurationError, match="at least 8x8"):
            make_policy(name).act(np.zeros((0, 0, 3), np.uint8), {"q": np.zeros(4)})
