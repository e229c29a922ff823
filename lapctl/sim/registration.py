"""Registration of the lapctl environments with Gymnasium (with ``max_episode_steps``)."""

from __future__ import annotations

import gymnasium as gym

from lapctl.task import ENV_IDS, MAX_EPISODE_STEPS, TASK_ENV_ID

__all__ = ["register_envs", "ENV_IDS"]

_ENTRY_POINTS = {
    "recover": "lapctl.sim.envs:LapRecoverEnv",
    "track": "lapctl.sim.envs:LapTrackEnv",
}


def register_envs() -> None:
    """Register ``lapctl/LapRecover-v0`` and ``lapctl/LapTrack-v0`` (idempotent)."""
    for task, env_id in TASK_ENV_ID.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point=_ENTRY_POINTS[task],
                max_episode_steps=MAX_EPISODE_STEPS[task],
            )
