"""Instrument trajectories for the tracking task (the paper's Table 2).

Each trajectory gives the marker centre's world position at time ``t`` (s),
starting at ``start`` (where the marker is centred in the view at ``t = 0``):

* ``line``: back and forth along a random direction, amplitude 20 mm, period
  8 s (peak speed 15.7 mm/s).
* ``curve``: a figure-eight (Lissajous 1:2) in a random tilted plane, 18 mm by
  12 mm, period 10 s (peak speed ≈ 11 mm/s), with a slow 8 mm depth wave.
* ``random``: a smooth random motion, the sum of three random sinusoids per
  axis (periods 3–12 s), scaled to an RMS speed of 8 mm/s.

The marker never goes below ``min_height_m`` above the tissue.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from lapctl._validation import choice
from lapctl.task import TRAJECTORIES

__all__ = [
    "Trajectory",
    "LineTrajectory",
    "CurveTrajectory",
    "RandomTrajectory",
    "make_trajectory",
    "TRAJECTORIES",
]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


class Trajectory(ABC):
    """Marker centre position (world, m) as a function of time."""

    #: The marker never goes lower than this above the tissue (m).
    min_height_m = 0.012

    def __init__(self, start: np.ndarray) -> None:
        self.start = np.array(start, dtype=float)

    @abstractmethod
    def _offset(self, t_s: float) -> np.ndarray:
        """Offset from the start at time ``t_s``."""

    def position(self, t_s: float) -> np.ndarray:
        """World position at time ``t_s`` (clamped above the tissue)."""
        p = self.start + self._offset(float(t_s))
        p[2] = max(p[2], self.min_height_m)
        return p


class LineTrajectory(Trajectory):
    """Back and forth along a line through the start."""

    amplitude_m = 0.020

    def __init__(self, start: np.ndarray, rng: np.random.Generator) -> None:
        super().__init__(start)
        d = rng.normal(size=3)
        d[2] *= 0.4  # mostly lateral, some depth
        self.direction = _unit(d)
        self.omega = 2 * np.pi / 8.0  # period 8 s
        self.phase = rng.choice([0.0, np.pi])

    def _offset(self, t_s: float) -> np.ndarray:
        return self.amplitude_m * np.sin(self.omega * t_s + self.phase) * self.direction


class CurveTrajectory(Trajectory):
    """A figure-eight in a random tilted plane, with a slow depth wave."""

    size_m = (0.018, 0.012)
    depth_m = 0.008

    def __init__(self, start: np.ndarray, rng: np.random.Generator) -> None:
        super().__init__(start)
        a = _unit(np.array([*rng.normal(size=2), 0.0]))
        b = np.cross(np.array([0.0, 0.0, 1.0]), a)
        tilt = rng.uniform(-0.4, 0.4)
        self.u = a
        self.v = _unit(np.cos(tilt) * b + np.sin(tilt) * np.array([0.0, 0.0, 1.0]))
        self.omega = 2 * np.pi / 10.0  # period 10 s

    def _offset(self, t_s: float) -> np.ndarray:
        w = self.omega * t_s
        planar = self.size_m[0] * np.sin(w) * self.u + self.size_m[1] * np.sin(2 * w) * self.v
        return planar + np.array([0.0, 0.0, self.depth_m * (np.cos(0.5 * w) - 1.0)])


class RandomTrajectory(Trajectory):
    """Smooth random motion: three random sinusoids per axis, fixed RMS speed."""

    rms_speed_m_s = 0.008

    def __init__(self, start: np.ndarray, rng: np.random.Generator) -> None:
        super().__init__(start)
        self.omega = 2 * np.pi / rng.uniform(3.0, 12.0, size=(3, 3))
        self.phase = rng.uniform(0, 2 * np.pi, size=(3, 3))
        amp = rng.uniform(0.3, 1.0, size=(3, 3))
        amp[2] *= 0.5  # less depth motion than lateral
        # RMS speed of sum_k A sin(w t + phi) per axis is sqrt(sum A^2 w^2 / 2)
        rms = np.sqrt(np.sum(amp**2 * self.omega**2) / 2)
        self.amp = amp * (self.rms_speed_m_s / rms)

    def _offset(self, t_s: float) -> np.ndarray:
        s = self.amp * (np.sin(self.omega * t_s + self.phase) - np.sin(self.phase))
        return s.sum(axis=1)


def make_trajectory(name: str, start: np.ndarray, rng: np.random.Generator) -> Trajectory:
    """Build the trajectory called ``name`` (``random``, ``line`` or ``curve``)."""
    classes = {"random": RandomTrajectory, "line": LineTrajectory, "curve": CurveTrajectory}
    return classes[choice(name, TRAJECTORIES, "trajectory")](start, rng)  # type: ignore[abstract]
