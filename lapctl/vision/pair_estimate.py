"""The estimate of two instruments in one frame: a pair of the one estimate type.

In the order of :data:`lapctl.task.INSTRUMENT_NAMES` (``"left"``, ``"right"``), as
the env's ``info["instruments"]``.

No OpenCV here: the IBVS feature sources and the decision import it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from lapctl.task import INSTRUMENT_NAMES, pair_features
from lapctl.vision.estimate import InstrumentEstimate

__all__ = ["PairEstimate"]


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
        return tuple(n for n, e in zip(INSTRUMENT_NAMES, self, strict=True) if not e.found)

    @property
    def features(self) -> np.ndarray | None:
        """The pair's features :func:`lapctl.task.pair_features` when both are found, else ``None``."""
        if not self.found:
            return None
        return pair_features(self.left.features, self.right.features)
