"""The policy interface every controller implements, and the policy registry."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, Protocol, cast, runtime_checkable

import numpy as np

from lapctl._validation import check_keywords
from lapctl.errors import ConfigurationError

if TYPE_CHECKING:  # pragma: no cover
    from lapctl.vision.estimate import InstrumentEstimate

__all__ = ["Policy", "EstimatePolicy", "make_policy", "register_policy", "available_policies"]


@runtime_checkable
class Policy(Protocol):
    """A controller: reads an observation (and the env's ``info``), returns an action.

    ``info`` carries ground truth; a policy must not read ``info["features"]``
    unless it is an oracle and says so in its name. Policies may read
    ``info["q"]`` (the arm's joint encoders, which a real robot has) and the
    camera intrinsics.
    """

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (clear internal state; seed any randomness)."""
        ...

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> Any:
        """Return the action for this observation."""
        ...


@runtime_checkable
class EstimatePolicy(Policy, Protocol):
    """A policy that can act on an estimate it is given instead of one it reads itself.

    :class:`~lapctl.policies.gated.GatedController` passes its own estimate
    this way, so the frame is tracked once.
    """

    def act_on(
        self, estimate: InstrumentEstimate, observation: np.ndarray, info: Mapping[str, Any]
    ) -> Any:
        """Return the action for ``estimate`` of this observation."""
        ...


# name -> "module:attribute" of a factory taking **kwargs; imported lazily so
# that, e.g., torch is imported only when the DQN is asked for.
_REGISTRY: dict[str, str | Callable[..., Policy]] = {
    "random": "lapctl.policies.random_policy:RandomPolicy",
    "autocamera": "lapctl.policies.autocamera:AutocameraPolicy",
    "ibvs": "lapctl.policies.ibvs.factory:ibvs_policy",
    "ibvs-discrete": "lapctl.policies.ibvs.factory:ibvs_discrete_policy",
    "ibvs-oracle": "lapctl.policies.ibvs.factory:ibvs_oracle_policy",
    "ibvs-gated": "lapctl.policies.gated:gated_ibvs_policy",
    "dqn": "lapctl.policies.dqn.policy:DQNController",
}


def register_policy(name: str, factory: str | Callable[..., Policy]) -> None:
    """Register a policy factory under ``name`` (a callable or ``"module:attr"``).

    A string is imported lazily, by the first :func:`make_policy` of ``name``;
    its form is checked here, so a malformed one is refused before it is kept.

    Raises:
        ConfigurationError: For an empty name, a string that is not
            ``"module:attribute"``, or a factory that is neither.

    Example:
        >>> register_policy("mine", "my_package.controllers")
        Traceback (most recent call last):
        ...
        lapctl.errors.ConfigurationError: policy 'mine': a factory string must be ...
    """
    if not isinstance(name, str) or not name:
        raise ConfigurationError(f"policy name must be a non-empty string, got {name!r}")
    if isinstance(factory, str):
        module_name, sep, attr = factory.partition(":")
        if not sep or not module_name or not attr or ":" in attr:
            raise ConfigurationError(
                f"policy {name!r}: a factory string must be 'module:attribute', "
                f"e.g. 'my_package.controllers:MyPolicy', got {factory!r}"
            )
    elif not callable(factory):
        raise ConfigurationError(
            f"policy {name!r}: the factory must be a callable or a 'module:attribute' "
            f"string, got {type(factory).__name__}"
        )
    _REGISTRY[name] = factory


def _import_factory(name: str, factory: str) -> Callable[..., Policy]:
    """The callable a ``"module:attribute"`` string names (a ConfigurationError if none)."""
    module_name, _, attr = factory.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        # Only the named module (or a package above it) being absent is the
        # registration's fault; a missing dependency inside it propagates.
        if exc.name is None or not (module_name + ".").startswith(exc.name + "."):
            raise
        raise ConfigurationError(
            f"policy {name!r}: cannot import module {module_name!r} of {factory!r}: {exc}"
        ) from exc
    try:
        value = getattr(module, attr)
    except AttributeError as exc:
        raise ConfigurationError(
            f"policy {name!r}: module {module_name!r} has no attribute {attr!r} ({factory!r})"
        ) from exc
    if not callable(value):
        raise ConfigurationError(
            f"policy {name!r}: {factory!r} is a {type(value).__name__}, not a callable"
        )
    return cast("Callable[..., Policy]", value)


def available_policies() -> tuple[str, ...]:
    """Names :func:`make_policy` accepts."""
    return tuple(sorted(_REGISTRY))


def make_policy(name: str, **kwargs: Any) -> Policy:
    """Build the policy registered as ``name`` with keyword arguments ``kwargs``.

    Raises:
        ConfigurationError: For an unknown name, keywords the factory does not
            take, or a registered ``"module:attribute"`` that does not import.

    Example:
        >>> make_policy("no-such-policy")
        Traceback (most recent call last):
        ...
        lapctl.errors.ConfigurationError: unknown policy 'no-such-policy'; available: ...
    """
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ConfigurationError(
            f"unknown policy {name!r}; available: {', '.join(available_policies())}"
        )
    factory = _REGISTRY[name]
    if isinstance(factory, str):
        factory = _import_factory(name, factory)
    check_keywords(factory, kwargs, f"policy {name!r}")
    return factory(**kwargs)
