"""A replay memory that stores every uint8 frame once.

Slot ``i`` of a ring holds an observation and the transition that starts there
(its next observation is slot ``i + 1``); an episode's final frame starts none,
and n-step returns are walked along the ring when sampled. Each frame carries a
move label, when given its ground-truth features (NaN otherwise), and when given
an expert's action in its state (``DQNConfig.expert_label_weight``; -1 otherwise).

>>> import numpy as np
>>> buf = ReplayBuffer(capacity=8, frame_shape=(4, 4, 3))
>>> frame = np.zeros((4, 4, 3), dtype=np.uint8)
>>> buf.start_episode(frame)
>>> buf.add(action=1, reward=-0.5, next_frame=frame + 1, terminated=False, truncated=False)
>>> buf.add(action=2, reward=3.0, next_frame=frame + 2, terminated=True, truncated=False)
>>> len(buf), buf.nbytes
(2, 600)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import check_int
from lapctl.errors import CheckpointError, ConfigurationError

__all__ = ["ReplayBuffer", "ReplayBatch"]

# Per-slot flag bits.
_HAS_TRANSITION = np.uint8(1)  # a transition starts at this slot
_TERMINATED = np.uint8(2)  # ... and the env terminated after it
_EPISODE_END = np.uint8(4)  # ... and it was the episode's last step (terminated or truncated)


@dataclass(frozen=True)
class ReplayBatch:
    """A sampled mini-batch of (n-step) transitions.

    Attributes:
        observations: uint8 frames ``(B, H, W, 3)``.
        actions: ``(B,)`` int64.
        returns: Discounted n-step rewards, ``(B,)`` float32.
        next_observations: uint8 frames to bootstrap from, ``(B, H, W, 3)``.
        discounts: ``gamma ** k`` for the bootstrap after ``k`` steps, 0 after a
            termination, ``(B,)`` float32.
        move_labels: Move label of the first observation, ``(B,)`` int64.
        next_move_labels: Move label of ``next_observations``, ``(B,)`` int64.
        features: Ground-truth features of the first observations stored
            with them, ``(B, 3)`` float32, NaN where none were given.
        expert_actions: The expert's action in each first observation's state
            stored with it, ``(B,)`` int64, -1 where none was given.
    """

    observations: np.ndarray
    actions: np.ndarray
    returns: np.ndarray
    next_observations: np.ndarray
    discounts: np.ndarray
    move_labels: np.ndarray
    next_move_labels: np.ndarray
    features: np.ndarray
    expert_actions: np.ndarray

    def __len__(self) -> int:
        """Transitions in the batch."""
        return int(self.actions.shape[0])

    @classmethod
    def join(cls, first: ReplayBatch, second: ReplayBatch) -> ReplayBatch:
        """One batch of ``first``'s transitions followed by ``second``'s."""
        return cls(
            **{
                f.name: np.concatenate([getattr(first, f.name), getattr(second, f.name)])
                for f in dataclasses.fields(cls)
            }
        )


class ReplayBuffer:
    """Ring buffer of uint8 frames with one slot per frame.

    Args:
        capacity: Slots (frames) held; the oldest are overwritten.
        frame_shape: Shape of one frame, e.g. ``(128, 128, 3)``.

    Raises:
        ConfigurationError: For a capacity below 2, a bad frame shape, or
            more memory than the machine can allocate.
    """

    _ARRAYS: tuple[str, ...] = (
        "frames",
        "actions",
        "rewards",
        "flags",
        "labels",
        "features",
        "expert_actions",
    )
    #: Arrays a state may lack, and what they load as: saved before they existed, or
    #: (``expert_actions``) left out of a state whose frames carry none.
    _OPTIONAL: dict[str, float] = {"features": np.nan, "expert_actions": -1}

    def __init__(self, capacity: int, frame_shape: Sequence[int] = (128, 128, 3)) -> None:
        capacity = check_int(capacity, "capacity", 2)
        shape = tuple(int(s) for s in frame_shape)
        if not shape or any(s < 1 for s in shape):
            raise ConfigurationError(f"frame_shape must be positive sizes, got {frame_shape!r}")
        self.capacity = capacity
        self.frame_shape = shape
        try:
            self.frames = np.zeros((capacity, *shape), dtype=np.uint8)
            self.actions = np.zeros(capacity, dtype=np.int64)
            self.rewards = np.zeros(capacity, dtype=np.float32)
            self.flags = np.zeros(capacity, dtype=np.uint8)
            self.labels = np.zeros(capacity, dtype=np.uint8)
            self.features = np.full((capacity, 3), np.nan, dtype=np.float32)
            self.expert_actions = np.full(capacity, -1, dtype=np.int8)
        except (MemoryError, ValueError) as exc:  # numpy's _ArrayMemoryError is a MemoryError
            need = capacity * (math.prod(shape) + 8 + 4 + 1 + 1 + 12 + 1 + 8)
            raise ConfigurationError(
                f"a replay buffer of {capacity} frames of {shape} needs about "
                f"{need / 2**30:.1f} GiB, which this machine cannot allocate: {exc}"
            ) from exc
        self._pos = 0  # slot of the newest frame
        self._frames_written = 0  # total frames ever written
        self._open = False  # an episode is running (the newest frame awaits its action)

    def start_episode(
        self,
        frame: ArrayLike,
        move_label: int = 0,
        features: ArrayLike | None = None,
        expert_action: int = -1,
    ) -> None:
        """Store the first frame of a new episode (and, optionally, its features and expert action)."""
        arr, feats = self._checked(frame, features)  # before anything changes
        expert = self._checked_expert(expert_action)
        if self._frames_written:
            self._pos = (self._pos + 1) % self.capacity
        self._write(self._pos, arr, move_label, feats, expert)
        self._open = True

    def add(
        self,
        action: int,
        reward: float,
        next_frame: ArrayLike,
        terminated: bool,
        truncated: bool,
        next_move_label: int = 0,
        next_features: ArrayLike | None = None,
        next_expert_action: int = -1,
    ) -> None:
        """Store one step taken from the newest frame.

        ``next_features`` are the ground-truth features ``(3,)`` of
        ``next_frame`` for an auxiliary loss (``None``: not stored, NaN);
        ``next_expert_action`` is an expert's action in ``next_frame``'s state
        (-1: none).

        Raises:
            ConfigurationError: When no episode is running (call
                :meth:`start_episode` first, and again after an episode ended).
        """
        if not self._open:
            raise ConfigurationError("no episode is running; call start_episode(frame) first")
        arr, feats = self._checked(next_frame, next_features)  # before anything changes
        expert = self._checked_expert(next_expert_action)
        i = self._pos
        self.actions[i] = int(action)
        self.rewards[i] = float(reward)
        flag = _HAS_TRANSITION
        if terminated:
            flag |= _TERMINATED
        if terminated or truncated:
            flag |= _EPISODE_END
            self._open = False
        self.flags[i] = flag
        self._pos = (i + 1) % self.capacity
        self._write(self._pos, arr, next_move_label, feats, expert)

    @staticmethod
    def _checked_expert(action: int) -> int:
        """An expert action as an int in ``[-1, 127]`` (-1: none), else a ConfigurationError."""
        return check_int(action, "expert_action", -1, 127)

    def _checked(
        self, frame: ArrayLike, features: ArrayLike | None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        arr = np.asarray(frame)
        if arr.shape != self.frame_shape:
            raise ConfigurationError(f"frame must have shape {self.frame_shape}, got {arr.shape}")
        if arr.dtype != np.uint8:
            raise ConfigurationError(f"frame must be uint8, got {arr.dtype}")
        if features is None:
            return arr, None
        f = np.asarray(features, dtype=np.float32)
        if f.shape != (3,):
            raise ConfigurationError(f"features must have shape (3,), got {f.shape}")
        return arr, f

    def _write(
        self,
        slot: int,
        frame: np.ndarray,
        label: int,
        features: np.ndarray | None = None,
        expert_action: int = -1,
    ) -> None:
        self.features[slot] = np.nan if features is None else features
        self.expert_actions[slot] = expert_action
        self.frames[slot] = frame
        self.labels[slot] = 1 if label else 0
        self.flags[slot] = 0  # the transition that started here (if any) is gone
        self._frames_written += 1

    def __len__(self) -> int:
        """Number of stored transitions that can be sampled."""
        return int(np.count_nonzero(self.flags & _HAS_TRANSITION))

    @property
    def frames_written(self) -> int:
        """Frames ever written (including overwritten ones)."""
        return self._frames_written

    @property
    def nbytes(self) -> int:
        """Bytes of all arrays of the buffer at full capacity."""
        return int(sum(getattr(self, name).nbytes for name in self._ARRAYS))

    def sample(
        self, batch_size: int, rng: np.random.Generator, n_step: int = 1, gamma: float = 0.99
    ) -> ReplayBatch:
        """Draw ``batch_size`` transitions uniformly (with replacement).

        Raises:
            ConfigurationError: When the buffer holds no transition or the
                arguments are invalid.
        """
        batch_size = check_int(batch_size, "batch_size", 1)
        n_step = check_int(n_step, "n_step", 1)
        valid = np.flatnonzero(self.flags & _HAS_TRANSITION)
        if valid.size == 0:
            raise ConfigurationError("the replay buffer holds no transition yet")
        idx = valid[rng.integers(0, valid.size, size=batch_size)]
        returns, next_idx, discounts = self._n_step(idx, n_step, float(gamma))
        return ReplayBatch(
            observations=self.frames[idx],
            actions=self.actions[idx],
            returns=returns,
            next_observations=self.frames[next_idx],
            discounts=discounts,
            move_labels=self.labels[idx].astype(np.int64),
            next_move_labels=self.labels[next_idx].astype(np.int64),
            features=self.features[idx],
            expert_actions=self.expert_actions[idx].astype(np.int64),
        )

    def _n_step(
        self, idx: np.ndarray, n_step: int, gamma: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        returns = np.zeros(idx.shape, dtype=np.float64)
        discount = np.ones(idx.shape, dtype=np.float64)
        active = np.ones(idx.shape, dtype=bool)  # still walking
        cur = idx.copy()
        next_idx = (idx + 1) % self.capacity
        done = np.zeros(idx.shape, dtype=bool)  # terminated: no bootstrap
        for k in range(n_step):
            flags = self.flags[cur]
            returns = np.where(active, returns + discount * self.rewards[cur], returns)
            discount = np.where(active, discount * gamma, discount)
            nxt = (cur + 1) % self.capacity
            next_idx = np.where(active, nxt, next_idx)
            done |= active & ((flags & _TERMINATED) != 0)
            stop = (flags & _EPISODE_END) != 0
            # the next slot must start a transition of the same episode to walk on
            stop |= (self.flags[nxt] & _HAS_TRANSITION) == 0
            if k + 1 < n_step:
                active &= ~stop
                cur = np.where(active, nxt, cur)
        discounts = np.where(done, 0.0, discount)
        return returns.astype(np.float32), next_idx, discounts.astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        """Arrays (views of the slots written so far) and counters for :meth:`load_state_dict`.

        ``expert_actions`` is left out while no frame written carries one (a
        buffer without them saves the state it saved before they existed).
        """
        filled = min(self._frames_written, self.capacity)
        state: dict[str, Any] = {name: getattr(self, name)[:filled] for name in self._ARRAYS}
        if not (state["expert_actions"] >= 0).any():
            del state["expert_actions"]
        state["meta"] = np.array(
            [self.capacity, self._pos, self._frames_written, int(self._open)], dtype=np.int64
        )
        state["frame_shape"] = np.array(self.frame_shape, dtype=np.int64)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned.

        Raises:
            CheckpointError: When the arrays do not match this buffer's
                capacity and frame shape, or the counters are inconsistent.
        """
        try:
            capacity, pos, written, is_open = (int(v) for v in np.asarray(state["meta"]))
            shape = tuple(int(s) for s in np.asarray(state["frame_shape"]))
            arrays = {
                name: np.asarray(state[name])
                for name in self._ARRAYS
                if name in state or name not in self._OPTIONAL
            }
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"replay state is incomplete or malformed: {exc}") from exc
        if capacity != self.capacity or shape != self.frame_shape:
            raise CheckpointError(
                f"replay state is for capacity {capacity} and frames {shape}, "
                f"this buffer has {self.capacity} and {self.frame_shape}"
            )
        filled = min(written, capacity)
        if not 0 <= pos < capacity or (written and pos >= filled):
            raise CheckpointError(f"replay position {pos} is inconsistent with {written} frames")
        for name, arr in arrays.items():
            ref = getattr(self, name)
            if arr.shape != (filled, *ref.shape[1:]) or arr.dtype != ref.dtype:
                raise CheckpointError(
                    f"replay array {name!r} has shape {arr.shape} {arr.dtype}, "
                    f"expected {(filled, *ref.shape[1:])} {ref.dtype}"
                )
        for name, arr in arrays.items():
            ref = getattr(self, name)
            ref[:filled] = arr
            ref[filled:] = self._OPTIONAL.get(name, 0)
        for name, fill in self._OPTIONAL.items():
            if name not in arrays:
                getattr(self, name)[:] = fill
        self._pos, self._frames_written, self._open = pos, written, bool(is_open)
