"""The dVRK autocamera rule: zones, dwell, stillness, pointing, quantisation, errors."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.errors import ConfigurationError, LapctlError
from lapctl.kinematics.actions import DISCRETE_ACTIONS, STEP_LIMITS
from lapctl.policies import make_policy
from lapctl.policies.autocamera import (
    AutocameraPolicy,
    ToolStillness,
    ZoomDwell,
    nearest_discrete_action,
    zoom_zone,
)
from lapctl.task import HOLD_ACTION

FRAME = np.zeros((128, 128, 3), np.uint8)
# 0.08 * 128 = 10.24 px (inner radius), 0.16 * 128 = 20.48 px (outer border)


@pytest.mark.parametrize(
    ("a", "b", "zone"),
    [
        ((64, 64), (64, 64), "inner"),  # d = 0
        ((54, 64), (74, 64), "inner"),  # d = 10 < 10.24
        ((53.5, 64), (74.5, 64), "dead"),  # d = 10.5
        ((44, 64), (84, 64), "dead"),  # d = 20
        ((43.6, 64), (84.4, 64), "dead"),  # d = 20.4
        ((43, 64), (85, 64), "outer"),  # d = 21
        ((64, 40), (64, 90), "outer"),  # vertical, d = 25
        ((60, 60), (72, 76), "inner"),  # diagonal: |(12, 16)| / 2 = 10
        ((58, 56), (70, 72), "inner"),  # the same, moved: only the distance counts
        ((0, 0), (127, 127), "outer"),
    ],
)
def test_zoom_zone_hand_computed(a, b, zone):
    assert zoom_zone(a, b, 128) == zone
    assert zoom_zone(b, a, 128) == zone  # either tool: d is half their distance


def test_zoom_zone_borders_belong_to_the_dead_zone():
    # 0.125 * 128 = 16 px and (0.125 + 0.25) * 128 = 48 px, exact in binary
    kw = {"inner_zone": 0.125, "dead_zone": 0.25}
    assert zoom_zone((0, 0), (32, 0), 128, **kw) == "dead"  # d = 16
    assert zoom_zone((0, 0), (31.9, 0), 128, **kw) == "inner"
    assert zoom_zone((0, 0), (96, 0), 128, **kw) == "dead"  # d = 48
    assert zoom_zone((0, 0), (96.1, 0), 128, **kw) == "outer"


def test_zoom_zone_widths_are_fractions_of_the_width():
    # d = 15 px: dead at 128 px wide (10.24..20.48), outer at 64 px (5.12..10.24)
    assert zoom_zone((49, 10), (79, 10), 128) == "dead"
    assert zoom_zone((49, 10), (79, 10), 64) == "outer"
    assert zoom_zone((49, 10), (79, 10), 128, inner_zone=0.2) == "inner"
    assert zoom_zone((49, 10), (79, 10), 128, dead_zone=0.0) == "outer"


def test_zoom_dwell_hand_computed():
    d = ZoomDwell(3)
    # entering starts the timer (0); steps 1, 2 in the zone: no zoom; 3 on: zoom while still
    assert [d.update("inner", True) for _ in range(5)] == [0, 0, 0, 1, 1]
    assert d.update("inner", False) == 0  # a tool moved: no zoom, the zone timer runs on
    assert d.update("inner", True) == 1
    assert d.update("outer", True) == 0  # straight to the other zone: its timer starts
    assert [d.update("outer", True) for _ in range(3)] == [0, 0, -1]
    assert d.update("dead", True) == 0  # resets
    assert [d.update("outer", True) for _ in range(4)] == [0, 0, 0, -1]
    d.reset()
    assert d.update("outer", True) == 0
    z = ZoomDwell(0)
    assert [z.update("inner", True) for _ in range(2)] == [0, 1]


def test_tool_stillness_counts_and_threshold():
    s = ToolStillness(2)
    a, b = np.zeros(3), np.array([0.05, 0.0, 0.0])
    assert s.update([a, b], 0.001).tolist() == [0, 0]  # first reading
    assert s.update([a, b], 0.001).tolist() == [1, 1]
    # exactly the threshold counts as moved; just below as still
    assert s.update([a + [0.001, 0, 0], b + [0.000999, 0, 0]], 0.001).tolist() == [0, 2]
    s.reset()
    assert s.update([a, b], 0.001).tolist() == [0, 0]


def _info(tips, q=(0.0, 0.0, 0.0, 0.05)):
    return {"q": list(q), "instruments": tuple({"tip_world": list(t)} for t in tips)}


def test_policy_zooms_in_after_the_dwell_when_both_tools_are_still():
    # home camera at z = 0.1 m looking down; tips 10 mm apart at z = 0: ~9 px apart (inner)
    policy = make_policy("autocamera")
    tips = [(-0.005, 0.0, 0.0), (0.005, 0.0, 0.0)]
    actions = [policy.act(FRAME, _info(tips)) for _ in range(5)]
    assert policy.last_zone == "inner"
    assert [round(float(a[2]), 6) for a in actions] == [0.0, 0.0, 0.0, 0.1, 0.1]  # +1 mm
    for a in actions:  # midpoint on the axis: no pan or tilt
        assert abs(a[0]) < 1e-6 and abs(a[1]) < 1e-6


def test_policy_zooms_out_in_the_outer_zone_and_not_while_a_tool_moves():
    policy = AutocameraPolicy()
    tips = np.array([(-0.04, 0.0, 0.0), (0.04, 0.0, 0.0)])  # ~73 px apart: outer
    zooms = []
    for k in range(8):
        moving = tips + [[0.0, 0.002 * min(k, 3), 0.0], [0.0, 0.0, 0.0]]
        zooms.append(round(float(policy.act(FRAME, _info(moving))[2]), 6))
    # the zone's dwell is over at step 3, but tool 0 moves 2 mm per step until step 3;
    # still at steps 4, 5, 6 (counts 1, 2, 3): the zoom starts at step 6
    assert policy.last_zone == "outer"
    assert zooms == [0.0] * 6 + [-0.1, -0.1]


def test_policy_still_threshold_is_wider_while_zooming():
    policy = AutocameraPolicy()
    tips = np.array([(-0.005, 0.0, 0.0), (0.005, 0.0, 0.0)])
    for _ in range(4):
        a = policy.act(FRAME, _info(tips))
    assert a[2] > 0  # zooming
    # 3 mm per step: a move at 1 mm, still at 5 mm (the threshold while zooming)
    a = policy.act(FRAME, _info(tips + [0.003, 0.0, 0.0]))
    assert a[2] > 0
    policy.reset()
    for k in range(6):
        a = policy.act(FRAME, _info(tips + [0.003 * k, 0.0, 0.0]))
        assert a[2] == 0.0  # never still at 1 mm


def _axis_angle(arm, q, point):
    T = arm.camera_pose(q)
    d = np.asarray(point) - T[:3, 3]
    return float(np.arccos(np.clip(d @ T[:3, 2] / np.linalg.norm(d), -1.0, 1.0)))


def test_pointing_turns_the_optical_axis_towards_the_3d_midpoint():
    policy = AutocameraPolicy()
    arm = policy.arm
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = arm.home()
        q[:2] = rng.uniform(-0.2, 0.2, 2)
        q[3] = rng.uniform(0.04, 0.07)
        tips = rng.uniform([-0.04, -0.04, -0.03], [0.04, 0.04, 0.0], (2, 3))
        mid = tips.mean(axis=0)
        a = policy.act(FRAME, _info(tips, q))
        q_next = q.copy()
        q_next[[0, 1, 3]] += a * STEP_LIMITS[[0, 1, 3]]
        before, after = _axis_angle(arm, q, mid), _axis_angle(arm, q_next, mid)
        assert after < before or before < 1e-6
        # the pointing solution itself puts the midpoint on the axis, insertion held
        target = policy.pointing_target(q, mid)
        assert _axis_angle(arm, target, mid) < 1e-6
        assert target[3] == q[3] and target[2] == q[2]
        # a full step only where the solution is more than a step away
        need = (target - q)[:2] / STEP_LIMITS[:2]
        np.testing.assert_allclose(a[:2], np.clip(need, -1, 1), atol=1e-6)


def test_nearest_discrete_action_is_the_nearest_step():
    steps = [
        np.array([s.delta if s.joint_index == j else 0.0 for j in range(4)])
        for s in DISCRETE_ACTIONS
    ]
    units = [st[[0, 1, 3]] / STEP_LIMITS[[0, 1, 3]] for st in steps]
    rng = np.random.default_rng(1)
    for u in rng.uniform(-1, 1, (200, 3)):
        dist = [np.linalg.norm(u - v) for v in units]
        assert nearest_discrete_action(u, 6) == int(np.argmin(dist))
        with_hold = [*dist, np.linalg.norm(u)]
        best = int(np.argmin(with_hold))
        assert nearest_discrete_action(u, 7) == (HOLD_ACTION if best == 6 else best)


def test_discrete_mode_returns_the_quantised_action():
    cont = AutocameraPolicy()
    disc = AutocameraPolicy(action_mode="discrete", n_actions=7)
    tips = [(-0.02, 0.01, 0.0), (0.04, 0.0, 0.0)]
    a = cont.act(FRAME, _info(tips))
    d = disc.act(FRAME, _info(tips))
    assert isinstance(d, int) and d == nearest_discrete_action(a, 7)


def test_missing_instruments_is_a_clear_error_at_the_first_act():
    policy = make_policy("autocamera")
    one_instrument_info = {"q": [0, 0, 0, 0.05], "features": [0.0, 0.0, 0.15]}
    with pytest.raises(ConfigurationError, match=r"info\['instruments'\].*instruments=2"):
        policy.act(FRAME, one_instrument_info)
    with pytest.raises(ConfigurationError, match="two instruments"):
        policy.act(FRAME, {"q": [0, 0, 0, 0.05], "instruments": ({"tip_world": [0, 0, 0]},)})
    with pytest.raises(ConfigurationError, match=r"\[1\]\['tip_world'\]"):
        policy.act(FRAME, {"q": [0, 0, 0, 0.05], "instruments": ({"tip_world": [0, 0, 0]}, {})})
    with pytest.raises(LapctlError):
        policy.act(FRAME, _info([(0, 0, np.nan), (0, 0, 0)]))
    with pytest.raises(ConfigurationError, match=r"info\['q'\]"):
        policy.act(FRAME, {"instruments": ()})


@pytest.mark.parametrize(
    "kwargs",
    [
        {"action_mode": "joystick"},
        {"n_actions": 5},
        {"inner_zone": -0.1},
        {"period_s": 0.0},
        {"zoom_step_m": 0.02},
        {"pointing_iterations": 0},
        {"no_such_option": 1},
    ],
)
def test_bad_arguments_are_refused(kwargs):
    with pytest.raises(ConfigurationError):
        make_policy("autocamera", **kwargs)
