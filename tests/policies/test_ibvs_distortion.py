"""IBVS behind a distorted lens: the tracker's estimate is undistorted with the calibration.

A synthetic closed loop with the arm model alone: a 12 mm marker disc at a
fixed point, seen through a barrel lens; a stub tracker reports the moment
ellipse of the distorted outline, as a tracker of the distorted image would.
The IBVS whose source undistorts with the lens's calibration reaches the
target in the pinhole camera (where the task's targets are defined); the naive
one, on the distorted features, settles where the distorted image shows the
target, off by the lens's displacement.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics, LensDistortion, polygon_ellipse
from lapctl.errors import ConfigurationError
from lapctl.kinematics import STEP_LIMITS, LaparoscopeArm
from lapctl.policies.ibvs import IBVSPolicy, undistort_estimate
from lapctl.policies.ibvs.feature_source import OracleFeatureSource, TrackerFeatureSource
from lapctl.policies.ibvs.interaction import MARKER_DIAMETER_M
from lapctl.sim.appearance import Appearance
from lapctl.vision.estimate import InstrumentEstimate

ARM = LaparoscopeArm()
LENS = LensDistortion(-0.15, 0.02)
SCOPE = CameraIntrinsics(128, 128, lens=LENS)
PINHOLE = SCOPE.pinhole
FRAME = np.zeros((128, 128, 3), np.uint8)
TARGET = np.array([0.55, -0.45, 0.15])  # off the centre, where the lens moves points
_ACTION_JOINTS = np.array([0, 1, 3])
_T = np.linspace(0, 2 * np.pi, 180, endpoint=False)


def outline(q: np.ndarray, p_world: np.ndarray, cam: CameraIntrinsics) -> np.ndarray:
    """Pixels of the marker disc's rim (facing the camera) as ``cam`` shows them."""
    T = ARM.camera_pose(q)
    p = T[:3, :3].T @ (p_world - T[:3, 3])
    r = MARKER_DIAMETER_M / 2
    rim = p + r * np.c_[np.cos(_T), np.sin(_T), np.zeros_like(_T)]
    return cam.project(rim)


def pinhole_features(q: np.ndarray, p_world: np.ndarray) -> np.ndarray:
    c, major, _, _ = polygon_ellipse(outline(q, p_world, PINHOLE))
    x, y = PINHOLE.pixels_to_features(c)
    return np.array([x, y, major / PINHOLE.width])


class StubTracker:
    """Reports the ellipse of the marker's outline in the distorted image."""

    def __init__(self, world: dict) -> None:
        self.world = world

    def update(self, frame: np.ndarray) -> InstrumentEstimate:
        uv = outline(self.world["q"], self.world["p"], SCOPE)
        c, major, minor, _ = polygon_ellipse(uv)
        d = uv - uv.mean(axis=0)
        _, v = np.linalg.eigh(d.T @ d)
        angle = math.atan2(v[1, 1], v[0, 1])
        return InstrumentEstimate.from_ellipse(PINHOLE, (c, major, minor, angle), 1.0, None, 50.0)


def run(policy: IBVSPolicy, world: dict, info_extra: dict | None = None, steps: int = 80):
    policy.reset()
    for _ in range(steps):
        info = {"q": world["q"], **(info_extra or {})}
        a = policy.act(FRAME, info)
        dq = np.zeros(4)
        dq[_ACTION_JOINTS] = np.asarray(a, dtype=float) * STEP_LIMITS[_ACTION_JOINTS]
        world["q"] = world["q"] + dq
    return pinhole_features(world["q"], world["p"])


def start() -> dict:
    return {"q": np.array([0.1, -0.12, 0.0, 0.06]), "p": np.array([0.004, -0.006, 0.0])}


def source(world: dict, **kwargs) -> TrackerFeatureSource:
    return TrackerFeatureSource(tracker_factory=lambda frame: StubTracker(world), **kwargs)


def test_the_undistorting_ibvs_reaches_the_target_and_the_naive_one_is_biased() -> None:
    world = start()
    f_corrected = run(
        IBVSPolicy(feature_source=source(world, camera=SCOPE), target_features=TARGET), world
    )
    world = start()
    f_naive = run(IBVSPolicy(feature_source=source(world), target_features=TARGET), world)
    err_corrected = np.abs(f_corrected - TARGET)
    err_naive = np.abs(f_naive - TARGET)
    assert err_corrected.max() < 2e-3, f_corrected
    # the naive loop settles where the distorted image shows the target: about 0.02 off in
    # x and y (5 px at 512 px) and 4 % too large
    assert err_naive[:2].min() > 0.015 and err_naive[2] > 0.004, f_naive
    expected = SCOPE.undistort_features(TARGET[:2]) - TARGET[:2]  # where seen == target
    assert np.allclose(f_naive[:2] - TARGET[:2], expected, atol=5e-3)


def test_the_calibration_in_info_is_used_and_is_the_same_as_the_cameras() -> None:
    app = Appearance.default()
    app = Appearance.from_info({**app.to_info(), "lens_k1": LENS.k1, "lens_k2": LENS.k2})
    world = start()
    f_info = run(
        IBVSPolicy(feature_source=source(world), target_features=TARGET),
        world,
        {"appearance": app.to_info()},
    )
    world = start()
    f_camera = run(
        IBVSPolicy(feature_source=source(world, camera=SCOPE), target_features=TARGET), world
    )
    assert np.abs(f_info - TARGET).max() < 2e-3
    assert np.allclose(f_info, f_camera, atol=1e-9)


def test_a_policy_given_a_lensed_camera_undistorts_with_it() -> None:
    policy = IBVSPolicy(intrinsics=SCOPE)
    assert isinstance(policy.feature_source, TrackerFeatureSource)
    assert policy.feature_source.camera == SCOPE
    assert IBVSPolicy().feature_source.camera is None  # type: ignore[attr-defined]


def test_without_a_lens_the_trackers_estimate_is_returned_as_it_is() -> None:
    world = start()
    for camera, info in ((None, {}), (PINHOLE, {}), (None, {"appearance": None})):
        src = source(world, camera=camera)
        est = src.read(FRAME, {"q": world["q"], **info})
        again = StubTracker(world).update(FRAME)
        assert est.found and np.array_equal(est.features, again.features)
        assert np.array_equal(est.center, again.center) and est.major == again.major
    lensless = {**Appearance.default().to_info(), "lens_k1": 0.0, "lens_k2": 0.0}
    est = source(world).read(FRAME, {"appearance": lensless})
    assert np.array_equal(est.features, StubTracker(world).update(FRAME).features)


def test_undistort_estimate_keeps_lost_estimates_and_refuses_bad_input() -> None:
    lost = InstrumentEstimate.not_found()
    assert undistort_estimate(lost, SCOPE) is lost
    est = InstrumentEstimate.from_features([0.3, 0.2, 0.1], 128)
    assert undistort_estimate(est, PINHOLE) is est
    with pytest.raises(ConfigurationError, match="CameraIntrinsics"):
        undistort_estimate(est, (128, 128))  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="InstrumentEstimate"):
        undistort_estimate([0.3, 0.2, 0.1], SCOPE)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="CameraIntrinsics"):
        TrackerFeatureSource(camera="scope")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="lens_k1"):
        source(start()).read(FRAME, {"appearance": {"fov_y_deg": 70.0}})


def test_the_oracle_reads_pinhole_ground_truth_unchanged() -> None:
    est = OracleFeatureSource().read(FRAME, {"features": [0.5, -0.4, 0.15]})
    assert est.features.tolist() == [0.5, -0.4, 0.15]
