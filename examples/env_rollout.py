"""Play a few recovery episodes with the IBVS controller of the benchmark.

Run with ``python examples/env_rollout.py``. The controller is built exactly as
``lapctl bench`` builds it (:func:`lapctl.evaluation.controllers.build_controller`):
IBVS-QP on the vision tracker's features, continuous actions.
"""

import gymnasium as gym
import numpy as np

import lapctl  # noqa: F401  (registers the lapctl/... environments)
from lapctl.evaluation.controllers import build_controller

EPISODES = 3


def main() -> None:
    """Run ``EPISODES`` episodes of ``lapctl/LapRecover-v0`` and print each outcome."""
    policy, action_mode = build_controller("ibvs", task="recover", scenario="A")
    env = gym.make("lapctl/LapRecover-v0", scenario="A", action_mode=action_mode)
    successes = 0
    try:
        for seed in range(EPISODES):
            obs, info = env.reset(seed=seed)
            policy.reset(seed=seed)
            start = np.round(info["features"], 3).tolist()
            steps, total_reward = 0, 0.0
            terminated = truncated = False
            while not (terminated or truncated):
                action = policy.act(obs, info)
                obs, reward, terminated, truncated, info = env.step(action)
                total_reward += float(reward)
                steps += 1
            success = bool(info["success"])  # set on the last step
            successes += success
            print(
                f"episode {seed}: start features {start} -> "
                f"final {np.round(info['features'], 3).tolist()}, "
                f"success={success}, steps={steps}, return={total_reward:.2f}, "
                f"rcm error {info['rcm_error']:.1e} m"
            )
    finally:
        env.close()
    print(f"success {successes}/{EPISODES} ({action_mode} IBVS, scenario A)")


if __name__ == "__main__":
    main()
