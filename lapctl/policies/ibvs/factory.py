"""The registry's IBVS factories: one instrument (the policies of ``policy.py``) or two (``pair_policy.py``).

``make_policy("ibvs", instruments=2)`` (and ``"ibvs-discrete"``,
``"ibvs-oracle"``) builds the pair's policy; ``instruments=1``, the default,
builds exactly the single-instrument policy it always has.
"""

from __future__ import annotations

from typing import Any

from lapctl.policies.ibvs.pair_policy import (
    PairDiscreteIBVSPolicy,
    PairIBVSPolicy,
    PairOracleIBVSPolicy,
)
from lapctl.policies.ibvs.policy import DiscreteIBVSPolicy, IBVSPolicy, OracleIBVSPolicy
from lapctl.task import check_instruments

__all__ = ["ibvs_policy", "ibvs_discrete_policy", "ibvs_oracle_policy"]


def ibvs_policy(*, instruments: int = 1, **kwargs: Any) -> IBVSPolicy:
    """:class:`IBVSPolicy`, or :class:`PairIBVSPolicy` for ``instruments=2``."""
    if check_instruments(instruments) == 2:
        return PairIBVSPolicy(**kwargs)
    return IBVSPolicy(**kwargs)


def ibvs_discrete_policy(*, instruments: int = 1, **kwargs: Any) -> DiscreteIBVSPolicy:
    """:class:`DiscreteIBVSPolicy`, or :class:`PairDiscreteIBVSPolicy` for ``instruments=2``."""
    if check_instruments(instruments) == 2:
        return PairDiscreteIBVSPolicy(**kwargs)
    return DiscreteIBVSPolicy(**kwargs)


def ibvs_oracle_policy(*, instruments: int = 1, **kwargs: Any) -> IBVSPolicy:
    """:class:`OracleIBVSPolicy`, or :class:`PairOracleIBVSPolicy` for ``instruments=2``."""
    if check_instruments(instruments) == 2:
        return PairOracleIBVSPolicy(**kwargs)
    return OracleIBVSPolicy(**kwargs)
