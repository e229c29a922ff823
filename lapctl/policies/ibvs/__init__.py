"""Image-based visual servoing as a QP: the law, its limits, the solver and the policies.

The law (:mod:`~lapctl.policies.ibvs.controller`) with its interaction matrix, its
hard limits (objects in a list), the QP back-ends, the feature sources and the
policies of ``make_policy("ibvs")``, ``"ibvs-discrete"`` and ``"ibvs-oracle"``.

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
    undistort_estimate,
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
    "undistort_estimate",
]
