import numpy as np
import pytest

from lapctl.errors import KinematicsError
from lapctl.kinematics import CollisionModel, LaparoscopeArm
from lapctl.kinematics.collision import INSTRUMENT_RADIUS_M, SCOPE_RADIUS_M


@pytest.fixture(scope="module")
def cm():
    return CollisionModel(LaparoscopeArm())


def vertical_instrument_at(x, y, z_tip):
    T = np.eye(4)
    T[:3, 3] = [x, y, z_tip]
    return T  # z along the shaft = world up


def test_tissue_distance_is_tip_height_when_vertical(cm):
    arm = cm.arm
    for depth in (0.02, 0.06, 0.12):
        q = arm.home()
        q[3] = depth
        tip_z = arm.rcm_point[2] - depth
        assert cm.scope_to_tissue(q) == pytest.approx(tip_z, abs=1e-9)


def test_tissue_distance_tilted_scope(cm):
    arm = cm.arm
    q = arm.home()
    q[0] = 0.5
    q[3] = 0.1
    # the lowest point of a tilted cylinder is the tip rim: tip height minus radius * sin(tilt)
    tip_z = arm.camera_pose(q)[2, 3]
    expected = tip_z - SCOPE_RADIUS_M * np.sin(0.5)
    assert cm.scope_to_tissue(q) == pytest.approx(expected, abs=1e-7)


def test_parallel_shafts_distance(cm):
    arm = cm.arm
    q = arm.home()
    # scope vertical at x = y = 0; a vertical instrument 40 mm to the side overlapping in z
    T = vertical_instrument_at(0.04, 0.0, 0.02)
    d = cm.scope_to_instrument(q, T)
    assert d == pytest.approx(0.04 - SCOPE_RADIUS_M - INSTRUMENT_RADIUS_M, abs=1e-7)
    c = cm.clearances(q, T)
    assert c.scope_to_instrument_m == pytest.approx(d)


def test_instrument_below_tip_distance(cm):
    arm = cm.arm
    q = arm.home()
    tip_z = arm.camera_pose(q)[2, 3]
    # instrument pointing straight down-up, its tip 30 mm straight... placed below the scope tip:
    # instrument spans z in [tip_z - 0.43, tip_z - 0.05] -> 50 mm gap along the axis
    T = vertical_instrument_at(0.0, 0.0, tip_z - 0.05 - 0.38)
    assert cm.scope_to_instrument(q, T) == pytest.approx(0.05, abs=1e-7)


def test_bad_pose(cm):
    with pytest.raises(KinematicsError):
        cm.scope_to_instrument(cm.arm.home(), np.zeros((3, 3)))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(KinematicsError, match="rotation"):
        cm.scope_to_instrument(cm.arm.home(), bad)
    with pytest.raises(KinematicsError):
        CollisionModel(cm.arm, scope_radius_m=-1.0)
