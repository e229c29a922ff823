"""The gated controller: the decision gates the inner policy, which gets the gate's estimate."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from lapctl.errors import ConfigurationError
from lapctl.policies.base import EstimatePolicy
from lapctl.policies.gated import GatedController
from lapctl.policies.ibvs import DiscreteIBVSPolicy
from lapctl.policies.ibvs.feature_source import OracleFeatureSource
from lapctl.task import HOLD_ACTION
from lapctl.vision import InstrumentEstimate

FRAME = np.zeros((128, 128, 3), np.uint8)
Q = [0.0, 0.0, 0.0, 0.05]


class _NeverRead:
    """A feature source that fails the test when read."""

    def reset(self) -> None:
        pass

    def read(self, observation: np.ndarray, info: Any) -> InstrumentEstimate:
        raise AssertionError("the inner policy read its own feature source")


class _Recorder:
    """A policy without act_on: it acts on the frame."""

    def __init__(self) -> None:
        self.calls = 0

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, observation: np.ndarray, info: Any) -> int:
        self.calls += 1
        return 2


def test_the_inner_ibvs_policy_acts_on_the_gates_estimate() -> None:
    inner = DiscreteIBVSPolicy(n_actions=7, feature_source=_NeverRead())
    assert isinstance(inner, EstimatePolicy)
    gate = GatedController(inner, feature_source=OracleFeatureSource())
    gate.reset(seed=0)
    info = {"q": Q, "features": [0.3, 0.0, 0.15]}  # beyond T_x: the gate moves
    action = gate.act(FRAME, info)
    assert gate.last_decision is not None and gate.last_decision.reason == "start"
    reference = DiscreteIBVSPolicy(n_actions=7, feature_source=OracleFeatureSource())
    assert action == reference.act(FRAME, info) == 3  # marker right of centre: joint6-
    # inside the thresholds after a stop: hold, and the inner policy is not asked
    gate.reset()
    assert gate.act(FRAME, {"q": Q, "features": [0.12, 0.0, 0.15]}) == HOLD_ACTION


def test_a_lost_estimate_holds() -> None:
    gate = GatedController(DiscreteIBVSPolicy(n_actions=7, feature_source=_NeverRead()),
                           feature_source=OracleFeatureSource())  # fmt: skip
    assert gate.act(FRAME, {"q": Q, "features": [np.inf, 0.0, 0.15]}) == HOLD_ACTION
    assert gate.last_decision is not None and gate.last_decision.reason == "lost"


def test_a_policy_without_act_on_acts_on_the_frame() -> None:
    inner = _Recorder()
    gate = GatedController(inner, feature_source=OracleFeatureSource(), hold_action="zeros")
    assert gate.act(FRAME, {"q": Q, "features": [0.5, 0.0, 0.15]}) == 2 and inner.calls == 1
    held = gate.act(FRAME, {"q": Q, "features": [0.0, 0.0, 0.15]})
    assert np.array_equal(held, np.zeros(3, np.float32)) and inner.calls == 1


def test_bad_arguments() -> None:
    with pytest.raises(ConfigurationError):
        GatedController(object())  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError):
        GatedController(_Recorder(), hold_action=1.5)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError):
        GatedController(_Recorder(), feature_source=object())  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="InstrumentEstimate"):
        DiscreteIBVSPolicy().act_on((True, [0.1, 0.0, 0.15]), FRAME, {"q": Q})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "frame",
    [np.zeros((4, 128, 3), np.uint8), np.zeros((128, 128), np.uint8), FRAME.astype(float)],
)
def test_a_frame_the_tracker_cannot_read_is_refused_not_held_on(frame: np.ndarray) -> None:
    # before, the tracker's VisionError read as "lost", and the controller held
    gated = GatedController(DiscreteIBVSPolicy(n_actions=7))
    with pytest.raises(ConfigurationError, match="observation must"):
        gated.act(frame, {"q": Q})
