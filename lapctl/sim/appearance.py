"""Appearance randomisation for scenario D: the documented ranges and the values drawn from them.

With ``randomize=True`` scenario D draws an :class:`Appearance` at each reset from the
reset's seed (:func:`draw_appearance`) within :class:`AppearanceRanges`, whose defaults
are part of the API; ``docs/concepts/optics.rst`` ("Appearance randomisation") gives the
table and the measurement behind the marker's hue range. :func:`camera_from_info` reads
the scope's calibration back from ``info["appearance"]``.
"""

from __future__ import annotations

import colorsys
import functools
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import as_finite_vector, check_int, check_seed, choice, is_number
from lapctl.camera import DEFAULT_FOV_Y_DEG, CameraIntrinsics, LensDistortion
from lapctl.errors import ConfigurationError
from lapctl.sim.optics import OPTICS_LIMITS, EndoscopeOptics, check_rgb
from lapctl.sim.tissue_looks import TISSUE_LOOKS

__all__ = [
    "Appearance",
    "AppearanceRanges",
    "APPEARANCE_LIMITS",
    "draw_appearance",
    "camera_from_info",
]

#: The hard limits of each drawn number (what :class:`Appearance` accepts); a
#: range of :class:`AppearanceRanges` must lie inside them.
APPEARANCE_LIMITS: dict[str, tuple[float, float]] = {
    "hue_shift_deg": (-180.0, 180.0),
    "saturation_scale": (0.0, 3.0),
    "brightness_scale": (0.0, 3.0),
    "light_gain": OPTICS_LIMITS["light_gain"],
    "ambient": OPTICS_LIMITS["ambient"],
    "specular_coeff": (0.0, 1.0),
    "noise_std": OPTICS_LIMITS["noise_std"],
    "smoke_density_per_m": OPTICS_LIMITS["smoke_density_per_m"],
    "lens_k1": (-0.5, 0.5),
    "lens_k2": (-0.5, 0.5),
    "fov_y_deg": (1.0, 170.0),
    "marker_hue_shift_deg": (-180.0, 180.0),
}
#: The numbers, in the order :func:`draw_appearance` draws them.
_NUMBERS: tuple[str, ...] = tuple(APPEARANCE_LIMITS)
#: The renderer's specular coefficient in scenarios A to C (``lightSpecularCoeff``).
_SPECULAR_COEFF = 0.15
#: A square camera at the largest field of view of the ranges checks that no lens folds.
_CHECK_SIZE = 128


