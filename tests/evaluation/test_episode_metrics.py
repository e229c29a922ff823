"""run_episode's camera metrics: moves per minute, the camera's path, time in view."""

from __future__ import annotations

from typing import Any

import numpy as np

from lapctl.evaluation.cells import Cell
from lapctl.evaluation.episode import EpisodeResult, run_episode
from lapctl.evaluation.summary import summarise
from lapctl.sim.envs import CONTROL_PERIOD_S
from lapctl.task import make_env


class _Script:
    """Insert (action 4), retract (5), hold (6) in turn; remembers the arm's q."""

    def __init__(self) -> None:
        self.qs: list[np.ndarray] = []
        self.t = 0

    def reset(self, seed: int | None = None) -> None:
        self.t = 0

    def act(self, observation: np.ndarray, info: Any) -> int:
        self.qs.append(np.asarray(info["q"], dtype=float).copy())
        self.t += 1
        return (4, 5, 6)[self.t % 3]


def test_camera_metrics_follow_the_arm() -> None:
    env = make_env("track", scenario="A", image_size=64, max_steps=8)
    try:
        policy = _Script()
        r = run_episode(env, policy, seed=3, task="track")
        arm = env.unwrapped.arm
    finally:
        env.close()
    qs = policy.qs
    assert r.steps == 8 == len(qs)
    moved = sum(bool(np.any(np.abs(b - a) > 0)) for a, b in zip(qs[:-1], qs[1:], strict=True))
    assert moved == 5  # retract, hold, insert, ...: the hold steps do not count
    assert r.camera_moves == moved  # the last step (8) holds
    assert np.isclose(r.camera_moves_per_min, 60.0 * 5 / (8 * CONTROL_PERIOD_S))
    centres = [arm.camera_pose(q)[:3, 3] for q in qs]
    path = sum(float(np.linalg.norm(b - a)) for a, b in zip(centres[:-1], centres[1:], strict=True))
    assert np.isclose(path, 0.050)  # five 10 mm insertions or retractions along the axis
    assert np.isclose(r.camera_path_m, path)
    assert r.time_in_view is None  # one instrument
    cell = summarise(Cell("script", "track", "A", "random"), [r, r], 64)
    assert cell.camera_path_m == r.camera_path_m
    assert cell.to_dict()["time_in_view"] is None
    old = EpisodeResult(**{**r.to_dict(), "trace_xy": (), "camera_path_m": None})
    assert summarise(Cell("script", "track", "A", "random"), [old, r], 64).camera_path_m == path
    assert (
        summarise(Cell("s", "track", "A", "random"), [old], 64).to_dict()["camera_path_m"] is None
    )


def test_a_policy_for_another_scope_angle_is_refused() -> None:
    import pytest

    from lapctl.errors import ConfigurationError
    from lapctl.policies import make_policy
    from lapctl.policies.gated import GatedController

    env = make_env("recover", "A", "continuous", 64, scope_angle_deg=30, roll=False)
    try:
        gated = GatedController(make_policy("ibvs-oracle"))
        for policy in (make_policy("ibvs-oracle"), gated):
            with pytest.raises(ConfigurationError, match="30 deg scope"):
                run_episode(env, policy, seed=0, task="recover")
        fits = make_policy("ibvs-oracle", arm=env.unwrapped.arm)
        assert fits.controller.arm.scope_angle_deg == 30
        r = run_episode(env, fits, seed=0, task="recover")
        assert r.steps >= 1
    finally:
        env.close()


def test_the_mean_rcm_error_is_measured_on_the_physical_arm() -> None:
    from lapctl.policies import make_policy

    env = make_env("recover", "A", "discrete", 64, arm="panda")
    try:
        r = run_episode(env, make_policy("ibvs-discrete"), seed=2, task="recover")
    finally:
        env.close()
    assert r.mean_rcm_error_m is not None
    assert 0.0 < r.mean_rcm_error_m <= r.max_rcm_error_m < 5e-4  # the software RCM's
    cell = summarise(Cell("ibvs-discrete", "recover", "A"), [r, r], 64)
    assert cell.mean_rcm_error_m == r.mean_rcm_error_m
