"""Small argument checks shared by the whole library (internal)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lapctl.errors import ConfigurationError, LapctlError


def as_finite_vector(
    value: ArrayLike,
    length: int,
    name: str,
    error: type[LapctlError] = ConfigurationError,
) -> np.ndarray:
    """Return ``value`` as a new float64 vector of ``length`` finite entries.

    Raises:
        error: When the value is not numeric, has another shape, or holds NaN/inf.
    """
    try:
        arr = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be numeric, got {type(value).__name__}") from exc
    if arr.shape != (length,):
        raise error(f"{name} must have shape ({length},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise error(f"{name} must be finite, got {arr.tolist()}")
    return arr


def positive(value: Any, name: str) -> float:
    """Return ``value`` as a float that is finite and > 0, else raise."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be a number, got {value!r}") from exc
    if not np.isfinite(v) or v <= 0.0:
        raise ConfigurationError(f"{name} must be a finite number > 0, got {value!r}")
    return v


def choice(value: Any, allowed: tuple[str, ...] | list[str], name: str) -> str:
    """Return ``value`` if it is one of ``allowed``, else raise a clear error."""
    if value not in allowed:
        raise ConfigurationError(
            f"unknown {name} {value!r}; allowed: {', '.join(map(str, allowed))}"
        )
    return str(value)
