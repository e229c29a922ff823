"""Scenario D's second instrument: the consistency gate rejects the marker's visible fragment."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from lapctl.errors import ConfigurationError
from lapctl.policies import make_policy
from lapctl.policies.gated import GatedController
from lapctl.policies.ibvs import DiscreteIBVSPolicy, IBVSPolicy, OracleIBVSPolicy
from lapctl.policies.ibvs.controller import IBVSController
from lapctl.policies.ibvs.feature_source import (
    ConsistencyGate,
    OracleFeatureSource,
    predict_features,
)
from lapctl.task import HOLD_ACTION
from lapctl.vision import InstrumentEstimate

FRAME = np.zeros((128, 128, 3), np.uint8)
Q = np.array([0.0, 0.0, 0.0, 0.05])
#: The endoscopic world's frames carry their calibration: the default gate applies there.
D_INFO = {"q": Q.tolist(), "appearance": {}}


def _est(x: float, y: float, size: float) -> InstrumentEstimate:
    return InstrumentEstimate.from_features([x, y, size], 128)


def _still(q_ref: Any, f: Any, q: Any) -> np.ndarray:
    return np.asarray(f, dtype=float)  # a still camera: the marker stays where it was


class _Scripted:
    """A feature source that plays a list of (x, y, size) estimates (``None``: lost)."""

    def __init__(self, script: list[tuple[float, float, float] | None]) -> None:
        self.script = script
        self.i = 0

    def reset(self) -> None:
        self.i = 0

    def read(self, observation: np.ndarray, info: Any) -> InstrumentEstimate:
        f = self.script[self.i]
        self.i += 1
        return InstrumentEstimate.not_found() if f is None else _est(*f)


# -- the gate ------------------------------------------------------------------------------


def test_a_consistent_estimate_passes_and_a_fragment_is_rejected() -> None:
    gate = ConsistencyGate(_still)
    first = _est(0.0, 0.0, 0.15)
    assert gate.check(first, Q) is first  # the first found estimate is the reference
    near = _est(0.03, -0.02, 0.155)  # one step of noise and motion
    assert gate.check(near, Q) is near and not gate.rejected
    # the visible part of a half-hidden marker: 25 % smaller, its centre off by 0.04
    fragment = gate.check(_est(0.07, -0.02, 0.116), Q)
    assert not fragment.found and gate.rejected and gate.frames_since_accepted == 1
    # a centre that jumps by more than the marker can move in a step
    assert not gate.check(_est(0.2, 0.0, 0.155), Q).found


def test_the_prediction_follows_the_cameras_own_motion() -> None:
    # the policies' prediction: the law's arm and camera
    law = IBVSController()
    gate = ConsistencyGate.for_controller(law)
    gate.check(_est(0.1, 0.0, 0.15), Q)
    moved = Q + [0.0, 0.0, 0.0, 0.01]  # joint8 in by 10 mm at about 6 cm
    f = predict_features(law.arm, law.interaction, Q, [0.1, 0.0, 0.15], moved)
    assert f[2] > 0.15 * 1.15 and f[0] > 0.1  # larger, and farther from the centre
    # first order, the law's L J gives the same to within the step's curvature
    lj = law.task_jacobian(Q, [0.1, 0.0, 0.15]) @ (moved - Q)
    assert np.allclose([f[0], f[1], np.log(f[2] / 0.15)], [0.1 + lj[0], lj[1], lj[2]], atol=0.03)
    assert not gate.check(_est(0.1, 0.0, 0.15), moved).found  # no change: not the marker
    gate.reset()
    gate.check(_est(0.1, 0.0, 0.15), Q)
    assert gate.check(_est(*f), moved).found


def test_a_rejected_fragment_does_not_move_the_reference() -> None:
    gate = ConsistencyGate(_still, size_rate=0.0, center_rate=0.0)
    gate.check(_est(0.0, 0.0, 0.15), Q)
    # a marker hidden a little more every step: after the first, each step alone is small
    for log_shrink in (0.1, 0.16, 0.22, 0.28):
        assert not gate.check(_est(0.0, 0.0, 0.15 * np.exp(-log_shrink)), Q).found
    assert gate.check(_est(0.0, 0.0, 0.15), Q).found  # the whole marker again


def test_the_gate_widens_while_the_marker_is_hidden() -> None:
    gate = ConsistencyGate(_still)  # the defaults: +0.05 centre a frame without the marker
    gate.check(_est(0.0, 0.0, 0.15), Q)
    moved = _est(0.25, 0.0, 0.15)  # where the instrument went while it was hidden
    assert not gate.check(moved, Q).found
    for _ in range(3):
        gate.check(InstrumentEstimate.not_found(), Q)
    assert gate.frames_since_accepted == 4
    assert gate.check(moved, Q).found and gate.frames_since_accepted == 0


def test_a_small_marker_gets_the_tracker_noise_of_its_pixels() -> None:
    gate = ConsistencyGate(_still)
    gate.check(_est(0.0, 0.0, 0.06), Q)  # 7.7 px: one pixel is 13 % of it
    assert gate.check(_est(0.0, 0.0, 0.06 * np.exp(-0.15)), Q).found
    gate.reset()
    gate.check(_est(0.0, 0.0, 0.15), Q)  # 19 px
    assert not gate.check(_est(0.0, 0.0, 0.15 * np.exp(-0.15)), Q).found


def test_fresh_copies_the_parameters_without_the_reference() -> None:
    gate = ConsistencyGate(_still, center_gate=0.1, size_rate=0.01)
    gate.check(_est(0.0, 0.0, 0.15), Q)
    twin = gate.fresh()
    assert (twin.center_gate, twin.size_rate) == (0.1, 0.01)
    assert twin.check(_est(0.5, 0.5, 0.05), Q).found  # no reference yet


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"center_gate": 0.0}, "center_gate must be a finite number > 0, got 0.0"),
        ({"size_gate": float("nan")}, "size_gate must be a finite number > 0, got nan"),
        ({"size_rate": -0.1}, "size_rate must be a finite number >= 0, got -0.1"),
    ],
)
def test_bad_gate_parameters_are_refused(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(ConfigurationError, match=message):
        ConsistencyGate(_still, **kwargs)


def test_bad_gate_inputs_are_refused() -> None:
    with pytest.raises(ConfigurationError, match="predict must be callable"):
        ConsistencyGate(None)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="estimate must be an InstrumentEstimate"):
        ConsistencyGate(_still).check([0.0, 0.0, 0.15], Q)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="endoscope_only must be a bool"):
        ConsistencyGate(_still, endoscope_only=1)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="consistency_gate must be 'auto', True, False or"):
        IBVSPolicy(consistency_gate="yes")
    with pytest.raises(ConfigurationError, match="consistency_gate must be 'auto', False or"):
        GatedController(make_policy("random", n_actions=7, seed=0), consistency_gate=1)  # type: ignore[arg-type]


# -- the policies --------------------------------------------------------------------------


def test_the_ibvs_policy_holds_on_a_fragment_instead_of_zooming_in() -> None:
    # the rule that failed D's episodes: the fragment's small size drove joint8 in by a full step
    script = [(0.0, 0.0, 0.15), (0.05, 0.03, 0.12), (0.0, 0.0, 0.15)]
    policy = IBVSPolicy(feature_source=_Scripted(script))
    policy.reset()
    info = D_INFO
    policy.act(FRAME, info)
    assert np.array_equal(policy.act(FRAME, info), np.zeros(3, np.float32))
    assert policy.consistency_gate is not None and policy.consistency_gate.rejected
    assert policy.last_estimate is not None and not policy.last_estimate.found
    policy.act(FRAME, info)
    assert policy.last_estimate.found  # the whole marker again
    # without the gate it zooms in on the fragment
    ungated = IBVSPolicy(feature_source=_Scripted(script), consistency_gate=False)
    ungated.reset()
    ungated.act(FRAME, info)
    assert ungated.act(FRAME, info)[2] > 0.5


def test_the_discrete_policy_and_the_gated_controller_hold_on_a_fragment() -> None:
    script = [(0.3, 0.0, 0.15), (0.34, 0.03, 0.11)]
    info = D_INFO
    discrete = DiscreteIBVSPolicy(n_actions=7, feature_source=_Scripted(script))
    discrete.reset()
    assert discrete.act(FRAME, info) != HOLD_ACTION
    assert discrete.act(FRAME, info) == HOLD_ACTION
    gate = GatedController(DiscreteIBVSPolicy(n_actions=7), feature_source=_Scripted(script))
    assert isinstance(gate.consistency_gate, ConsistencyGate)
    assert gate.consistency_gate is not gate.policy.consistency_gate  # type: ignore[attr-defined]
    gate.reset()
    assert gate.act(FRAME, info) != HOLD_ACTION  # beyond T_x: it moves
    assert gate.act(FRAME, info) == HOLD_ACTION
    assert gate.last_estimate is not None and not gate.last_estimate.found
    with pytest.raises(ConfigurationError, match=r"needs info\['q'\]"):
        gate.act(FRAME, {"appearance": {}})


def test_by_default_only_the_endoscopic_worlds_frames_are_gated() -> None:
    script = [(0.0, 0.0, 0.15), (0.05, 0.03, 0.12)]
    plain = IBVSPolicy(feature_source=_Scripted(script))  # scenarios A to C: no calibration
    plain.reset()
    plain.act(FRAME, {"q": Q.tolist()})
    assert plain.act(FRAME, {"q": Q.tolist()})[2] > 0.5  # as the ungated law
    always = IBVSPolicy(feature_source=_Scripted(script), consistency_gate=True)
    always.reset()
    always.act(FRAME, {"q": Q.tolist()})
    assert not always.act(FRAME, {"q": Q.tolist()}).any()
    assert always.consistency_gate is not None and not always.consistency_gate.endoscope_only
    gate = ConsistencyGate(_still, endoscope_only=True)
    assert gate.applies(D_INFO) and not gate.applies({"q": Q.tolist()})


def test_ground_truth_and_a_random_inner_policy_are_not_gated() -> None:
    assert OracleIBVSPolicy().consistency_gate is None
    assert IBVSPolicy(feature_source=OracleFeatureSource()).consistency_gate is None
    inner = DiscreteIBVSPolicy(n_actions=7)
    assert GatedController(inner, feature_source=OracleFeatureSource()).consistency_gate is None
    assert GatedController(make_policy("random", n_actions=7, seed=0)).consistency_gate is None
    assert IBVSPolicy(consistency_gate=False).consistency_gate is None
    mine = ConsistencyGate(_still)
    assert (
        GatedController(
            inner, feature_source=OracleFeatureSource(), consistency_gate=mine
        ).consistency_gate
        is mine
    )


# -- a seeded episode of scenario D --------------------------------------------------------


def test_a_d_tracking_episode_survives_the_second_instruments_pass() -> None:
    """Seed 2852516535 (``lapctl bench`` seed 0, track/D/line, episode 2).

    The second instrument starts hiding the marker at step 11; without the gate
    the tracker's fragment (size 0.12 for 0.15) drove the scope in by a full
    step twice and the episode failed at step 18 (size over its failure box).
    """
    from lapctl.task import make_env

    env = make_env("track", "D", "continuous", 128, "line")
    policy = make_policy("ibvs")
    try:
        obs, info = env.reset(seed=2852516535)
        policy.reset()
        rejected_while_hidden = 0
        for _ in range(40):
            action = policy.act(obs, info)
            gate = policy.consistency_gate  # type: ignore[attr-defined]
            rejected_while_hidden += int(gate.rejected and info["clutter_occlusion"] > 0)
            obs, _, terminated, truncated, info = env.step(action)
            assert not terminated, f"failed at step {info['step']}: {info['features']}"
        assert rejected_while_hidden >= 1
        assert abs(info["features"][2] - 0.15) < 0.03
    finally:
        env.close()


def test_reacquire_frames_lets_the_gate_take_the_whole_marker_back() -> None:
    """Seed 1813095357 (``lapctl bench`` seed 0, track/D/line, episode 484).

    One of ``scenario_d_table2_500``'s 12 IBVS-QP failures. While the second
    instrument hid most of the marker, the widened gate accepted a fragment as its
    reference. The whole marker, back in view and found by the tracker, was then
    rejected at every frame; the law held and the episode failed at step 46. With
    ``reacquire_frames=3`` the gate takes the marker back and the episode tracks.
    """
    from lapctl.evaluation.episode import run_episode
    from lapctl.task import make_env

    env = make_env("track", "D", "continuous", 128, "line")
    try:
        plain = run_episode(env, make_policy("ibvs"), 1813095357, "track")
        gate = ConsistencyGate.for_controller(
            IBVSController(), endoscope_only=True, reacquire_frames=3
        )
        reacquiring = run_episode(
            env, make_policy("ibvs", consistency_gate=gate), 1813095357, "track"
        )
    finally:
        env.close()
    assert not plain.success and plain.steps == 46
    assert reacquiring.success and reacquiring.steps == 150
