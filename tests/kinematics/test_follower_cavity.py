"""The software RCM's tissue rows over scenario D's cavity (a height field), against brute force."""

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial import cKDTree

from lapctl.errors import KinematicsError
from lapctl.kinematics import (
    ArmCollisionModel,
    HeightField,
    RcmFollower,
    TissuePlane,
    make_arm,
    surface_distances,
)
from lapctl.sim.cavity import CavityShape

#: One random step of each scope coordinate: the paper's 2 deg and 10 mm, roll 5 deg.
STEP = np.array([np.deg2rad(2.0), np.deg2rad(2.0), np.deg2rad(5.0), 0.010])
ARM = make_arm("lbr-iiwa", scope_angle_deg=30)
CAPSULES = ArmCollisionModel(ARM)


class BruteForce:
    """Distances to the height field sampled every 0.5 mm over its square (a k-d tree)."""

    def __init__(self, shape):
        self.shape = shape
        t = np.arange(-shape.half_extent_m, shape.half_extent_m + 1e-9, 0.0005)
        x, y = np.meshgrid(t, t)
        self.tree = cKDTree(np.stack([x.ravel(), y.ravel(), shape.height_m(x, y).ravel()], 1))

    def signed(self, points):
        # Farther than 10 cm from the floor's samples: 10 cm (a lower bound; fast).
        d = np.minimum(self.tree.query(points, distance_upper_bound=0.1)[0], 0.1)
        e = self.shape.half_extent_m
        inside = (np.abs(points[:, 0]) <= e) & (np.abs(points[:, 1]) <= e)
        below = inside & (points[:, 2] < self.shape.height_m(points[:, 0], points[:, 1]))
        return np.where(below, -d, d)

    def capsule_gaps(self, q):
        """Each moving capsule's least distance (less its radius, at most 10 cm less) (m)."""
        cm = CAPSULES
        data = ARM.model.createData()
        pin.forwardKinematics(ARM.model, data, q)
        A, B = cm.endpoints(data, pin.SE3(ARM.shaft_pose(q)))
        out = []
        for i in cm.moving:
            t = np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(B[i] - A[i]) / 0.001) + 1))
            pts = A[i] + t[:, None] * (B[i] - A[i])
            out.append(self.signed(pts).min() - cm.radii[i])
        return np.array(out)


def _walk(follower, seed, n, insert_bias):
    """A seeded walk of scope steps, insertion mostly inwards (towards the floor)."""
    rng = np.random.default_rng(seed)
    lo, hi = ARM.scope_reference.lower, ARM.scope_reference.upper
    q, s = ARM.home(), ARM.scope_home()
    for _ in range(n):
        delta = np.zeros(4)
        k = rng.integers(4)
        sign = rng.choice([-1.0, 1.0]) if k != 3 else (1.0 if rng.random() < insert_bias else -1.0)
        delta[k] = sign * STEP[k]
        s = np.clip(s + delta, lo, hi)
        out = follower.step(q, s)
        q = out.q
        yield q, out


@pytest.fixture(scope="module")
def cavity():
    shape = CavityShape.random(1)
    return shape, BruteForce(shape)


def test_surface_distances_against_brute_force(cavity):
    shape, brute = cavity
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(-0.1, 0.1, (6000, 2)), rng.uniform(-0.01, 0.08, 6000)])
    true = brute.signed(p)
    err = surface_distances(shape, p).distance_m - true
    tangent_only = surface_distances(shape, p, refine=0).distance_m - true
    near = (true > 0) & (true < 0.01)
    mid = (true >= 0.01) & (true < 0.02)
    # Measured (seeds 0-3): over by at most 0.07 mm within 10 mm, 3.5 mm at 10-20 mm (the
    # tangent plane at the point's (x, y) alone: 0.97 mm within 10 mm). The brute force's own
    # grid puts up to 0.35 mm on the true distance.
    assert err[near].max() < 0.3e-3 and np.abs(err[near]).max() < 0.6e-3
    assert err[mid].max() < 5e-3 and err[mid].min() > -5e-3
    assert tangent_only[near].max() > err[near].max()  # the refinement does something
    assert (np.sign(err + true) == np.sign(true))[np.abs(true) > 1e-3].all()  # inside is inside


def test_a_plane_and_a_tilted_plane_are_exact():
    p = np.random.default_rng(1).uniform(-0.1, 0.1, (50, 3))
    flat = surface_distances(TissuePlane(0.02), p)
    np.testing.assert_allclose(flat.distance_m, p[:, 2] - 0.02, atol=1e-15)
    np.testing.assert_allclose(flat.normal, np.tile([0.0, 0.0, 1.0], (50, 1)))
    a = 0.4  # z = a x: distance (z - a x) / sqrt(1 + a^2) for any refinement
    tilted = HeightField(lambda x, y: a * x, lambda x, y: (np.full_like(x, a), np.zeros_like(y)))
    for refine in (0, 1, 3):
        d = surface_distances(tilted, p, refine=refine).distance_m
        np.testing.assert_allclose(d, (p[:, 2] - a * p[:, 0]) / np.hypot(1.0, a), atol=1e-15)


