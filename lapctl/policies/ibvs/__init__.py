"""Image-based visual servoing as a QP: the law, its limits, the solver and the policies.

* :mod:`~lapctl.policies.ibvs.interaction`: the interaction matrix of ``(x, y, log size)``.
* :mod:`~lapctl.policies.ibvs.controller`: the IBVS-QP law (:class:`IBVSController`).
* :mod:`~lapctl.policies.ibvs.limits`, :mod:`~lapctl.policies.ibvs.clearance`: the
  hard limits, objects in a list (joint limits, tissue and instrument clearance).
* :mod:`~lapctl.policies.ibvs.qp_solver`: the QP back-ends (qpsolvers).
* :mod:`~lapctl.policies.ibvs.feature_source`: where the estimate comes from
  (the vision tracker, or ground truth for the oracle).
* :mod:`~lapctl.policies.ibvs.policy`: the policies of ``make_policy("ibvs")``,
  ``"ibvs-discrete"`` and ``"ibvs-oracle"``.

>>> from lapctl.policies.ibvs import IBVSPolicy
>>> IBVSPolicy().controller.solver
'daqp'
"""

from lapctl.policies.ibvs.clearance import InstrumentClearanceLimit, TissueClearanceLimit
from lapctl.policies.ibvs.controller import IBVSController, IBVSSolution
from lapctl.policies.ibvs.feature_source import (
    FeatureSource,
    OracleFeatureSource,
    TrackerFeatureSource,
    feature_source_or_tracker,
)
from lapctl.policies.ibvs.interaction import FeatureInteraction
from lapctl.policies.ibvs.limits import JointPositionLimit, Limit
from lapctl.policies.ibvs.policy import (
    DEFAULT_TARGET_FEATURES,
    DEFAULT_TOLERANCE,
    DiscreteIBVSPolicy,
    IBVSPolicy,
    OracleIBVSPolicy,
)

__all__ = [
    "DEFAULT_TARGET_FEATURES",
    "DEFAULT_TOLERANCE",
    "IBVSPolicy",
    "DiscreteIBVSPolicy",
    "OracleIBVSPolicy",
    "IBVSController",
    "IBVSSolution",
    "FeatureInteraction",
    "Limit",
    "JointPositionLimit",
    "TissueClearanceLimit",
    "InstrumentClearanceLimit",
    "FeatureSource",
    "TrackerFeatureSource",
    "OracleFeatureSource",
    "feature_source_or_tracker",
]
