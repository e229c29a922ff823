"""Two instruments without markers (scenario C): both grey tips, each kept as its own instrument.

Both tips are the same steel, so colour cannot tell them apart as it tells the
pair's markers (:class:`~lapctl.vision.PairMarkerTracker`). What does is the
side their shafts come from: each shaft trails back to its own trocar, so in
the image it leaves its tip in its own direction. In the lapctl envs (1277
frames of recovery and tracking in C, at 128 px) the left instrument's shaft
leaves its tip at -61 to -31 degrees (up and to the right of the image), the
right one's at 27 to 45 degrees (down and to the right), 65 to 93 degrees
apart. That cue is chosen over the two others at hand because

* it needs nothing but the frame: a trocar's projection needs the trocars'
  positions and the camera's pose, which a tracker of frames has not;
* it holds where continuity fails: two tips that cross or touch look alike,
  and a tip that leaves the view and comes back has no track to continue,
  while each shaft still points to its own side (the right tip left of the
  left one is still the right one);
* the shaft is long and dark, so its direction is read well where the jaw's
  own axis is not (a jaw seen end-on, or cut in two by the other shaft).

Each frame: :func:`~lapctl.vision.find_instrument_tips` gives the grey blobs
next to a shaft, and rays from each blob's centre the directions in which the
frame stays dark beyond it (its shaft, or another shaft it lies on). Each
instrument takes the blob with a shaft nearest its reference direction
(within ``max_angle_deg``; never both the same blob; the distance from the
instrument's last position breaks ties between fragments of one jaw), and the
reference follows the camera (the blob's shaft moves it a share ``adapt`` of
the way). Its own :class:`~lapctl.vision.InstrumentTipTracker` (colour model
learnt on its first blob) then tracks the jaw from that blob's window, in a
copy of the frame where the other instrument's blobs are painted out, so that
two tips close together are never fitted as one, and
:func:`~lapctl.vision.marker_from_jaw` converts the jaw to the hidden marker's
point (``geometry``), with the shaft's side taken from the ray, not from the
darkness at the jaw's ends (another shaft passing by the jaw's tip confuses
that). An instrument given no blob (out of view, hidden, or merged with the
other's tip) reads as not found on its own.

Limits: a jaw partly hidden by the other instrument's shaft is fitted by its
visible part, and its marker point can be off by 5 to 20 px at 128 px; two
tips that touch make one blob, given to one instrument, the other lost.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import cv2
import numpy as np

from lapctl._validation import check_keywords, finite
from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError, VisionError
from lapctl.vision.detection import TipRegion, dark_mask, find_instrument_tips
from lapctl.vision.ellipse import fit_ellipse_moments
from lapctl.vision.estimate import InstrumentEstimate
from lapctl.vision.frames import as_rgb_frame
from lapctl.vision.instrument_geometry import InstrumentGeometry, marker_from_jaw
from lapctl.vision.pair_estimate import PairEstimate
from lapctl.vision.tip_tracker import InstrumentTipTracker
from lapctl.vision.tracker import CamShiftTracker

__all__ = ["PairTipTracker", "PAIR_SHAFT_ANGLES_DEG"]

#: The image direction (degrees, from ``+u`` towards ``+v``) in which each instrument's shaft
#: leaves its tip in the lapctl envs, left then right (the medians of the measurement in the
#: module docstring): the references each episode starts from.
PAIR_SHAFT_ANGLES_DEG: tuple[float, float] = (-44.0, 35.0)

#: Painted over the other instrument's tips: saturated red, neither steel nor shaft.
_PAINT = np.array([200, 30, 30], np.uint8)
#: Most blobs considered per frame (two tips, each possibly cut in two by the other's shaft).
_MAX_BLOBS = 4
#: The rays along which a shaft is sought from each blob (degrees), their length (a share of
#: the image width beyond the blob) and the share of dark pixels that makes a ray a shaft.
_RAY_ANGLES_DEG = np.arange(0.0, 360.0, 5.0) - 180.0
_RAY_COS, _RAY_SIN = np.cos(np.radians(_RAY_ANGLES_DEG)), np.sin(np.radians(_RAY_ANGLES_DEG))
_RAY_LENGTH = 0.1
_RAY_DARK = 0.8


def _wrap_deg(a: Any) -> Any:
    """``a`` (degrees, a number or an array) in (-180, 180]."""
    return -((-a + 180.0) % 360.0 - 180.0)


class _Blob(NamedTuple):
    region: TipRegion
    center: np.ndarray  # px
    shaft_deg: np.ndarray  # the directions (degrees) in which a shaft leaves the blob


def _shaft_directions(dark: np.ndarray, region: TipRegion, center: np.ndarray) -> np.ndarray:
    """The ray directions (degrees) from ``center`` along which the frame stays dark.

    Along each of :data:`_RAY_ANGLES_DEG`, the pixels from the blob's edge out to
    ``_RAY_LENGTH`` of the image width beyond it (in the image) are dark for at least
    ``_RAY_DARK`` of them: a shaft leaves the blob that way (its own, or another's that
    it lies on).
    """
    h, w = dark.shape
    bw, bh = region.window[2:]
    reach = math.hypot(bw, bh) + max(4.0, _RAY_LENGTH * w)
    r = np.arange(1.0, reach + 1.0)
    u = np.rint(center[0] + _RAY_COS[:, None] * r).astype(int)
    v = np.rint(center[1] + _RAY_SIN[:, None] * r).astype(int)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    uc, vc = np.clip(u, 0, w - 1), np.clip(v, 0, h - 1)
    outside_blob = inside & ~region.mask[vc, uc]
    # the first samples past the blob's edge, as many as the ray length
    count = np.cumsum(outside_blob, axis=1)
    use = outside_blob & (count <= max(4.0, _RAY_LENGTH * w))
    n = use.sum(axis=1)
    darkness = np.where(n >= 3, (dark[vc, uc] & use).sum(axis=1) / np.maximum(n, 1), 0.0)
    return _RAY_ANGLES_DEG[darkness >= _RAY_DARK]


class PairTipTracker:
    """Track both instruments' grey tips and tell them apart by their shafts (see the module).

    Args:
        geometry: Report marker-equivalent features
            (:class:`~lapctl.vision.InstrumentGeometry`, the envs' ground truth in
            scenario C; the default); ``None`` reports the tip regions themselves.
        shaft_angles_deg: The initial reference directions of the left and the
            right shaft (degrees, image ``+u`` towards ``+v``).
        max_angle_deg: Largest angle between a blob's shaft and an instrument's
            reference for the blob to be that instrument's, in (0, 180].
        adapt: Share of the way an assigned blob moves its instrument's
            reference, in [0, 1].
        continuity_deg: Cost (degrees of shaft angle) of a blob one image width
            away from the instrument's last position (>= 0).
        **tracker_options: Keyword arguments of :class:`~lapctl.vision.CamShiftTracker`.

    Raises:
        ConfigurationError: On an invalid option.

    Example:
        >>> frame = np.full((128, 128, 3), (190, 40, 35), np.uint8)
        >>> for shaft, tip in (((127, 0), (60, 50)), ((127, 110), (70, 70))):
        ...     _ = cv2.line(frame, shaft, tip, (20, 20, 23), 6)
        >>> _ = cv2.line(frame, (60, 50), (50, 58), (190, 196, 204), 6)
        >>> _ = cv2.line(frame, (70, 70), (58, 64), (190, 196, 204), 6)
        >>> pair = PairTipTracker(geometry=None).update(frame)
        >>> [round(c) for c in pair.left.center], [round(c) for c in pair.right.center]
        ([55, 54], [64, 67])
        >>> pair.lost
        ()
    """

    def __init__(
        self,
        *,
        geometry: InstrumentGeometry | None = InstrumentGeometry(),  # noqa: B008 - frozen
        shaft_angles_deg: tuple[float, float] = PAIR_SHAFT_ANGLES_DEG,
        max_angle_deg: float = 60.0,
        adapt: float = 0.3,
        continuity_deg: float = 100.0,
        **tracker_options: Any,
    ) -> None:
        if geometry is not None and not isinstance(geometry, InstrumentGeometry):
            raise ConfigurationError(
                f"geometry must be an InstrumentGeometry or None, got {type(geometry).__name__}"
            )
        try:
            angles = tuple(float(a) for a in shaft_angles_deg)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(
                f"shaft_angles_deg must be two angles (degrees), got {shaft_angles_deg!r:.60}"
            ) from exc
        if len(angles) != 2 or not all(math.isfinite(a) for a in angles):
            raise ConfigurationError(
                f"shaft_angles_deg must be two finite angles (degrees), got {shaft_angles_deg!r:.60}"
            )
        self.max_angle_deg = finite(max_angle_deg, "max_angle_deg", 0.0, strict=True)
        if self.max_angle_deg > 180.0:
            raise ConfigurationError(f"max_angle_deg must be in (0, 180], got {max_angle_deg!r}")
        self.adapt = finite(adapt, "adapt", 0.0)
        if self.adapt > 1.0:
            raise ConfigurationError(f"adapt must be in [0, 1], got {adapt!r}")
        self.continuity_deg = finite(continuity_deg, "continuity_deg", 0.0)
        check_keywords(CamShiftTracker, tracker_options, "tracker")
        self.geometry = geometry
        self._initial = (angles[0], angles[1])
        self._options = dict(tracker_options)
        self.reset()

    def reset(self) -> None:
        """Forget both tracks and the shafts' directions (a new episode starts)."""
        self._refs = list(self._initial)
        self._ordered = False  # whether a frame with both tips apart set the references
        self._last: list[np.ndarray | None] = [None, None]
        self._trackers: list[InstrumentTipTracker | None] = [None, None]
        self._camera: CameraIntrinsics | None = None

    @property
    def shaft_angles_deg(self) -> tuple[float, float]:
        """The current reference directions of the left and the right shaft (degrees)."""
        return (self._refs[0], self._refs[1])

    def update(self, frame: np.ndarray) -> PairEstimate:
        """Find both tips in ``frame``; an instrument given no tip reads as not found.

        Raises:
            VisionError: When ``frame`` is not a uint8 RGB image.
        """
        frame = as_rgb_frame(frame)
        h, w = frame.shape[:2]
        if self._camera is None or (self._camera.width, self._camera.height) != (w, h):
            self._camera = CameraIntrinsics(w, h)
            self._trackers = [None, None]
        blobs = self._blobs(frame)
        chosen = self._assign(blobs, w)
        estimates = []
        for k, b in enumerate(chosen):
            if b is None:
                self._last[k] = None
                estimates.append(InstrumentEstimate.not_found())
                continue
            angle = self._shaft_of(b, k)
            # paint out the other's blobs: those whose axis is nearer the other's reference
            others = [
                o.region
                for o in blobs
                if o is not b
                and (o is chosen[1 - k] or self._distance(o, 1 - k) < self._distance(o, k))
            ]
            estimates.append(self._track(k, frame, b.region, others, angle))
            self._refs[k] += self.adapt * _wrap_deg(angle - self._refs[k])
            self._last[k] = b.center
        return PairEstimate(estimates[0], estimates[1])

    # -- internals -------------------------------------------------------------------------

    def _distance(self, blob: _Blob, k: int) -> float:
        """Angle (degrees) from instrument ``k``'s shaft direction to ``blob``'s nearest shaft.

        ``inf`` when no shaft leaves the blob.
        """
        if blob.shaft_deg.size == 0:
            return math.inf
        return float(np.min(np.abs(_wrap_deg(blob.shaft_deg - self._refs[k]))))

    def _shaft_of(self, blob: _Blob, k: int) -> float:
        """``blob``'s shaft direction nearest instrument ``k``'s (degrees)."""
        d = _wrap_deg(blob.shaft_deg - self._refs[k])
        return float(self._refs[k] + d[int(np.argmin(np.abs(d)))])

    def _blobs(self, frame: np.ndarray) -> list[_Blob]:
        """The grey blobs next to a shaft, with the directions of their shafts."""
        blobs = []
        dark = dark_mask(frame)
        for region in find_instrument_tips(frame, max_count=_MAX_BLOBS):
            ellipse = fit_ellipse_moments(region.mask.astype(np.uint8))
            if ellipse is None or not ellipse.major > 0.0:
                continue
            center = np.asarray(ellipse.center, dtype=float)
            shafts = _shaft_directions(dark, region, center)
            blobs.append(_Blob(region, center, shafts))
        return blobs

    def _assign(self, blobs: list[_Blob], width: int) -> tuple[_Blob | None, _Blob | None]:
        """The left's and the right's blob (see the module docstring)."""

        def cost(blob: _Blob, k: int) -> float | None:
            d = self._distance(blob, k)
            if d > self.max_angle_deg:
                return None
            last = self._last[k]
            if last is not None:
                d += self.continuity_deg * float(np.linalg.norm(blob.center - last)) / width
            return d

        options: list[_Blob | None] = [*blobs, None]
        best: tuple[float, _Blob | None, _Blob | None] = (math.inf, None, None)
        for left in options:
            c_left = 0.0 if left is None else cost(left, 0)
            if c_left is None:
                continue
            for right in options:
                if right is not None and right is left:
                    continue
                c_right = 0.0 if right is None else cost(right, 1)
                if c_right is None:
                    continue
                missing = (left is None) + (right is None)
                total = c_left + c_right + 1000.0 * missing  # a tip found beats any cost
                if total < best[0]:
                    best = (total, left, right)
        return best[1], best[2]

    def _track(
        self,
        k: int,
        frame: np.ndarray,
        region: TipRegion,
        others: list[TipRegion],
        shaft_deg: float,
    ) -> InstrumentEstimate:
        """Instrument ``k``'s tracker on ``region``, the other blobs painted out."""
        assert self._camera is not None  # noqa: S101 - set by update
        view = frame
        if others:
            blobs = np.zeros(frame.shape[:2], np.uint8)
            for o in others:
                blobs[o.mask] = 1
            hide = (cv2.dilate(blobs, np.ones((3, 3), np.uint8)) > 0) & ~region.mask
            view = frame.copy()
            view[hide] = _PAINT
        tracker = self._trackers[k]
        if tracker is None:
            try:  # the colour model of this instrument's first blob
                tracker = InstrumentTipTracker.from_reference(view, region.window, **self._options)
            except VisionError:  # a blob that singles out no tip: try again on the next frame
                return InstrumentEstimate.not_found()
            self._trackers[k] = tracker
        else:
            tracker.reset(region.window)
        jaw = tracker.update(view)
        if self.geometry is None or not jaw.found:
            return jaw
        shaft = np.array([math.cos(math.radians(shaft_deg)), math.sin(math.radians(shaft_deg))])
        est, _ = marker_from_jaw(jaw, view, self.geometry, self._camera, shaft_direction=shaft)
        return est
