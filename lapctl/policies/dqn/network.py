"""The network of Table 1: a five-block convolutional trunk with a Q head and a move head.

Input is a batch of uint8 RGB frames ``(B, H, W, 3)`` exactly as the envs render
them; the network divides by 255 itself, so frames travel to the device as
uint8 (four times less to copy than float32). The trunk is five blocks of
conv 3×3 (padding 1) → max-pool 2×2 → ReLU with 16, 16, 32, 32, 64 filters,
128×128×3 → 4×4×64 = 1024 features; the Q head is 1024 → 256 → ``n_actions``
and the move head 1024 → 128 → 2 (logits of *no move* and *move*).

The layers use torch's ``channels_last`` memory format, which a permuted
``(B, H, W, 3)`` frame already is. Training, acting and the ONNX export all
run :meth:`QMoveNetwork.forward`.

>>> import torch
>>> net = QMoveNetwork(n_actions=6)
>>> out = net(torch.zeros(2, 128, 128, 3, dtype=torch.uint8))
>>> tuple(out.q.shape), tuple(out.move_logits.shape)
((2, 6), (2, 2))
>>> net.parameter_count()
430552
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from lapctl._validation import check_int
from lapctl.errors import ConfigurationError
from lapctl.policies.dqn.config import check_image_size

__all__ = [
    "QMoveNetwork",
    "NetworkOutput",
    "TRUNK_CHANNELS",
    "Q_HIDDEN",
    "MOVE_HIDDEN",
]

#: Filters of the five convolution blocks (Table 1).
TRUNK_CHANNELS: tuple[int, ...] = (16, 16, 32, 32, 64)
#: Hidden units of the Q head (Table 1).
Q_HIDDEN: int = 256
#: Hidden units of the move head (Table 1).
MOVE_HIDDEN: int = 128


class NetworkOutput(NamedTuple):
    """What :class:`QMoveNetwork` returns for a batch.

    Attributes:
        q: Action values, ``(B, n_actions)``.
        move_logits: Logits of (no move, move), ``(B, 2)``.
    """

    q: torch.Tensor
    move_logits: torch.Tensor


class QMoveNetwork(nn.Module):
    """Table 1 of the paper: conv trunk, Q head and move head.

    Named for its two outputs, the Q values and the move decision's logits
    (not ``QNetwork``: in Stable-Baselines3 that is a Q-value-only network).

    Args:
        n_actions: Outputs of the Q head (6 for recovery, 7 with the hold action).
        image_size: Side of the square input in pixels (a multiple of 32; the
            paper uses 128).

    Raises:
        ConfigurationError: For a non-positive ``n_actions`` or an image size
            that five 2×2 poolings do not divide.
    """

    def __init__(self, n_actions: int = 6, image_size: int = 128) -> None:
        super().__init__()
        self.n_actions = check_int(n_actions, "n_actions", 1, high=64)
        self.image_size = check_image_size(image_size)
        blocks: list[nn.Module] = []
        in_ch = 3
        for out_ch in TRUNK_CHANNELS:
            # conv -> pool -> ReLU as in Table 1 (ReLU after the pooling is
            # the same function as before it, on a quarter of the values).
            blocks += [nn.Conv2d(in_ch, out_ch, 3, padding=1), nn.MaxPool2d(2), nn.ReLU()]
            in_ch = out_ch
        self.trunk = nn.Sequential(*blocks)
        side = image_size // 2 ** len(TRUNK_CHANNELS)
        self.feature_dim = side * side * TRUNK_CHANNELS[-1]
        self.q_head = nn.Sequential(
            nn.Linear(self.feature_dim, Q_HIDDEN), nn.ReLU(), nn.Linear(Q_HIDDEN, n_actions)
        )
        self.move_head = nn.Sequential(
            nn.Linear(self.feature_dim, MOVE_HIDDEN), nn.ReLU(), nn.Linear(MOVE_HIDDEN, 2)
        )
        self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]

    def features(self, frames: torch.Tensor) -> torch.Tensor:
        """Trunk features ``(B, feature_dim)`` of uint8 frames ``(B, H, W, 3)``."""
        x = frames.permute(0, 3, 1, 2)  # a channels-last view, no copy
        return self.trunk(x.to(torch.float32) * (1.0 / 255.0)).flatten(1)

    def forward(self, frames: torch.Tensor) -> NetworkOutput:
        """Q values and move logits of uint8 frames ``(B, H, W, 3)``."""
        z = self.features(frames)
        return NetworkOutput(self.q_head(z), self.move_head(z))

    def q_values(self, frames: torch.Tensor) -> torch.Tensor:
        """Q values only (skips the move head), ``(B, n_actions)``."""
        return self.q_head(self.features(frames))

    def parameter_count(self, part: str = "all") -> int:
        """Number of trainable parameters of ``part``.

        Args:
            part: ``"all"``, ``"trunk"``, ``"q_head"`` or ``"move_head"``.

        Raises:
            ConfigurationError: For another ``part``.
        """
        modules = {
            "all": self,
            "trunk": self.trunk,
            "q_head": self.q_head,
            "move_head": self.move_head,
        }
        if part not in modules:
            raise ConfigurationError(f"unknown part {part!r}; allowed: {', '.join(modules)}")
        return sum(p.numel() for p in modules[part].parameters() if p.requires_grad)
