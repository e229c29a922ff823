"""The task's vocabulary is defined once, in lapctl.task, and the rest of the package uses it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from lapctl import task
from lapctl.errors import ConfigurationError


def test_the_vocabulary_is_the_one_the_package_uses() -> None:
    from lapctl.evaluation import cells
    from lapctl.kinematics import DISCRETE_ACTIONS
    from lapctl.sim import ENV_IDS, TaskSpec, scene, trajectories

    assert task.HOLD_ACTION == len(DISCRETE_ACTIONS)
    assert scene.SCENARIOS is task.SCENARIOS and cells.SCENARIOS is task.SCENARIOS
    assert trajectories.TRAJECTORIES is task.TRAJECTORIES
    assert cells.TASKS is task.TASKS and tuple(task.TASK_ENV_ID) == task.TASKS
    assert ENV_IDS is task.ENV_IDS and tuple(task.TASK_ENV_ID.values()) == task.ENV_IDS
    assert TaskSpec is task.TaskSpec


def test_the_dqn_config_adds_mixed_to_the_task_scenarios() -> None:
    from lapctl.policies.dqn.config import SCENARIOS, TASKS

    assert SCENARIOS == (*task.SCENARIOS, "mixed") and TASKS is task.TASKS


def test_make_env_builds_each_task() -> None:
    env = task.make_env("track", "A", "discrete", 32, "line")
    assert env.unwrapped.trajectory_name == "line" and env.action_space.n == task.HOLD_ACTION + 1
    assert env.spec is not None and env.spec.max_episode_steps == task.MAX_EPISODE_STEPS["track"]
    env.close()
    env = task.make_env("recover", "C", "continuous", 32, "-", max_steps=7)
    assert env.unwrapped.max_steps == 7 and env.spec is not None
    assert env.spec.max_episode_steps == 7 and env.unwrapped.scenario == "C"
    env.close()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"task": "sleep"},
        {"task": "recover", "trajectory": "line"},
        {"task": "recover", "scenario": "Z"},
        {"task": "recover", "max_steps": 0},
        {"task": "track", "bogus": 1},
    ],
)
def test_make_env_refuses_bad_arguments(kwargs) -> None:
    with pytest.raises(ConfigurationError):
        task.make_env(**{"image_size": 32, **kwargs})


def test_a_longer_episode_through_make_env_is_not_cut_by_the_time_limit() -> None:
    steps = task.MAX_EPISODE_STEPS["recover"] + 2
    env = task.make_env("recover", image_size=32, max_steps=steps)
    env.reset(seed=1, options={"features": (0.5, 0.5, 0.15)})
    for i in range(steps):
        _, _, term, trunc, info = env.step(0 if i % 2 == 0 else 1)
        assert not term
        assert trunc == (i == steps - 1), i
    assert info["success"] is False
    env.close()


def test_task_spec_is_frozen_and_checked() -> None:
    spec = task.TaskSpec()
    with pytest.raises(ValueError):
        spec.target[0] = 1.0
    assert np.array_equal(spec.target, [0.0, 0.0, 0.15])
    assert gym.spec(task.RECOVER_ENV_ID).max_episode_steps == task.MAX_EPISODE_STEPS["recover"]
