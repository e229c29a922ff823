"""CAMShift tracking of a colour model, with lost-track detection and global re-search.

``docs/concepts/vision.rst`` ("Tracking, lost track and re-acquisition") gives each step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

import cv2
import numpy as np

from lapctl._validation import check_int, finite, is_integer
from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError, VisionError
from lapctl.vision.backprojection import backproject_region
from lapctl.vision.color_model import ColorModel
from lapctl.vision.ellipse import Ellipse, ellipse_from_moments
from lapctl.vision.estimate import InstrumentEstimate
from lapctl.vision.frames import Window, as_rgb_frame, as_window, clip_window
from lapctl.vision.reference import MAX_COVERAGE, PROBABILITY_THRESHOLD, reference_model

__all__ = ["CamShiftTracker"]

_T = TypeVar("_T", bound="CamShiftTracker")


#: Most CAMShift iterations a tracker may ask for (OpenCV's own limit is 2**31 - 1,
#: which at a sub-pixel threshold would spin for minutes on one frame).
_MAX_ITERATIONS = 1000


class CamShiftTracker:
    """Track the region of a frame that matches a :class:`ColorModel`.

    :class:`~lapctl.vision.MarkerTracker` and
    :class:`~lapctl.vision.InstrumentTipTracker` are this tracker with a colour
    model and an automatic detector of their own (:meth:`from_reference`).

    Args:
        model: The colour model to track.
        frame_shape: ``(H, W[, 3])`` of the frames to come.
        window: Initial window ``(x, y, w, h)``; ``None`` starts with a global search.
        search_margin: Search-region growth on each side, as a fraction of the
            window size (0.5 cost 12 % more per 512×512 frame and tracked no
            better, ``benchmarks/perf_vision.py``).
        min_search_margin_px: Smallest growth on each side (px); ``None`` gives
            ``max(8, W / 16)``, the same share of the image at any resolution.
        window_padding: Padding of the moment window, fraction of the CAMShift window.
        min_mass_px: Smallest back-projected mass of a found target, in pixels of
            probability 1; ``None`` gives ``max(3, 2e-4 * H * W)`` (3.3 px at
            128×128, 52 px at 512×512).
        min_confidence: Smallest mean probability inside the fitted ellipse.
        max_iterations: CAMShift's iteration limit (1 to 1000).
        epsilon_px: CAMShift's convergence threshold (px), at least 1 (OpenCV
            moves the window by whole pixels: a smaller one never stops early).
        max_refinements: Most refits of the moments inside the padded box of the
            last fitted ellipse (they stop as soon as the box stops changing).

    Raises:
        ConfigurationError: On an invalid parameter.
        VisionError: On an invalid frame shape or window.
    """

    #: What :meth:`from_reference` learns and finds (set by the subclasses).
    _target: ClassVar[str] = ""
    _find: ClassVar[Callable[..., Window]]
    _factory: ClassVar[Callable[..., ColorModel]]

    def __init__(
        self,
        model: ColorModel,
        frame_shape: tuple[int, ...],
        window: Window | None = None,
        *,
        search_margin: float = 0.35,
        min_search_margin_px: int | None = None,
        window_padding: float = 0.25,
        min_mass_px: float | None = None,
        min_confidence: float = 0.25,
        max_iterations: int = 10,
        epsilon_px: float = 1.0,
        max_refinements: int = 10,
    ) -> None:
        if not isinstance(model, ColorModel):
            raise ConfigurationError(f"model must be a ColorModel, got {type(model).__name__}")
        try:
            h, w = frame_shape[0], frame_shape[1]
        except (TypeError, KeyError, IndexError) as exc:
            raise VisionError(f"frame_shape must be (H, W[, 3]), got {frame_shape!r:.80}") from exc
        if not (is_integer(h) and is_integer(w)):  # int() took 127.9 as 127 and "128"
            raise VisionError(f"frame_shape must be integers (H, W[, 3]), got {frame_shape!r:.80}")
        h, w = int(h), int(w)
        if not (0 < h <= 8192 and 0 < w <= 8192):
            raise VisionError(
                f"frame_shape must be (H, W) of 1 to 8192 pixels, got {frame_shape!r}"
            )
        as_rgb_frame(np.empty((h, w, 3), np.uint8), "a frame of frame_shape")
        self._model = model
        self._shape = (h, w)
        self._camera = CameraIntrinsics(w, h)
        self._margin = finite(search_margin, "search_margin", 0.0)
        self._min_margin = (
            max(8, int(math.ceil(w / 16)))
            if min_search_margin_px is None
            else int(finite(min_search_margin_px, "min_search_margin_px", 0.0))
        )
        self._padding = finite(window_padding, "window_padding", 0.0)
        self._min_mass = (
            max(3.0, 2e-4 * h * w)
            if min_mass_px is None
            else finite(min_mass_px, "min_mass_px", 0.0)
        )
        self._min_conf = finite(min_confidence, "min_confidence", 0.0)
        if self._min_conf > 1.0:
            raise ConfigurationError(f"min_confidence must be in [0, 1], got {min_confidence!r}")
        max_iterations = check_int(max_iterations, "max_iterations", 1, _MAX_ITERATIONS)
        self._refinements = check_int(max_refinements, "max_refinements", 1)
        eps = finite(epsilon_px, "epsilon_px", 0.0)
        if eps < 1.0:
            raise ConfigurationError(
                f"epsilon_px must be >= 1, got {epsilon_px!r}: OpenCV's mean shift moves the "
                "window by whole pixels, and a threshold below 1 px never stops it early"
            )
        self._criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, max_iterations, eps)
        self._window: Window | None = None if window is None else as_window(window, self._shape)
        self._lost_frames = 0

    @classmethod
    def from_reference(
        cls: type[_T],
        frame: np.ndarray,
        roi: Window | None = None,
        *,
        model_options: dict[str, Any] | None = None,
        **tracker_options: Any,
    ) -> _T:
        """Learn the target's colour model from ``frame`` and start tracking there.

        Args:
            frame: uint8 RGB reference frame showing the target.
            roi: Window ``(x, y, w, h)`` around the target; ``None`` finds it with
                the subclass's detector.
            model_options: Keyword arguments of the subclass's colour model.
            **tracker_options: Keyword arguments of the subclass's constructor.

        Raises:
            VisionError: On a bad frame or region, or when no target is found.
            ConfigurationError: On an invalid option, or on this base class.
        """
        if not cls._target:
            raise ConfigurationError(
                f"{cls.__name__} has no detector; use MarkerTracker or InstrumentTipTracker"
            )
        frame = as_rgb_frame(frame)
        try:
            window, model = reference_model(
                frame, roi, cls._find, cls._factory, model_options, cls._target
            )
            return cls(model, frame.shape, window, **tracker_options)
        except TypeError as exc:  # an unknown keyword option
            raise ConfigurationError(f"invalid {cls.__name__} option: {exc}") from exc

    @property
    def model(self) -> ColorModel:
        """The colour model being tracked."""
        return self._model

    @property
    def frame_shape(self) -> tuple[int, int]:
        """``(H, W)`` of the frames this tracker accepts."""
        return self._shape

    @property
    def window(self) -> Window | None:
        """Current tracking window, ``None`` while the target is lost."""
        return self._window

    @property
    def lost(self) -> bool:
        """Whether the next :meth:`update` starts with a global search."""
        return self._window is None

    @property
    def lost_frames(self) -> int:
        """Number of consecutive frames in which the target was not found."""
        return self._lost_frames

    def reset(self, window: Window | None = None) -> None:
        """Forget the track: re-acquire globally, or start from ``window``.

        Args:
            window: Optional window ``(x, y, w, h)`` to restart from.

        Raises:
            VisionError: When ``window`` is invalid.
        """
        self._window = None if window is None else as_window(window, self._shape)
        self._lost_frames = 0

    def update(self, frame: np.ndarray) -> InstrumentEstimate:
        """Track the target into ``frame``.

        Args:
            frame: uint8 RGB frame of the tracker's ``frame_shape``.

        Returns:
            The estimate; ``found`` is ``False`` (and the numbers zero) when the
            target is neither near the last window nor anywhere in the frame.

        Raises:
            VisionError: When ``frame`` is not a uint8 RGB image of ``frame_shape``.
        """
        frame = as_rgb_frame(frame)
        if frame.shape[:2] != self._shape:
            raise VisionError(
                f"frame must have the tracker's shape {self._shape + (3,)}, got {frame.shape}"
            )
        estimate = None
        if self._window is not None:
            estimate = self._track_local(frame, self._window)
        if estimate is None:
            estimate = self._search_global(frame)
        if estimate is None:
            self._window = None
            self._lost_frames += 1
            return InstrumentEstimate.not_found()
        self._window = estimate.window
        self._lost_frames = 0
        return estimate

    # -- internals -------------------------------------------------------------------------

    def _search_region(self, window: Window) -> Window:
        x, y, w, h = window
        mx = max(self._min_margin, int(math.ceil(self._margin * w)))
        my = max(self._min_margin, int(math.ceil(self._margin * h)))
        region = clip_window((x - mx, y - my, w + 2 * mx, h + 2 * my), self._shape)
        return region if region is not None else (0, 0, self._shape[1], self._shape[0])

    def _track_local(self, frame: np.ndarray, window: Window) -> InstrumentEstimate | None:
        """The tracked-frame path (``benchmarks/perf_vision.py`` times it alone)."""
        region = self._search_region(window)
        prob = backproject_region(frame, self._model, region)
        return self._camshift(frame, prob, region, window)

    def _search_global(self, frame: np.ndarray) -> InstrumentEstimate | None:
        full = (0, 0, self._shape[1], self._shape[0])
        prob = backproject_region(frame, self._model, full)
        try:
            _, mask = cv2.threshold(prob, PROBABILITY_THRESHOLD, 255, cv2.THRESH_BINARY)
            n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        except cv2.error as exc:
            raise VisionError(f"global search failed: {exc.msg.strip()}") from exc
        if n <= 1 or int(stats[1:, cv2.CC_STAT_AREA].sum()) > MAX_COVERAGE * prob.size:
            return None  # nothing, or the model matches most of the frame: no target
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        x, y, w, h = (int(v) for v in stats[best, :4])
        return self._camshift(frame, prob, full, (x, y, w, h))

    def _camshift(
        self, frame: np.ndarray, prob: np.ndarray, region: Window, window: Window
    ) -> InstrumentEstimate | None:
        rx, ry, rw, rh = region
        local = clip_window((window[0] - rx, window[1] - ry, window[2], window[3]), (rh, rw))
        if local is None:
            return None
        try:
            _, new = cv2.CamShift(prob, local, self._criteria)
        except cv2.error:
            return None  # OpenCV refuses an empty window: nothing to track here
        new_local = clip_window(tuple(int(v) for v in new), (rh, rw))  # type: ignore[arg-type]
        if new_local is None:
            return None
        nx, ny, nw, nh = new_local
        px = int(math.ceil(self._padding * nw)) + 1
        py = int(math.ceil(self._padding * nh)) + 1
        sub = clip_window((nx - px, ny - py, nw + 2 * px, nh + 2 * py), (rh, rw))
        if sub is None:
            return None
        fit = self._fit(prob, sub)
        if fit is None:
            return None
        # refit inside the padded box of the fitted ellipse until the box stops changing
        # (CAMShift may settle on part of the target); a box leaving the search region
        # back-projects the union of the two (frame coordinates)
        ellipse, mass = fit
        last_box: Window | None = None
        for _ in range(self._refinements):
            box = self._ellipse_box(
                ellipse._replace(center=(ellipse.center[0] + rx, ellipse.center[1] + ry))
            )
            if box is None or box == last_box:
                break
            last_box = box
            bx, by, bw, bh = box
            if bx < rx or by < ry or bx + bw > rx + rw or by + bh > ry + rh:
                x0, y0 = min(bx, rx), min(by, ry)
                x1, y1 = max(bx + bw, rx + rw), max(by + bh, ry + rh)
                prob = backproject_region(frame, self._model, (x0, y0, x1 - x0, y1 - y0))
                rx, ry, rw, rh = x0, y0, x1 - x0, y1 - y0
            fit = self._fit(prob, (bx - rx, by - ry, bw, bh))
            if fit is None:
                return None
            ellipse, mass = fit
        # the window tracked into the next frame: the box of the final fit
        if last_box is None:
            last_box = (region[0] + nx, region[1] + ny, nw, nh)
        ellipse = ellipse._replace(center=(ellipse.center[0] + rx, ellipse.center[1] + ry))
        area = max(1.0, math.pi / 4.0 * ellipse.major * ellipse.minor)
        confidence = min(1.0, mass / area)
        if confidence < self._min_conf:
            return None
        height, width = self._shape
        if ellipse.major > max(height, width) or mass > MAX_COVERAGE * height * width:
            return None  # larger than the frame: the model matches the background
        return InstrumentEstimate.from_ellipse(self._camera, ellipse, confidence, last_box, mass)

    def _fit(self, prob: np.ndarray, sub: Window) -> tuple[Ellipse, float] | None:
        """Moment ellipse (crop coordinates) and mass of ``prob`` inside ``sub``."""
        sx, sy, sw, sh = sub
        try:
            m = cv2.moments(prob[sy : sy + sh, sx : sx + sw], False)
        except cv2.error as exc:
            raise VisionError(f"moment computation failed: {exc.msg.strip()}") from exc
        mass = m["m00"] / 255.0
        if mass < self._min_mass:
            return None
        ellipse = ellipse_from_moments(
            m["m00"], m["m10"], m["m01"], m["mu20"], m["mu11"], m["mu02"], (sx, sy)
        )
        return None if ellipse is None else (ellipse, mass)

    def _ellipse_box(self, ellipse: Ellipse) -> Window | None:
        """Padded bounding box of ``ellipse`` (frame coordinates), clipped to the frame."""
        a, b = 0.5 * ellipse.major, 0.5 * ellipse.minor
        c, s = math.cos(ellipse.angle), math.sin(ellipse.angle)
        scale = 1.0 + self._padding
        ex = scale * math.hypot(a * c, b * s) + 2.0
        ey = scale * math.hypot(a * s, b * c) + 2.0
        u, v = ellipse.center
        x0, y0 = int(math.floor(u - ex)), int(math.floor(v - ey))
        x1, y1 = int(math.ceil(u + ex)) + 1, int(math.ceil(v + ey)) + 1
        return clip_window((x0, y0, x1 - x0, y1 - y0), self._shape)
