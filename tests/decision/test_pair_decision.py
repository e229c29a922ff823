"""The move decision on a pair of instruments (issue 23)."""

import numpy as np
import pytest

from lapctl.decision import MoveDecider, Thresholds, decide
from lapctl.errors import ConfigurationError
from lapctl.task import PAIR_TASK
from lapctl.vision import InstrumentEstimate

TH = Thresholds.from_task(PAIR_TASK)


def est(x, y, size=0.15):
    return InstrumentEstimate.from_features([x, y, size], 128)


def test_pair_thresholds_from_the_pair_task():
    assert (TH.T_x, TH.T_y, TH.T_l, TH.T_h) == (0.15, 0.15, 0.35, 0.65)
    assert TH.target == (0.0, 0.0, 0.5) and TH.tolerance == (0.2, 0.2, 0.2)


def test_a_centred_pair_at_its_spread_is_idle_and_settles():
    d = decide((est(-0.5, 0.0), est(0.5, 0.0)), TH, moving=False)
    assert (d.move, d.reason, d.lost) == (False, "idle", ())
    np.testing.assert_allclose(d.error, [0.0, 0.0, 0.0], atol=1e-12)
    assert decide((est(-0.5, 0.0), est(0.5, 0.0)), TH, moving=True).reason == "settled"


@pytest.mark.parametrize(
    ("left", "right", "violated", "error"),
    [
        ((-0.2, 0.0), (0.2, 0.0), ("size_low",), (0.0, 0.0, -0.3)),  # spread 0.2: too far
        ((-0.8, 0.0), (0.8, 0.0), ("size_high",), (0.0, 0.0, 0.3)),  # spread 0.8: too close
        ((-0.1, 0.0), (0.5, 0.8), ("x", "y"), (0.2, 0.4, 0.0)),  # 0.6 by 0.8 apart: spread 0.5
    ],
)
def test_pair_decisions_against_hand_computed_features(left, right, violated, error):
    d = decide((est(*left), est(*right)), TH, moving=False)
    assert d.move and d.reason == "start" and d.violated == violated
    np.testing.assert_allclose(d.error, error, atol=1e-12)


def test_a_lost_instrument_is_named_and_holds_the_arm():
    lost = InstrumentEstimate.not_found()
    for pair, names in (
        ((lost, est(0.5, 0.0)), ("left",)),
        ((est(-0.5, 0.0), lost), ("right",)),
        ((lost, lost), ("left", "right")),
    ):
        d = decide(pair, TH, moving=True)
        assert (d.move, d.reason, d.lost, d.violated) == (False, "lost", names, ())
    one = decide(lost, TH, moving=True)  # one instrument: nothing to name
    assert one.reason == "lost" and one.lost == ()


def test_move_decider_keeps_the_hysteresis_over_pairs():
    d = MoveDecider(TH)
    steps = [(0.0, 0.0), (0.2, 0.0), (0.12, 0.0), (0.05, 0.0), (0.12, 0.0)]  # midpoint x
    reasons = [d.update((est(mx - 0.5, 0.0), est(mx + 0.5, 0.0))).reason for mx, _ in steps]
    assert reasons == ["idle", "start", "continue", "settled", "idle"]


@pytest.mark.parametrize(
    "bad",
    [(est(0, 0),), (est(0, 0), est(0, 0), est(0, 0)), (est(0, 0), np.zeros(3))],
)
def test_a_malformed_pair_is_refused(bad):
    with pytest.raises(ConfigurationError, match="a pair estimate must be two InstrumentEstimates"):
        decide(bad, TH, moving=False)
