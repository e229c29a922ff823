"""Controllers: the Policy protocol, random, IBVS-QP and DQN policies."""

from lapctl.policies.base import Policy, available_policies, make_policy, register_policy

__all__ = ["Policy", "make_policy", "register_policy", "available_policies"]
