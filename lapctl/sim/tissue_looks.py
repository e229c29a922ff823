"""Procedural tissue looks for the abdominal cavity: liver, bowel, fat and peritoneum.

Seeded textures from the helpers of :mod:`lapctl.sim.texture` (``docs/concepts/optics.rst``,
"Tissue looks"); :func:`write_tissue_look` writes one as a PNG for ``p.loadTexture``.

>>> a = tissue_look_texture("liver", seed=1, size=64)
>>> a.shape, a.dtype.name, bool((a == tissue_look_texture("liver", seed=1, size=64)).all())
((64, 64, 3), 'uint8', True)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from lapctl._files import atomic_write_file
from lapctl._validation import check_int, check_seed, choice
from lapctl.errors import ConfigurationError, SimulationError
from lapctl.sim.texture import draw_vessels, smooth_noise

__all__ = ["TISSUE_LOOKS", "tissue_look_texture", "write_tissue_look"]

#: The tissue looks, by name.
TISSUE_LOOKS: tuple[str, ...] = ("liver", "bowel", "fat", "peritoneum")


@dataclass(frozen=True)
class _Recipe:
    """How one look is painted (colours are linear RGB in [0, 1])."""

    base: tuple[float, float, float]
    mottle: float  #: amplitude of the coarse brightness variation
    fine_cells: int  #: cells of the fine noise across the texture (lobules, grain)
    fine: float  #: amplitude of the fine noise
    vessel: tuple[float, float, float]
    vessel_strength: float
    vessel_roots: tuple[int, int]  #: number of vessel trees drawn from [low, high)
    spots: int  #: number of wet specular spots
    lobule_cells: int = 0  #: Voronoi lobules across the texture (0: none)
    lobule_border: tuple[float, float, float] = (0.0, 0.0, 0.0)
    folds: float = 0.0  #: depth of the bowel's folds (0: none)
    fat: float = 0.0  #: amount of fat patches


# fmt: off
_RECIPES: dict[str, _Recipe] = {
    "liver": _Recipe(base=(0.46, 0.11, 0.09), mottle=0.20, fine_cells=48, fine=0.14,
                     vessel=(0.26, 0.04, 0.05), vessel_strength=0.5, vessel_roots=(2, 4), spots=70),
    "bowel": _Recipe(base=(0.80, 0.44, 0.40), mottle=0.15, fine_cells=32, fine=0.06,
                     vessel=(0.62, 0.10, 0.12), vessel_strength=0.6, vessel_roots=(4, 7), spots=45,
                     folds=0.28, fat=0.35),
    "fat": _Recipe(base=(0.93, 0.78, 0.42), mottle=0.10, fine_cells=24, fine=0.05,
                   vessel=(0.72, 0.22, 0.14), vessel_strength=0.45, vessel_roots=(2, 4), spots=60,
                   lobule_cells=60, lobule_border=(0.78, 0.42, 0.22)),
    "peritoneum": _Recipe(base=(0.90, 0.76, 0.72), mottle=0.08, fine_cells=20, fine=0.05,
                          vessel=(0.72, 0.14, 0.16), vessel_strength=0.75, vessel_roots=(8, 12),
                          spots=35, fat=0.15),
}
# fmt: on
_FAT_RGB = np.array([0.90, 0.72, 0.38])
_SPOT_RGB = np.array([1.0, 0.96, 0.94])


def _lobule_borders(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """A map in [0, 1] of the borders between Voronoi cells around random points.

    ``cv2.distanceTransformWithLabels`` labels each pixel with its nearest
    point; a border is where the label changes.
    """
    seeds = np.full((size, size), 255, dtype=np.uint8)
    pts = rng.integers(0, size, size=(cells, 2))
    seeds[pts[:, 1], pts[:, 0]] = 0
    _, labels = cv2.distanceTransformWithLabels(
        seeds, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    border = np.zeros((size, size), dtype=np.float32)
    border[:, 1:] += labels[:, 1:] != labels[:, :-1]
    border[1:, :] += labels[1:, :] != labels[:-1, :]
    blurred = cv2.GaussianBlur(np.minimum(border, 1.0), (0, 0), max(0.7, size / 400))
    return np.clip(blurred * 2.0, 0.0, 1.0).astype(np.float64)


def _wet_spots(rng: np.random.Generator, size: int, count: int) -> np.ndarray:
    """A map in [0, 1] of ``count`` small soft highlights (wet tissue's specular spots).

    Each is a small ellipse of random size and direction, blurred, with a
    saturated core.
    """
    acc = np.zeros((size, size), dtype=np.float32)
    for _ in range(count):
        centre = rng.uniform(0, size, 2)
        axes = size * np.array([rng.uniform(0.003, 0.012), rng.uniform(0.0015, 0.005)])
        c = (round(centre[0] * 16), round(centre[1] * 16))
        ax = (max(1, round(axes[0] * 16)), max(1, round(axes[1] * 16)))
        cv2.ellipse(acc, c, ax, float(rng.uniform(0, 180)), 0, 360, 1.0, -1, cv2.LINE_AA, 4)
    blurred = cv2.GaussianBlur(acc, (0, 0), max(0.6, size / 400))
    return np.clip(blurred * 1.6, 0.0, 1.0).astype(np.float64)


def _mix(
    base: np.ndarray, colour: np.ndarray | tuple[float, ...], amount: np.ndarray
) -> np.ndarray:
    """``base`` blended towards ``colour`` by ``amount`` (H, W) in [0, 1]."""
    a = amount[..., None]
    return base * (1 - a) + np.asarray(colour) * a


def tissue_look_texture(look: str, seed: int, size: int = 512) -> np.ndarray:
    """A seeded texture of one tissue look, uint8 RGB (size, size, 3).

    Args:
        look: One of :data:`TISSUE_LOOKS`.
        seed: Seed of the texture (an integer >= 0); the same look and seed
            give the same texture.
        size: Side in pixels, in [16, 4096].

    Raises:
        ConfigurationError: An unknown look, a bad seed or size.
    """
    choice(look, TISSUE_LOOKS, "tissue look")
    check_seed(seed, allow_none=False)
    check_int(size, "size", 16, 4096)
    r = _RECIPES[look]
    # one stream per look: the looks of one seed are not the same pattern recoloured
    rng = np.random.default_rng([int(seed), TISSUE_LOOKS.index(look)])
    coarse = smooth_noise(rng, size, 5)
    # value noise is blocky at fine scales: soften it over a third of a cell
    fine = cv2.GaussianBlur(smooth_noise(rng, size, r.fine_cells), (0, 0), size / r.fine_cells / 3)
    shade = 1.0 + r.mottle * (coarse - 0.5) * 2 + r.fine * (fine - 0.5) * 2
    img = np.asarray(r.base)[None, None, :] * shade[..., None]
    if r.folds > 0:  # bowel loops: wavy grooves across the texture
        warp = smooth_noise(rng, size, 4)
        y = np.linspace(0, 1, size)[:, None]
        phase = 2 * np.pi * (7 * y + 1.2 * warp)
        groove = (0.5 + 0.5 * np.cos(phase)) ** 3
        img *= (1 - r.folds * groove)[..., None]
    if r.lobule_cells:
        img = _mix(img, r.lobule_border, 0.6 * _lobule_borders(rng, size, r.lobule_cells))
    if r.fat > 0:
        fat = np.clip((smooth_noise(rng, size, 6) - (1 - r.fat)) * 4.0, 0, 1)
        img = _mix(img, _FAT_RGB, 0.8 * fat)
    lo, hi = r.vessel_roots
    vessels = draw_vessels(rng, size, n_roots=int(rng.integers(lo, hi)))
    img = _mix(img, r.vessel, r.vessel_strength * vessels)
    img = _mix(img, _SPOT_RGB, _wet_spots(rng, size, r.spots))
    return np.clip(np.round(img * 255), 0, 255).astype(np.uint8)


def write_tissue_look(path: str | os.PathLike[str], look: str, seed: int, size: int = 512) -> Path:
    """Write :func:`tissue_look_texture` as a PNG at ``path`` (whole or not at all).

    The folder must exist. Returns the path.

    Raises:
        ConfigurationError: Bad arguments, or a path that does not end in ``.png``.
        SimulationError: OpenCV could not encode the image.
    """
    target = Path(path)
    if target.suffix.lower() != ".png":
        raise ConfigurationError(f"the texture file must end in .png, got {target.name!r}")
    img = tissue_look_texture(look, seed, size)
    ok, data = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    if not ok:
        raise SimulationError(f"OpenCV could not encode the {look} texture as PNG")
    payload = data.tobytes()
    return atomic_write_file(target, lambda fh: fh.write(payload))
