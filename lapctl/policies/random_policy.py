"""The floor of every comparison: uniformly random actions."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from lapctl._validation import check_int, check_seed, choice
from lapctl.errors import ConfigurationError
from lapctl.task import ACTION_MODES

__all__ = ["RandomPolicy"]


class RandomPolicy:
    """Uniformly random actions, seeded by :meth:`reset`.

    Args:
        action_space: A Gymnasium ``Discrete`` or ``Box`` space to sample from (with
            the policy's own generator); when given, the other arguments are ignored.
        action_mode: ``"discrete"`` (integers ``0..n_actions-1``) or
            ``"continuous"`` (float32 vectors uniform in [-1, 1]^3).
        n_actions: Size of the discrete action space (6 recovery, 7 tracking).
        seed: Seed of the generator (``reset(seed=...)`` re-seeds it).

    Example:
        >>> p = RandomPolicy(n_actions=6, seed=0)
        >>> a = [p.act(None, {}) for _ in range(5)]
        >>> p.reset(seed=0); a == [p.act(None, {}) for _ in range(5)]
        True
        >>> RandomPolicy(action_mode="continuous", seed=1).act(None, {}).shape
        (3,)
    """

    def __init__(
        self,
        action_space: Any = None,
        *,
        action_mode: str = "discrete",
        n_actions: int = 6,
        seed: int | None = None,
    ) -> None:
        self._discrete_n: int | None = None
        self._low: np.ndarray | None = None
        self._high: np.ndarray | None = None
        self._start = 0
        if action_space is not None:
            if hasattr(action_space, "n"):
                try:
                    self._discrete_n = int(action_space.n)
                    self._start = int(getattr(action_space, "start", 0))
                except (TypeError, ValueError) as exc:
                    raise ConfigurationError(
                        f"a Discrete action space needs integer n and start, got {action_space!r}"
                    ) from exc
            elif hasattr(action_space, "low") and hasattr(action_space, "high"):
                self._low = np.asarray(action_space.low, dtype=np.float64)
                self._high = np.asarray(action_space.high, dtype=np.float64)
                if not (np.isfinite(self._low).all() and np.isfinite(self._high).all()):
                    raise ConfigurationError("a Box action space must be bounded to sample from")
            else:
                raise ConfigurationError(
                    f"action_space must be a Discrete or a Box space, got {action_space!r}"
                )
        elif choice(action_mode, ACTION_MODES, "action_mode") == "discrete":
            self._discrete_n = check_int(n_actions, "n_actions", 1)
        else:
            self._low, self._high = -np.ones(3), np.ones(3)
        if self._discrete_n is not None and not 1 <= self._discrete_n <= 2**62:
            raise ConfigurationError(
                f"need between 1 and 2**62 discrete actions, got {self._discrete_n}"
            )
        self._rng = np.random.default_rng(check_seed(seed))

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; a given ``seed`` re-seeds the generator."""
        if seed is not None:
            self._rng = np.random.default_rng(check_seed(seed))

    def act(self, observation: Any, info: Mapping[str, Any]) -> Any:
        """A uniformly random action; the observation and ``info`` are not read."""
        if self._discrete_n is not None:
            return self._start + int(self._rng.integers(self._discrete_n))
        low, high = self._low, self._high
        if low is None or high is None:  # pragma: no cover - set in __init__
            raise ConfigurationError("continuous RandomPolicy without bounds")
        return self._rng.uniform(low, high).astype(np.float32)
