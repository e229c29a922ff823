"""run_episode on other arms and scopes: the horizon, the physical joints, a DQN refused."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from lapctl.errors import ConfigurationError
from lapctl.evaluation.cells import Cell
from lapctl.evaluation.episode import EpisodeResult, run_episode
from lapctl.evaluation.report import markdown_table
from lapctl.evaluation.summary import summarise
from lapctl.task import make_env


class _Rolls:
    """roll+ three times, then roll- (the 0 degree scope's horizon: -5, -10, -15, -10 ...)."""

    def __init__(self) -> None:
        self.t = 0
        self.arm_qs: list[np.ndarray] = []

    def reset(self, seed: int | None = None) -> None:
        self.t = 0

    def act(self, observation: np.ndarray, info: Any) -> int:
        self.arm_qs.append(np.asarray(info["arm_q"]).copy())
        self.t += 1
        return 6 if self.t <= 3 else 7


def test_max_horizon_error_and_summary() -> None:
    env = make_env("recover", scenario="A", image_size=64, max_steps=5, roll=True)
    try:
        r = run_episode(env, _Rolls(), seed=0, task="recover")
    finally:
        env.close()
    assert r.max_horizon_error_deg == pytest.approx(15.0, abs=1e-3)
    cell = summarise(Cell("rolls", "recover", "A", "-"), [r], 64)
    assert cell.max_horizon_error_deg == pytest.approx(15.0, abs=1e-3)
    assert "| 15.0 |" in markdown_table([cell])
    old = EpisodeResult(**{**r.to_dict(), "trace_xy": (), "max_horizon_error_deg": None})
    assert (
        summarise(Cell("r", "recover", "A", "-"), [old], 64).to_dict()["max_horizon_error_deg"]
        is None
    )


def test_limit_violations_read_the_physical_joints() -> None:
    env = make_env("recover", scenario="A", image_size=64, max_steps=3, arm="lbr-iiwa", roll=True)
    try:
        policy = _Rolls()
        robot = env.unwrapped.robot
        home = robot.home()

        class Tight:
            """The iiwa with limits tight about its home (the env's follower keeps the real ones)."""

            lower = home - 1e-6
            upper = home + 1e-6

            def __getattr__(self, name: str) -> Any:
                return getattr(robot, name)

        env.unwrapped.robot = Tight()
        r = run_episode(env, policy, seed=0, task="recover")
    finally:
        env.close()
    assert r.limit_violations == 3  # every roll moved joints beyond the tightened limits
    assert r.max_rcm_error_m < 5e-4


def test_a_six_output_dqn_refuses_a_roll_env() -> None:
    from lapctl.policies.base import make_policy

    dqn = make_policy("dqn", num_threads=1)
    size = dqn.network.image_size
    env = make_env("recover", scenario="A", image_size=size, scope_angle_deg=30)
    try:
        with pytest.raises(ConfigurationError, match="6 action outputs.*roll=True"):
            run_episode(env, dqn, seed=0, task="recover")
    finally:
        env.close()


def test_serial_arm_clearances_are_the_least_over_the_episode() -> None:
    from lapctl.kinematics.arm_collision import ArmCollisionModel

    env = make_env("recover", scenario="A", image_size=64, max_steps=4, arm="panda", roll=True)
    try:
        policy = _Rolls()
        r = run_episode(env, policy, seed=0, task="recover")
        model = ArmCollisionModel(env.unwrapped.robot)
        qs = [*policy.arm_qs, np.asarray(env.unwrapped._arm_q)]  # every state the episode met
    finally:
        env.close()
    c = [model.clearances(q) for q in qs]
    assert r.min_clearance_arm_tissue_m == pytest.approx(min(x.tissue_m for x in c), abs=1e-12)
    assert r.min_clearance_self_m == pytest.approx(min(x.self_m for x in c), abs=1e-12)
    assert 0.0 < r.min_clearance_self_m < 1.0
    cell = summarise(Cell("rolls", "recover", "A", "-"), [r], 64).to_dict()
    assert cell["min_clearance_self_m"] == pytest.approx(r.min_clearance_self_m)
    plain = make_env("recover", scenario="A", image_size=64, max_steps=2, roll=True)
    try:  # the eight-joint arm has no link model: nothing reported
        r8 = run_episode(plain, _Rolls(), seed=0, task="recover")
    finally:
        plain.close()
    assert r8.min_clearance_self_m is None and r8.min_clearance_arm_tissue_m is None
    assert (
        summarise(Cell("r", "recover", "A", "-"), [r8], 64).to_dict()["min_clearance_self_m"]
        is None
    )