def _check_number(value: Any, name: str) -> float:
    low, high = APPEARANCE_LIMITS[name]
    if not (is_number(value) and math.isfinite(value) and low <= value <= high):
        raise ConfigurationError(f"{name} must be a number in [{low:g}, {high:g}], got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Appearance:
    r"""How scenario D looks in one episode (drawn by :func:`draw_appearance`).

    Attributes:
        tissue_look: One of :data:`~lapctl.sim.tissue_looks.TISSUE_LOOKS`.
        tissue_seed: Seed of the look's texture
            (:func:`~lapctl.sim.tissue_looks.tissue_look_texture`), >= 0.
        hue_shift_deg: Hue shift of the tissue (degrees, added, wraps around).
        saturation_scale: Factor on the tissue's saturation (HSV, clipped to 1).
        brightness_scale: Factor on the tissue's brightness (HSV value, clipped to 1).
        light_gain: The tip light's gain :math:`P` (:class:`~lapctl.sim.optics.EndoscopeOptics`).
        ambient: The ambient level :math:`a` (the optics').
        specular_coeff: The renderer's specular coefficient (PyBullet's
            ``lightSpecularCoeff``; 0.15 in scenarios A to C).
        noise_std: The sensor's read noise :math:`\sigma_r` (the optics').
        smoke_density_per_m: Smoke extinction :math:`\beta` (1/m; 0: no smoke).
        lens_k1: The lens's :math:`k_1` (:class:`~lapctl.camera.LensDistortion`).
        lens_k2: The lens's :math:`k_2`.
        fov_y_deg: Vertical field of view (degrees).
        marker_hue_shift_deg: Hue shift of the marker's colour (degrees).

    Each number must lie in :data:`APPEARANCE_LIMITS`, and the lens must not
    fold over inside a square image of the field of view
    (:meth:`~lapctl.camera.LensDistortion.check`); else ConfigurationError.

    Example:
        >>> a = Appearance.default()
        >>> a.tissue_look, a.optics().distortion == a.camera(CameraIntrinsics()).lens
        ('liver', True)
        >>> Appearance.from_info(a.to_info()) == a
        True
    """

    tissue_look: str
    tissue_seed: int
    hue_shift_deg: float
    saturation_scale: float
    brightness_scale: float
    light_gain: float
    ambient: float
    specular_coeff: float
    noise_std: float
    smoke_density_per_m: float
    lens_k1: float
    lens_k2: float
    fov_y_deg: float
    marker_hue_shift_deg: float

    def __post_init__(self) -> None:
        choice(self.tissue_look, TISSUE_LOOKS, "tissue_look")
        object.__setattr__(self, "tissue_seed", check_seed(self.tissue_seed, "tissue_seed", False))
        for name in _NUMBERS:
            object.__setattr__(self, name, _check_number(getattr(self, name), name))
        # the lens must be one-to-one over the image (a square one: the envs')
        CameraIntrinsics(_CHECK_SIZE, _CHECK_SIZE, self.fov_y_deg, lens=self.lens)

    @classmethod
    def default(cls) -> Appearance:
        """Scenario D without randomisation: the liver look, no colour shift, the optics' defaults.

        With the renderer's specular coefficient of scenarios A to C and
        :data:`~lapctl.camera.DEFAULT_FOV_Y_DEG`.
        """
        optics = EndoscopeOptics()
        return cls(
            tissue_look="liver",
            tissue_seed=0,
            hue_shift_deg=0.0,
            saturation_scale=1.0,
            brightness_scale=1.0,
            light_gain=optics.light_gain,
            ambient=optics.ambient,
            specular_coeff=_SPECULAR_COEFF,
            noise_std=optics.noise_std,
            smoke_density_per_m=optics.smoke_density_per_m,
            lens_k1=optics.distortion.k1,
            lens_k2=optics.distortion.k2,
            fov_y_deg=DEFAULT_FOV_Y_DEG,
            marker_hue_shift_deg=0.0,
        )

    @property
    def lens(self) -> LensDistortion:
        """The lens, :class:`~lapctl.camera.LensDistortion` of ``lens_k1``, ``lens_k2``."""
        return LensDistortion(self.lens_k1, self.lens_k2)

    def to_info(self) -> dict[str, Any]:
        """The values as a plain dict (str, int and float; JSON-serialisable): ``info["appearance"]``."""
        return asdict(self)

    @classmethod
    def from_info(cls, info: Mapping[str, Any]) -> Appearance:
        """The appearance that :meth:`to_info` wrote (every key, no other).

        Raises:
            ConfigurationError: A missing or unknown key, or a bad value.
        """
        if not isinstance(info, Mapping):
            raise ConfigurationError(f"appearance info must be a mapping, got {info!r:.60}")
        names = [f.name for f in fields(cls)]
        missing = [n for n in names if n not in info]
        unknown = sorted(str(k) for k in info if k not in names)
        if missing or unknown:
            raise ConfigurationError(
                f"appearance info must have exactly the keys {', '.join(names)}; "
                f"missing: {', '.join(missing) or 'none'}; unknown: {', '.join(unknown) or 'none'}"
            )
        return cls(**{n: info[n] for n in names})

    def optics(self, base: EndoscopeOptics | None = None) -> EndoscopeOptics:
        """``base`` (the optics' defaults when ``None``) with this light, noise, smoke and lens."""
        if base is None:
            base = EndoscopeOptics()
        elif not isinstance(base, EndoscopeOptics):
            raise ConfigurationError(f"base must be an EndoscopeOptics, got {base!r:.60}")
        return replace(
            base,
            light_gain=self.light_gain,
            ambient=self.ambient,
            noise_std=self.noise_std,
            smoke_density_per_m=self.smoke_density_per_m,
            distortion=self.lens,
        )

    def camera(self, base: CameraIntrinsics) -> CameraIntrinsics:
        """``base`` (size, near and far planes) with this field of view and lens: the calibrated camera.

        Its :attr:`~lapctl.camera.CameraIntrinsics.pinhole` is the camera to render with.
        """
        if not isinstance(base, CameraIntrinsics):
            raise ConfigurationError(f"base must be a CameraIntrinsics, got {base!r:.60}")
        return _calibrated(base, self.fov_y_deg, self.lens_k1, self.lens_k2)

    @property
    def shifts_colour(self) -> bool:
        """Whether :meth:`apply_colour` changes anything."""
        return (
            self.hue_shift_deg % 360.0 != 0.0
            or self.saturation_scale != 1.0
            or self.brightness_scale != 1.0
        )

    def apply_colour(self, image: np.ndarray, mask: ArrayLike | None = None) -> np.ndarray:
        """The tissue's hue, saturation and brightness shifts applied to a uint8 RGB image.

        One ``cv2.cvtColor`` round trip on float32 (``docs/concepts/optics.rst``,
        "Colour shifts"); with no shift, an unchanged copy.

        Args:
            image: uint8 RGB (H, W, 3).
            mask: Optional boolean (H, W): the pixels to change (others are kept).

        Returns:
            A new uint8 (H, W, 3) array.

        Raises:
            ConfigurationError: Not a uint8 (H, W, 3) array, or a mask of another shape.
        """
        check_rgb(image, "image")
        where: np.ndarray | None = None
        if mask is not None:
            where = np.asarray(mask)
            if where.dtype != np.bool_ or where.shape != image.shape[:2]:
                raise ConfigurationError(
                    f"mask must be a boolean array of shape {image.shape[:2]}, got "
                    f"{where.dtype} {where.shape}"
                )
        if not self.shifts_colour:
            return image.copy()
        import cv2

        hsv = cv2.cvtColor(image.astype(np.float32) * np.float32(1.0 / 255.0), cv2.COLOR_RGB2HSV)
        h, s, v = cv2.split(hsv)
        h += np.float32(self.hue_shift_deg % 360.0)
        h[h >= 360.0] -= np.float32(360.0)
        s *= np.float32(self.saturation_scale)
        v *= np.float32(self.brightness_scale)
        np.clip(s, 0.0, 1.0, out=s)
        np.clip(v, 0.0, 1.0, out=v)
        rgb: np.ndarray = cv2.cvtColor(cv2.merge([h, s, v]), cv2.COLOR_HSV2RGB)
        rgb = rgb * np.float32(255.0)
        out = np.rint(np.clip(rgb, 0.0, 255.0, out=rgb), out=rgb).astype(np.uint8)
        if where is not None:
            out = np.where(where[..., None], out, image)
        return out

    def marker_rgba(self, base_rgba: ArrayLike) -> tuple[float, float, float, float]:
        """The marker's colour: ``base_rgba`` (RGBA in [0, 1]) with its hue shifted.

        >>> a = replace(Appearance.default(), marker_hue_shift_deg=120.0)
        >>> [round(c, 3) for c in a.marker_rgba((1.0, 0.0, 0.0, 1.0))]   # red to green
        [0.0, 1.0, 0.0, 1.0]
        """
        c = as_finite_vector(base_rgba, 4, "base_rgba")
        if c.min() < 0 or c.max() > 1:
            raise ConfigurationError(f"base_rgba must be RGBA in [0, 1], got {c.tolist()}")
        h, s, v = colorsys.rgb_to_hsv(*c[:3])
        r, g, b = colorsys.hsv_to_rgb((h + self.marker_hue_shift_deg / 360.0) % 1.0, s, v)
        return float(r), float(g), float(b), float(c[3])


@functools.lru_cache(maxsize=64)
def _calibrated(base: CameraIntrinsics, fov_y_deg: float, k1: float, k2: float) -> CameraIntrinsics:
    return replace(base, fov_y_deg=fov_y_deg, lens=LensDistortion(k1, k2))


@dataclass(frozen=True)
class AppearanceRanges:
    """The ranges :func:`draw_appearance` draws from (uniformly; ``(low, high)`` each).

    A range with ``low == high`` is a fixed value; each must lie within
    :data:`APPEARANCE_LIMITS`. The defaults are the documented ranges of scenario D
    (``docs/concepts/optics.rst`` gives the table and why each range is what it is).

    Args:
        tissue_looks: The looks drawn from (each equally likely).
        tissue_variants: Textures per look, in [1, 1000]: ``tissue_seed`` is drawn
            from ``0 .. tissue_variants - 1`` (a few, so the renderer keeps them).
        hue_shift_deg: The tissue's hue shift.
        saturation_scale: The tissue's saturation factor.
        brightness_scale: The tissue's brightness factor.
        light_gain: The tip light's gain.
        ambient: The ambient level.
        specular_coeff: The renderer's specular coefficient.
        noise_std: The read noise.
        smoke_density_per_m: Smoke (1/m).
        lens_k1: The lens's ``k1``.
        lens_k2: The lens's ``k2``.
        fov_y_deg: The vertical field of view (degrees).
        marker_hue_shift_deg: The marker's hue shift, inside what the marker
            colour model handles.

    Raises:
        ConfigurationError: A range that is not two finite numbers with
            ``low <= high`` inside its limits, an unknown or repeated look, a
            bad ``tissue_variants``, or lens ranges of which some corner folds
            over inside a square image at the largest field of view.

    Example:
        >>> r = AppearanceRanges(smoke_density_per_m=(0.0, 0.0))   # no smoke
        >>> r.smoke_density_per_m, r.lens_k1
        ((0.0, 0.0), (-0.15, -0.06))
    """

    tissue_looks: tuple[str, ...] = TISSUE_LOOKS
    tissue_variants: int = 8
    hue_shift_deg: tuple[float, float] = (-6.0, 6.0)
    saturation_scale: tuple[float, float] = (0.85, 1.15)
    brightness_scale: tuple[float, float] = (0.85, 1.15)
    light_gain: tuple[float, float] = (0.7, 1.4)
    ambient: tuple[float, float] = (0.05, 0.2)
    specular_coeff: tuple[float, float] = (0.05, 0.4)
    noise_std: tuple[float, float] = (0.005, 0.02)
    smoke_density_per_m: tuple[float, float] = (0.0, 6.0)
    lens_k1: tuple[float, float] = (-0.15, -0.06)
    lens_k2: tuple[float, float] = (0.01, 0.02)
    fov_y_deg: tuple[float, float] = (67.0, 73.0)
    marker_hue_shift_deg: tuple[float, float] = (-8.0, 8.0)

    def __post_init__(self) -> None:
        looks = self.tissue_looks
        if isinstance(looks, str) or not isinstance(looks, (tuple, list)) or not looks:
            raise ConfigurationError(
                f"tissue_looks must be a non-empty sequence of {', '.join(TISSUE_LOOKS)}, "
                f"got {looks!r}"
            )
        for look in looks:
            choice(look, TISSUE_LOOKS, "tissue look")
        if len(set(looks)) != len(looks):
            raise ConfigurationError(f"tissue_looks must not repeat a look, got {looks!r}")
        object.__setattr__(self, "tissue_looks", tuple(str(x) for x in looks))
        n = check_int(self.tissue_variants, "tissue_variants", 1, 1000)
        object.__setattr__(self, "tissue_variants", n)
        for name in _NUMBERS:
            object.__setattr__(self, name, _check_range(getattr(self, name), name))
        fov = self.fov_y_deg[1]  # the largest corner radius: the widest view
        for k1 in np.linspace(*self.lens_k1, 5):
            for k2 in np.linspace(*self.lens_k2, 5):
                lens = LensDistortion(k1, k2)
                try:
                    cam = CameraIntrinsics(_CHECK_SIZE, _CHECK_SIZE, fov, lens=lens)
                except ConfigurationError as exc:
                    raise ConfigurationError(
                        f"the lens ranges lens_k1={self.lens_k1}, lens_k2={self.lens_k2} "
                        f"include k1={k1:g}, k2={k2:g}, which folds over inside a square image "
                        f"with a {fov:g} degree field of view; narrow them"
                    ) from exc
                try:  # (when the envs draw it, not at an episode's first frame)
                    lens.check_inverse(cam, samples=33)
                except ConfigurationError as exc:
                    raise ConfigurationError(
                        f"the ranges fov_y_deg={self.fov_y_deg}, lens_k1={self.lens_k1}, "
                        f"lens_k2={self.lens_k2} include k1={k1:g}, k2={k2:g} at {fov:g} degrees, "
                        "which cannot be inverted over a square image; narrow them"
                    ) from exc

    def low(self) -> Appearance:
        """The appearance at every range's low end (the first look, texture seed 0)."""
        return self._at(0)

    def high(self) -> Appearance:
        """The appearance at every range's high end (the last look, the last texture seed)."""
        return self._at(1)

    def _at(self, end: int) -> Appearance:
        values = {name: getattr(self, name)[end] for name in _NUMBERS}
        return Appearance(
            tissue_look=self.tissue_looks[-1 if end else 0],
            tissue_seed=self.tissue_variants - 1 if end else 0,
            **values,
        )


def _check_range(value: Any, name: str) -> tuple[float, float]:
    low, high = APPEARANCE_LIMITS[name]
    try:
        a, b = value
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(
            f"{name} must be a range (low, high) of two numbers, got {value!r}"
        ) from exc
    if not (is_number(a) and is_number(b) and math.isfinite(a) and math.isfinite(b)):
        raise ConfigurationError(f"{name} must be two finite numbers, got {value!r}")
    if a > b:
        raise ConfigurationError(f"{name} must have low <= high, got {value!r}")
    if a < low or b > high:
        raise ConfigurationError(f"{name} must lie within [{low:g}, {high:g}], got {value!r}")
    return float(a), float(b)


@functools.cache
def _default_ranges() -> AppearanceRanges:
    """The documented ranges, built (and their lenses checked) once."""
    return AppearanceRanges()


def draw_appearance(
    rng: np.random.Generator, ranges: AppearanceRanges | None = None, edges: bool = False
) -> Appearance:
    """Draw an :class:`Appearance` uniformly from ``ranges`` (the defaults when ``None``).

    The look, the texture seed, then one number per range in the order of
    :data:`APPEARANCE_LIMITS`, even for a fixed range (so fixing one leaves the others).
    With ``edges`` each number is its range's low or high end instead (a fair
    coin each, from the same draws): a corner of the ranges' box, which uniform
    draws (training's) come near with a vanishing share of their draws.

    Args:
        rng: The generator (for example one seeded from the reset's seed).
        ranges: The ranges.
        edges: Draw every number at one end of its range.

    Raises:
        ConfigurationError: ``rng`` is not a :class:`numpy.random.Generator`, or
            ``ranges`` not an :class:`AppearanceRanges`.

    Example:
        >>> a = draw_appearance(np.random.default_rng(7))
        >>> a == draw_appearance(np.random.default_rng(7)), 67.0 <= a.fov_y_deg <= 73.0
        (True, True)
    """
    if not isinstance(edges, bool):
        raise ConfigurationError(f"edges must be true or false, got {edges!r}")
    if not isinstance(rng, np.random.Generator):
        raise ConfigurationError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    r = _default_ranges() if ranges is None else ranges
    if not isinstance(r, AppearanceRanges):
        raise ConfigurationError(f"ranges must be an AppearanceRanges, got {ranges!r:.60}")
    look = r.tissue_looks[int(rng.integers(len(r.tissue_looks)))]
    seed = int(rng.integers(r.tissue_variants))
    u = rng.random(len(_NUMBERS))
    values = {}
    for name, x in zip(_NUMBERS, u, strict=True):
        low, high = getattr(r, name)
        if edges:
            values[name] = low if x < 0.5 else high
        else:
            values[name] = low if low == high else min(high, low + (high - low) * float(x))
    return Appearance(tissue_look=look, tissue_seed=seed, **values)


def camera_from_info(info: Mapping[str, Any], base: CameraIntrinsics) -> CameraIntrinsics | None:
    """The calibrated camera of an episode, from ``info["appearance"]`` (``None`` without one).

    :meth:`Appearance.camera` of ``base`` with the recorded field of view and lens
    (cached: it is read at every step).

    Raises:
        ConfigurationError: ``info["appearance"]`` without ``fov_y_deg``,
            ``lens_k1`` and ``lens_k2`` numbers, or a lens that folds over.
    """
    entry = info.get("appearance")
    if entry is None:
        return None
    try:
        fov, k1, k2 = (entry[k] for k in ("fov_y_deg", "lens_k1", "lens_k2"))
    except (KeyError, TypeError) as exc:
        raise ConfigurationError(
            "info['appearance'] must hold fov_y_deg, lens_k1 and lens_k2 (Appearance.to_info)"
        ) from exc
    for name, v in (("fov_y_deg", fov), ("lens_k1", k1), ("lens_k2", k2)):
        _check_number(v, name)
    return _calibrated(base, float(fov), float(k1), float(k2))
