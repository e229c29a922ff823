"""DiscreteIBVSPolicy's safety_margin: a move predicted to leave the shrunk failure box is passed over."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.errors import ConfigurationError
from lapctl.evaluation.controllers import scope_model
from lapctl.evaluation.episode import policy_seed
from lapctl.kinematics.actions import action_delta
from lapctl.policies import make_policy
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.demos import DEMO_SAFETY_MARGIN, make_demonstrator
from lapctl.policies.ibvs import DiscreteIBVSPolicy
from lapctl.policies.ibvs.feature_source import OracleFeatureSource
from lapctl.task import TaskSpec, make_env

FRAME = np.zeros((128, 128, 3), np.uint8)
Q = [0.0, 0.0, 0.0, 0.05]


def _policy(margin: object = None, n_actions: int = 6) -> DiscreteIBVSPolicy:
    return DiscreteIBVSPolicy(
        n_actions=n_actions, feature_source=OracleFeatureSource(), safety_margin=margin
    )


def _predicted(policy: DiscreteIBVSPolicy, action: int) -> np.ndarray:
    sol = policy.last_solution
    assert sol is not None
    e = sol.error + sol.task_jacobian @ action_delta(action)
    return np.array([e[0], e[1], 0.15 * np.exp(e[2])])


def test_a_large_marker_near_the_border_zooms_out_instead_of_rotating() -> None:
    info = {"q": Q, "features": [0.85, 0.0, 0.23]}
    nearest, safe = _policy(), _policy(DEMO_SAFETY_MARGIN)
    a_nearest, a_safe = nearest.act(FRAME, info), safe.act(FRAME, info)
    assert a_nearest == 3  # joint6-: the rotation towards the centre
    assert a_safe == 5  # joint8-: retract
    # the rotation's predicted size stays above the shrunk bound (0.25 - 0.03); the retraction's is below it
    assert _predicted(nearest, 3)[2] > 0.22
    assert _predicted(safe, 5)[2] < 0.22


def test_away_from_the_failure_border_the_rule_is_the_nearest_one() -> None:
    rng = np.random.default_rng(3)
    nearest, safe = _policy(n_actions=7), _policy(DEMO_SAFETY_MARGIN, n_actions=7)
    same = 0
    for _ in range(60):
        f = [*rng.uniform(-0.6, 0.6, 2), rng.uniform(0.09, 0.19)]
        info = {"q": Q, "features": f, "tolerance": [0.2, 0.2, 0.06]}
        a = nearest.act(FRAME, info)
        if all(
            not TaskSpec(max_error=(1.6, 1.6, 0.14)).out_of_bounds(_predicted(nearest, b))
            for b in range(6)
        ):
            assert safe.act(FRAME, info) == a
            same += 1
    assert same > 30


def test_when_no_move_keeps_the_margin_the_nearest_is_taken() -> None:
    info = {"q": Q, "features": [0.88, 0.88, 0.245]}
    tight = _policy((0.79, 0.069))  # just inside the allowed room: nothing keeps it
    assert tight.act(FRAME, info) == _policy().act(FRAME, info)


@pytest.mark.parametrize(
    "margin",
    [(-0.01, 0.0), (0.8, 0.0), (0.1, 0.07), (np.nan, 0.0), (0.1,), (0.1, 0.01, 0.0), "wide"],
)
def test_bad_margins_are_refused(margin: object) -> None:
    with pytest.raises(ConfigurationError, match="safety_margin"):
        _policy(margin)


def test_the_pair_refuses_it() -> None:
    with pytest.raises(ConfigurationError, match="one instrument's rule"):
        make_policy("ibvs-discrete", instruments=2, safety_margin=(0.1, 0.03))


def test_the_demonstrator_has_it_and_bench_does_not() -> None:
    assert make_demonstrator(DQNConfig()).safety_margin.tolist() == list(DEMO_SAFETY_MARGIN)
    assert make_policy("ibvs-discrete").safety_margin is None


def test_scenario_d_start_the_nearest_rule_loses_in_one_step() -> None:
    # A D recovery start (seed 4150443841 of `lapctl eval --scenarios D --episodes 200 --seed 777`)
    # with the marker large near the border: the rotation takes its size past 0.25.
    seed = 4150443841
    outcomes = []
    for margin in (None, DEMO_SAFETY_MARGIN):
        env = make_env("recover", "D", "discrete", 128, "-")
        policy = make_policy(
            "ibvs-discrete",
            feature_source=OracleFeatureSource(),
            safety_margin=margin,
            **scope_model(0.0),
        )
        policy.reset(seed=policy_seed(seed))
        obs, info = env.reset(seed=seed)
        steps, done = 0, False
        while not done:
            obs, reward, term, trunc, info = env.step(policy.act(obs, info))
            steps, done = steps + 1, term or trunc
        env.close()
        outcomes.append((steps, bool(term and reward > 0), info["features"][2]))
    (n0, ok0, size0), (n1, ok1, _) = outcomes
    assert (n0, ok0) == (1, False) and size0 >= 0.25
    assert ok1 and n1 > 1
