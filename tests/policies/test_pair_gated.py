"""The gated IBVS on two instruments: the pair task's thresholds, and who acts when one is lost."""

from __future__ import annotations

import numpy as np

from lapctl.decision import Thresholds
from lapctl.policies import make_policy
from lapctl.policies.ibvs.feature_source import PairOracleFeatureSource
from lapctl.policies.ibvs.pair_policy import PairDiscreteIBVSPolicy
from lapctl.task import HOLD_ACTION, PAIR_TASK

FRAME = np.zeros((128, 128, 3), np.uint8)
NAN = [np.nan] * 3


def _info(left, right):
    return {
        "q": [0.0, 0.0, 0.0, 0.05],
        "target_features": PAIR_TASK.target.tolist(),
        "tolerance": PAIR_TASK.tolerance.tolist(),
        "instruments": ({"features": left}, {"features": right}),
    }


def _gate():
    return make_policy("ibvs-gated", instruments=2, feature_source=PairOracleFeatureSource())


def test_the_pair_gate_uses_the_pair_tasks_thresholds():
    gate = _gate()
    assert isinstance(gate.policy, PairDiscreteIBVSPolicy) and gate.policy.n_actions == 7
    th = Thresholds.from_task(PAIR_TASK)
    assert gate.decider._thresholds == th  # noqa: SLF001 - what the gate decides with
    # the spread 0.5 +- 0.05 inside the pair's band: idle, hold
    assert gate.act(FRAME, _info([-0.5, 0.0, 0.15], [0.45, 0.05, 0.15])) == HOLD_ACTION
    assert gate.last_decision.reason == "idle"
    # the spread 0.2: well below T_l of the pair: the inner policy moves in (joint8+)
    action = gate.act(FRAME, _info([-0.2, 0.0, 0.15], [0.2, 0.0, 0.15]))
    assert gate.last_decision.reason == "start" and action == 4


def test_one_lost_lets_the_fallback_act_and_both_lost_holds():
    gate = _gate()
    inner = PairDiscreteIBVSPolicy(n_actions=7, feature_source=PairOracleFeatureSource())
    info = _info([0.6, 0.1, 0.15], NAN)
    action = gate.act(FRAME, info)
    assert gate.last_decision.reason == "lost" and gate.last_decision.lost == ("right",)
    assert action == inner.act(FRAME, info) != HOLD_ACTION
    assert gate.act(FRAME, _info(NAN, NAN)) == HOLD_ACTION


def test_a_focused_gate_decides_on_that_instrument_with_the_papers_thresholds():
    import pytest

    from lapctl.errors import ConfigurationError

    gate = make_policy(
        "ibvs-gated", instruments=2, focus="left", feature_source=PairOracleFeatureSource()
    )
    assert gate.focus == "left" and gate.decider._thresholds == Thresholds()  # noqa: SLF001
    info = {**_info([0.02, 0.0, 0.15], [0.6, 0.0, 0.15]), "focus": "left"}
    info["target_features"], info["tolerance"] = [0.0, 0.0, 0.15], [0.2, 0.2, 0.2]
    assert gate.act(FRAME, info) == HOLD_ACTION  # the left centred: hold (the pair's spread 0.29)
    info["instruments"] = ({"features": [0.6, 0.3, 0.15]}, {"features": [0.9, 0.3, 0.15]})
    assert gate.act(FRAME, info) != HOLD_ACTION and gate.last_decision.reason == "start"
    # the focused one lost and the other seen: the inner fallback looks for it
    info["instruments"] = ({"features": NAN}, {"features": [0.5, 0.0, 0.15]})
    assert gate.act(FRAME, info) != HOLD_ACTION
    with pytest.raises(ConfigurationError, match="decides for focus 'left'; the env's focus is"):
        gate.act(FRAME, {**info, "focus": "right"})
    with pytest.raises(ConfigurationError, match="focus='left' chooses between two instruments"):
        make_policy("ibvs-gated", focus="left")


def test_a_plain_consistency_gate_checks_each_instrument_of_a_pair() -> None:
    import pytest

    from lapctl.errors import ConfigurationError
    from lapctl.policies import make_policy
    from lapctl.policies.gated import GatedController
    from lapctl.policies.ibvs.feature_source import (
        ConsistencyGate,
        PairConsistencyGate,
        PairTrackerFeatureSource,
    )

    still = ConsistencyGate(lambda q_ref, f, q: f)
    pair = make_policy("ibvs-discrete", instruments=2, n_actions=7)
    gated = GatedController(pair, feature_source=PairTrackerFeatureSource(), consistency_gate=still)
    assert isinstance(gated.consistency_gate, PairConsistencyGate)
    one = make_policy("ibvs-discrete", n_actions=7)
    with pytest.raises(ConfigurationError, match="checks two instruments"):
        GatedController(one, consistency_gate=PairConsistencyGate(still))
