r"""The tissue surface the software RCM keeps the arm above: a plane, or a height field.

:class:`~lapctl.kinematics.ArmCollisionModel` and
:class:`~lapctl.kinematics.RcmFollower` measure the arm's clearance from a
:class:`TissueSurface`: anything with ``height_m(x, y)`` and ``gradient(x, y)``
(arrays in, arrays out, world metres), such as scenario D's
:class:`~lapctl.sim.cavity.CavityShape`. The plane ``z = z_m``
(:class:`TissuePlane`, the default) has exact closed forms; a height field
given as two functions is a :class:`HeightField`. A surface may say where it
exists with an attribute ``half_extent_m`` (the square ``|x|, |y| <=
half_extent_m``, as ``CavityShape``); outside it there is no tissue.

The distance of a point :math:`p` from a height field :math:`z = h(x, y)`
(:func:`surface_distances`) is that from its tangent plane at the point's
:math:`(x, y)`,

.. math::

    d \approx \frac{p_z - h(p_x, p_y)}{\sqrt{1 + \lVert\nabla h\rVert^2}},
    \qquad n = \frac{(-\nabla h, 1)}{\sqrt{1 + \lVert\nabla h\rVert^2}},

then, ``refine`` times for the points that estimate puts within
:data:`REFINE_WITHIN_M`, that from the tangent plane at the foot of the last
estimate, :math:`(x, y)` of :math:`p - d\,n` (a fixed-point step towards the
closest surface point, where :math:`p - f` is along the normal). It is an
approximation, exact for a plane, close where the surface's radius of
curvature is large against the distance. Measured against a brute-force
distance to scenario D's floors (``CavityShape.random``, seeds 0 to 3; the
test in ``tests/kinematics/test_follower_cavity.py``): within 10 mm of the
floor, over by at most 0.1 mm (the tangent plane alone: 1 mm); at 10 to 20
mm, by 3.5 mm; farther, by up to about a third of the distance (steep bulges
beside the point). The clearance rows act within 30 mm and hold 5 mm, where
it is good to a tenth of a millimetre.

>>> import numpy as np
>>> bump = HeightField(lambda x, y: 0.01 * x, lambda x, y: (np.full_like(x, 0.01), 0 * y))
>>> r = surface_distances(bump, [[0.0, 0.0, 0.02]])
>>> round(float(r.distance_m[0]), 6), [round(float(v), 4) + 0.0 for v in r.normal[0]]
(0.019999, [-0.01, 0.0, 1.0])
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import check_int, is_number
from lapctl.errors import KinematicsError

__all__ = [
    "REFINE_WITHIN_M",
    "TissueSurface",
    "TissuePlane",
    "HeightField",
    "TabulatedSurface",
    "SurfaceDistances",
    "tissue_surface",
    "surface_distances",
]

#: Fixed-point steps of :func:`surface_distances` after the tangent plane at the point's (x, y).
DEFAULT_REFINE = 1
#: ... for the points whose estimate is within this (m): farther, a step may land on a steep
#: flank whose tangent plane passes far closer than the surface does (measured).
REFINE_WITHIN_M = 0.015


@runtime_checkable
class TissueSurface(Protocol):
    """A tissue surface ``z = height_m(x, y)`` (world, m) with its analytic gradient."""

    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> np.ndarray:
        """The height z (m) at world x, y (arrays broadcast together)."""
        ...

    def gradient(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(dz/dx, dz/dy)`` at world x, y."""
        ...


