"""IBVS-QP on two instruments: the registry, the pair law in closed loop, the lost fallback."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError
from lapctl.kinematics import LaparoscopeArm
from lapctl.kinematics.actions import STEP_LIMITS
from lapctl.policies import make_policy
from lapctl.policies.ibvs import DiscreteIBVSPolicy, IBVSPolicy, OracleIBVSPolicy
from lapctl.policies.ibvs.feature_source import OracleFeatureSource, PairOracleFeatureSource
from lapctl.policies.ibvs.interaction import MARKER_DIAMETER_M
from lapctl.policies.ibvs.pair_policy import (
    PairDiscreteIBVSPolicy,
    PairIBVSPolicy,
    PairOracleIBVSPolicy,
)
from lapctl.task import HOLD_ACTION
from lapctl.vision import InstrumentEstimate, PairEstimate
from lapctl.vision.synthetic import MARKER_RGB, PAIR_MARKER_RGB, draw_ellipse, tissue_background

CAM = CameraIntrinsics(128, 128)
FRAME = np.zeros((128, 128, 3), np.uint8)
ARM = LaparoscopeArm()
_JOINTS = [0, 1, 3]


def features_of(q, points_world):
    """Ground truth (x, y, size) of discs at ``points_world`` seen from ``q`` (NaN when out)."""
    T = ARM.camera_pose(q)
    out = []
    for p in points_world:
        pc = T[:3, :3].T @ (np.asarray(p) - T[:3, 3])
        x, y = CAM.pixels_to_features(CAM.project(pc[None])[0])
        size = CAM.fx * MARKER_DIAMETER_M / (CAM.width * pc[2])
        out.append([x, y, size] if max(abs(x), abs(y)) <= 1.0 else [np.nan] * 3)
    return out


def info_of(q, points_world, **extra):
    fl, fr = features_of(q, points_world)
    return {
        "q": np.asarray(q, dtype=float).tolist(),
        "instruments": ({"features": fl}, {"features": fr}),
        **extra,
    }


def pair_of(f):
    a, b = np.asarray(f[0])[:2], np.asarray(f[1])[:2]
    return np.array([*(0.5 * (a + b)), 0.5 * np.linalg.norm(a - b)])


@pytest.mark.parametrize(
    ("name", "single", "pair"),
    [
        ("ibvs", IBVSPolicy, PairIBVSPolicy),
        ("ibvs-discrete", DiscreteIBVSPolicy, PairDiscreteIBVSPolicy),
        ("ibvs-oracle", OracleIBVSPolicy, PairOracleIBVSPolicy),
    ],
)
def test_registry_builds_one_or_two_instruments(name, single, pair):
    assert type(make_policy(name)) is single
    assert type(make_policy(name, instruments=1)) is single
    assert type(make_policy(name, instruments=2)) is pair
    for bad in (0, 3, True, "2", 2.0):
        with pytest.raises(ConfigurationError, match="instruments must be 1 or 2"):
            make_policy(name, instruments=bad)


def test_gated_registry_entry_and_its_errors():
    gate = make_policy("ibvs-gated")
    assert type(gate.policy) is DiscreteIBVSPolicy and gate.policy.n_actions == 7
    with pytest.raises(ConfigurationError, match="instruments must be 1 or 2"):
        make_policy("ibvs-gated", instruments=3)
    with pytest.raises(ConfigurationError, match="n_actions must be 7"):
        make_policy("ibvs-gated", n_actions=6)


@pytest.mark.parametrize("seed", range(4))
def test_pair_law_brings_the_pair_to_its_target_in_closed_loop(seed):
    rng = np.random.default_rng(seed)
    policy = make_policy("ibvs-oracle", instruments=2)
    q = ARM.home()
    q[:2] = rng.uniform(-0.1, 0.1, 2)
    # two markers ~45-75 mm below the home camera, 20-40 mm apart
    c = np.array([*rng.uniform(-0.01, 0.01, 2), rng.uniform(0.025, 0.055)])
    half = np.array([rng.uniform(0.01, 0.02), rng.uniform(-0.005, 0.005), 0.0])
    points = [c - half, c + half]
    start = pair_of(features_of(q, points))
    for _ in range(40):
        a = policy.act(FRAME, info_of(q, points))
        q[_JOINTS] += a * STEP_LIMITS[_JOINTS]
        q = ARM.clip(q)
    final = pair_of(features_of(q, points))
    assert np.all(np.isfinite(final))
    assert abs(final[0]) <= 0.1 and abs(final[1]) <= 0.1  # the pair task's tolerance
    assert abs(final[2] - 0.5) <= 0.1, (start, final)
    assert ARM.rcm_error(q) < 1e-9  # the RCM holds by construction


def test_one_instrument_lost_recentres_the_visible_one_and_zooms_out():
    policy = PairIBVSPolicy(feature_source=PairOracleFeatureSource())
    info = {
        "q": [0.0, 0.0, 0.0, 0.05],
        "instruments": ({"features": [0.5, 0.2, 0.15]}, {"features": [np.nan] * 3}),
    }
    a = policy.act(FRAME, info)
    assert policy.last_estimate.lost == ("right",)
    assert a[2] < 0  # retract: zoom out
    # the step moves the visible marker towards the centre
    q = np.array(info["q"])
    q[_JOINTS] += a * STEP_LIMITS[_JOINTS]
    dx = policy.last_solution.task_jacobian @ (q - np.array(info["q"]))
    assert dx[0] < 0 and dx[1] < 0
    # mirrored: the left lost
    info["instruments"] = ({"features": [np.nan] * 3}, {"features": [-0.5, 0.0, 0.15]})
    a = policy.act(FRAME, info)
    assert policy.last_estimate.lost == ("left",) and a[2] < 0


def test_both_lost_and_the_discrete_hold_rule():
    lost = {"q": [0, 0, 0, 0.05], "instruments": ({"features": [np.nan] * 3},) * 2}
    assert not make_policy("ibvs-oracle", instruments=2).act(FRAME, lost).any()
    src = PairOracleFeatureSource()
    assert PairDiscreteIBVSPolicy(n_actions=7, feature_source=src).act(FRAME, lost) == HOLD_ACTION
    assert PairDiscreteIBVSPolicy(n_actions=6, feature_source=src).act(FRAME, lost) == 5
    # inside the pair's tolerance box: hold; one lost: never hold
    disc = PairDiscreteIBVSPolicy(n_actions=7, feature_source=src)
    inside = {
        "q": [0, 0, 0, 0.05],
        "tolerance": [0.2, 0.2, 0.2],
        "instruments": ({"features": [-0.5, 0.05, 0.15]}, {"features": [0.45, 0.0, 0.15]}),
    }
    assert disc.act(FRAME, inside) == HOLD_ACTION
    inside["instruments"] = ({"features": [0.02, 0.0, 0.15]}, {"features": [np.nan] * 3})
    assert disc.act(FRAME, inside) != HOLD_ACTION


def test_pair_policy_refuses_a_single_estimate():
    policy = PairIBVSPolicy(feature_source=OracleFeatureSource())  # a one-instrument source
    with pytest.raises(ConfigurationError, match="PairEstimate"):
        policy.act(FRAME, {"q": [0, 0, 0, 0.05], "features": [0.0, 0.0, 0.15]})
    with pytest.raises(ConfigurationError, match="PairEstimate"):
        policy.act_on(InstrumentEstimate.not_found(), FRAME, {"q": [0, 0, 0, 0.05]})
    with pytest.raises(ConfigurationError, match="instruments=2"):
        make_policy("ibvs-oracle", instruments=2).act(FRAME, {"q": [0, 0, 0, 0.05]})
    with pytest.raises(ConfigurationError, match="lost_zoom_out"):
        PairIBVSPolicy(lost_zoom_out=1.0)
    with pytest.raises(ConfigurationError, match="feature_source"):
        PairOracleIBVSPolicy(feature_source=PairOracleFeatureSource())


def test_pair_oracle_keeps_clear_of_both_instruments():
    policy = PairOracleIBVSPolicy()
    assert len(policy.controller.limits) == 4
    T0, T1 = np.eye(4), np.eye(4)
    T1[0, 3] = 0.03
    info = info_of(ARM.home(), [(-0.015, 0, 0.04), (0.015, 0, 0.04)])
    info["instruments"][0]["world_T_instrument"] = T0
    info["instruments"][1]["world_T_instrument"] = T1
    policy.act(FRAME, info)
    np.testing.assert_array_equal(policy.controller.limits[3].pose, T1)
    # the oracle's one home (OracleIBVSPolicy): its limits and pose checks, named per instrument
    assert isinstance(policy, OracleIBVSPolicy) and policy.consistency_gate is None
    info["instruments"][1]["world_T_instrument"] = np.eye(3)
    with pytest.raises(
        ConfigurationError,
        match=r"info\['instruments'\]\[1\]\['world_T_instrument'\] must be a finite 4x4 matrix, got shape \(3, 3\)",
    ):
        policy.act(FRAME, info)
    with pytest.raises(
        ConfigurationError, match="the oracle reads info\\['features'\\]; it takes no"
    ):
        OracleIBVSPolicy(feature_source=OracleFeatureSource())


def test_pair_policy_on_the_pair_tracker_of_a_synthetic_frame():
    frame = tissue_background((128, 128), np.random.default_rng(0))
    frame = draw_ellipse(frame, (40.0, 60.0), 16.0, 11.0, 0.3, MARKER_RGB)
    frame = draw_ellipse(frame, (92.0, 70.0), 16.0, 10.0, -0.5, PAIR_MARKER_RGB)
    policy = make_policy("ibvs", instruments=2)
    a = policy.act(frame, {"q": [0.0, 0.0, 0.0, 0.05]})
    est = policy.last_estimate
    assert isinstance(est, PairEstimate) and est.found
    np.testing.assert_allclose(est.left.center, (40, 60), atol=0.6)
    np.testing.assert_allclose(est.right.center, (92, 70), atol=0.6)
    assert a.shape == (3,) and np.all(np.abs(a) <= 1.0) and np.abs(a).max() > 0


def _focus_info(left, right, focus="left"):
    return {
        "q": [0.0, 0.0, 0.0, 0.05],
        "focus": focus,
        "target_features": [0.0, 0.0, 0.15],
        "tolerance": [0.2, 0.2, 0.2],
        "instruments": ({"features": left}, {"features": right}),
    }


def test_a_focus_serves_that_instrument_as_the_single_law_does():
    src = PairOracleFeatureSource()
    single = IBVSPolicy(feature_source=OracleFeatureSource())
    for focus, k in (("left", 0), ("right", 1)):
        f = ([0.3, -0.2, 0.12], [0.7, 0.1, 0.15])  # the other inside the band (0.8)
        f = f if k == 0 else f[::-1]
        info = _focus_info(*f, focus=focus)
        a = PairIBVSPolicy(feature_source=src).act(FRAME, info)
        expected = single.act(FRAME, {"q": info["q"], "features": f[k]})
        np.testing.assert_allclose(a, expected, atol=1e-9)
    # the other lost: the focused one is still served; the focused lost: the fallback
    lost = PairIBVSPolicy(feature_source=src)
    a = lost.act(FRAME, _focus_info([0.3, -0.2, 0.12], [np.nan] * 3))
    np.testing.assert_allclose(
        a, single.act(FRAME, {"q": [0, 0, 0, 0.05], "features": [0.3, -0.2, 0.12]}), atol=1e-9
    )
    a = lost.act(FRAME, _focus_info([np.nan] * 3, [0.5, 0.2, 0.15]))
    assert lost.last_estimate.lost == ("left",) and a[2] < 0  # zoom out to find it


def test_a_focus_keeps_the_other_in_view_where_possible():
    src = PairOracleFeatureSource()
    info = _focus_info([-0.05, 0.0, 0.15], [0.95, 0.0, 0.15])  # the other beyond the band
    with_term = PairIBVSPolicy(feature_source=src)
    a = with_term.act(FRAME, info)
    L_other = with_term.pair_interaction.point.matrix([0.95, 0.0, 0.15])
    J = ARM.camera_jacobian(np.array(info["q"]))

    def other_dx(action):
        dq = np.zeros(4)
        dq[_JOINTS] = action * STEP_LIMITS[_JOINTS]
        return float((L_other @ J @ dq)[0])

    # without the term (a tiny weight) the law centres the focused one: the other drifts out
    without = PairIBVSPolicy(feature_source=src, in_view_weight=1e-9).act(FRAME, info)
    assert other_dx(without) > 0.0 > other_dx(a)  # the term brings the other back in
    # the focused one stays inside its tolerance box (shrunk by keep_margin): hard rows
    dq = np.zeros(4)
    dq[_JOINTS] = a * STEP_LIMITS[_JOINTS]
    e_next = with_term.last_solution.error + with_term.last_solution.task_jacobian @ dq
    assert abs(e_next[0]) <= 0.08 + 1e-6 and abs(e_next[1]) <= 0.08 + 1e-6
    assert np.log(0.126 / 0.15) - 1e-6 <= e_next[2] <= np.log(0.174 / 0.15) + 1e-6
    # the focused one outside that box: its law alone, whatever the other
    near = _focus_info([-0.09, 0.0, 0.15], [0.95, 0.0, 0.15])
    np.testing.assert_allclose(
        PairIBVSPolicy(feature_source=src).act(FRAME, near),
        PairIBVSPolicy(feature_source=src, in_view_weight=1e-12).act(FRAME, near),
        atol=1e-9,
    )
    # the focused one is kept near its target: the discrete law holds inside its box
    disc = PairDiscreteIBVSPolicy(n_actions=7, feature_source=src)
    assert disc.act(FRAME, _focus_info([0.05, 0.0, 0.15], [0.5, 0.0, 0.15])) == HOLD_ACTION
    assert disc.act(FRAME, _focus_info([np.nan] * 3, [0.05, 0.0, 0.15])) != HOLD_ACTION
    with pytest.raises(ConfigurationError, match="in_view_band must be in"):
        PairIBVSPolicy(in_view_band=1.5)
    with pytest.raises(ConfigurationError, match="in_view_weight must be"):
        PairDiscreteIBVSPolicy(in_view_weight=0.0)
    with pytest.raises(ConfigurationError, match="keep_margin must be in"):
        PairIBVSPolicy(keep_margin=1.2)
    with pytest.raises(ConfigurationError, match="info\\['focus'\\] must be one of"):
        PairIBVSPolicy(feature_source=src).act(FRAME, {**info, "focus": "both"})


@pytest.mark.parametrize("focus", ["left", "right"])
def test_focus_centres_that_instrument_in_a_seeded_episode(focus):
    import gymnasium as gym

    import lapctl  # noqa: F401 - registers the envs

    env = gym.make("lapctl/LapRecover-v0", instruments=2, focus=focus, action_mode="continuous")
    try:
        obs, info = env.reset(seed=3)
        k = ("left", "right").index(focus)
        start = info["instruments"][k]["features"]
        policy = make_policy("ibvs", instruments=2)  # the pair tracker's estimates
        policy.reset(seed=3)
        for _ in range(40):
            obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
            if terminated or truncated:
                break
        assert terminated and reward > 0 and info["in_tolerance"], (start, info["features"])
        f = info["instruments"][k]["features"]
        np.testing.assert_allclose(info["features"], f)  # the focused one is the task's
        assert abs(f[0]) <= 0.1 and abs(f[1]) <= 0.1 and abs(f[2] - 0.15) <= 0.1
        assert max(abs(start[0]), abs(start[1]), abs(start[2] - 0.15) * 2) > 0.1  # it moved
    finally:
        env.close()


def test_the_in_view_term_never_keeps_the_focused_one_from_its_tolerance():
    # an episode where a soft term without the box stalled the focused marker at x = -0.114,
    # just outside its tolerance, pulling the other (x = 0.98) into view
    import gymnasium as gym

    import lapctl  # noqa: F401 - registers the envs

    env = gym.make("lapctl/LapRecover-v0", instruments=2, focus="left", action_mode="continuous")
    try:
        obs, info = env.reset(seed=718332538)
        policy = make_policy("ibvs-oracle", instruments=2)
        for _ in range(20):
            obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
            if terminated or truncated:
                break
        assert terminated and reward > 0 and info["in_tolerance"]
    finally:
        env.close()
