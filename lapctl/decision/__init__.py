"""Movement decision: thresholds ``T_l, T_h, T_x, T_y`` with hysteresis (the paper's Fig. 4).

>>> import numpy as np
>>> from lapctl.decision import Thresholds, decide
>>> from lapctl.vision import InstrumentEstimate
>>> est = InstrumentEstimate(True, np.zeros(2), 30.0, features=np.array([0.0, 0.3, 0.15]))
>>> d = decide(est, Thresholds(), moving=False)
>>> d.move, d.violated, d.reason
(True, ('y',), 'start')
"""

from lapctl.decision.decider import MoveDecider
from lapctl.decision.move_decision import Bound, MoveDecision, Reason
from lapctl.decision.move_rule import EstimateLike, decide
from lapctl.decision.thresholds import (
    DEFAULT_BAND,
    DEFAULT_SIZE_TARGET,
    DEFAULT_TOLERANCE,
    Thresholds,
)

__all__ = [
    "Thresholds",
    "decide",
    "MoveDecision",
    "MoveDecider",
    "EstimateLike",
    "Reason",
    "Bound",
    "DEFAULT_BAND",
    "DEFAULT_SIZE_TARGET",
    "DEFAULT_TOLERANCE",
]
