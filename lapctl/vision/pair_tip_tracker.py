"""Two instruments without markers (scenario C): both grey tips, each kept as its own instrument.

Both tips are the same steel, so colour cannot tell them apart as it tells the
pair's markers (:class:`~lapctl.vision.PairMarkerTracker`). What does is the
side their shafts come from: each shaft trails back to its own trocar, so in
the image it leaves its tip in its own direction. In the lapctl envs (the
default arm with a 0 degree scope) the left instrument's shaft leaves its tip
up and to the right of the image, the right one's down and to the right
(:data:`PAIR_SHAFT_ANGLES_DEG` the starting references), several tens of
degrees apart. That cue is chosen over the two others at hand because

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
instrument's last position breaks ties between fragments of one jaw; an
instrument left without a blob costs as much as 100 degrees, so that a tip
is not given to the wrong instrument only to find both), and the reference
follows the camera (the blob's shaft moves it a share ``adapt`` of the way,
never more than 25 degrees from where it started: one wrong assignment
cannot drag it to the other side).

Two tips that touch make one blob. When only one instrument got a blob and
both shafts end in it (each shaft is the line ``cv2.fitLine`` fits to the
dark pixels in its reference's sector around the blob; it ends there when
that line is not dark on the blob's far side, as a shaft passing under a jaw
is), the blob is cut in two, each pixel going to the nearer line.

Its own :class:`~lapctl.vision.InstrumentTipTracker` (colour model learnt on
its first blob) then tracks each jaw from its blob's window, in a copy of the
frame where the other instrument's blobs are painted out, so that two tips
close together are never fitted as one. The jaw is then completed where the
other shaft cuts it (the left shaft passes in front of the right jaw in the
lapctl envs): a jaw whose axis is its shaft's, with background beyond its
tip and only its own shaft (no wider dark) beyond its other end, is whole,
and its aspect (length over width), axis and width are remembered. Any other
jaw is extended along its axis (the remembered one for 15 frames, else the
reference, when its visible part is cut across) over the other shaft to the
steel beyond it (the rest of the jaw), and an end hidden with nothing beyond
is put where the remembered aspect (3 before any whole jaw) puts it from the
seen end. :func:`~lapctl.vision.marker_from_jaw` converts the jaw to the
hidden marker's point (``geometry``), with the shaft's side taken from the
ray, not from the darkness at the jaw's ends (another shaft passing by the
jaw's tip confuses that). An instrument given no blob (out of view or
hidden) reads as not found on its own.

Limits: a jaw hidden but for a sliver (the left shaft close to the camera)
is placed from that sliver and the remembered aspect, several pixels off.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import cv2
import numpy as np

from lapctl._validation import as_real_array, check_keywords, finite
from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError, VisionError
from lapctl.vision.detection import TipRegion, dark_mask, find_instrument_tips, tip_mask
from lapctl.vision.ellipse import fit_ellipse_moments
from lapctl.vision.estimate import InstrumentEstimate
from lapctl.vision.frames import as_rgb_frame
from lapctl.vision.instrument_geometry import InstrumentGeometry, marker_from_jaw
from lapctl.vision.pair_estimate import PairEstimate
from lapctl.vision.tip_tracker import InstrumentTipTracker
from lapctl.vision.tracker import CamShiftTracker

__all__ = ["PairTipTracker", "PAIR_SHAFT_ANGLES_DEG"]

#: The image direction (degrees, from ``+u`` towards ``+v``) in which each instrument's shaft
#: leaves its tip in the lapctl envs (default arm, 0 degree scope), left then right: the
#: references each episode starts from.
PAIR_SHAFT_ANGLES_DEG: tuple[float, float] = (-44.0, 35.0)

#: Painted over the other instrument's tips: saturated red, neither steel nor shaft.
_PAINT = np.array([200, 30, 30], np.uint8)
#: Most blobs considered per frame (two tips, each possibly cut in two by the other's shaft).
_MAX_BLOBS = 4
#: Farthest (degrees) a reference follows the camera from its initial direction: the env's
#: shafts stay within 17 degrees of theirs (module docstring), and a reference let go farther
#: drifts to the other instrument's side after one wrong assignment.
_MAX_DRIFT_DEG = 25.0
#: Cost (degrees of shaft angle) of an instrument given no blob: a tip found is worth a
#: worse fit, but not two poor ones (a tip given to the other instrument, a scrap to this one).
_MISS_COST_DEG = 100.0
#: The rays along which a shaft is sought from each blob (degrees), their length (a share of
#: the image width beyond the blob) and the share of dark pixels that makes a ray a shaft.
_RAY_ANGLES_DEG = np.arange(0.0, 360.0, 5.0) - 180.0
_RAY_COS, _RAY_SIN = np.cos(np.radians(_RAY_ANGLES_DEG)), np.sin(np.radians(_RAY_ANGLES_DEG))
_RAY_LENGTH = 0.1
_RAY_DARK = 0.8
#: A jaw's apparent length over its width (the moment ellipse's axes): at most this (the
#: lapctl grasper's jaw is 4 times as long as it is wide, a little more in perspective).
_MAX_ASPECT = 4.5
#: Moment axis to the side of the rectangle it fits (as instrument_geometry's).
_RECT = math.sqrt(12.0) / 4.0
#: Largest angle (degrees) between a jaw's moment axis and its shaft for a jaw fitted as seen.
_CUT_DEG = 10.0
#: Frames for which a cut jaw takes the axis of the last whole one.
_MEMORY_FRAMES = 15
#: A jaw's length over width before any whole jaw was seen (the lapctl envs' jaws seen whole
#: at the start of an episode are 2.4 to 3.2 times as long as wide).
_DEFAULT_ASPECT = 3.0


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
        try:  # real numbers only: a string or a truth value is not an angle
            arr = as_real_array(shaft_angles_deg, "shaft_angles_deg", what="two angles (degrees)")
        except ConfigurationError:
            raise ConfigurationError(
                f"shaft_angles_deg must be two angles (degrees), got {shaft_angles_deg!r:.60}"
            ) from None
        if arr.shape != (2,) or not np.all(np.isfinite(arr)):
            raise ConfigurationError(
                f"shaft_angles_deg must be two finite angles (degrees), got {shaft_angles_deg!r:.60}"
            )
        angles = (float(arr[0]), float(arr[1]))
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
        self._last: list[np.ndarray | None] = [None, None]
        self._trackers: list[InstrumentTipTracker | None] = [None, None]
        # each instrument's last whole jaw: its length over width, its axis (radians, towards
        # the shaft), the frames since and its width (px)
        self._whole: list[tuple[float, float, int, float] | None] = [None, None]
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
            # the tracks, last centres and jaw widths are in the former size's pixels
            self._trackers, self._last, self._whole = [None, None], [None, None], [None, None]
        blobs = self._blobs(frame)
        chosen = self._assign(blobs, w)
        if (chosen[0] is None) != (chosen[1] is None):  # two tips touching: one blob?
            found = chosen[0] if chosen[0] is not None else chosen[1]
            assert found is not None  # noqa: S101 - one of them is
            parts = self._split(found, frame)
            if parts is not None:
                blobs = [b for b in blobs if b is not found] + list(parts)
                chosen = parts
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
            mate = chosen[1 - k]
            region = None if mate is None else mate.region
            estimates.append(self._track(k, frame, b, others, region, angle))
            ref = self._refs[k] + self.adapt * _wrap_deg(angle - self._refs[k])
            drift = float(
                np.clip(_wrap_deg(ref - self._initial[k]), -_MAX_DRIFT_DEG, _MAX_DRIFT_DEG)
            )
            self._refs[k] = self._initial[k] + drift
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

    def _split(self, blob: _Blob, frame: np.ndarray) -> tuple[_Blob, _Blob] | None:
        """``blob`` as the left's and the right's tips when both shafts end in it, else ``None``.

        Each shaft near the blob is the line fitted (``cv2.fitLine``) to the dark
        pixels in the sector of its reference direction around the blob; a shaft
        ends in the blob when its line is not dark on the blob's far side (a
        shaft that passes under a jaw is). The blob's pixels go to the nearer
        line; each part must be a tip of its own (``min_area_px`` of
        :func:`find_instrument_tips`, 4 px).
        """
        dark = dark_mask(frame)
        h, w = dark.shape
        vs, us = np.nonzero(blob.region.mask)
        pts = np.stack([us, vs], axis=1).astype(float)
        radius = float(np.max(np.linalg.norm(pts - blob.center, axis=1))) + 1.0
        reach = radius + max(6.0, 0.15 * w)
        dv, du = np.nonzero(dark)
        dpts = np.stack([du, dv], axis=1).astype(float)
        rel = dpts - blob.center
        dist = np.linalg.norm(rel, axis=1)
        ang = np.degrees(np.arctan2(rel[:, 1], rel[:, 0]))
        lines = []
        for k in (0, 1):
            ref = self._refs[k]
            near = (dist > 1.0) & (dist <= reach) & (np.abs(_wrap_deg(ang - ref)) <= 25.0)
            if near.sum() < 8:
                return None
            vx, vy, x0, y0 = cv2.fitLine(
                dpts[near].astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01
            )[:, 0]
            direction = np.array([vx, vy], dtype=float)
            if float(direction @ [math.cos(math.radians(ref)), math.sin(math.radians(ref))]) < 0:
                direction = -direction
            if abs(_wrap_deg(math.degrees(math.atan2(direction[1], direction[0])) - ref)) > 20.0:
                return None
            origin = np.array([x0, y0], dtype=float)
            # the shaft's line beyond the blob's far side: dark there means it passes by
            t = float((blob.center - origin) @ direction)
            far = origin + (t - radius - np.arange(2.0, 8.0))[:, None] * direction
            if _samples(dark, far).mean() > 0.5:
                return None
            lines.append((origin, direction))
        gaps = []
        for origin, direction in lines:
            rel = pts - origin
            gaps.append(np.abs(rel[:, 0] * direction[1] - rel[:, 1] * direction[0]))
        to_left = gaps[0] <= gaps[1]
        parts: list[_Blob] = []
        for take in (to_left, ~to_left):
            if take.sum() < max(4, 0.15 * len(take)):  # a tip each, not a corner of one
                return None
            mask = np.zeros_like(blob.region.mask)
            mask[vs[take], us[take]] = True
            x0, y0 = int(us[take].min()), int(vs[take].min())
            window = (x0, y0, int(us[take].max()) - x0 + 1, int(vs[take].max()) - y0 + 1)
            region = TipRegion(window, mask, int(take.sum()))
            ellipse = fit_ellipse_moments(mask.astype(np.uint8))
            if ellipse is None or not ellipse.major > 0.0:
                return None
            center = np.asarray(ellipse.center, dtype=float)
            angle = math.degrees(math.atan2(lines[len(parts)][1][1], lines[len(parts)][1][0]))
            parts.append(_Blob(region, center, np.array([angle])))  # its fitted shaft
        return parts[0], parts[1]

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
                total = c_left + c_right + _MISS_COST_DEG * missing
                if total < best[0]:
                    best = (total, left, right)
        return best[1], best[2]

    def _track(
        self,
        k: int,
        frame: np.ndarray,
        blob: _Blob,
        others: list[TipRegion],
        other: TipRegion | None,
        shaft_deg: float,
    ) -> InstrumentEstimate:
        """Instrument ``k``'s tracker on ``blob``, the other blobs painted out."""
        assert self._camera is not None  # noqa: S101 - set by update
        region = blob.region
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
        if not jaw.found:
            return jaw
        shaft = np.array([math.cos(math.radians(shaft_deg)), math.sin(math.radians(shaft_deg))])
        jaw = self._complete_jaw(k, jaw, frame, blob, other)
        if self.geometry is None:
            return jaw
        est, _ = marker_from_jaw(jaw, view, self.geometry, self._camera, shaft_direction=shaft)
        return est

    def _complete_jaw(
        self,
        k: int,
        jaw: InstrumentEstimate,
        frame: np.ndarray,
        blob: _Blob,
        other: TipRegion | None,
    ) -> InstrumentEstimate:
        """``jaw`` as a whole where the other instrument's shaft cuts it (see the module).

        A jaw whose axis is its shaft's (within ``_CUT_DEG``) and whose ends
        are both seen (background beyond its tip, its own shaft beyond the other
        end) is whole: its aspect (length over width) is remembered. Otherwise
        it is refitted along its shaft's direction ``shaft_deg``: its blob's
        extent along that line, extended beyond each end where a dark run (the
        other shaft) is followed by steel (the rest of the jaw); an end hidden
        under the other shaft with nothing beyond is put where the remembered
        aspect puts it from the other end.
        """
        assert self._camera is not None  # noqa: S101 - set by update
        steel = tip_mask(frame)
        if other is not None:  # the other instrument's tip is not this jaw
            steel = steel & ~other.mask
        dark = dark_mask(frame)
        whole = self._whole[k]
        shaft_deg = self._refs[k]
        diff = abs(float(_wrap_deg(math.degrees(jaw.angle) - _ray_axis(blob.shaft_deg, shaft_deg))))
        aligned = min(diff, 180.0 - diff) <= _CUT_DEG
        if aligned:  # the jaw's own axis is its shaft's: its ellipse as fitted
            axis = np.array([math.cos(jaw.angle), math.sin(jaw.angle)])
            towards = np.array(
                [math.cos(math.radians(shaft_deg)), math.sin(math.radians(shaft_deg))]
            )
            d = axis if float(axis @ towards) >= 0 else -axis  # towards the shaft
            length = jaw.major * _RECT
            width = max(jaw.minor * _RECT, 1.0)
            tip, end = jaw.center - 0.5 * length * d, jaw.center + 0.5 * length * d
            aspect = None if whole is None else whole[0]
        else:  # cut across: refitted along the last whole jaw's axis, or the reference
            recent = whole is not None and whole[2] < _MEMORY_FRAMES
            phi = whole[1] if whole is not None and recent else math.radians(shaft_deg)
            d = np.array([math.cos(phi), math.sin(phi)])  # towards the shaft
            vs, us = np.nonzero(blob.region.mask)
            pts = np.stack([us, vs], axis=1).astype(float)
            side = np.array([-d[1], d[0]])
            along, across = pts @ d, pts @ side
            counts = np.bincount(np.rint(along - along.min()).astype(int))
            width = max(float(np.median(counts[counts >= 0.5 * counts.max()])), 1.0)
            if whole is not None and recent:  # a sliver is narrower than the jaw
                width = max(width, whole[3])
            mid = float(np.median(across))
            tip = float(along.min()) * d + mid * side
            end = float(along.max()) * d + mid * side
            length = float(along.max() - along.min())
            aspect = _DEFAULT_ASPECT if whole is None else whole[0]
        tip_state, tip_ext = _walk(steel, dark, tip, -d, width)
        end_state, end_ext = _walk(steel, dark, end, d, width)
        if end_state == "dark" and not _crossed(dark, end, d, width):
            end_state = "seen"  # the jaw's own shaft
        inner = tip + np.linspace(0.15, 0.85, 8)[:, None] * (end - tip)
        if aligned and tip_state == end_state == "seen" and _samples(steel, inner).all():
            self._whole[k] = (min(length / width, _MAX_ASPECT), math.atan2(d[1], d[0]), 0, width)
            return jaw  # whole: both ends seen, no gap
        if whole is not None:
            self._whole[k] = (whole[0], whole[1], whole[2] + 1, whole[3])
        tip = tip - tip_ext * d
        end = end + end_ext * d
        if aspect is not None and aspect * width > float(np.linalg.norm(end - tip)):
            if tip_state == "dark" and end_state != "dark":
                tip = end - aspect * width * d
            elif end_state == "dark" and tip_state != "dark":
                end = tip + aspect * width * d
        full = float(np.linalg.norm(end - tip))
        if not (aligned and full > length) and not (not aligned and 0.0 < full):
            return jaw
        if full > _MAX_ASPECT * width:
            return jaw
        ellipse = (0.5 * (tip + end), full / _RECT, width / _RECT, math.atan2(d[1], d[0]))
        return InstrumentEstimate.from_ellipse(
            self._camera, ellipse, jaw.confidence, jaw.window, jaw.mass
        )


