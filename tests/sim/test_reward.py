import numpy as np
import pytest

from lapctl.errors import ConfigurationError
from lapctl.sim import TaskSpec, recover_reward, shaped_reward


def test_exact_boundaries():
    spec = TaskSpec()
    t, m = spec.tolerance, spec.max_error
    for i in range(3):
        f = spec.target.copy()
        f[i] += t[i] / 2  # on the tolerance border: success
        assert recover_reward(f, spec) == (3.0, True, False)
        f[i] = spec.target[i] + t[i] / 2 + 1e-9
        out = recover_reward(f, spec)
        assert not out.success and not out.failure and out.reward == pytest.approx(0.0, abs=1e-6)
        f[i] = spec.target[i] + m[i] / 2  # on the failure border: not yet failure
        out = recover_reward(f, spec)
        assert not out.failure and out.reward == pytest.approx(-spec.weights[i])
        f[i] = spec.target[i] + m[i] / 2 + 1e-9
        assert recover_reward(f, spec) == (-3.0, False, True)


def test_shaped_reward_is_monotone_and_bounded():
    spec = TaskSpec()
    xs = np.linspace(0.1, 0.9, 50)
    r = [shaped_reward([x, 0.0, 0.15], spec) for x in xs]
    assert np.all(np.diff(r) < 0)
    corner = spec.target + spec.max_error / 2
    assert shaped_reward(corner, spec) == pytest.approx(-spec.weights.sum())


def test_nan_features_fail():
    assert recover_reward([np.nan, 0, 0.15], TaskSpec()).failure


@pytest.mark.parametrize(
    "kwargs",
    [
        {"tolerance": (0.2, 0.2)},
        {"tolerance": (0.0, 0.2, 0.06)},
        {"max_error": (0.1, 1.8, 0.2)},
        {"weights": (-1, 1, 1)},
        {"target": (0, 0, np.nan)},
        {"max_error": (1.8, 1.8, 0.5)},
    ],
)
def test_bad_task_spec(kwargs):
    with pytest.raises(ConfigurationError):
        TaskSpec(**kwargs)


def test_pair_rules_need_both_in_view_for_success_and_fail_on_a_marker_out():
    from lapctl.task import PAIR_TASK

    inside, between = [0.05, 0.0, 0.55], [0.3, 0.0, 0.5]
    assert recover_reward(inside, PAIR_TASK) == (3.0, True, False)
    out = recover_reward(inside, PAIR_TASK, in_view=False)  # in tolerance, one marker hidden
    assert not out.success and not out.failure and out.reward <= 0.0
    assert recover_reward(inside, PAIR_TASK, in_box=False) == (-3.0, False, True)
    assert recover_reward(between, PAIR_TASK, in_box=False) == (-3.0, False, True)
    assert recover_reward(between, PAIR_TASK) == recover_reward(between, PAIR_TASK, in_view=False)
