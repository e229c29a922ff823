"""Closed loop with the arm model alone: features from projecting a fixed 3-D point."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.kinematics import STEP_LIMITS, CameraIntrinsics, LaparoscopeArm, action_delta
from lapctl.policies.ibvs import DiscreteIBVSPolicy, IBVSPolicy
from lapctl.policies.ibvs.controller import IBVSController
from lapctl.policies.ibvs.feature_source import OracleFeatureSource
from lapctl.policies.ibvs.interaction import MARKER_DIAMETER_M

ARM = LaparoscopeArm()
CAM = CameraIntrinsics(128, 128)
TARGET = np.array([0.0, 0.0, 0.15])
HALF_TOL = np.array([0.1, 0.1, 0.03])
FRAME = np.zeros((128, 128, 3), np.uint8)


def features(q: np.ndarray, p_world: np.ndarray) -> np.ndarray | None:
    """(x, y, size) of the 12 mm marker at p_world seen from camera_pose(q); None if not visible."""
    T = ARM.camera_pose(q)
    p = T[:3, :3].T @ (p_world - T[:3, 3])
    if p[2] <= 0.005:
        return None
    x, y = CAM.pixels_to_features(CAM.project(p[None, :])[0])
    return np.array([x, y, CAM.fx * MARKER_DIAMETER_M / (CAM.width * p[2])])


def inside(f: np.ndarray) -> bool:
    return bool(np.all(np.abs(f - TARGET) <= HALF_TOL))


def random_start(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A marker point and a start configuration from which it is in view (not in tolerance)."""
    while True:
        p = np.array([*rng.uniform(-0.05, 0.05, 2), rng.uniform(0.0, 0.04)])
        q = np.array([*rng.uniform(-0.35, 0.35, 2), 0.0, rng.uniform(0.03, 0.1)])
        f = features(q, p)
        if f is not None and np.all(np.abs(f[:2]) < 0.9) and 0.06 < f[2] < 0.4 and not inside(f):
            return p, q


@pytest.mark.parametrize("seed", range(12))
def test_continuous_ibvs_converges_into_tolerance(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p, q = random_start(rng)
    ctrl = IBVSController(ARM)
    for _ in range(40):
        f = features(q, p)
        assert f is not None, "the marker left the view"
        if inside(f):
            break
        dq = ctrl.step(q, f, TARGET)
        assert np.all(np.abs(dq) <= STEP_LIMITS + 1e-12)
        q = q + dq
        assert ARM.within_limits(q)
        assert ARM.rcm_error(q) < 1e-9
    else:
        pytest.fail(f"not in tolerance after 40 steps; features {f}")
    # ... and the loop keeps converging to the exact target (a few steps more).
    for _ in range(15):
        q = q + ctrl.step(q, features(q, p), TARGET)
    f = features(q, p)
    assert f is not None
    assert np.abs(f[:2]).max() * 512 / 2 < 1.0  # centring error under 1 px at 512 px
    assert abs(f[2] - TARGET[2]) < 1e-3


@pytest.mark.parametrize("seed", range(12))
def test_discrete_ibvs_converges_into_tolerance(seed: int) -> None:
    rng = np.random.default_rng(1000 + seed)
    p, q = random_start(rng)
    policy = DiscreteIBVSPolicy(feature_source=OracleFeatureSource())
    policy.reset()
    for _ in range(60):
        f = features(q, p)
        assert f is not None, "the marker left the view"
        if inside(f):
            return
        a = policy.act(FRAME, {"q": q, "features": f})
        assert 0 <= a < 6
        q = np.clip(q + action_delta(a), ARM.lower, ARM.upper)  # what the env does
        assert ARM.rcm_error(q) < 1e-9
    pytest.fail(f"not in tolerance after 60 discrete steps; features {f}")


def test_continuous_policy_action_drives_the_env_mapping() -> None:
    rng = np.random.default_rng(7)
    p, q = random_start(rng)
    policy = IBVSPolicy(feature_source=OracleFeatureSource())
    for _ in range(40):
        f = features(q, p)
        if inside(f):
            return
        a = policy.act(FRAME, {"q": q, "features": f, "target_features": TARGET})
        assert a.shape == (3,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1.0)
        dq = np.zeros(4)
        dq[[0, 1, 3]] = a.astype(float) * STEP_LIMITS[[0, 1, 3]]  # the env's Box scaling
        q = np.clip(q + dq, ARM.lower, ARM.upper)
    pytest.fail("continuous policy did not reach the tolerance box")