def test_the_cavity_stops_a_plunge_that_the_plane_lets_in(cavity):
    shape, brute = cavity
    followers = {"plane": RcmFollower(ARM), "cavity": RcmFollower(ARM, tissue=shape)}
    gaps = {}
    for name, follower in followers.items():
        q, s = ARM.home(), ARM.scope_home()
        for insertion in np.arange(0.06, 0.205, 0.01):  # the tip would reach z = -0.05
            s[3] = insertion
            out = follower.step(q, s)
            q = out.q
        gaps[name] = brute.capsule_gaps(q)
        assert out.rcm_error_m < 0.5e-3
    assert gaps["plane"][-1] < -0.01  # the scope 1 cm deep in the bulge
    assert not out.converged
    assert 0.005 - 0.3e-3 <= gaps["cavity"][-1] < 0.0065  # stopped at the 5 mm margin
    assert gaps["cavity"].min() == gaps["cavity"][-1]  # the links are far above


def test_random_scope_motions_over_the_cavity_never_enter_it(cavity):
    shape, brute = cavity
    plane = min(brute.capsule_gaps(q).min() for q, _ in _walk(RcmFollower(ARM), 1, 30, 0.85))
    assert plane < 0.0  # the plane-only follower's scope goes into the floor on this walk
    follower = RcmFollower(ARM)
    follower.set_tissue(shape)
    gaps, rcm = [], []
    for q, out in _walk(follower, 1, 30, 0.85):
        assert ARM.within_limits(q, tol=0.0)
        gaps.append(brute.capsule_gaps(q).min())
        rcm.append(out.rcm_error_m)
    assert min(gaps) > 0.005 - 0.3e-3, min(gaps)  # the margin, less the brute force's grid
    assert max(rcm) <= 0.5e-3 and np.mean(rcm) <= 0.1e-3


def test_back_to_the_plane_is_the_plane_follower(cavity):
    shape, _ = cavity
    fresh = RcmFollower(ARM)
    switched = RcmFollower(ARM, tissue=shape)
    list(_walk(switched, 2, 5, 0.85))
    switched.set_tissue(None)
    assert switched.tissue == TissuePlane(0.0) and switched.collision.tissue_is_plane
    for (q1, o1), (q2, o2) in zip(
        _walk(fresh, 3, 12, 0.9), _walk(switched, 3, 12, 0.9), strict=True
    ):
        assert np.array_equal(q1, q2) and o1[1:] == o2[1:]


def test_tissue_distances_and_clearances_on_the_cavity(cavity):
    shape, brute = cavity
    cm = ArmCollisionModel(ARM, tissue=shape)
    follower = RcmFollower(ARM, tissue=shape)
    q, s = ARM.home(), ARM.scope_home()
    for k, insertion in enumerate(np.arange(0.06, 0.205, 0.01)):
        s[3] = insertion
        q = follower.step(q, s).q
        d = cm.tissue_distances(q)
        true = brute.capsule_gaps(q)
        assert len(d) == len(cm.moving) and cm.clearances(q).tissue_m == d.min()
        if k == 0:  # 4 cm from the floor: within a third
            assert abs(d[-1] - true[-1]) < true[-1] / 3
    assert abs(d[-1] - true[-1]) < 0.4e-3  # at the 5 mm margin: the brute force's grid


def test_bad_tissue_surfaces():
    cm = ArmCollisionModel(ARM)
    for bad in ("floor", (1, 2), object(), float("nan")):
        with pytest.raises(KinematicsError):
            cm.set_tissue(bad)
    with pytest.raises(KinematicsError, match="not both"):
        ArmCollisionModel(ARM, tissue_height_m=0.01, tissue=CavityShape())
    with pytest.raises(KinematicsError, match="half_extent_m"):
        HeightField(np.sin, np.cos, half_extent_m=-1.0)
    nan = HeightField(lambda x, y: np.nan * x, lambda x, y: (0 * x, 0 * y))
    with pytest.raises(KinematicsError, match="not finite"):
        surface_distances(nan, [[0.0, 0.0, 0.1]])
    with pytest.raises(KinematicsError, match="refine"):
        surface_distances(TissuePlane(), [[0.0, 0.0, 0.1]], refine=-1)
    with pytest.raises(KinematicsError, match="points"):
        surface_distances(TissuePlane(), [0.0, 0.0, 0.1])
    follower = RcmFollower(ARM, tissue=nan)
    with pytest.raises(KinematicsError, match="not finite"):
        follower.step(ARM.home(), ARM.scope_home() + np.array([0, 0, 0, 0.05]))


def test_a_constant_height_field_is_broadcast_and_a_wrong_shape_refused() -> None:
    from lapctl.errors import KinematicsError
    from lapctl.kinematics import HeightField, surface_distances
    from lapctl.kinematics.tissue_surface import TabulatedSurface

    slope = HeightField(lambda x, y: 0.01 * x, lambda x, y: (0.01, 0.0))
    d = surface_distances(slope, np.array([[0.0, 0.0, 0.05], [0.01, 0.0, 0.05]])).distance_m
    assert d.shape == (2,) and d[0] == pytest.approx(0.05 / np.sqrt(1 + 1e-4))
    flat = TabulatedSurface(HeightField(lambda x, y: 0.0, lambda x, y: (0.0, 0.0), 0.1))
    assert float(flat.height_m(0.02, 0.03)) == 0.0
    bad = HeightField(lambda x, y: np.zeros(7), lambda x, y: (0.0, 0.0))
    with pytest.raises(KinematicsError, match="one value per point"):
        surface_distances(bad, np.zeros((2, 3)))


def test_a_table_too_large_is_refused() -> None:
    from lapctl.errors import KinematicsError
    from lapctl.kinematics import HeightField
    from lapctl.kinematics.tissue_surface import TabulatedSurface

    huge = HeightField(lambda x, y: 0.0 * x, lambda x, y: (0.0 * x, 0.0 * y), half_extent_m=5.0)
    with pytest.raises(KinematicsError, match="give a smaller half_extent_m"):
        TabulatedSurface(huge)
