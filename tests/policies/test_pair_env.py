"""The two-instrument controllers in the envs: errors, actions, the tracker on rendered frames."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from lapctl.errors import ConfigurationError
from lapctl.policies import make_policy
from lapctl.task import make_env
from lapctl.vision import PairMarkerTracker


def test_autocamera_in_a_one_instrument_env_names_the_missing_key():
    env = make_env("recover", scenario="A", action_mode="continuous")
    obs, info = env.reset(seed=0)
    with pytest.raises(ConfigurationError, match=r"info\['instruments'\].*instruments=2"):
        make_policy("autocamera").act(obs, info)
    env.close()


@pytest.mark.parametrize("mode", ["continuous", "discrete"])
def test_autocamera_actions_are_valid_in_a_pair_env(mode):
    env = make_env("track", scenario="A", action_mode=mode, trajectory="bimanual", instruments=2)
    policy = make_policy("autocamera", action_mode=mode, n_actions=7)
    obs, info = env.reset(seed=3)
    policy.reset(seed=3)
    for _ in range(8):
        action = policy.act(obs, info)
        assert env.action_space.contains(action)
        obs, _, terminated, truncated, info = env.step(action)
        assert not (terminated or truncated)
    env.close()


def test_pair_ibvs_recovers_in_scenario_a():
    env = make_env("recover", scenario="A", action_mode="continuous", instruments=2)
    policy = make_policy("ibvs", instruments=2)
    obs, info = env.reset(seed=0)
    policy.reset(seed=0)
    for _ in range(30):
        obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
        if terminated or truncated:
            break
    assert terminated and info["in_tolerance"] and info["both_in_view"]
    env.close()


@pytest.mark.parametrize("scenario", ["A", "B"])
def test_pair_tracker_on_rendered_frames(scenario):
    env = make_env("recover", scenario=scenario, instruments=2)
    tracker = PairMarkerTracker()
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        tracker.reset()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pair = tracker.update(obs)
        for est, inst in zip(pair, info["instruments"], strict=True):
            assert est.found == bool(inst["visible"])
            if est.found:  # 3 px: the rendered disc's centre, as tests/sim/test_pair.py allows
                assert np.linalg.norm(est.center - inst["marker_center_px"]) < 3.0
    env.close()
