"""DrQ's random shift of a batch of frames (``DQNConfig.augment_shift``).

DrQ (Kostrikov, Yarats and Fergus, *Image augmentation is all you need:
regularizing deep reinforcement learning from pixels*, ICLR 2021) pads each
frame by ``pad`` pixels, repeating its border (replicate padding), and crops it
back to its size at an offset drawn uniformly from ``{0, ..., 2 pad}`` in each
axis, independently for every frame. The update applies it to the sampled
observations and, with their own draws, to the next observations.

:func:`shift_frames` does the pad and crop as one integer-index gather, without
building the padded frame: output pixel ``(i, j)`` is input pixel
``(clamp(i + oy - pad), clamp(j + ox - pad))``, which is what cropping the
replicate-padded frame at ``(oy, ox)`` gives. Frames keep their dtype (uint8
stays uint8) and device.

>>> import torch
>>> frame = torch.arange(16, dtype=torch.uint8).reshape(1, 4, 4, 1)
>>> shift_frames(frame, torch.tensor([[1, 2]]), pad=1)[0, ..., 0]
tensor([[ 1,  2,  3,  3],
        [ 5,  6,  7,  7],
        [ 9, 10, 11, 11],
        [13, 14, 15, 15]], dtype=torch.uint8)
"""

from __future__ import annotations

import torch

from lapctl._validation import check_int
from lapctl.errors import ConfigurationError

__all__ = ["random_shift", "shift_frames", "draw_offsets"]


def _check(frames: torch.Tensor, pad: int) -> int:
    """``pad`` as an int, once it and ``frames`` are checked."""
    pad = check_int(pad, "pad", 0)
    if not isinstance(frames, torch.Tensor) or frames.ndim != 4:
        shape = tuple(frames.shape) if isinstance(frames, torch.Tensor) else type(frames).__name__
        raise ConfigurationError(f"frames must be a (B, H, W, C) tensor, got {shape}")
    return pad


def draw_offsets(n: int, pad: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """``n`` crop offsets ``(oy, ox)``, each uniform in ``{0, ..., 2 pad}``: ``(n, 2)`` int64, CPU.

    Drawn on the CPU from ``generator`` (torch's global CPU generator when
    ``None``, which the trainer seeds and checkpoints), whatever device the
    frames are on.
    """
    return torch.randint(0, 2 * pad + 1, (n, 2), generator=generator, dtype=torch.int64)


def shift_frames(frames: torch.Tensor, offsets: torch.Tensor, pad: int) -> torch.Tensor:
    """Crop each replicate-padded frame of ``frames`` ``(B, H, W, C)`` at its ``offsets`` row.

    ``offsets`` is ``(B, 2)``: the crop's row and column ``(oy, ox)`` in the
    frame padded by ``pad``; ``(pad, pad)`` leaves a frame as it is. Content
    moves by ``pad - oy`` rows and ``pad - ox`` columns.

    Raises:
        ConfigurationError: Frames that are not ``(B, H, W, C)``, offsets that
            are not ``(B, 2)`` in ``[0, 2 pad]``, or a negative ``pad``.
    """
    pad = _check(frames, pad)
    b, h, w, _ = frames.shape
    offsets = torch.as_tensor(offsets).to(device=frames.device, dtype=torch.int64)
    if tuple(offsets.shape) != (b, 2):
        raise ConfigurationError(f"offsets must be ({b}, 2), got {tuple(offsets.shape)}")
    if b and (int(offsets.min()) < 0 or int(offsets.max()) > 2 * pad):
        raise ConfigurationError(f"offsets must lie in [0, {2 * pad}] (pad {pad})")
    dev = frames.device
    rows = (torch.arange(h, device=dev)[None, :] + offsets[:, :1] - pad).clamp_(0, h - 1)
    cols = (torch.arange(w, device=dev)[None, :] + offsets[:, 1:] - pad).clamp_(0, w - 1)
    batch = torch.arange(b, device=dev)[:, None, None]
    return frames[batch, rows[:, :, None], cols[:, None, :]]


def random_shift(
    frames: torch.Tensor, pad: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """DrQ's random shift: each frame shifted by its own offsets (:func:`draw_offsets`).

    ``pad=0`` returns ``frames`` themselves and draws nothing.

    Raises:
        ConfigurationError: As :func:`shift_frames`.
    """
    pad = _check(frames, pad)
    if pad == 0:
        return frames
    return shift_frames(frames, draw_offsets(frames.shape[0], pad, generator), pad)
