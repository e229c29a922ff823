"""Small argument checks shared by the whole library (internal)."""

from __future__ import annotations

import inspect
from collections.abc import Mapping, Sequence
from typing import Any, TypeGuard

import numpy as np
from numpy.typing import ArrayLike

from lapctl.errors import ConfigurationError, LapctlError


def as_real_array(
    value: Any,
    name: str,
    error: type[LapctlError] = ConfigurationError,
    what: str = "numeric",
) -> np.ndarray:
    """Return ``value`` as a new float64 array of real numbers; anything else is refused.

    numpy turns a complex array into floats by dropping the imaginary part (only a
    ``ComplexWarning``), reads ``True`` as 1 (also inside a list of floats) and
    parses strings: a joint vector or an action of any of these is a caller's
    mistake, not numbers. ``None`` in a list becomes NaN (not finite, for the
    caller's finiteness check to refuse).

    Raises:
        error: When the value is not real numbers (the message says ``name``
            must be ``what``, or real numbers for a complex or boolean array).

    Example:
        >>> as_real_array([1, 2.5], "q").tolist()
        [1.0, 2.5]
        >>> as_real_array(np.array([0.1 + 1j]), "q")
        Traceback (most recent call last):
        ...
        lapctl.errors.ConfigurationError: q must be real numbers, got an array of complex128
        >>> as_real_array([True, 0.5], "q")
        Traceback (most recent call last):
        ...
        lapctl.errors.ConfigurationError: q must be real numbers, got a truth value in a list
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be {what}, got {type(value).__name__}") from exc
    kind = raw.dtype.kind
    if kind in "bc":
        raise error(f"{name} must be real numbers, got an array of {raw.dtype}")
    if kind == "O" and not all(v is None or is_number(v) for v in raw.flat):
        raise error(f"{name} must be {what}, got {type(value).__name__}")
    if kind not in "iufO":  # strings, dates, records
        raise error(f"{name} must be {what}, got {type(value).__name__} of {raw.dtype}")
    if isinstance(value, (list, tuple)) and _has_truth_value(value):  # [True, 1] is int64
        raise error(f"{name} must be real numbers, got a truth value in a list")
    return np.array(raw, dtype=np.float64, copy=True)


def _has_truth_value(values: Any) -> bool:
    """Whether the (nested) list ``values`` holds a bool (numpy casts it to 1.0 or 0.0)."""
    if isinstance(values, (list, tuple)):
        return any(_has_truth_value(v) for v in values)
    return isinstance(values, (bool, np.bool_))


def as_finite_vector(
    value: ArrayLike,
    length: int,
    name: str,
    error: type[LapctlError] = ConfigurationError,
    finite: bool = True,
) -> np.ndarray:
    """Return ``value`` as a new float64 vector of ``length`` entries, finite unless ``finite=False``.

    Raises:
        error: When the value is not real numbers (:func:`as_real_array`), has
            another shape, or (with ``finite``) holds NaN/inf.
    """
    arr = as_real_array(value, name, error)
    if arr.shape != (length,):
        raise error(f"{name} must have shape ({length},), got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise error(f"{name} must be finite, got {arr.tolist()}")
    return arr


def is_number(value: Any) -> bool:
    """Whether ``value`` is a real number (int or float, numpy's included; not a bool)."""
    return not isinstance(value, (bool, np.bool_)) and isinstance(
        value, (int, float, np.integer, np.floating)
    )


def is_integer(value: Any) -> TypeGuard[int | np.integer[Any]]:
    """Whether ``value`` is an integer (int or numpy's; not a bool)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def check_int(
    value: Any,
    name: str,
    low: int,
    high: int | None = None,
    error: type[LapctlError] = ConfigurationError,
) -> int:
    """``value`` as a Python int in ``[low, high]`` (``>= low`` without ``high``), else ``error``.

    Python's and numpy's integers pass; a bool or a float (even ``3.0``) does not.

    Example:
        >>> check_int(np.int64(3), "n", 1)
        3
        >>> check_int(0, "n", 1, high=8)
        Traceback (most recent call last):
        ...
        lapctl.errors.ConfigurationError: n must be an integer in [1, 8], got 0
    """
    if not is_integer(value) or value < low or (high is not None and value > high):
        bounds = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise error(f"{name} must be an integer {bounds}, got {value!r}")
    return int(value)


#: The largest seed lapctl takes, everywhere (envs, controllers, every command):
#: ``2**64 - 1``, the largest that ``torch.manual_seed`` accepts (training seeds torch).
SEED_MAX = 2**64 - 1


def check_seed(seed: Any, name: str = "seed", allow_none: bool = True) -> int | None:
    """``seed`` as an int (or ``None`` where allowed).

    Raises:
        ConfigurationError: Unless an integer in ``[0, SEED_MAX]``.
    """
    if seed is None and allow_none:
        return None
    if (
        isinstance(seed, (bool, np.bool_))
        or not isinstance(seed, (int, np.integer))
        or not 0 <= seed <= SEED_MAX
    ):
        what = "None or an integer" if allow_none else "an integer"
        raise ConfigurationError(f"{name} must be {what} >= 0 and <= 2**64 - 1, got {seed!r}")
    return int(seed)


def check_keywords(
    target: Any, kwargs: Mapping[str, Any], what: str, extra: tuple[str, ...] = ()
) -> None:
    """ConfigurationError (naming the accepted ones) when ``target`` does not take ``kwargs``.

    ``extra`` names further accepted options (those a caller takes before
    passing the rest on to ``target``); a ``target`` without a signature passes.
    """
    try:
        params = inspect.signature(target).parameters
    except (TypeError, ValueError):  # no signature to read (a builtin): the target checks
        return
    accepted = [
        n
        for n, p in params.items()
        if n != "self" and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    ]
    takes_any = any(p.kind == p.VAR_KEYWORD for p in params.values())
    unknown = sorted(str(k) for k in kwargs if k not in accepted and k not in extra)
    if unknown and not takes_any:
        raise ConfigurationError(
            f"unknown {what} option(s) {', '.join(unknown)}; allowed: "
            + (", ".join(sorted({*accepted, *extra})) or "none")
        )


def finite(
    value: Any,
    name: str,
    low: float | None = None,
    strict: bool = False,
    high: float | None = None,
    numbers_only: bool = False,
) -> float:
    """``value`` as a finite float, ``>= low`` (``> low`` when ``strict``) and ``<= high`` if given.

    Anything ``float()`` takes passes (a numeric string, a bool) unless
    ``numbers_only``: then only a real number (:func:`is_number`) does.

    Raises:
        ConfigurationError: Not a number, not finite, or out of the bounds.
    """
    if numbers_only and not is_number(value):
        raise ConfigurationError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except OverflowError as exc:  # an int beyond any float
        raise ConfigurationError(
            f"{name} must be a finite number, got an integer of {len(str(value))} digits"
        ) from exc
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be a number, got {value!r}") from exc
    too_low = low is not None and (v <= low if strict else v < low)
    if not np.isfinite(v) or too_low or (high is not None and v > high):
        if low is None:
            need = "finite" if high is None else f"a finite number <= {high:g}"
        elif high is None:
            need = f"a finite number {'>' if strict else '>='} {low:g}"
        else:
            need = f"a finite number in {'(' if strict else '['}{low:g}, {high:g}]"
        raise ConfigurationError(f"{name} must be {need}, got {value!r}")
    return v


def positive(value: Any, name: str) -> float:
    """Return ``value`` as a float that is finite and > 0, else raise."""
    return finite(value, name, 0.0, strict=True)


def choice(value: Any, allowed: tuple[str, ...] | list[str], name: str) -> str:
    """Return ``value`` if it is one of ``allowed``, else raise a clear error."""
    if value not in allowed:
        raise ConfigurationError(
            f"unknown {name} {value!r}; allowed: {', '.join(map(str, allowed))}"
        )
    return str(value)


def check_unique(values: Sequence[Any], name: str) -> None:
    """Refuse a list that names an item twice (``name``: what the list holds, plural).

    A benchmark list with a repeat would play its cells twice and count the same
    seeds as new episodes.

    >>> check_unique(["A", "B"], "scenarios")
    >>> check_unique(["A", "B", "A"], "scenarios")
    Traceback (most recent call last):
    ...
    lapctl.errors.ConfigurationError: the scenarios name 'A' more than once; name each once
    """
    seen: set[Any] = set()
    twice: list[Any] = []
    for v in values:
        try:
            if v in seen:
                twice.append(v)
            seen.add(v)
        except TypeError:  # unhashable: no name at all
            raise ConfigurationError(f"the {name} must be names, got {v!r:.60}") from None
    if twice:
        raise ConfigurationError(
            f"the {name} name {', '.join(repr(v) for v in dict.fromkeys(twice))} more than once; "
            "name each once"
        )
