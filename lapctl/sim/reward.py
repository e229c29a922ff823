r"""The paper's reward, Eq. (1)–(2), with the two signs the transcription lost restored.

.. math::

   r = \begin{cases}
     +3 & \text{every } |i - i_0| \le t_i/2 \quad\text{(success, terminate)}\\
     -3 & \text{any } |i - i_0| > m_i/2 \quad\text{(failure, terminate)}\\
     -\sum_i \lambda_i \dfrac{2\max(|i - i_0|, t_i/2) - t_i}{m_i - t_i} & \text{otherwise}
   \end{cases}

The shaped term is 0 on the tolerance border and :math:`-\lambda_i` on the
failure border of feature *i*. The transcription of the paper reads "≤" in the
failure case and "+" in front of :math:`t_i/(m_i-t_i)`; with those signs the
reward would grow with the error, which contradicts the text around it.

With ``roll=True`` (an env whose scope can roll) every step's reward also
loses :func:`horizon_penalty`, :data:`HORIZON_WEIGHT` per
:data:`~lapctl.task.HORIZON_BOUND_DEG` of horizon error
(:mod:`lapctl.kinematics.horizon`); without roll the reward is the paper's.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from lapctl.task import HORIZON_BOUND_DEG, TaskSpec

__all__ = [
    "RewardOutcome",
    "shaped_reward",
    "recover_reward",
    "horizon_penalty",
    "SUCCESS_REWARD",
    "FAILURE_REWARD",
    "HORIZON_WEIGHT",
]

SUCCESS_REWARD = 3.0
FAILURE_REWARD = -3.0
#: The horizon penalty per :data:`~lapctl.task.HORIZON_BOUND_DEG` (10°) of
#: horizon error: at the IBVS-QP's bound a tenth of a feature's shaped penalty on its
#: failure border.
HORIZON_WEIGHT = 0.1


def horizon_penalty(horizon_error_deg: float) -> float:
    """``HORIZON_WEIGHT · |h| / HORIZON_BOUND_DEG`` (≥ 0; 0 for an undefined horizon, NaN).

    >>> horizon_penalty(-10.0)
    0.1
    """
    h = float(horizon_error_deg)
    return 0.0 if h != h else HORIZON_WEIGHT * abs(h) / HORIZON_BOUND_DEG


class RewardOutcome(NamedTuple):
    """A step's reward and what it says about the episode."""

    reward: float
    success: bool
    failure: bool


def shaped_reward(features: ArrayLike, spec: TaskSpec) -> float:
    """The shaped term of Eq. (2) (≤ 0), without the terminal cases.

    >>> abs(round(shaped_reward([0.1, 0.0, 0.15], TaskSpec()), 12))   # on the tolerance border
    0.0
    >>> round(shaped_reward([0.9, 0.0, 0.15], TaskSpec()), 6)    # x on its failure border
    -0.333333
    """
    err = np.maximum(spec.error(features), spec.tolerance / 2)
    return float(
        -np.sum(spec.weights * (2 * err - spec.tolerance) / (spec.max_error - spec.tolerance))
    )


def recover_reward(
    features: ArrayLike, spec: TaskSpec, *, in_view: bool = True, in_box: bool = True
) -> RewardOutcome:
    """Eq. (1)–(2): +3 on success, −3 on failure, the shaped term otherwise.

    With two instruments (:data:`lapctl.task.PAIR_TASK` on the pair's features)
    success also needs ``in_view`` (both markers in view) and failure also
    comes when ``in_box`` is false (a marker left the failure box,
    :func:`lapctl.task.markers_in_box`).

    >>> from lapctl.task import PAIR_TASK
    >>> recover_reward([0.0, 0.0, 0.5], PAIR_TASK).success
    True
    >>> recover_reward([0.0, 0.0, 0.5], PAIR_TASK, in_view=False)[1:]  # in tolerance, one lost
    (False, False)
    """
    if not in_box or spec.out_of_bounds(features):
        return RewardOutcome(FAILURE_REWARD, False, True)
    if in_view and spec.in_tolerance(features):
        return RewardOutcome(SUCCESS_REWARD, True, False)
    return RewardOutcome(shaped_reward(features, spec), False, False)
