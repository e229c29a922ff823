"""The IBVS-QP rolls in an env with roll: the fourth action component, the horizon bounded."""

import numpy as np
import pytest

from lapctl.evaluation.episode import run_episode
from lapctl.kinematics import STEP_LIMITS_ROLL
from lapctl.policies import make_policy
from lapctl.task import make_env


@pytest.fixture(scope="module")
def env30():
    env = make_env("recover", "A", "continuous", 64, arm="lbr-iiwa", scope_angle_deg=30)
    yield env
    env.close()


def test_the_policy_rolls_as_the_fourth_component_and_keeps_the_horizon_bound(env30):
    pol = make_policy("ibvs", arm=env30.unwrapped.arm, step_limits=STEP_LIMITS_ROLL)
    assert pol.action_joints == (0, 1, 3, 2)
    obs, info = env30.reset(seed=1)
    pol.reset(seed=1)
    a = pol.act(obs, info)
    assert a.shape == env30.action_space.shape == (4,) and a.dtype == np.float32
    results = [run_episode(env30, pol, seed=s, task="recover") for s in range(4)]
    assert all(r.success for r in results)
    # the linearised bound overshoots 10 degrees by a fraction of a degree at most
    assert max(r.max_horizon_error_deg for r in results) <= 10.5
    assert max(r.max_rcm_error_m for r in results) < 5e-4 and not any(
        r.limit_violations for r in results
    )


def test_without_roll_the_action_keeps_three_components_and_the_oracle_keeps_the_horizon():
    assert make_policy("ibvs").action_joints == (0, 1, 3)
    names = [type(lim).__name__ for lim in make_policy("ibvs-oracle").controller.limits]
    assert names == ["JointPositionLimit", "TissueClearanceLimit", "InstrumentClearanceLimit"]
    rolling = make_policy("ibvs-oracle", step_limits=STEP_LIMITS_ROLL).controller.limits
    assert "HorizonLimit" in [type(lim).__name__ for lim in rolling]
