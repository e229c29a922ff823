"""The abdominal cavity's wall as a mesh file: a curved floor with organ-like bulges.

:class:`CavityShape` is a height field over the tissue patch's square (a bowl plus
Gaussian bulges, :class:`Bulge`); :func:`write_cavity_obj` writes it as a Wavefront
OBJ, since the scene is built only from files that every renderer loads
(``docs/concepts/optics.rst``, "The cavity floor").

>>> shape = CavityShape()
>>> round(float(shape.height_m(0.0, 0.0)), 4), round(float(shape.height_m(0.15, 0.0)), 4)
(0.0069, 0.03)
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from lapctl._files import atomic_write_file
from lapctl._validation import check_int, check_seed, is_number
from lapctl.errors import ConfigurationError
from lapctl.sim.meshes import TISSUE_HALF_EXTENT_M

__all__ = [
    "Bulge",
    "CavityShape",
    "DEFAULT_BULGES",
    "MAX_HEIGHT_M",
    "RELIEF_M",
    "cavity_obj",
    "cavity_triangles",
    "write_cavity_obj",
]


#: The least height span (m) of a :meth:`CavityShape.random` floor over ``|x|, |y| <= 5 cm``.
RELIEF_M = 0.03
#: The greatest height (m) of a :meth:`CavityShape.random` floor within 8 cm of the centre
#: (the scope's home position is 10 cm above ``z = 0``).
MAX_HEIGHT_M = 0.05


@dataclass(frozen=True)
class Bulge:
    """One smooth bulge of the cavity floor: ``height · exp(-|p - centre|² / (2 radius²))``.

    Args:
        x_m: Centre, x (m, world frame).
        y_m: Centre, y (m).
        radius_m: Standard deviation of the Gaussian (m), in [0.005, 0.2].
        height_m: Height at the centre (m), in [-0.08, 0.08] (negative: a hollow).
    """

    x_m: float
    y_m: float
    radius_m: float
    height_m: float

    def __post_init__(self) -> None:
        limits = {"x_m": (-1.0, 1.0), "y_m": (-1.0, 1.0), "radius_m": (0.005, 0.2)}
        _check_numbers(self, {**limits, "height_m": (-0.08, 0.08)}, "bulge ")


def _check_numbers(obj: object, limits: dict[str, tuple[float, float]], what: str = "") -> None:
    for name, (low, high) in limits.items():
        v = getattr(obj, name)
        if not (is_number(v) and math.isfinite(v) and low <= v <= high):
            raise ConfigurationError(
                f"{what}{name} must be a number in [{low:g}, {high:g}], got {v!r}"
            )


#: The default floor under the scope's home view (which spans about ±7 cm at
#: z = 0): a liver-like lobe, bowel loops and a fat pad, 1.8 to 4 cm high.
DEFAULT_BULGES: tuple[Bulge, ...] = (
    Bulge(0.035, -0.025, 0.022, 0.040),
    Bulge(-0.040, 0.030, 0.018, 0.028),
    Bulge(0.010, 0.050, 0.014, 0.020),
    Bulge(-0.045, -0.040, 0.020, 0.032),
    Bulge(0.060, 0.050, 0.016, 0.018),
)


@dataclass(frozen=True)
class CavityShape:
    r"""The cavity floor's height field :math:`z(x, y)` (m) and how it is meshed.

    .. math::

        z = b \, \frac{x^2 + y^2}{h^2} + \sum_i H_i
            \exp\left(-\frac{(x - x_i)^2 + (y - y_i)^2}{2 r_i^2}\right)

    Args:
        half_extent_m: Half side ``h`` of the square patch (m), in [0.02, 1]
            (default: the tissue patch's, :data:`~lapctl.sim.meshes.TISSUE_HALF_EXTENT_M`).
        bowl_m: Rise ``b`` of the curved wall at distance ``h`` from the centre
            (m), in [-0.1, 0.1] (default 0.03).
        bulges: A tuple of :class:`Bulge` (default :data:`DEFAULT_BULGES`).
        resolution: Grid cells per side of the mesh, in [2, 512] (default 48:
            cells of 6.25 mm, under 0.5 mm from the height field for the default
            bulges; each cell is two triangles).
        uv_repeat: How many times the texture repeats across the patch, in
            (0, 64] (default 1).
    """

    half_extent_m: float = TISSUE_HALF_EXTENT_M
    bowl_m: float = 0.03
    bulges: tuple[Bulge, ...] = DEFAULT_BULGES
    resolution: int = 48
    uv_repeat: float = 1.0

    def __post_init__(self) -> None:
        _check_numbers(self, {"half_extent_m": (0.02, 1.0), "bowl_m": (-0.1, 0.1)})
        if not isinstance(self.bulges, tuple) or not all(isinstance(g, Bulge) for g in self.bulges):
            raise ConfigurationError("bulges must be a tuple of Bulge")
        check_int(self.resolution, "resolution", 2, 512)
        u = self.uv_repeat
        if not (is_number(u) and math.isfinite(u) and 0 < u <= 64):
            raise ConfigurationError(f"uv_repeat must be a number in (0, 64], got {u!r}")

    @classmethod
    def random(cls, seed: int, bulges: int = 5) -> CavityShape:
        """A seeded floor with ``bulges`` bulges (in [1, 12]) under the home view.

        The first bulge is 3 to 4 cm high within 3 cm of the centre; the others
        are 0.8 to 3.5 cm high, 1.2 to 3.5 cm wide (standard deviation), within
        8 cm of the centre. Draws whose heights over ``|x|, |y| <= 5 cm`` span
        less than :data:`RELIEF_M`, or that rise above :data:`MAX_HEIGHT_M`
        within 8 cm of the centre, are redrawn: every floor has that relief
        under the home view and stays 5 cm below the scope's home position.
        """
        check_seed(seed, allow_none=False)
        check_int(bulges, "bulges", 1, 12)
        rng = np.random.default_rng(int(seed))
        g = np.linspace(-0.05, 0.05, 21)
        x, y = np.meshgrid(g, g)
        xw, yw = np.meshgrid(np.linspace(-0.08, 0.08, 33), np.linspace(-0.08, 0.08, 33))
        while True:  # redrawn (from the same stream) until the relief is there
            cx, cy = (float(c) for c in rng.uniform(-0.03, 0.03, 2))
            out = [Bulge(cx, cy, float(rng.uniform(0.015, 0.03)), float(rng.uniform(0.03, 0.04)))]
            for _ in range(int(bulges) - 1):
                bx, by = (float(c) for c in rng.uniform(-0.08, 0.08, 2))
                out.append(
                    Bulge(
                        bx, by, float(rng.uniform(0.012, 0.035)), float(rng.uniform(0.008, 0.035))
                    )
                )
            shape = cls(bulges=tuple(out))
            z = shape.height_m(x, y)
            if z.max() - z.min() >= RELIEF_M and shape.height_m(xw, yw).max() <= MAX_HEIGHT_M:
                return shape

    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> np.ndarray:
        """The floor's height z (m) at world x, y (arrays broadcast together)."""
        x, y = np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float)
        z = self.bowl_m * (x * x + y * y) / self.half_extent_m**2
        for _, e in self._bulges(x, y):
            z = z + e
        return np.asarray(z)

    def _bulges(self, x: np.ndarray, y: np.ndarray) -> list[tuple[Bulge, np.ndarray]]:
        return [
            (g, g.height_m * np.exp(-((x - g.x_m) ** 2 + (y - g.y_m) ** 2) / (2 * g.radius_m**2)))
            for g in self.bulges
        ]

    def gradient(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """The height field's derivatives dz/dx, dz/dy at world x, y (analytic)."""
        x, y = np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float)
        zx = 2 * self.bowl_m * x / self.half_extent_m**2
        zy = 2 * self.bowl_m * y / self.half_extent_m**2
        for g, e in self._bulges(x, y):
            zx = zx - e * (x - g.x_m) / g.radius_m**2
            zy = zy - e * (y - g.y_m) / g.radius_m**2
        return np.asarray(zx), np.asarray(zy)


