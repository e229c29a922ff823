"""Two instruments in scenario D: the pair's consistency gate rejects a hidden marker's fragment."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from lapctl.errors import ConfigurationError
from lapctl.policies import make_policy
from lapctl.policies.ibvs.controller import IBVSController
from lapctl.policies.ibvs.feature_source import (
    ConsistencyGate,
    PairConsistencyGate,
    PairOracleFeatureSource,
    predict_features,
)
from lapctl.policies.ibvs.pair_policy import PairIBVSPolicy
from lapctl.task import HOLD_ACTION
from lapctl.vision import InstrumentEstimate, PairEstimate

FRAME = np.zeros((128, 128, 3), np.uint8)
Q = np.array([0.0, 0.0, 0.0, 0.05])
LEFT, RIGHT = (-0.4, 0.05, 0.15), (0.4, -0.05, 0.15)


def _est(f: Any) -> InstrumentEstimate:
    return InstrumentEstimate.not_found() if f is None else InstrumentEstimate.from_features(f, 128)


def _pair(left: Any, right: Any) -> PairEstimate:
    return PairEstimate(_est(left), _est(right))


def _d_info(q: Any = Q) -> dict[str, Any]:
    """Scenario D's frames carry the endoscope's calibration: the default gate applies there."""
    return {"q": np.asarray(q, dtype=float).tolist(), "appearance": {}}


class _Scripted:
    """A pair feature source that plays a list of (left, right) features (``None``: lost)."""

    def __init__(self, script: list[tuple[Any, Any]]) -> None:
        self.script = script
        self.i = 0

    def reset(self) -> None:
        self.i = 0

    def read(self, observation: np.ndarray, info: Any) -> PairEstimate:
        pair = _pair(*self.script[self.i])
        self.i += 1
        return pair


def _moved_and_seen() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scope in by 8 mm and panned: where the two still markers are seen from there."""
    law = IBVSController()
    q1 = Q + [0.01, -0.01, 0.0, 0.008]
    left = predict_features(law.arm, law.interaction, Q, LEFT, q1)
    right = predict_features(law.arm, law.interaction, Q, RIGHT, q1)
    return q1, left, right


def test_each_instrument_is_checked_against_its_own_motion() -> None:
    gate = PairConsistencyGate.for_controller(IBVSController())
    assert gate.check(_pair(LEFT, RIGHT), Q).found  # the first reading is the reference
    q1, left, right = _moved_and_seen()
    # the camera moved: the markers where its motion puts them are accepted ...
    assert gate.check(_pair(left, right), q1).found and gate.rejected == ()
    # ... a left marker half hidden by the clutter instrument (its fragment: a third
    # smaller, centre off by 0.05) is rejected, and the right one still accepted
    fragment = (left[0] + 0.05, left[1], left[2] * 0.67)
    checked = gate.check(_pair(fragment, right), q1)
    assert checked.lost == ("left",) and checked.right.found and gate.rejected == ("left",)
    # the stale reading (the markers where they were before the camera moved) is rejected too
    assert gate.check(_pair(LEFT, RIGHT), q1).lost == ("left", "right")
    # the left's reference did not move with its fragment: the whole marker is accepted again
    assert gate.check(_pair(left, right), q1).found
    # the left's gate and the right's are two gates with one prediction and parameters
    g_left, g_right = gate.gates
    assert g_left is not g_right and g_left.center_gate == g_right.center_gate


def test_the_pair_policy_gates_scenario_d_and_holds_on_a_rejection() -> None:
    q1, left, right = _moved_and_seen()
    fragment = (left[0] + 0.05, left[1], left[2] * 0.67)
    script = [(LEFT, RIGHT), (fragment, right)]
    policy = PairIBVSPolicy(feature_source=_Scripted(script))
    assert isinstance(policy.consistency_gate, PairConsistencyGate)
    assert policy.consistency_gate.endoscope_only  # "auto": scenario D's frames only
    policy.act(FRAME, _d_info())
    a = policy.act(FRAME, _d_info(q1))
    assert policy.last_estimate.lost == ("left",)  # rejected: read as lost ...
    assert not a.any() and policy.last_solution is None  # ... and held, not the fallback
    # a marker the tracker lost (not rejected) takes the fallback: re-centre the other, zoom out
    twin = PairIBVSPolicy(feature_source=_Scripted([(None, right)]), consistency_gate=False)
    assert twin.act(FRAME, _d_info(q1))[2] < 0
    # with a focus only the focused marker's rejection holds; the other's reads as lost
    focus = PairIBVSPolicy(feature_source=_Scripted(script))
    focus.act(FRAME, {**_d_info(), "focus": "right"})
    served = focus.act(FRAME, {**_d_info(q1), "focus": "right"})
    assert focus.last_estimate.lost == ("left",) and served.any()
    single = PairIBVSPolicy(feature_source=_Scripted([(None, right)]), consistency_gate=False)
    np.testing.assert_array_equal(served, single.act(FRAME, {**_d_info(q1), "focus": "right"}))
    # scenarios A to C (no calibration in info): the default gate does not apply
    policy.reset()
    policy.act(FRAME, {"q": Q.tolist()})
    policy.act(FRAME, {"q": q1.tolist()})
    assert policy.last_estimate.found
    # with the gate off the fragment is served as the pair
    off = PairIBVSPolicy(feature_source=_Scripted(script), consistency_gate=False)
    off.act(FRAME, _d_info())
    off.act(FRAME, _d_info(q1))
    assert off.consistency_gate is None and off.last_estimate.found


