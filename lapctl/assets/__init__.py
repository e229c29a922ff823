"""Packaged data: URDFs of the arm and the instrument, the shipped DQN model."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["asset_path", "ARM_URDF", "INSTRUMENT_URDF"]


def asset_path(*parts: str) -> Path:
    """Return the filesystem path of a packaged asset (``asset_path("urdf", "x.urdf")``)."""
    return Path(str(resources.files("lapctl.assets").joinpath(*parts)))


ARM_URDF = asset_path("urdf", "laparoscope_arm.urdf")
INSTRUMENT_URDF = asset_path("urdf", "instrument.urdf")
