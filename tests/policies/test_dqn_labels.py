import gymnasium
import numpy as np
import pytest

from lapctl.policies.dqn.labels import move_label


@pytest.mark.parametrize(
    ("features", "label"),
    [
        ([0.0, 0.0, 0.15], 0),
        ([0.1, -0.1, 0.18], 0),  # on the border of the box counts as inside
        ([0.11, 0.0, 0.15], 1),
        ([0.0, 0.0, 0.19], 1),
        ([0.0, -0.3, 0.15], 1),
    ],
)
def test_labels_follow_the_tolerance_box(features, label):
    info = {
        "features": np.array(features),
        "target_features": np.array([0.0, 0.0, 0.15]),
        "tolerance": np.array([0.2, 0.2, 0.06]),
    }
    assert move_label(info) == label


def test_fallbacks():
    assert move_label({"in_tolerance": True}) == 0
    assert move_label({"in_tolerance": False}) == 1
    assert move_label({}) == 1


def test_labels_agree_with_the_env_success_box():
    env = gymnasium.make("lapctl/LapRecover-v0", max_steps=15)
    env.action_space.seed(0)
    checked = 0
    for ep in range(4):
        _, info = env.reset(seed=ep)
        while True:
            assert move_label(info) == (0 if info["in_tolerance"] else 1)
            checked += 1
            _, _, terminated, truncated, info = env.step(env.action_space.sample())
            if terminated or truncated:
                assert move_label(info) == (0 if info["in_tolerance"] else 1)
                break
    env.close()
    assert checked > 4
