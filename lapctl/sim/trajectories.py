"""Instrument trajectories for the tracking task (the paper's Table 2).

Each trajectory gives the marker centre's world position at time ``t`` (s),
starting at ``start`` (where the marker is centred in the view at ``t = 0``):

* ``line``: back and forth along a random direction, amplitude 20 mm, period
  8 s (peak speed 15.7 mm/s).
* ``curve``: a figure-eight (Lissajous 1:2) in a random tilted plane, 18 mm by
  12 mm, period 10 s (peak speed ≈ 11 mm/s), with a slow 8 mm depth wave.
* ``random``: a smooth random motion, the sum of three random sinusoids per
  axis (periods 3–12 s), scaled to an RMS speed of 8 mm/s.

With two instruments (:func:`make_pair_trajectories`) each follows its own
draw of one of these, or the pair follows ``bimanual``
(:class:`BimanualTrajectory`): the hands take turns, as in suturing. After a
first pause of 0.3–1.0 s one hand (drawn) makes a stroke of 1.5–2.5 s while the
other holds still; a pause of 0.3–1.0 s with both still follows, then the other
hand strokes, and so on. A stroke goes, along a minimum-jerk profile, from where
the hand is to a point drawn uniformly in a 10 mm disc (lateral) about the
hand's start, ±4 mm in depth, lifted on the way by up to 5 mm (the arc of a
needle drive); strokes reach ≈ 25 mm/s at most, ≈ 8 mm/s typically.

The marker never goes below ``min_height_m`` above the tissue: above ``z = 0``
(the flat patch of scenarios A to C), or above a floor given as a function of
x, y (scenario D's cavity, :func:`make_trajectory`'s ``floor``).

:class:`ClutterPass` is the path of scenario D's second, untracked instrument:
a seeded pass between the scope and the tissue that hides the tracked marker
for a while.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from lapctl._validation import choice
from lapctl.task import PAIR_TRAJECTORIES, TRAJECTORIES

__all__ = [
    "Trajectory",
    "LineTrajectory",
    "CurveTrajectory",
    "RandomTrajectory",
    "make_trajectory",
    "BimanualTrajectory",
    "Stroke",
    "make_pair_trajectories",
    "ClutterPass",
    "TRAJECTORIES",
    "PAIR_TRAJECTORIES",
]

#: A floor height (m) as a function of world x, y (m).
Floor = Callable[[float, float], float]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


class Trajectory(ABC):
    """Marker centre position (world, m) as a function of time."""

    #: The marker never goes lower than this above the tissue (m).
    min_height_m = 0.012

    def __init__(self, start: np.ndarray) -> None:
        self.start = np.array(start, dtype=float)
        #: The tissue's height under a point (``None``: the plane ``z = 0``).
        self.floor: Floor | None = None

    @abstractmethod
    def _offset(self, t_s: float) -> np.ndarray:
        """Offset from the start at time ``t_s``."""

    def position(self, t_s: float) -> np.ndarray:
        """World position at time ``t_s`` (clamped above the tissue)."""
        p = self.start + self._offset(float(t_s))
        if self.floor is None:
            p[2] = max(p[2], self.min_height_m)
        else:
            p[2] = max(p[2], float(self.floor(float(p[0]), float(p[1]))) + self.min_height_m)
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


def make_trajectory(
    name: str, start: np.ndarray, rng: np.random.Generator, floor: Floor | None = None
) -> Trajectory:
    """Build the trajectory called ``name`` (``random``, ``line`` or ``curve``).

    ``floor`` (x, y) -> height (m) keeps the marker ``min_height_m`` above a
    tissue that is not the plane ``z = 0``.
    """
    classes = {"random": RandomTrajectory, "line": LineTrajectory, "curve": CurveTrajectory}
    traj = classes[choice(name, TRAJECTORIES, "trajectory")](start, rng)  # type: ignore[abstract]
    traj.floor = floor
    return traj


class Stroke(NamedTuple):
    """One stroke of a hand in :class:`BimanualTrajectory` (offsets from the hand's start)."""

    start_s: float  #: when it starts (s)
    duration_s: float  #: how long it lasts (s)
    from_m: np.ndarray  #: (3,) offset at its start
    to_m: np.ndarray  #: (3,) offset at its end


def _min_jerk(s: float) -> float:
    """The minimum-jerk profile ``10 s³ − 15 s⁴ + 6 s⁵`` on [0, 1]."""
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


class BimanualTrajectory(Trajectory):
    """One hand of the ``bimanual`` pair: still except during its own strokes.

    Build the pair with :meth:`pair`, which draws the two hands' alternating
    schedule (see the module docstring for the distribution).

    Args:
        start: The marker's start (world, m).
        strokes: This hand's strokes, in time order, not overlapping.
    """

    #: Range of a stroke's duration (s).
    stroke_s = (1.5, 2.5)
    #: Range of the pauses (both hands still) between strokes, and before the first (s).
    pause_s = (0.3, 1.0)
    #: Radius of the disc (lateral, m) about the hand's start where a stroke ends.
    reach_m = 0.010
    #: A stroke's end is within this of the start in depth (world z, m).
    depth_m = 0.004
    #: Most lift (world +z, m) along a stroke: a sine arc over its course.
    lift_m = 0.005

    def __init__(self, start: np.ndarray, strokes: Sequence[Stroke]) -> None:
        super().__init__(start)
        self.strokes = tuple(strokes)

    @classmethod
    def pair(
        cls,
        starts: Sequence[np.ndarray],
        rng: np.random.Generator,
        duration_s: float,
    ) -> tuple[BimanualTrajectory, BimanualTrajectory]:
        """The two hands, taking turns over ``duration_s`` (still afterwards)."""
        strokes: tuple[list[Stroke], list[Stroke]] = ([], [])
        where = [np.zeros(3), np.zeros(3)]
        t = float(rng.uniform(*cls.pause_s))
        hand = int(rng.integers(2))
        while t < float(duration_s):
            length = float(rng.uniform(*cls.stroke_s))
            r = cls.reach_m * math.sqrt(float(rng.uniform()))
            a = float(rng.uniform(0.0, 2 * math.pi))
            dz = float(rng.uniform(-cls.depth_m, cls.depth_m))
            to = np.array([r * math.cos(a), r * math.sin(a), dz])
            strokes[hand].append(Stroke(t, length, where[hand], to))
            where[hand] = to
            t += length + float(rng.uniform(*cls.pause_s))
            hand = 1 - hand
        return cls(starts[0], strokes[0]), cls(starts[1], strokes[1])

    def moving(self, t_s: float) -> bool:
        """Whether this hand is in a stroke at ``t_s``."""
        return any(k.start_s < t_s < k.start_s + k.duration_s for k in self.strokes)

    def _offset(self, t_s: float) -> np.ndarray:
        offset = np.zeros(3)
        for k in self.strokes:
            if t_s <= k.start_s:
                break
            s = (t_s - k.start_s) / k.duration_s
            if s >= 1.0:
                offset = k.to_m.copy()
                continue
            m = _min_jerk(s)
            offset = k.from_m + m * (k.to_m - k.from_m)
            offset[2] += self.lift_m * math.sin(math.pi * m)
        return offset


def make_pair_trajectories(
    name: str,
    starts: Sequence[np.ndarray],
    rng: np.random.Generator,
    floor: Floor | None = None,
    duration_s: float = 15.0,
) -> tuple[Trajectory, Trajectory]:
    """The two instruments' trajectories (``instruments=2``), in the order left, right.

    ``random``, ``line``, ``curve``: each instrument its own draw of
    :func:`make_trajectory` (the left's first, from the same ``rng``);
    ``bimanual``: :meth:`BimanualTrajectory.pair` over ``duration_s``.
    """
    choice(name, PAIR_TRAJECTORIES, "trajectory")
    if name == "bimanual":
        pair: tuple[Trajectory, Trajectory] = BimanualTrajectory.pair(starts, rng, duration_s)
        for traj in pair:
            traj.floor = floor
        return pair
    return make_trajectory(name, starts[0], rng, floor), make_trajectory(
        name, starts[1], rng, floor
    )


class ClutterPass:
    r"""A second, untracked instrument's pass between the scope and the target (scenario D).

    The instrument's tip starts parked beside the view, at ``crossing_m −
    travel_m · direction``, is pushed across the line of sight to ``crossing_m
    + overshoot_m · direction`` and withdrawn again over ``duration_s`` from
    ``start_s``, along :math:`s(\tau) = \sin^2(\pi\tau)`,
    :math:`\tau = (t - t_0)/T`: its shaft, which trails back to its trocar,
    then crosses the line of sight and hides the tracked marker, partly or
    fully, for a few steps. Outside the pass the instrument is withdrawn (not
    in the scene).

    Args:
        start_s: When the pass starts (s since the episode's start).
        duration_s: How long it lasts (s).
        crossing_m: The point (world, m) on the line of sight that the tip passes.
        direction: Unit direction (world) of the push, across the line of sight.
        travel_m: Distance of the parked tip from ``crossing_m``.
        overshoot_m: How far beyond ``crossing_m`` the tip goes.
    """

    def __init__(
        self,
        start_s: float,
        duration_s: float,
        crossing_m: np.ndarray,
        direction: np.ndarray,
        travel_m: float = 0.07,
        overshoot_m: float = 0.015,
    ) -> None:
        self.start_s = float(start_s)
        self.duration_s = float(duration_s)
        self.crossing_m = np.array(crossing_m, dtype=float)
        self.direction = _unit(np.array(direction, dtype=float))
        self.travel_m = float(travel_m)
        self.overshoot_m = float(overshoot_m)

    @classmethod
    def draw(
        cls,
        rng: np.random.Generator,
        camera_m: np.ndarray,
        target_m: np.ndarray,
        trocar_m: np.ndarray,
        window_s: float,
    ) -> ClutterPass:
        """A seeded pass that starts within ``window_s`` and crosses the line of sight.

        The crossing point lies 30 to 50 % of the way from the target to the
        camera; the push goes away from the instrument's trocar, across the
        line of sight; the pass starts 0.1 s to ``window_s`` after the episode's
        start (never at it) and lasts 1.5 to 3 s.
        """
        camera = np.asarray(camera_m, dtype=float)
        target = np.asarray(target_m, dtype=float)
        start = float(rng.uniform(0.1, max(0.1, float(window_s))))
        duration = float(rng.uniform(1.5, 3.0))
        crossing = target + float(rng.uniform(0.3, 0.5)) * (camera - target)
        sight = _unit(camera - target)
        away = crossing - np.asarray(trocar_m, dtype=float)
        away[2] = 0.0
        away += rng.normal(0.0, 0.2, 3) * np.linalg.norm(away) * np.array([1.0, 1.0, 0.0])
        across = away - np.dot(away, sight) * sight
        return cls(start, duration, crossing, across)

    def active(self, t_s: float) -> bool:
        """Whether the instrument is in the scene at ``t_s`` (during the pass)."""
        return self.start_s <= float(t_s) <= self.start_s + self.duration_s

    def tip_position(self, t_s: float) -> np.ndarray:
        """The tip's world position (m) at ``t_s`` (parked beside the view outside the pass)."""
        tau = min(max((float(t_s) - self.start_s) / self.duration_s, 0.0), 1.0)
        s = math.sin(math.pi * tau) ** 2
        park = self.crossing_m - self.travel_m * self.direction
        return park + s * (self.travel_m + self.overshoot_m) * self.direction