def _ray_axis(rays_deg: np.ndarray, ref_deg: float, half_deg: float = 20.0) -> float:
    """The middle (degrees) of the shaft rays within ``half_deg`` of ``ref_deg`` (``ref_deg`` if none)."""
    d = _wrap_deg(np.asarray(rays_deg, dtype=float) - ref_deg)
    d = d[np.abs(d) <= half_deg]
    if d.size == 0:
        return ref_deg
    return float(ref_deg + 0.5 * (d.min() + d.max()))


def _samples(mask: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``mask`` at ``points`` (``(..., 2)`` px, ``u, v``); ``False`` outside the image."""
    h, w = mask.shape
    u = np.rint(points[..., 0]).astype(int)
    v = np.rint(points[..., 1]).astype(int)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    return inside & mask[np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)]


def _walk(
    steel: np.ndarray, dark: np.ndarray, start: np.ndarray, step: np.ndarray, width: float
) -> tuple[str, float]:
    """What lies beyond a jaw's end ``start`` along ``step`` (a unit vector): see _complete_jaw.

    Returns ``("seen", 0)`` (background or the image's border beyond its own steel),
    ``("piece", r)`` (a dark run, then steel ending ``r`` px beyond ``start``) or
    ``("dark", 0)``. Each sample is the majority of three lines 1 px apart along ``step``.
    """
    r = np.arange(1.0, 3.0 * width + 8.0)
    side = np.array([-step[1], step[0]])
    pts = start + r[:, None, None] * step + np.array([-1.0, 0.0, 1.0])[None, :, None] * side
    is_steel = _samples(steel, pts).sum(axis=1) >= 2
    is_dark = _samples(dark, pts).sum(axis=1) >= 2
    n, i = len(r), 0
    while i < n and is_steel[i]:  # the jaw's own rounded end
        i += 1
    if i >= n or not is_dark[i]:
        return "seen", 0.0
    while i < n and is_dark[i]:
        i += 1
    if i < n and is_steel[i]:
        while i < n and is_steel[i]:
            i += 1
        return "piece", float(r[i - 1])
    return "dark", 0.0


def _crossed(dark: np.ndarray, end: np.ndarray, d: np.ndarray, width: float) -> bool:
    """Whether the dark beyond a jaw's shaft end ``end`` is wider than the jaw: another shaft."""
    side = np.array([-d[1], d[0]])
    off = 0.5 * width + np.array([2.0, 3.0, 4.0])
    r = np.array([2.0, 3.0, 4.0])
    pts = end + r[:, None, None] * d + np.concatenate([off, -off])[None, :, None] * side
    return bool(_samples(dark, pts).mean() >= 0.5)