def _grid(s: CavityShape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mesh grid's x, y (each (n + 1, n + 1); row j: y = ticks[j]) and heights."""
    n, h = int(s.resolution), s.half_extent_m
    ticks = np.linspace(-h, h, n + 1)
    x, y = np.meshgrid(ticks, ticks)
    return x, y, s.height_m(x, y)


def _cells(n: int) -> np.ndarray:
    """0-based vertex indices (2 n², 3) of the grid's triangles, counter-clockwise from +z."""
    j, i = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (j * (n + 1) + i).ravel()
    b, c, d = a + 1, a + n + 2, a + n + 1
    return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1).reshape(-1, 3)


def _shape(shape: CavityShape | None) -> CavityShape:
    s = CavityShape() if shape is None else shape
    if not isinstance(s, CavityShape):
        raise ConfigurationError(f"shape must be a CavityShape, got {type(s).__name__}")
    return s


def cavity_triangles(shape: CavityShape | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The floor's mesh as arrays: vertices (N, 3) m and 0-based triangles (M, 3).

    The same vertices and triangles, in the same order, as :func:`cavity_obj`
    writes (for a collision model of the mesh the renderer draws).

    >>> v, t = cavity_triangles(CavityShape(resolution=4))
    >>> v.shape, t.shape, t[:2].tolist()
    ((25, 3), (32, 3), [[0, 1, 6], [0, 6, 5]])
    """
    s = _shape(shape)
    x, y, z = _grid(s)
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1), _cells(int(s.resolution))


def cavity_obj(shape: CavityShape | None = None, name: str = "") -> str:
    """Wavefront OBJ text of the cavity floor: a grid of the height field, facing +z.

    ``(resolution + 1)²`` vertices with texture coordinates ``(x + h, y + h) /
    2h`` (times ``uv_repeat``) and unit normals from the analytic gradient
    (smooth shading), two counter-clockwise triangles per cell.

    >>> text = cavity_obj(CavityShape(resolution=4))
    >>> sum(line.startswith("v ") for line in text.splitlines()), sum(
    ...     line.startswith("f ") for line in text.splitlines())
    (25, 32)
    """
    s = _shape(shape)
    n, h = int(s.resolution), s.half_extent_m
    x, y, z = _grid(s)
    zx, zy = s.gradient(x, y)
    normals = np.stack([-zx, -zy, np.ones_like(zx)], axis=-1)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    uv = np.stack([(x + h) / (2 * h), (y + h) / (2 * h)], axis=-1) * s.uv_repeat
    lines = [
        f"# lapctl {name or 'cavity'}: height field over a square of half extent "
        f"{h * 1000:g} mm, {n}x{n} cells, bowl {s.bowl_m * 1000:g} mm, {len(s.bulges)} bulges",
        "# written by lapctl.sim.cavity (cavity_obj); do not edit",
    ]
    lines += [
        f"v {a:.7f} {b:.7f} {c:.7f}"
        for a, b, c in zip(x.ravel(), y.ravel(), z.ravel(), strict=True)
    ]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in uv.reshape(-1, 2)]
    lines += [f"vn {a:.6f} {b:.6f} {c:.6f}" for a, b, c in normals.reshape(-1, 3)]

    lines += [f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}" for a, b, c in _cells(n) + 1]
    return "\n".join(lines) + "\n"


def write_cavity_obj(
    path: str | os.PathLike[str], shape: CavityShape | None = None, name: str = ""
) -> Path:
    """Write :func:`cavity_obj` to ``path`` (whole or not at all); returns the path.

    The folder must exist. PyBullet caches meshes by file name, so write
    different shapes to different names.

    Raises:
        ConfigurationError: A path that does not end in ``.obj``, or a bad shape.
    """
    target = Path(path)
    if target.suffix.lower() != ".obj":
        raise ConfigurationError(f"the mesh file must end in .obj, got {target.name!r}")
    data = cavity_obj(shape, name=name or target.stem).encode()
    return atomic_write_file(target, lambda fh: fh.write(data))