def test_the_gate_options_of_the_pair_policies() -> None:
    single = ConsistencyGate(lambda q_ref, f, q: f, center_gate=0.1)
    policy = make_policy("ibvs-discrete", instruments=2, consistency_gate=single)
    gate = policy.consistency_gate
    assert isinstance(gate, PairConsistencyGate) and gate.gates[0] is single
    assert gate.gates[1].center_gate == 0.1 and not gate.endoscope_only
    pair = PairConsistencyGate(single)
    assert make_policy("ibvs", instruments=2, consistency_gate=pair).consistency_gate is pair
    assert make_policy("ibvs", instruments=2, consistency_gate=True).consistency_gate.applies({})
    # ground truth needs no validation
    assert make_policy("ibvs-oracle", instruments=2).consistency_gate is None
    src = PairOracleFeatureSource()
    assert make_policy("ibvs", instruments=2, feature_source=src).consistency_gate is None
    with pytest.raises(ConfigurationError, match="consistency_gate must be 'auto', True, False"):
        make_policy("ibvs", instruments=2, consistency_gate="yes")
    with pytest.raises(ConfigurationError, match="must be a ConsistencyGate, got PairConsistency"):
        make_policy("ibvs", consistency_gate=pair)  # one instrument
    with pytest.raises(ConfigurationError, match="gate must be a ConsistencyGate"):
        PairConsistencyGate(None)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="must be a PairEstimate"):
        pair.check(_est(LEFT), Q)  # type: ignore[arg-type]


def test_the_gated_pair_controller_checks_with_a_fresh_copy() -> None:
    q1, left, right = _moved_and_seen()
    fragment = (left[0] + 0.05, left[1], left[2] * 0.67)
    gated = make_policy(
        "ibvs-gated", instruments=2, feature_source=_Scripted([(LEFT, RIGHT), (fragment, right)])
    )
    gate = gated.consistency_gate
    assert isinstance(gate, PairConsistencyGate) and gate is not gated.policy.consistency_gate
    gated.act(FRAME, _d_info())
    gated.act(FRAME, _d_info(q1))
    # by default a rejected reading is bridged by the gate's prediction (test_pair_gated.py)
    assert gated.predict_frames > 0 and gated.last_estimate.lost == ()
    held = make_policy(
        "ibvs-gated", instruments=2, feature_source=_Scripted([(LEFT, RIGHT), (fragment, right)])
    )
    held.predict_frames = 0  # the rule without the bridge: hold at once
    held.act(FRAME, _d_info())
    action = held.act(FRAME, _d_info(q1))
    assert held.last_estimate.lost == ("left",) and held.last_decision.lost == ("left",)
    assert action == HOLD_ACTION  # rejected: hidden, not lost; the fallback does not act
    lost = make_policy("ibvs-gated", instruments=2, feature_source=_Scripted([(None, right)]))
    assert lost.act(FRAME, _d_info(q1)) != HOLD_ACTION  # lost: the inner fallback acts


def test_a_near_marker_gets_a_motion_allowance_in_proportion_to_its_size() -> None:
    still = ConsistencyGate(lambda q_ref, f, q: np.asarray(f, dtype=float))
    near = ConsistencyGate(lambda q_ref, f, q: np.asarray(f, dtype=float), nominal_size=0.15)
    for gate in (still, near):
        gate.check(_est((0.6, 0.0, 0.25)), Q)  # a marker nearer than the paper's (size 0.25)
    moved = _est((0.7, 0.0, 0.25 * 1.1))  # 0.1 and 10 % in a frame: its speed at that depth
    assert not still.check(moved, Q).found and near.check(moved, Q).found
    # at the nominal size and below, the gate is the unscaled one
    small = ConsistencyGate(lambda q_ref, f, q: np.asarray(f, dtype=float), nominal_size=0.15)
    small.check(_est((0.0, 0.0, 0.12)), Q)
    assert not small.check(_est((0.1, 0.0, 0.12)), Q).found
    assert near.fresh().nominal_size == 0.15 and still.nominal_size is None
    # the pair's default gates scale; one instrument's do not (its behaviour is unchanged)
    pair_gate = make_policy("ibvs", instruments=2).consistency_gate
    assert all(g.nominal_size == 0.15 for g in pair_gate.gates)
    assert make_policy("ibvs").consistency_gate.nominal_size is None
    with pytest.raises(ConfigurationError, match="nominal_size must be a finite number > 0"):
        ConsistencyGate(lambda q_ref, f, q: f, nominal_size=0.0)
