import numpy as np
import pytest

from lapctl.decision import MoveDecider, Thresholds, decide
from lapctl.errors import ConfigurationError
from lapctl.vision import InstrumentEstimate

TH = Thresholds()


def est(x: float = 0.0, y: float = 0.0, s: float = 0.15) -> InstrumentEstimate:
    return InstrumentEstimate(True, np.zeros(2), s * 128, features=np.array([x, y, s]))


def test_inside_tolerance_idle_and_settled() -> None:
    assert decide(est(), TH, moving=False).reason == "idle"
    d = decide(est(), TH, moving=True)
    assert (d.move, d.reason, d.violated) == (False, "settled", ())


@pytest.mark.parametrize(
    ("features", "violated"),
    [
        ((0.2, 0.0, 0.15), ("x",)),
        ((-0.2, 0.0, 0.15), ("x",)),
        ((0.0, 0.3, 0.15), ("y",)),
        ((0.0, 0.0, 0.1), ("size_low",)),
        ((0.0, 0.0, 0.2), ("size_high",)),
        ((0.5, -0.5, 0.3), ("x", "y", "size_high")),
    ],
)
def test_start_reports_the_crossed_thresholds(features, violated) -> None:
    d = decide(est(*features), TH, moving=False)
    assert d.move and d.reason == "start" and d.violated == violated
    np.testing.assert_allclose(d.error, np.array(features) - (0, 0, 0.15))


def test_exact_threshold_does_not_start_and_just_beyond_does() -> None:
    for feats in (
        (TH.T_x, 0, 0.15),
        (-TH.T_x, 0, 0.15),
        (0, TH.T_y, 0.15),
        (0, 0, TH.T_l),
        (0, 0, TH.T_h),
    ):
        assert decide(est(*feats), TH, moving=False).reason == "idle", feats
    eps = 1e-9
    for feats in (
        (TH.T_x + eps, 0, 0.15),
        (0, -TH.T_y - eps, 0.15),
        (0, 0, TH.T_l - eps),
        (0, 0, TH.T_h + eps),
    ):
        assert decide(est(*feats), TH, moving=False).reason == "start", feats


def test_exact_tolerance_border_stops_and_just_beyond_continues() -> None:
    hx, hy, hs = TH.half_tolerance
    s0 = TH.size_target
    for feats in ((hx, 0, s0), (0, -hy, s0), (0, 0, s0 - hs), (0, 0, s0 + hs), (hx, hy, s0 + hs)):
        assert decide(est(*feats), TH, moving=True).reason == "settled", feats
    eps = 1e-9
    for feats, bound in (
        ((hx + eps, 0, s0), "x"),
        ((0, hy + eps, s0), "y"),
        ((0, 0, s0 - hs - eps), "size_low"),
        ((0, 0, s0 + hs + eps), "size_high"),
    ):
        d = decide(est(*feats), TH, moving=True)
        assert d.reason == "continue" and d.violated == (bound,)


def test_hysteresis_band() -> None:
    # between the tolerance border (0.1) and the threshold (0.15): the decision depends on the state
    e = est(0.12)
    assert not decide(e, TH, moving=False).move
    assert decide(e, TH, moving=True).move


def test_lost_estimate_holds_never_raises() -> None:
    for moving in (False, True):
        d = decide(InstrumentEstimate.not_found(), TH, moving)
        assert (d.move, d.reason, d.violated) == (False, "lost", ())
        assert d.error.tolist() == [0.0, 0.0, 0.0]


def test_targets_are_respected() -> None:
    th = Thresholds(x_target=0.5, y_target=-0.2)
    assert decide(est(0.5, -0.2), th, moving=False).reason == "idle"
    assert decide(est(0.0, -0.2), th, moving=False).violated == ("x",)


def test_bad_arguments() -> None:
    with pytest.raises(ConfigurationError):
        decide(est(), "thresholds", False)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError):
        decide(est(), TH, moving="yes")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError):
        decide(object(), TH, False)  # type: ignore[arg-type]

    class Bad:
        found = True
        features = np.array([np.nan, 0.0, 0.1])

    with pytest.raises(ConfigurationError):
        decide(Bad(), TH, False)


def test_decider_keeps_state_and_lost_resets_it() -> None:
    d = MoveDecider()
    seq = [
        est(0.12),
        est(0.2),
        est(0.12),
        InstrumentEstimate.not_found(),
        est(0.12),
        est(0.16),
        est(0.1),
    ]
    reasons = [d.update(e).reason for e in seq]
    assert reasons == ["idle", "start", "continue", "lost", "idle", "start", "settled"]
    assert not d.moving
    d.update(est(0.3))
    assert d.moving
    d.reset()
    assert not d.moving
    with pytest.raises(ConfigurationError):
        MoveDecider("x")  # type: ignore[arg-type]


def test_decision_is_immutable() -> None:
    d = decide(est(0.3), TH, False)
    with pytest.raises(ValueError):
        d.error[0] = 1.0
