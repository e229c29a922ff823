r"""Breathing: the periodic motion of the abdominal tissue (scenario D).

At time :math:`t` since the episode's start the tissue is displaced by
:math:`\tfrac{1}{2}(1 - \cos 2\pi f t)\,(A_\mathrm{cc}, 0, A_\mathrm{ap})`, world
frame, :math:`f` = rate / 60: 0 at the start (end of expiration), the full
excursion at the end of inspiration (``docs/concepts/envs.rst``, "Breathing").

>>> b = Breathing(rate_bpm=12.0, amplitude_m=(0.010, 0.004))
>>> b.offset_m(0.0).tolist(), b.offset_m(2.5).round(6).tolist()   # half a breath: the peak
([0.0, 0.0, 0.0], [0.01, 0.0, 0.004])
>>> Breathing(amplitude_m=0).is_off
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from lapctl._validation import is_number
from lapctl.errors import ConfigurationError

__all__ = ["Breathing", "DEFAULT_BREATHING_RATE_BPM", "DEFAULT_BREATHING_AMPLITUDE_M"]

#: Breaths per minute of scenario D's default breathing.
DEFAULT_BREATHING_RATE_BPM = 12.0
#: (craniocaudal, anteroposterior) excursion (m) of scenario D's default breathing.
DEFAULT_BREATHING_AMPLITUDE_M = (0.010, 0.004)
#: The largest excursion accepted on either axis (m).
_MAX_AMPLITUDE_M = 0.05


def _amplitude(value: Any) -> tuple[float, float]:
    """``value`` as (craniocaudal, anteroposterior) metres: a pair, or one number for both."""
    if is_number(value):
        pair = (float(value), float(value))
    else:
        try:
            arr = np.asarray(value, dtype=float)
            if arr.shape != (2,):
                raise ValueError(f"shape {arr.shape}")
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(
                f"breathing_amplitude_m must be a number or a pair (craniocaudal, "
                f"anteroposterior) in metres, got {value!r}"
            ) from exc
        pair = (float(arr[0]), float(arr[1]))
    if not all(math.isfinite(a) and 0.0 <= a <= _MAX_AMPLITUDE_M for a in pair):
        raise ConfigurationError(
            f"breathing_amplitude_m must lie in [0, {_MAX_AMPLITUDE_M:g}] m on each axis "
            f"(0 turns breathing off), got {value!r}"
        )
    return pair


@dataclass(frozen=True)
class Breathing:
    """Periodic displacement of the tissue (the module docstring gives the formula).

    Args:
        rate_bpm: Breaths per minute, in [0, 60] (default 12; 0 turns breathing off).
        amplitude_m: Excursion (m): a pair (craniocaudal, anteroposterior), or
            one number for both axes, each in [0, 0.05]; 0 turns breathing off
            (default (0.010, 0.004)).

    Raises:
        ConfigurationError: A rate or an amplitude out of range, or not numbers.
    """

    rate_bpm: float = DEFAULT_BREATHING_RATE_BPM
    amplitude_m: Any = DEFAULT_BREATHING_AMPLITUDE_M

    def __post_init__(self) -> None:
        r = self.rate_bpm
        if not (is_number(r) and math.isfinite(r) and 0 <= r <= 60):
            raise ConfigurationError(
                f"breathing_rate_bpm must be a number in [0, 60] breaths per minute (0 turns "
                f"breathing off), got {r!r}"
            )
        object.__setattr__(self, "rate_bpm", float(r))
        object.__setattr__(self, "amplitude_m", _amplitude(self.amplitude_m))

    @property
    def is_off(self) -> bool:
        """Whether the tissue stands still (rate 0 or both amplitudes 0)."""
        return self.rate_bpm == 0.0 or self.amplitude_m == (0.0, 0.0)

    @property
    def peak_m(self) -> np.ndarray:
        """The displacement at the end of inspiration (world frame, m); zeros when off."""
        if self.is_off:
            return np.zeros(3)
        cc, ap = self.amplitude_m
        return np.array([cc, 0.0, ap])

    def offset_m(self, t_s: float) -> np.ndarray:
        """The tissue's displacement (3-vector, world frame, m) at ``t_s`` seconds."""
        if self.is_off:
            return np.zeros(3)
        phase = 0.5 * (1.0 - math.cos(2.0 * math.pi * self.rate_bpm / 60.0 * float(t_s)))
        return phase * self.peak_m
