"""Registration of the lapctl environments with Gymnasium.

Both ids are registered with ``max_episode_steps`` (:data:`lapctl.task.MAX_EPISODE_STEPS`),
so ``gymnasium.make`` wraps them in ``TimeLimit``, which truncates at the same
step as the envs themselves (they truncate at ``max_steps`` and report
``info["success"]`` there). For a longer episode through ``gymnasium.make``,
pass ``max_episode_steps`` along with ``max_steps``, or use
:func:`lapctl.task.make_env`, which passes both.
"""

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
