"""Registration of the lapctl environments with Gymnasium."""

from __future__ import annotations

import gymnasium as gym

__all__ = ["register_envs", "ENV_IDS"]

ENV_IDS: tuple[str, ...] = ("lapctl/LapRecover-v0", "lapctl/LapTrack-v0")


def register_envs() -> None:
    """Register ``lapctl/LapRecover-v0`` and ``lapctl/LapTrack-v0`` (idempotent)."""
    if "lapctl/LapRecover-v0" not in gym.registry:
        gym.register(id="lapctl/LapRecover-v0", entry_point="lapctl.sim.envs:LapRecoverEnv")
    if "lapctl/LapTrack-v0" not in gym.registry:
        gym.register(id="lapctl/LapTrack-v0", entry_point="lapctl.sim.envs:LapTrackEnv")
