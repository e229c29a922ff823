"""The trained DQN as a controller: greedy actions and the move head's decision.

>>> from lapctl.policies import make_policy
>>> policy = make_policy("dqn", model_path="no/such/model.safetensors")
Traceback (most recent call last):
...
lapctl.errors.CheckpointError: checkpoint no/such/model.safetensors does not exist
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lapctl.errors import ConfigurationError, VisionError
from lapctl.policies.dqn.agent import resolve_device
from lapctl.policies.dqn.checkpoint import load_model
from lapctl.policies.dqn.config import DQNConfig

__all__ = ["DQNPolicy", "DQNDecision", "DEFAULT_MODEL_PATH"]

#: The shipped model (its model card is ``dqn_recover.json`` beside it).
DEFAULT_MODEL_PATH: Path = (
    Path(__file__).resolve().parents[2] / "assets" / "models" / "dqn_recover.safetensors"
)


@dataclass(frozen=True)
class DQNDecision:
    """Both heads' outputs for one frame.

    Attributes:
        action: Greedy action of the Q head.
        move: The move head's decision (``True``: the arm should move).
        move_probability: Softmax probability of *move*.
        q_values: Q values of all actions (float64 copy).
    """

    action: int
    move: bool
    move_probability: float
    q_values: np.ndarray


class DQNPolicy:
    """Greedy controller from a DQN model or training checkpoint.

    Reads only the frame (never ``info``'s ground truth).

    Args:
        model_path: A ``.safetensors`` model (from ``lapctl train``, or the
            shipped one when ``None``) or a training ``checkpoint.pt``.
        device: ``"cpu"`` or ``"cuda"``.
        num_threads: If given, ``torch.set_num_threads(num_threads)`` (a
            process-wide setting); ``1`` is the fastest for one frame at a time.

    Raises:
        CheckpointError: For a missing, corrupt, unsafe or foreign model file.
        ConfigurationError: For a bad device or thread count.
    """

    def __init__(
        self,
        model_path: str | os.PathLike[str] | None = None,
        device: str = "cpu",
        num_threads: int | None = None,
    ) -> None:
        if num_threads is not None:
            if isinstance(num_threads, bool) or not isinstance(num_threads, int) or num_threads < 1:
                raise ConfigurationError(
                    f"num_threads must be an integer >= 1, got {num_threads!r}"
                )
            torch.set_num_threads(num_threads)
        self.device = resolve_device(device)
        self.model_path = Path(model_path) if model_path is not None else DEFAULT_MODEL_PATH
        loaded = load_model(self.model_path, self.device)
        self.network = loaded.network
        self.config: DQNConfig | None = loaded.config
        self.metadata = dict(loaded.metadata)
        self.last_decision: DQNDecision | None = None

    @property
    def n_actions(self) -> int:
        """Number of discrete actions of the Q head."""
        return self.network.n_actions

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; the greedy policy has no randomness, so ``seed`` is unused."""
        self.last_decision = None

    def decide(self, observation: np.ndarray) -> DQNDecision:
        """Run both heads on one uint8 RGB frame ``(H, W, 3)``.

        Raises:
            VisionError: When the frame is not uint8 of the network's size.
        """
        frame = np.asarray(observation)
        size = self.network.image_size
        if frame.shape != (size, size, 3) or frame.dtype != np.uint8:
            raise VisionError(
                f"the DQN expects a uint8 frame of shape ({size}, {size}, 3), "
                f"got {frame.dtype} {frame.shape}"
            )
        x = torch.from_numpy(np.ascontiguousarray(frame)[None])
        if self.device.type != "cpu":
            x = x.to(self.device)
        with torch.inference_mode():
            out = self.network(x)
            q = out.q[0].cpu().numpy().astype(np.float64)
            logits = out.move_logits[0].cpu().numpy().astype(np.float64)
        # softmax of two logits: P(move) = 1 / (1 + exp(l_hold - l_move))
        p_move = float(1.0 / (1.0 + np.exp(logits[0] - logits[1])))
        decision = DQNDecision(
            action=int(np.argmax(q)), move=p_move >= 0.5, move_probability=p_move, q_values=q
        )
        self.last_decision = decision
        return decision

    def act(self, observation: np.ndarray, info: Mapping[str, Any] | None = None) -> int:
        """Greedy action for ``observation``; the move decision is in :attr:`last_decision`."""
        return self.decide(observation).action

    def should_move(self, observation: np.ndarray) -> bool:
        """The move head's decision for ``observation`` (``True``: move)."""
        return self.decide(observation).move
