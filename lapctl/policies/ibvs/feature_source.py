"""Where the IBVS controller gets its image features from: the tracker, or ground truth.

A feature source turns an observation (and the env's ``info``) into an
:class:`~lapctl.vision.InstrumentEstimate`, the one estimate type that vision,
decision and policies share. The controller never looks at ground truth unless
it is given :class:`OracleFeatureSource`, which the oracle policy (named so)
uses.

Two instruments: a :class:`PairFeatureSource` gives a
:class:`~lapctl.vision.PairEstimate` ``(left, right)`` instead, from the pair
tracker's two colour models (:class:`PairTrackerFeatureSource`) or from ground
truth (:class:`PairOracleFeatureSource`); each instrument's estimate is
"not found" on its own.

A source gives the features of the pinhole camera, in which the task's
targets, the ground truth and the interaction matrix are defined. Behind a
distorted lens (scenario D) the tracker measures in the distorted image, so
:class:`TrackerFeatureSource` undistorts its estimate
(:func:`undistort_estimate`) with the camera's calibration: the episode's,
``info["appearance"]`` (:func:`lapctl.sim.appearance.camera_from_info`), when
the env reports one, else the lens of the ``camera`` it was given. Without
either (scenarios A to C) the tracker's estimate is returned as it is.

A tracker's estimate can be found and wrong: while another instrument passes
in front of the marker (scenario D's clutter), the tracker fits the visible
fragment, whose ellipse is smaller and off-centre. :class:`ConsistencyGate`
(the IBVS policies' validation gate) accepts an estimate only where the
marker can be, given the last accepted one and the camera's own motion since.
Two instruments: :class:`PairConsistencyGate` runs one such gate per instrument.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import check_int, finite
from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError, LapctlWarning, VisionError
from lapctl.vision.estimate import InstrumentEstimate
from lapctl.vision.pair_estimate import PairEstimate

__all__ = [
    "FeatureSource",
    "TrackerFeatureSource",
    "OracleFeatureSource",
    "ConsistencyGate",
    "PairConsistencyGate",
    "predict_features",
    "PairFeatureSource",
    "PairTrackerFeatureSource",
    "PairOracleFeatureSource",
    "feature_source_or_tracker",
    "undistort_estimate",
]

_NOT_FOUND = InstrumentEstimate.not_found()
#: A run of rejected estimates: the last one's features, joints and major axis (px), the
#: run's length, and its last step's own image motion (``None`` for a run of one).
_Run = tuple[np.ndarray, np.ndarray, float, int, "np.ndarray | None"]


@runtime_checkable
class FeatureSource(Protocol):
    """Produces the features the IBVS law servoes on."""

    def reset(self) -> None:
        """Forget everything (a new episode starts)."""
        ...

    def read(self, observation: np.ndarray, info: Mapping[str, Any]) -> InstrumentEstimate:
        """The estimate of this frame."""
        ...


class TrackerFeatureSource:
    """Features from a vision tracker, built lazily on the first frame of an episode.

    The tracker is made by ``tracker_factory(frame)`` (by default
    :meth:`lapctl.vision.MarkerTracker.from_reference`, which learns the marker's
    colour from that frame) and then fed every frame with ``update(frame)``. When
    the factory cannot find the marker (:class:`~lapctl.errors.VisionError`) the
    reading is "not found" and the factory is tried again on the next frame.

    The colour is learnt again where it no longer matches: when the tracker has
    lost the marker for ``relearn_after`` frames in a row (its ``lost_frames``)
    and the factory finds one in the frame, without doubting its region (no
    :class:`~lapctl.errors.LapctlWarning`), the new tracker replaces the old one
    from that frame on. Under scenario D's scope light a marker first seen
    close up is washed out and darkens as the scope withdraws, so that the first
    frame's colour no longer matches it. While the marker is out of view or
    hidden the factory finds nothing and the old tracker stays.

    The estimate is then taken to the pinhole camera (:func:`undistort_estimate`)
    when the camera has a lens: the calibration in ``info["appearance"]`` when
    the env gives one, else ``camera``'s lens (at the frame's resolution).

    Args:
        tracker_factory: Callable ``frame -> tracker`` whose ``update(frame)``
            returns an :class:`~lapctl.vision.InstrumentEstimate`.
        camera: The calibrated camera (field of view and
            :attr:`~lapctl.camera.CameraIntrinsics.lens`) for frames whose env
            reports no calibration; ``None``: a pinhole camera.
        relearn_after: Lost frames in a row after which the colour is learnt
            again from a frame where the factory finds the marker (see above);
            ``None``: never.
        **tracker_options: Passed to the default factory.
    """

    def __init__(
        self,
        tracker_factory: Callable[[np.ndarray], Any] | None = None,
        *,
        camera: CameraIntrinsics | None = None,
        relearn_after: int | None = 3,
        **tracker_options: Any,
    ) -> None:
        if tracker_factory is not None and not callable(tracker_factory):
            raise ConfigurationError(f"tracker_factory must be callable, got {tracker_factory!r}")
        if tracker_factory is not None and tracker_options:
            raise ConfigurationError("tracker_options apply only to the default tracker factory")
        if camera is not None and not isinstance(camera, CameraIntrinsics):
            raise ConfigurationError(f"camera must be a CameraIntrinsics, got {camera!r:.60}")
        self._factory = tracker_factory
        self._options = dict(tracker_options)
        self._tracker: Any = None
        self.camera = camera
        self.relearn_after = (
            None if relearn_after is None else check_int(relearn_after, "relearn_after", 1)
        )

    def reset(self) -> None:
        """Drop the tracker; the next frame builds a new one."""
        self._tracker = None

    def _make(self, frame: np.ndarray) -> Any:
        if self._factory is not None:
            return self._factory(frame)
        from lapctl.vision import MarkerTracker  # OpenCV only when a tracker is needed

        return MarkerTracker.from_reference(frame, **self._options)

    def read(self, observation: np.ndarray, info: Mapping[str, Any]) -> InstrumentEstimate:
        """Track the marker in ``observation``; ``info`` gives only the calibration.

        The tracker's estimate in the pinhole camera (undistorted when the
        camera has a lens), or :meth:`InstrumentEstimate.not_found` when it is
        lost or reports no positive size.
        """
        if self._tracker is None:
            try:
                self._tracker = self._make(observation)
            except VisionError:
                return _NOT_FOUND
        est = self._tracker.update(observation)
        if not isinstance(est, InstrumentEstimate):
            raise ConfigurationError(
                f"the tracker's update() must return an InstrumentEstimate, got {est!r:.60}"
            )
        if not est.found and self._lost_long():
            fresh = self._relearn(observation)
            if fresh is not None:
                self._tracker, est = fresh
        return self._to_pinhole(est, observation, info)

    def _lost_long(self) -> bool:
        """Whether the tracker has been lost for ``relearn_after`` frames in a row."""
        lost = getattr(self._tracker, "lost_frames", None)
        return (
            self.relearn_after is not None and isinstance(lost, int) and lost >= self.relearn_after
        )

    def _relearn(self, observation: np.ndarray) -> tuple[Any, InstrumentEstimate] | None:
        """A tracker learnt afresh on ``observation`` and its estimate there, or ``None``.

        ``None`` where the factory finds no marker, doubts its region (a
        :class:`~lapctl.errors.LapctlWarning`) or the new tracker does not find it.
        """
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", LapctlWarning)
            try:
                tracker = self._make(observation)
            except VisionError:
                return None
        doubted = False
        for w in caught:  # pass on the warnings that do not doubt the region
            if issubclass(w.category, LapctlWarning):
                doubted = True
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        if doubted:
            return None
        est = tracker.update(observation)
        if not isinstance(est, InstrumentEstimate) or not est.found:
            return None
        return tracker, est

    def _to_pinhole(
        self, est: InstrumentEstimate, observation: np.ndarray, info: Mapping[str, Any]
    ) -> InstrumentEstimate:
        """``est`` in the pinhole camera, or not found when lost or of no positive size."""
        if not est.found or not est.features[2] > 0.0:
            return _NOT_FOUND
        camera = self._calibration(observation, info)
        if camera is None:
            return est
        est = undistort_estimate(est, camera)
        return est if est.features[2] > 0.0 else _NOT_FOUND

    def _calibration(
        self, observation: np.ndarray, info: Mapping[str, Any]
    ) -> CameraIntrinsics | None:
        """The camera with a lens that the estimate is undistorted with, or ``None``."""
        if self.camera is None and (not isinstance(info, Mapping) or "appearance" not in info):
            return None  # scenarios A to C: nothing to undistort (and nothing imported)
        h, w = np.shape(observation)[:2]
        base = self.camera if self.camera is not None else CameraIntrinsics(w, h)
        base = base.scaled(w, h) if (base.width, base.height) != (w, h) else base
        camera = base
        if isinstance(info, Mapping) and "appearance" in info:
            from lapctl.sim.appearance import camera_from_info

            camera = camera_from_info(info, base) or base
        return camera if camera.lens is not None else None


class OracleFeatureSource:
    """Ground-truth features ``info["features"]`` (for the oracle policy only).

    The estimate is :meth:`InstrumentEstimate.from_features` in the
    observation's pixels.

    Example:
        >>> import numpy as np
        >>> OracleFeatureSource().read(np.zeros((8, 8, 3), np.uint8),
        ...                            {"features": [0.1, 0.0, 0.2]}).features.tolist()
        [0.1, 0.0, 0.2]
    """

    def reset(self) -> None:
        """Nothing to forget."""

    def read(self, observation: np.ndarray, info: Mapping[str, Any]) -> InstrumentEstimate:
        """Read ``info["features"]``; a marker outside the image reads as not found."""
        if "features" not in info:
            raise ConfigurationError(
                "the oracle needs info['features'] (the ground-truth x, y, size); "
                f"info has: {', '.join(map(str, info))}"
            )
        try:
            f = np.array(info["features"], dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError("info['features'] must be 3 numbers (x, y, size)") from exc
        if f.shape != (3,):
            raise ConfigurationError(f"info['features'] must have shape (3,), got {f.shape}")
        shape = np.shape(observation)
        if len(shape) != 3:
            raise ConfigurationError(f"observation must be an image (H, W, 3), got shape {shape}")
        try:
            return InstrumentEstimate.from_features(f, int(shape[1]), int(shape[0]))
        except VisionError as exc:
            raise ConfigurationError(f"observation of shape {shape}: {exc}") from exc


def predict_features(
    arm: Any, interaction: Any, q_ref: ArrayLike, features_ref: ArrayLike, q: ArrayLike
) -> np.ndarray:
    """Where a world-fixed marker seen at ``features_ref`` from ``q_ref`` appears from ``q``.

    The marker's centre is back-projected at the depth its size gives
    (:meth:`~lapctl.policies.ibvs.interaction.FeatureInteraction.depth_m`),
    moved into the camera at ``q`` (``arm.camera_pose``) and projected again;
    its size scales with the inverse of its depth. Exact for a world-fixed
    point, whatever the step (the law's ``L J`` is its derivative).

    Args:
        arm: The arm (:meth:`~lapctl.kinematics.LaparoscopeArm.camera_pose`).
        interaction: The law's
            :class:`~lapctl.policies.ibvs.interaction.FeatureInteraction`.
        q_ref: Joints the marker was seen from.
        features_ref: Its ``(x, y, size)`` then.
        q: Joints now.

    Returns:
        The predicted ``(x, y, size)``; NaN when the marker would be behind the camera.
    """
    x, y, size = (float(v) for v in np.asarray(features_ref, dtype=float))
    kx, ky = interaction.intrinsics.feature_to_metric_scale()
    z = interaction.depth_m(size)
    p_ref = np.array([kx * x * z, ky * y * z, z, 1.0])
    p = np.linalg.solve(arm.camera_pose(q), arm.camera_pose(q_ref) @ p_ref)
    if not p[2] > 0.0:
        return np.full(3, np.nan)
    return np.array([p[0] / p[2] / kx, p[1] / p[2] / ky, size * z / p[2]])


class ConsistencyGate:
    r"""Validation gate: accept an estimate only where the marker can have moved to.

    The marker is a disc of fixed diameter, and between two frames its image
    features change by the camera's own motion, which the joint encoders give,
    and by the instrument's motion, which is bounded. With the last accepted
    estimate :math:`s_a` at joints :math:`q_a`, :math:`n` frames ago,
    ``predict(q_a, s_a, q)`` gives where a still marker would be now
    (:func:`predict_features` with the law's arm and interaction matrix), and
    an estimate is accepted when, in :math:`(x, y, \log \mathrm{size})`,

    .. math::

       \lVert (x, y) - (\hat x, \hat y) \rVert \le g_c + \kappa\,\lVert (\hat x, \hat y) - (x_a, y_a) \rVert + (n - 1)\,r_c,

       \lvert \log \mathrm{size} - \log \widehat{\mathrm{size}} \rvert
       \le \max\!\big(g_s, \sigma_\mathrm{px} / d_a\big)
       + \kappa\,\lvert \log \widehat{\mathrm{size}} - \log \mathrm{size}_a \rvert + (n - 1)\,r_s,

    with :math:`d_a` the accepted estimate's major axis in pixels. The gates
    :math:`g` cover one frame's tracker noise and instrument motion;
    :math:`\kappa` the prediction's own error, a share of the predicted
    motion (the depth read from the size is off by some 10 to 20 % where the
    disc is seen obliquely, near the image's corners, and the motion of the
    image scales with the inverse depth); the rates
    :math:`r` the motion of each further frame without an accepted estimate
    (lost or rejected), so the gate widens while the marker is hidden and
    re-acquires it wherever it went. A rejected estimate reads as not found
    (the policies hold); the reference is not moved by it, so a fragment that
    shrinks step by step cannot walk the reference along with it.

    The defaults: the normalised centre moves at most about 0.05 a step (the
    trajectories' 15.7 mm/s peak at the home depth of about 6 cm, with the
    breathing), and the size's log about 0.03 (the same speed in depth);
    the tracker's own step-to-step noise, with the camera's motion
    compensated, stays under 0.06 in both in scenarios A to D (128 px). A
    marker half hidden by another instrument reads 10 % to 75 % smaller.

    Where it applies: with ``endoscope_only`` (the policies' default,
    ``consistency_gate="auto"``) only to frames of the endoscopic world, whose
    ``info`` holds its calibration (``info["appearance"]``, scenario D),
    where a second instrument can pass in front of the marker: :meth:`applies`.
    In scenarios A to C the tracker's errors are of another kind (on B's
    textured tissue, or the tip's size in C, recovery sometimes reads a
    size 20 to 75 % off for a few steps, and the ungated law still recovers),
    and the benchmark there stays that of the ungated law.

    Args:
        predict: ``(q_ref, features_ref, q) -> features``, where a still marker
            seen at ``features_ref`` from ``q_ref`` is seen from ``q``.
        center_gate: :math:`g_c`, normalised image units (> 0).
        size_gate: :math:`g_s`, in log size (> 0).
        size_noise_px: :math:`\sigma_\mathrm{px}`, the major axis's noise (px,
            >= 0): a small marker's size is noisier in log.
        model_error: :math:`\kappa` (>= 0).
        center_rate: :math:`r_c` per further frame (>= 0).
        size_rate: :math:`r_s` per further frame (>= 0).
        endoscope_only: Apply only to the endoscopic world's frames (:meth:`applies`).
        nominal_size: The marker size the gates and rates are given for
            (``None``: for every size). A marker seen larger is nearer, and the
            same motion moves its image faster (by the inverse of its depth,
            which is in proportion to its size): with ``nominal_size`` the
            gates :math:`g` and rates :math:`r` are scaled by
            :math:`\max(1, \mathrm{size}_a / \mathrm{nominal\_size})`. The
            pair's gates set it to the paper's 0.15, at which the defaults
            were measured (:class:`PairConsistencyGate`).
        reacquire_frames: :math:`k`, re-acquisition (an int >= 0; 0, the
            default, never): after :math:`k` rejected estimates in a row that
            are consistent with each other (each one within the one-frame gate
            of the one before, :math:`n = 1`), the last one is accepted as the
            new reference. Without it, a fragment that was accepted while the
            gate was wide becomes the reference, and the gate then rejects the
            whole marker, read correctly, for many frames. The pair's gated
            controller turns it on for its own copy
            (:class:`~lapctl.policies.gated.GatedController`).

    Attributes:
        rejected: Whether the last :meth:`check` rejected a found estimate.
        frames_since_accepted: :math:`n`, frames since the last accepted
            estimate (0 right after one; 0 before the first).

    Example:
        >>> import numpy as np
        >>> gate = ConsistencyGate(lambda q_ref, f, q: f)  # a still camera
        >>> q = np.zeros(4)
        >>> gate.check(InstrumentEstimate.from_features([0.0, 0.0, 0.15], 128), q).found
        True
        >>> gate.check(InstrumentEstimate.from_features([0.01, 0.0, 0.09], 128), q).found
        False
        >>> gate.rejected, gate.frames_since_accepted
        (True, 1)
    """

    def __init__(
        self,
        predict: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
        *,
        center_gate: float = 0.08,
        size_gate: float = 0.08,
        size_noise_px: float = 1.5,
        model_error: float = 0.25,
        center_rate: float = 0.05,
        size_rate: float = 0.03,
        endoscope_only: bool = False,
        nominal_size: float | None = None,
        reacquire_frames: int = 0,
    ) -> None:
        if not callable(predict):
            raise ConfigurationError(f"predict must be callable, got {predict!r:.60}")
        self._predict = predict
        self.center_gate = finite(center_gate, "center_gate", 0.0, strict=True)
        self.size_gate = finite(size_gate, "size_gate", 0.0, strict=True)
        self.size_noise_px = finite(size_noise_px, "size_noise_px", 0.0)
        self.model_error = finite(model_error, "model_error", 0.0)
        self.center_rate = finite(center_rate, "center_rate", 0.0)
        self.size_rate = finite(size_rate, "size_rate", 0.0)
        if not isinstance(endoscope_only, bool):
            raise ConfigurationError(f"endoscope_only must be a bool, got {endoscope_only!r:.60}")
        self.endoscope_only = endoscope_only
        self.nominal_size = (
            None if nominal_size is None else finite(nominal_size, "nominal_size", 0.0, strict=True)
        )
        self.reacquire_frames = check_int(reacquire_frames, "reacquire_frames", 0)
        self.rejected = False
        self.frames_since_accepted = 0
        self._ref: tuple[np.ndarray, np.ndarray, float] | None = None  # features, q, major px
        # re-acquisition: the run of rejected estimates, each consistent with the one before
        self._candidate: _Run | None = None
        # the marker's own image motion per frame at the last accepted estimate (x, y)
        self._velocity: np.ndarray | None = None

    @classmethod
    def for_controller(cls, controller: Any, **options: Any) -> ConsistencyGate:
        """The gate of an :class:`~lapctl.policies.ibvs.controller.IBVSController`'s geometry.

        Its ``arm`` and ``interaction`` predict the marker (:func:`predict_features`).
        """
        arm, interaction = controller.arm, controller.interaction

        def predict(q_ref: np.ndarray, features_ref: np.ndarray, q: np.ndarray) -> np.ndarray:
            return predict_features(arm, interaction, q_ref, features_ref, q)

        return cls(predict, **options)

    def fresh(self, **changes: Any) -> ConsistencyGate:
        """A new gate with this one's prediction and parameters, and no reference.

        ``changes``: parameters of the copy that differ (``reacquire_frames=3``).
        """
        options = {
            "center_gate": self.center_gate,
            "size_gate": self.size_gate,
            "size_noise_px": self.size_noise_px,
            "model_error": self.model_error,
            "center_rate": self.center_rate,
            "size_rate": self.size_rate,
            "endoscope_only": self.endoscope_only,
            "nominal_size": self.nominal_size,
            "reacquire_frames": self.reacquire_frames,
        }
        unknown = set(changes) - set(options)
        if unknown:
            raise ConfigurationError(
                f"unknown gate parameter(s) {', '.join(sorted(unknown))}; allowed: "
                f"{', '.join(options)}"
            )
        return ConsistencyGate(self._predict, **{**options, **changes})

    def applies(self, info: Mapping[str, Any]) -> bool:
        """Whether to check the estimates of a frame with this ``info``.

        Always, or with ``endoscope_only`` when ``info`` holds the endoscope's
        calibration ``info["appearance"]`` (scenario D's frames).
        """
        return not self.endoscope_only or (isinstance(info, Mapping) and "appearance" in info)

    def reset(self) -> None:
        """Forget the reference: the next found estimate is accepted as it is."""
        self._ref = None
        self._velocity = None
        self._candidate = None
        self.rejected = False
        self.frames_since_accepted = 0

    def check(self, estimate: InstrumentEstimate, q: ArrayLike) -> InstrumentEstimate:
        """``estimate`` when it is consistent (or lost), else :meth:`InstrumentEstimate.not_found`.

        Args:
            estimate: The feature source's estimate of this frame (pinhole camera).
            q: The joint reading of this frame, ``info["q"]``.

        Raises:
            ConfigurationError: When ``estimate`` is not an
                :class:`~lapctl.vision.InstrumentEstimate`.
        """
        if not isinstance(estimate, InstrumentEstimate):
            raise ConfigurationError(
                f"estimate must be an InstrumentEstimate, got {type(estimate).__name__}"
            )
        self.rejected = False
        if self._ref is not None:
            self.frames_since_accepted += 1
        if not estimate.found:
            self._candidate = None  # a frame without it breaks a run of rejected ones
            return estimate
        f = np.array(estimate.features, dtype=float)
        qv = np.array(q, dtype=float)
        major = max(float(estimate.major), 1e-9)
        velocity = None
        if self._ref is not None:
            p, consistent = self._within(f, self._ref, qv, self.frames_since_accepted - 1)
            if consistent:
                # what the camera's motion does not explain, per frame since the reference
                velocity = (f[:2] - p[:2]) / max(self.frames_since_accepted, 1)
            else:
                run = self._run(f, qv, major)
                if run is None or run[3] < self.reacquire_frames:
                    self.rejected = True
                    return _NOT_FOUND
                velocity = run[4]  # re-acquired: the run's own last step
        self._velocity = velocity
        self._candidate = None
        self._ref = (f, qv, major)
        self.frames_since_accepted = 0
        return estimate

    def _within(
        self, f: np.ndarray, ref: tuple[np.ndarray, np.ndarray, float], qv: np.ndarray, extra: int
    ) -> tuple[np.ndarray, bool]:
        """The prediction from ``ref`` and whether ``f`` is inside the gate, ``extra`` frames on."""
        f_ref, q_ref, major_ref = ref
        p = np.asarray(self._predict(q_ref, f_ref, qv), dtype=float)
        if not p[2] > 0.0:  # behind the camera (NaN)
            return p, False
        k = self.model_error
        m = 1.0 if self.nominal_size is None else max(1.0, f_ref[2] / self.nominal_size)
        center_gate = (
            m * self.center_gate
            + k * math.hypot(p[0] - f_ref[0], p[1] - f_ref[1])
            + extra * m * self.center_rate
        )
        size_gate = (
            max(m * self.size_gate, self.size_noise_px / major_ref)
            + k * abs(math.log(p[2] / f_ref[2]))
            + extra * m * self.size_rate
        )
        consistent = (
            math.hypot(f[0] - p[0], f[1] - p[1]) <= center_gate
            and abs(math.log(f[2] / p[2])) <= size_gate
        )
        return p, consistent

    def _run(self, f: np.ndarray, qv: np.ndarray, major: float) -> _Run | None:
        """This rejected estimate's run of mutually consistent ones (``None``: not counted)."""
        if self.reacquire_frames == 0:
            return None
        run: _Run = (f, qv, major, 1, None)
        if self._candidate is not None:
            f_c, q_c, major_c, n, _ = self._candidate
            p, consistent = self._within(f, (f_c, q_c, major_c), qv, 0)
            if consistent:
                run = (f, qv, major, n + 1, f[:2] - p[:2])
        self._candidate = run
        return run

    def prediction(self, q: ArrayLike) -> np.ndarray | None:
        r"""Where the marker is expected now: the last accepted estimate advanced by its motion.

        The last accepted features :math:`s_a` (at joints :math:`q_a`, :math:`n`
        frames ago) moved by the camera's own motion to ``q`` (the gate's
        ``predict``) and by :math:`n` times the marker's own image motion per
        frame when it was accepted (the part of its last step that the
        camera's motion did not explain; none after the first accepted
        estimate): a constant-velocity model of the instrument, in the image,
        with the size as the camera's motion leaves it.

        Args:
            q: The joint reading of this frame, ``info["q"]``.

        Returns:
            The predicted ``(x, y, size)``, or ``None`` before the first
            accepted estimate and where the marker would be behind the camera.
        """
        if self._ref is None:
            return None
        f_ref, q_ref, _ = self._ref
        p = np.array(self._predict(q_ref, f_ref, np.array(q, dtype=float)), dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or not p[2] > 0.0:
            return None
        if self._velocity is not None and np.all(np.isfinite(self._velocity)):
            p[:2] += self.frames_since_accepted * self._velocity
        return p


class PairConsistencyGate:
    """The validation gate of a pair: one :class:`ConsistencyGate` per instrument.

    Each instrument's estimate is checked against its own reference, by the
    rule and defaults of :class:`ConsistencyGate`, and a rejected one reads as
    not found on its own (the pair's policies then serve the other, as when
    one is lost). The gate is per instrument, not on the pair's features,
    because its prediction is a world-fixed disc whose depth its size gives
    (:func:`predict_features`): each marker is one, the pair's midpoint and
    spread are not (the midpoint of two markers at different depths does not
    move as a point does, and the spread gives no depth); and another
    instrument hides one marker at a time, whose rejection then leaves the
    other marker's reading in use.

    Args:
        gate: The left instrument's gate; the right one's is its
            :meth:`ConsistencyGate.fresh` copy (same prediction and parameters).

    Attributes:
        gates: ``(left, right)``, the two :class:`ConsistencyGate`.

    Example:
        >>> gate = PairConsistencyGate(ConsistencyGate(lambda q_ref, f, q: f))  # a still camera
        >>> est = lambda x, y, s: InstrumentEstimate.from_features([x, y, s], 128)
        >>> q = np.zeros(4)
        >>> gate.check(PairEstimate(est(-0.5, 0, 0.15), est(0.5, 0, 0.15)), q).found
        True
        >>> gate.check(PairEstimate(est(-0.5, 0, 0.15), est(0.56, 0, 0.1)), q).lost
        ('right',)
        >>> gate.rejected
        ('right',)
    """

    def __init__(self, gate: ConsistencyGate) -> None:
        if not isinstance(gate, ConsistencyGate):
            raise ConfigurationError(f"gate must be a ConsistencyGate, got {gate!r:.60}")
        self.gates: tuple[ConsistencyGate, ConsistencyGate] = (gate, gate.fresh())

    @classmethod
    def for_controller(cls, controller: Any, **options: Any) -> PairConsistencyGate:
        """The pair gate of an IBVS controller's geometry (:meth:`ConsistencyGate.for_controller`).

        Scaled as the pair policies' default gate (``nominal_size`` 0.15 unless given).

        ``controller.interaction`` must be one marker's
        :class:`~lapctl.policies.ibvs.interaction.FeatureInteraction` (or a
        :class:`~lapctl.policies.ibvs.interaction.PairInteraction`, whose
        ``point`` is one).
        """
        interaction = getattr(controller.interaction, "point", controller.interaction)
        arm = controller.arm

        def predict(q_ref: np.ndarray, features_ref: np.ndarray, q: np.ndarray) -> np.ndarray:
            return predict_features(arm, interaction, q_ref, features_ref, q)

        # the pair policies' default: the allowance scales with the size above the paper's
        from lapctl.task import TaskSpec

        options.setdefault("nominal_size", float(TaskSpec().target[2]))
        return cls(ConsistencyGate(predict, **options))

    @property
    def endoscope_only(self) -> bool:
        """As :attr:`ConsistencyGate.endoscope_only`."""
        return self.gates[0].endoscope_only

    @property
    def rejected(self) -> tuple[str, ...]:
        """The names of the instruments whose estimate the last :meth:`check` rejected."""
        from lapctl.task import INSTRUMENT_NAMES

        return tuple(n for n, g in zip(INSTRUMENT_NAMES, self.gates, strict=True) if g.rejected)

    def fresh(self, **changes: Any) -> PairConsistencyGate:
        """A new pair gate with these gates' prediction and parameters, and no reference.

        ``changes``: as :meth:`ConsistencyGate.fresh`, for both gates.
        """
        return PairConsistencyGate(self.gates[0].fresh(**changes))

    def applies(self, info: Mapping[str, Any]) -> bool:
        """As :meth:`ConsistencyGate.applies`."""
        return self.gates[0].applies(info)

    def reset(self) -> None:
        """Forget both references."""
        for gate in self.gates:
            gate.reset()

    def check(self, estimate: PairEstimate, q: ArrayLike) -> PairEstimate:
        """``estimate`` with each instrument's reading checked by its own gate.

        Raises:
            ConfigurationError: When ``estimate`` is not a :class:`~lapctl.vision.PairEstimate`.
        """
        if not isinstance(estimate, PairEstimate):
            raise ConfigurationError(
                f"the pair's estimate must be a PairEstimate (left, right), got "
                f"{type(estimate).__name__}"
            )
        return PairEstimate(
            self.gates[0].check(estimate.left, q), self.gates[1].check(estimate.right, q)
        )

    def bridge(
        self, checked: PairEstimate, q: ArrayLike, width: int, height: int, max_frames: int
    ) -> PairEstimate:
        """``checked`` with a rejected reading replaced by its gate's :meth:`ConsistencyGate.prediction`.

        Only while the other instrument's reading is found, and for at most
        ``max_frames`` frames since the rejected one's last accepted estimate
        (then it reads as not found again); a marker merely lost (out of view,
        or the tracker lost it) is left lost. Call it right after :meth:`check`
        on the same frame.

        Args:
            checked: What :meth:`check` returned for this frame.
            q: The joint reading of this frame.
            width: The frame's width (px), for the predicted estimate.
            height: The frame's height (px).
            max_frames: The most frames a rejected marker is predicted for (>= 0).

        Example:
            >>> gate = PairConsistencyGate(ConsistencyGate(lambda q_ref, f, q: f))  # a still camera
            >>> est = lambda x, y, s: InstrumentEstimate.from_features([x, y, s], 128)
            >>> q = np.zeros(4)
            >>> _ = gate.check(PairEstimate(est(-0.5, 0, 0.15), est(0.5, 0, 0.15)), q)
            >>> _ = gate.check(PairEstimate(est(-0.5, 0, 0.15), est(0.52, 0, 0.15)), q)
            >>> checked = gate.check(PairEstimate(est(-0.5, 0, 0.15), est(0.56, 0, 0.1)), q)
            >>> gate.bridge(checked, q, 128, 128, max_frames=5).right.features.round(2).tolist()
            [0.54, 0.0, 0.15]
        """
        parts = [checked.left, checked.right]
        for k, gate in enumerate(self.gates):
            if not (gate.rejected and parts[1 - k].found):
                continue
            if not gate.frames_since_accepted <= max_frames:
                continue
            p = gate.prediction(q)
            if p is not None:
                parts[k] = InstrumentEstimate.from_features(p, width, height)
        return PairEstimate(parts[0], parts[1])


def undistort_estimate(
    estimate: InstrumentEstimate, camera: CameraIntrinsics
) -> InstrumentEstimate:
    """``estimate``, measured in ``camera``'s (distorted) image, in the pinhole camera.

    The ellipse is undistorted by
    :meth:`~lapctl.camera.CameraIntrinsics.undistort_ellipse` and the features
    recomputed from it (``x``, ``y`` of the undistorted centre, ``size`` its
    major axis over the width); ``confidence``, ``mass`` and the tracker's
    ``window`` (in the image's pixels) are kept. ``camera`` must have the
    frame's size. A lost estimate, or a camera without a lens, is returned as
    it is.

    Example:
        >>> from lapctl.camera import LensDistortion
        >>> scope = CameraIntrinsics(128, 128, lens=LensDistortion(-0.12, 0.01))
        >>> seen = InstrumentEstimate.from_features([0.6, -0.5, 0.1], 128)
        >>> undistort_estimate(seen, scope).features.round(3).tolist()
        [0.624, -0.52, 0.109]
    """
    if not isinstance(camera, CameraIntrinsics):
        raise ConfigurationError(f"camera must be a CameraIntrinsics, got {camera!r:.60}")
    if not isinstance(estimate, InstrumentEstimate):
        raise ConfigurationError(
            f"estimate must be an InstrumentEstimate, got {type(estimate).__name__}"
        )
    if camera.lens is None or not estimate.found:
        return estimate
    ellipse = camera.undistort_ellipse(
        estimate.center, estimate.major, estimate.minor, estimate.angle
    )
    return InstrumentEstimate.from_ellipse(
        camera.pinhole, ellipse, estimate.confidence, estimate.window, estimate.mass
    )


def feature_source_or_tracker(feature_source: Any) -> FeatureSource:
    """``feature_source``, or a new :class:`TrackerFeatureSource` when it is ``None``.

    Raises:
        ConfigurationError: When ``feature_source`` has no ``reset()`` and
            ``read(observation, info)``.
    """
    source = feature_source if feature_source is not None else TrackerFeatureSource()
    if not isinstance(source, FeatureSource):
        raise ConfigurationError(
            f"feature_source must have reset() and read(observation, info), got {feature_source!r}"
        )
    return source


_LOST_PAIR = PairEstimate(_NOT_FOUND, _NOT_FOUND)


@runtime_checkable
class PairFeatureSource(Protocol):
    """Produces the two instruments' estimates the pair's IBVS law servoes on."""

    def reset(self) -> None:
        """Forget everything (a new episode starts)."""
        ...

    def read(self, observation: np.ndarray, info: Mapping[str, Any]) -> PairEstimate:
        """The pair's estimate of this frame, ``(left, right)``."""
        ...


class PairTrackerFeatureSource(TrackerFeatureSource):
    """Both instruments' estimates from :class:`~lapctl.vision.PairMarkerTracker`.

    The tracker (two colour models: the left instrument's green marker, the
    right's blue one) is built on the first frame of an episode; each
    estimate is taken to the pinhole camera as :class:`TrackerFeatureSource`
    does, and one that is lost, or has no positive size, reads as not found
    on its own.

    Args:
        tracker_factory: Callable ``frame -> tracker`` whose ``update(frame)``
            returns a :class:`~lapctl.vision.PairEstimate`; by default a
            :class:`~lapctl.vision.PairMarkerTracker` with ``tracker_options``.
        camera: As :class:`TrackerFeatureSource`.
        **tracker_options: Passed to :class:`~lapctl.vision.PairMarkerTracker`.

    Example:
        >>> import cv2
        >>> from lapctl.vision.synthetic import MARKER_RGB, PAIR_MARKER_RGB
        >>> frame = np.full((128, 128, 3), (185, 45, 40), np.uint8)
        >>> _ = cv2.circle(frame, (32, 64), 8, MARKER_RGB, -1)
        >>> pair = PairTrackerFeatureSource().read(frame, {})
        >>> pair.left.found, pair.lost
        (True, ('right',))
    """

    def __init__(
        self,
        tracker_factory: Callable[[np.ndarray], Any] | None = None,
        *,
        camera: CameraIntrinsics | None = None,
        relearn_after: None = None,
        **tracker_options: Any,
    ) -> None:
        if relearn_after is not None:  # the rule lives in TrackerFeatureSource.read, not used here
            raise ConfigurationError(
                "relearn_after is for one instrument's tracker; the pair tracker learns each "
                f"marker's colour when it first finds it (got relearn_after={relearn_after!r})"
            )
        super().__init__(tracker_factory, camera=camera, relearn_after=None, **tracker_options)

    def _make(self, frame: np.ndarray) -> Any:
        if self._factory is not None:
            return self._factory(frame)
        from lapctl.vision import PairMarkerTracker

        return PairMarkerTracker(**self._options)

    def read(self, observation: np.ndarray, info: Mapping[str, Any]) -> PairEstimate:  # type: ignore[override]
        """Track both markers in ``observation``; ``info`` gives only the calibration."""
        if self._tracker is None:
            try:
                self._tracker = self._make(observation)
            except VisionError:
                return _LOST_PAIR
        pair = self._tracker.update(observation)
        if not isinstance(pair, PairEstimate):
            raise ConfigurationError(
                f"the pair tracker's update() must return a PairEstimate, got {pair!r:.60}"
            )
        return PairEstimate(
            self._to_pinhole(pair.left, observation, info),
            self._to_pinhole(pair.right, observation, info),
        )


class PairOracleFeatureSource:
    """Ground truth ``info["instruments"][i]["features"]`` (for the pair's oracle only).

    A marker out of view (its features NaN) reads as not found.

    Example:
        >>> info = {"instruments": ({"features": [-0.5, 0.0, 0.15]},
        ...                         {"features": [np.nan] * 3})}
        >>> PairOracleFeatureSource().read(np.zeros((8, 8, 3), np.uint8), info).lost
        ('right',)
    """

    def reset(self) -> None:
        """Nothing to forget."""

    def read(self, observation: np.ndarray, info: Mapping[str, Any]) -> PairEstimate:
        """Read both instruments' ground-truth features."""
        if not isinstance(info, Mapping) or "instruments" not in info:
            raise ConfigurationError(
                "the pair oracle needs info['instruments'] (an env made with instruments=2); "
                f"info has: {', '.join(map(str, info)) if isinstance(info, Mapping) else info!r}"
            )
        instruments = info["instruments"]
        if not isinstance(instruments, (tuple, list)) or len(instruments) != 2:
            raise ConfigurationError(
                f"info['instruments'] must hold two instruments, got {instruments!r:.80}"
            )
        shape = np.shape(observation)
        if len(shape) != 3:
            raise ConfigurationError(f"observation must be an image (H, W, 3), got shape {shape}")
        estimates = []
        for i, inst in enumerate(instruments):
            if not isinstance(inst, Mapping) or "features" not in inst:
                raise ConfigurationError(
                    f"the pair oracle needs info['instruments'][{i}]['features']"
                )
            try:
                estimates.append(
                    InstrumentEstimate.from_features(inst["features"], int(shape[1]), int(shape[0]))
                )
            except VisionError as exc:
                raise ConfigurationError(f"info['instruments'][{i}]['features']: {exc}") from exc
        return PairEstimate(estimates[0], estimates[1])