@dataclass(frozen=True)
class TissuePlane:
    """The plane ``z = z_m`` (the tissue of scenarios A to C, at ``z_m = 0``)."""

    z_m: float = 0.0

    def __post_init__(self) -> None:
        if not (is_number(self.z_m) and math.isfinite(self.z_m)):
            raise KinematicsError(
                f"the tissue plane's z_m must be a finite number, got {self.z_m!r}"
            )

    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> np.ndarray:
        """``z_m`` everywhere."""
        return np.full(np.broadcast(np.asarray(x_m), np.asarray(y_m)).shape, float(self.z_m))

    def gradient(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Zeros."""
        shape = np.broadcast(np.asarray(x_m), np.asarray(y_m)).shape
        return np.zeros(shape), np.zeros(shape)


@dataclass(frozen=True)
class HeightField:
    """A :class:`TissueSurface` from two functions of world ``(x, y)`` arrays.

    Args:
        height: ``height(x, y) -> z`` (m).
        slope: ``slope(x, y) -> (dz/dx, dz/dy)``.
        half_extent_m: The surface exists over ``|x|, |y| <= half_extent_m``
            (``None``: everywhere).
    """

    height: Callable[[np.ndarray, np.ndarray], ArrayLike]
    slope: Callable[[np.ndarray, np.ndarray], tuple[ArrayLike, ArrayLike]]
    half_extent_m: float | None = None

    def __post_init__(self) -> None:
        if not (callable(self.height) and callable(self.slope)):
            raise KinematicsError("a HeightField needs two callables: height(x, y) and slope(x, y)")
        e = self.half_extent_m
        if e is not None and not (is_number(e) and math.isfinite(e) and e > 0):
            raise KinematicsError(f"half_extent_m must be a finite number > 0 or None, got {e!r}")

    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> np.ndarray:
        """``height(x, y)`` as a float array."""
        return np.asarray(self.height(np.asarray(x_m, float), np.asarray(y_m, float)), float)

    def gradient(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``slope(x, y)`` as two float arrays."""
        gx, gy = self.slope(np.asarray(x_m, float), np.asarray(y_m, float))
        return np.asarray(gx, float), np.asarray(gy, float)


#: The most points a :class:`TabulatedSurface` samples (scenario D's cavity: 301 × 301).
MAX_TABLE_POINTS = 4_000_000


class TabulatedSurface:
    """A surface with a ``half_extent_m`` tabulated on a grid: bilinear height and gradient.

    The height and the analytic gradient are sampled once (at construction)
    every ``spacing_m`` over the square; between samples both are bilinear, in
    one lookup (:meth:`height_and_gradient`), whatever the surface costs to
    evaluate (a ``CavityShape``'s Gaussians). Outside the square: its edge's values.

    Args:
        surface: The surface (it must have ``half_extent_m``).
        spacing_m: The grid's spacing (m), in [1e-4, 0.05] (default 1 mm: on
            scenario D's floors, heights within about 0.03 mm of the surface's).

    Raises:
        KinematicsError: A surface without ``half_extent_m``, or a bad spacing.
    """

    def __init__(self, surface: TissueSurface, spacing_m: float = 0.001) -> None:
        e = half_extent(surface)
        if e is None:
            raise KinematicsError("only a surface with a half_extent_m can be tabulated")
        if not (is_number(spacing_m) and 1e-4 <= spacing_m <= 0.05):
            raise KinematicsError(f"spacing_m must be a number in [1e-4, 0.05], got {spacing_m!r}")
        n = max(1, math.ceil(2 * e / spacing_m))
        if (n + 1) ** 2 > MAX_TABLE_POINTS:  # 3 floats a point: about 100 MB at the cap
            raise KinematicsError(
                f"tabulating a {2 * e:g} m square every {spacing_m:g} m takes {(n + 1) ** 2} "
                f"points, over {MAX_TABLE_POINTS}: give a smaller half_extent_m or spacing_m"
            )
        t = np.linspace(-e, e, n + 1)
        x, y = np.meshgrid(t, t)  # row j: y = t[j]
        table = np.stack(_evaluate(surface, x, y), axis=-1)
        if table.shape != (n + 1, n + 1, 3) or not np.isfinite(table).all():
            raise KinematicsError(
                "the tissue surface's height or gradient is not finite on its square"
            )
        self.surface = surface
        self.half_extent_m = e
        self._n = n
        self._step = 2 * e / n
        self._table = table
        #: The highest sample (m).
        self.top_m = float(table[..., 0].max())

    def height_and_gradient(
        self, x_m: ArrayLike, y_m: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(z, dz/dx, dz/dy)`` at world x, y (bilinear between the grid's samples)."""
        e, n = self.half_extent_m, self._n
        u = (np.clip(np.asarray(x_m, float), -e, e) + e) / self._step
        v = (np.clip(np.asarray(y_m, float), -e, e) + e) / self._step
        i = np.minimum(u.astype(int), n - 1)
        j = np.minimum(v.astype(int), n - 1)
        fu, fv = (u - i)[..., None], (v - j)[..., None]
        t = self._table
        low = t[j, i] + fu * (t[j, i + 1] - t[j, i])
        high = t[j + 1, i] + fu * (t[j + 1, i + 1] - t[j + 1, i])
        r = low + fv * (high - low)
        return r[..., 0], r[..., 1], r[..., 2]

    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> np.ndarray:
        """The tabulated height (m)."""
        return self.height_and_gradient(x_m, y_m)[0]

    def gradient(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """The tabulated gradient."""
        return self.height_and_gradient(x_m, y_m)[1:]


def tissue_surface(surface: Any) -> TissueSurface:
    """The :class:`TissueSurface` that ``surface`` names.

    ``None`` is the plane ``z = 0``; a number ``z`` the plane ``z``; a pair of
    callables ``(height, slope)`` a :class:`HeightField`; an object with
    callable ``height_m`` and ``gradient`` (a ``CavityShape``) itself.

    Raises:
        KinematicsError: For anything else, or a bad ``half_extent_m``.
    """
    if surface is None:
        return TissuePlane()
    if is_number(surface):
        return TissuePlane(surface)
    if isinstance(surface, tuple) and len(surface) == 2 and all(map(callable, surface)):
        return HeightField(*surface)
    if callable(getattr(surface, "height_m", None)) and callable(
        getattr(surface, "gradient", None)
    ):
        half_extent(surface)  # checked now, not at the first QP
        return surface  # type: ignore[no-any-return]
    raise KinematicsError(
        "the tissue surface must be None, a number (a plane's z), a pair of callables "
        f"(height, slope) or an object with height_m(x, y) and gradient(x, y), got {surface!r}"
    )


def half_extent(surface: TissueSurface) -> float | None:
    """The surface's ``half_extent_m`` (where it exists), or ``None`` (everywhere)."""
    e = getattr(surface, "half_extent_m", None)
    if e is not None and not (is_number(e) and math.isfinite(e) and e > 0):
        raise KinematicsError(
            f"the tissue surface's half_extent_m must be a finite number > 0, got {e!r}"
        )
    return None if e is None else float(e)


class SurfaceDistances(NamedTuple):
    """Signed distances (n,) (m; negative below the surface) and unit normals (n, 3) (world)."""

    distance_m: np.ndarray
    normal: np.ndarray


def _evaluate(
    surface: TissueSurface, x: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Height and gradient at ``(x, y)``, each of ``x``'s shape (a constant is broadcast).

    Raises:
        KinematicsError: When the surface returns values of another shape.
    """
    g = surface.gradient(x, y)
    try:
        gx, gy = g
        out = [np.broadcast_to(np.asarray(v, dtype=float), x.shape)
               for v in (surface.height_m(x, y), gx, gy)]  # fmt: skip
    except (TypeError, ValueError):
        raise KinematicsError(
            f"a tissue surface's height_m and gradient must give one value per point (x of shape "
            f"{x.shape}), got {np.shape(surface.height_m(x, y))} and a gradient {g!r:.60}"
        ) from None
    return out[0], out[1], out[2]


def _tangent(
    surface: TissueSurface, p: np.ndarray, x: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distance of points ``p`` from the tangent planes at ``(x, y)`` and their unit normals."""
    if isinstance(surface, TabulatedSurface):  # one lookup for both
        z, gx, gy = surface.height_and_gradient(x, y)
    else:
        z, gx, gy = _evaluate(surface, x, y)
    norm = np.sqrt(1.0 + gx * gx + gy * gy)
    n = np.stack([-gx / norm, -gy / norm, 1.0 / norm], axis=-1)
    d = (p[:, 0] - x) * n[:, 0] + (p[:, 1] - y) * n[:, 1] + (p[:, 2] - z) * n[:, 2]
    return d, n


def surface_distances(
    surface: TissueSurface, points: ArrayLike, refine: int = DEFAULT_REFINE
) -> SurfaceDistances:
    """Approximate signed distances of world points from a height field (module docstring).

    Points outside the surface's ``half_extent_m`` square are infinitely far
    (no tissue there); feet that would leave the square are held on its edge.

    Args:
        surface: The surface.
        points: (n, 3) world points (m).
        refine: Fixed-point steps after the tangent plane at each point's (x, y)
            (0: that tangent plane only), for the points within :data:`REFINE_WITHIN_M`.

    Raises:
        KinematicsError: Points not (n, 3) finite, a bad ``refine``, or a
            surface that gives non-finite heights or gradients there.
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or not np.isfinite(p).all():
        raise KinematicsError(f"points must be finite, of shape (n, 3), got {p.shape}")
    refine = check_int(refine, "refine", 0, error=KinematicsError)
    return _distances(surface, p, refine, half_extent(surface))


def _distances(
    surface: TissueSurface, p: np.ndarray, refine: int, e: float | None
) -> SurfaceDistances:
    """:func:`surface_distances` of checked (n, 3) points, the half extent ``e`` given."""
    x, y = p[:, 0], p[:, 1]
    d, n = _tangent(surface, p, x, y)
    for _ in range(refine):
        near = np.flatnonzero(d < REFINE_WITHIN_M)
        if not len(near):
            break
        fx, fy = x[near] - d[near] * n[near, 0], y[near] - d[near] * n[near, 1]
        if e is not None:
            fx, fy = np.clip(fx, -e, e), np.clip(fy, -e, e)
        d, n = d.copy(), n.copy()
        d[near], n[near] = _tangent(surface, p[near], fx, fy)
    checked = isinstance(surface, TabulatedSurface)  # finite by construction
    if not checked and not (np.isfinite(d).all() and np.isfinite(n).all()):
        raise KinematicsError(
            "the tissue surface's height or gradient is not finite at some points"
        )
    if e is not None:
        d = np.where((np.abs(x) <= e) & (np.abs(y) <= e), d, np.inf)
    return SurfaceDistances(d, n)
