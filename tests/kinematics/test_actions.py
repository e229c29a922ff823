import numpy as np
import pytest

from lapctl.errors import ActionError, JointLimitError
from lapctl.kinematics import (
    DISCRETE_ACTIONS,
    STEP_LIMITS,
    LaparoscopeArm,
    action_delta,
    apply_action,
)


@pytest.fixture(scope="module")
def arm():
    return LaparoscopeArm()


def test_six_paper_actions():
    assert len(DISCRETE_ACTIONS) == 6
    deltas = np.array([action_delta(a) for a in range(6)])
    np.testing.assert_allclose(np.abs(deltas).max(axis=0), STEP_LIMITS)
    np.testing.assert_allclose(deltas.sum(axis=0), 0.0)  # each + has its -
    assert deltas[0, 0] == pytest.approx(np.deg2rad(2.0))
    assert deltas[4, 3] == pytest.approx(0.010)
    assert np.all(deltas[:, 2] == 0.0)  # roll held


def test_apply_clips_at_limits(arm):
    q = arm.home()
    q[3] = arm.lower[3] + 0.003
    q2 = apply_action(arm, q, 5)
    assert q2[3] == pytest.approx(arm.lower[3])
    assert arm.within_limits(q2)
    q3 = apply_action(arm, arm.home(), 2)
    assert q3[1] == pytest.approx(np.deg2rad(2.0))


@pytest.mark.parametrize("bad", [-1, 6, 2.0, True, "1", None])
def test_bad_action(arm, bad):
    with pytest.raises(ActionError):
        apply_action(arm, arm.home(), bad)


def test_apply_requires_q_inside_limits(arm):
    q = arm.home()
    q[0] = 2.0
    with pytest.raises(JointLimitError):
        apply_action(arm, q, 0)
