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


def test_the_gates_prediction_is_the_last_accepted_reading_at_its_own_speed() -> None:
    from lapctl.policies.ibvs.feature_source import ConsistencyGate
    from lapctl.vision.estimate import InstrumentEstimate

    def est(x, size=0.15):
        return InstrumentEstimate.from_features([x, 0.1, size], 128)

    gate = ConsistencyGate(lambda q_ref, f, q: f)  # a still camera
    q = np.zeros(4)
    assert gate.prediction(q) is None  # nothing accepted yet
    gate.check(est(0.40), q)
    assert np.allclose(gate.prediction(q), [0.40, 0.1, 0.15])  # one reading: no speed yet
    gate.check(InstrumentEstimate.not_found(), q)  # a frame without it: the speed is per frame
    gate.check(est(0.46), q)
    assert np.allclose(gate.prediction(q), [0.46, 0.1, 0.15])
    assert not gate.check(est(0.5, size=0.05), q).found and gate.rejected  # a fragment
    assert np.allclose(gate.prediction(q), [0.49, 0.1, 0.15])  # 0.46 + 1 frame at 0.03
    gate.check(InstrumentEstimate.not_found(), q)
    assert np.allclose(gate.prediction(q), [0.52, 0.1, 0.15])
    gate.reset()
    assert gate.prediction(q) is None


class _Scripted:
    """A pair source that plays a script of (left, right) features (None: not found)."""

    def __init__(self, script):
        self.script, self.i = list(script), 0

    def reset(self):
        self.i = 0

    def read(self, observation, info):
        from lapctl.vision.estimate import InstrumentEstimate
        from lapctl.vision.pair_estimate import PairEstimate

        row = self.script[self.i]
        self.i += 1
        return PairEstimate(
            *(
                InstrumentEstimate.not_found()
                if f is None
                else InstrumentEstimate.from_features(f, 128)
                for f in row
            )
        )


def _bridging_gate(script, predict_frames):
    from lapctl.policies.gated import GatedController
    from lapctl.policies.ibvs.feature_source import (
        ConsistencyGate,
        PairConsistencyGate,
        PairTrackerFeatureSource,
    )

    class Source(_Scripted, PairTrackerFeatureSource):  # a pair source, by its type
        pass

    still = PairConsistencyGate(ConsistencyGate(lambda q_ref, f, q: f))
    inner = PairDiscreteIBVSPolicy(n_actions=7, feature_source=PairOracleFeatureSource())
    return GatedController(
        inner,
        thresholds=Thresholds.from_task(PAIR_TASK),
        feature_source=Source(script),
        consistency_gate=still,
        predict_frames=predict_frames,
    )


def test_a_rejected_reading_is_servoed_on_the_prediction_for_a_bounded_number_of_frames():
    import pytest

    from lapctl.errors import ConfigurationError

    left = [-0.50, 0.0, 0.15]
    # the right instrument drifts out at 0.08 a frame; then only fragments of it are read
    script = [(left, [0.50, 0.0, 0.15]), (left, [0.58, 0.0, 0.15])]
    script += [(left, [0.6, 0.0, 0.04])] * 6
    info = _info(left, [0.4, 0.0, 0.15])  # the oracle's features: not read by this gate
    gate = _bridging_gate(script, predict_frames=4)
    gate.reset()
    seen, actions = [], []
    for _ in script:
        actions.append(gate.act(FRAME, info))
        right = gate.last_estimate.right
        seen.append(round(float(right.features[0]), 3) if right.found else None)
    # four frames on the prediction (0.58 + 0.08 n), then the gate holds: hidden, not lost
    assert seen == [0.5, 0.58, 0.66, 0.74, 0.82, 0.9, None, None]
    assert gate.last_decision.reason == "lost" and actions[-2:] == [HOLD_ACTION] * 2
    # meanwhile the predicted midpoint leaves the pair's band: the inner policy acts
    assert actions[:4] == [HOLD_ACTION] * 4 and HOLD_ACTION not in actions[4:6]
    held = _bridging_gate(script, predict_frames=0)  # the former rule: hold at once
    held.reset()
    assert [held.act(FRAME, info) for _ in script] == [HOLD_ACTION] * 8
    assert held.last_estimate.right.found is False
    with pytest.raises(ConfigurationError, match="predict_frames must be an integer >= 0"):
        _bridging_gate(script, predict_frames=-1)


def test_a_run_of_agreeing_rejected_readings_re_acquires_the_marker() -> None:
    import pytest

    from lapctl.errors import ConfigurationError
    from lapctl.policies.ibvs.feature_source import ConsistencyGate
    from lapctl.vision.estimate import InstrumentEstimate

    def est(x, size):
        return InstrumentEstimate.from_features([x, 0.0, size], 128)

    q = np.zeros(4)
    off = ConsistencyGate(lambda q_ref, f, q: f)  # a still camera; never re-acquires
    on = off.fresh(reacquire_frames=3)
    assert (off.reacquire_frames, on.reacquire_frames, on.center_gate) == (0, 3, off.center_gate)
    for gate in (off, on):
        gate.check(est(0.30, 0.10), q)  # a fragment became the reference
    # the whole marker, read correctly and steadily: about 0.5 larger in log size
    whole = [est(0.30 + 0.01 * n, 0.165) for n in range(5)]
    assert [off.check(e, q).found for e in whole] == [False] * 5
    assert [on.check(e, q).found for e in whole] == [False, False, True, True, True]
    on.check(InstrumentEstimate.not_found(), q)
    assert np.allclose(on.prediction(q), [0.35, 0.0, 0.165])  # 0.34 + its own 0.01 a frame
    # a frame without it breaks a run: it starts again
    again = ConsistencyGate(lambda q_ref, f, q: f, reacquire_frames=2)
    again.check(est(0.30, 0.10), q)
    seen = [again.check(e, q).found for e in (whole[0], InstrumentEstimate.not_found(), whole[1])]
    assert seen == [False, False, False] and again.check(whole[2], q).found
    with pytest.raises(ConfigurationError, match="reacquire_frames must be an integer >= 0"):
        ConsistencyGate(lambda q_ref, f, q: f, reacquire_frames=-1)
    with pytest.raises(ConfigurationError, match="unknown gate parameter"):
        off.fresh(gain=2)


def test_the_pair_gated_controllers_own_gate_re_acquires_and_the_ibvs_ones_do_not():
    gated = make_policy("ibvs-gated", instruments=2)
    assert [g.reacquire_frames for g in gated.consistency_gate.gates] == [3, 3]
    assert [g.reacquire_frames for g in gated.policy.consistency_gate.gates] == [0, 0]
    assert make_policy("ibvs", instruments=2).consistency_gate.gates[0].reacquire_frames == 0
    one = make_policy("ibvs-gated")  # one instrument: its gate as before
    assert one.consistency_gate.reacquire_frames == 0
