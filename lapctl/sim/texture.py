"""Procedural tissue textures: plain red (scenarios A and C) and a seeded tissue-like one (B).

The B texture stands in for the paper's real surgical photograph: a mottled red
base, branching darker vessels and small specular highlights; the same seed always
gives the same texture.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["plain_tissue_texture", "tissue_texture", "smooth_noise", "draw_vessels"]

_BASE_RED = np.array([0.72, 0.12, 0.10])


def plain_tissue_texture(size: int = 64) -> np.ndarray:
    """A uniform red texture (scenario A), uint8 (size, size, 3)."""
    img = np.empty((size, size, 3), dtype=np.uint8)
    img[:] = np.round(_BASE_RED * 255).astype(np.uint8)
    return img


def smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Bilinearly upsampled random grid in [0, 1] (value noise)."""
    grid = rng.random((cells + 1, cells + 1))
    t = np.linspace(0, cells, size, endpoint=False)
    i = t.astype(int)
    f = t - i
    f = f * f * (3 - 2 * f)
    a = grid[np.ix_(i, i)]
    b = grid[np.ix_(i, i + 1)]
    c = grid[np.ix_(i + 1, i)]
    d = grid[np.ix_(i + 1, i + 1)]
    fx = f[None, :]
    fy = f[:, None]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def draw_vessels(rng: np.random.Generator, size: int, n_roots: int) -> np.ndarray:
    """A map in [0, 1] of branching vessels: random walks drawn as tapering lines."""
    acc = np.zeros((size, size), dtype=np.float32)
    stack = [
        (rng.uniform(0, size), rng.uniform(0, size), rng.uniform(0, 2 * np.pi), size * 0.012)
        for _ in range(n_roots)
    ]
    segments = 0
    while stack and segments < 600:
        x, y, heading, width = stack.pop()
        for _ in range(int(rng.integers(10, 25))):
            heading += rng.normal(0, 0.3)
            step = size * 0.02
            nx, ny = x + step * np.cos(heading), y + step * np.sin(heading)
            p0, p1 = (int(x * 16), int(y * 16)), (int(nx * 16), int(ny * 16))
            cv2.line(acc, p0, p1, 1.0, max(1, int(round(width))), cv2.LINE_AA, 4)
            x, y = nx, ny
            segments += 1
            if not (0 <= x < size and 0 <= y < size):
                break
            if rng.random() < 0.15 and width > 1.0:
                stack.append(
                    (x, y, heading + rng.choice([-1, 1]) * rng.uniform(0.5, 1.1), width * 0.7)
                )
            width *= 0.97
    return cv2.GaussianBlur(acc, (0, 0), sigmaX=max(0.6, size / 500)).astype(np.float64)


def tissue_texture(seed: int, size: int = 256) -> np.ndarray:
    """A tissue-like texture (scenario B), uint8 (size, size, 3), deterministic in ``seed``.

    >>> a = tissue_texture(3, size=64)
    >>> a.shape, a.dtype.name, bool((a == tissue_texture(3, size=64)).all())
    ((64, 64, 3), 'uint8', True)
    """
    rng = np.random.default_rng(seed)
    mottle = 0.6 * smooth_noise(rng, size, 6) + 0.4 * smooth_noise(rng, size, 18)
    base = _BASE_RED[None, None, :] * (0.75 + 0.45 * mottle[..., None])
    # yellowish fat patches
    fat = np.clip((smooth_noise(rng, size, 4) - 0.72) * 5.0, 0, 1)[..., None]
    base = base * (1 - 0.6 * fat) + np.array([0.85, 0.62, 0.35]) * 0.6 * fat
    vessels = draw_vessels(rng, size, n_roots=int(rng.integers(3, 6)))[..., None]
    base = base * (1 - 0.65 * vessels) + np.array([0.35, 0.03, 0.08]) * 0.65 * vessels
    # specular highlights: small bright spots
    spots = np.clip((smooth_noise(rng, size, 24) - 0.85) * 8.0, 0, 1)[..., None]
    base = base * (1 - 0.7 * spots) + 0.7 * spots * np.array([1.0, 0.92, 0.9])
    return np.clip(np.round(base * 255), 0, 255).astype(np.uint8)
