"""The estimate of two instruments in one frame: a pair of the one estimate type.

No OpenCV here: the IBVS feature sources and the decision import it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from lapctl.vision.estimate import InstrumentEstimate

__all__ = ["PAIR_NAMES", "PairEstimate"]

#: The instruments' names, in the order of their estimates (the env's ``info["instruments"]``).
PAIR_NAMES: tuple[str, str] = ("left", "right")


class PairEstimate(NamedTuple):
    """The estimates of the two instruments in one frame, ``(left, right)``.

    A tuple of two :class:`~lapctl.vision.InstrumentEstimate`, as
    :func:`lapctl.decision.decide` takes a pair.

    Example:
        >>> left = InstrumentEstimate.from_features([-0.5, 0.0, 0.15], 128)
        >>> pair = PairEstimate(left, InstrumentEstimate.not_found())
        >>> pair.found, pair.lost
        (False, ('right',))
        >>> PairEstimate(left, left).features is None, pair.features is None
        (False, True)
    """

    left: InstrumentEstimate
    right: InstrumentEstimate

    @property
    def found(self) -> bool:
        """Whether both instruments were found."""
        return self.left.found and self.right.found

    @property
    def lost(self) -> tuple[str, ...]:
        """The names of the instruments not found."""
        return tuple(n for n, e in zip(PAIR_NAMES, self, strict=True) if not e.found)

    @property
    def features(self) -> np.ndarray | None:
        """The pair's ``(m_x, m_y, spread)`` when both are found, else ``None``."""
        if not self.found:
            return None
        d = self.left.features[:2] - self.right.features[:2]
        mid = 0.5 * (self.left.features[:2] + self.right.features[:2])
        return np.array([mid[0], mid[1], 0.5 * float(np.hypot(d[0], d[1]))])
