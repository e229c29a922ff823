"""Two instruments without markers: the pair tip tracker on the env's scenario-C frames."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from lapctl.errors import ConfigurationError, VisionError
from lapctl.evaluation.cells import make_cells
from lapctl.evaluation.controllers import build_controller
from lapctl.evaluation.runner import make_batches, run_batch
from lapctl.vision import PairEstimate, PairTipTracker, find_instrument_tip, find_instrument_tips


@pytest.fixture(scope="module")
def env():
    e = gym.make("lapctl/LapRecover-v0", instruments=2, scenario="C", focus="left")
    yield e
    e.close()


def _truth(info):
    return [(i["visible"], np.asarray(i["marker_center_px"])) for i in info["instruments"]]


def _check_pair(est: PairEstimate, info, atol_px: float) -> None:
    """Both found, each within ``atol_px`` of its own marker point and nearer it than the other's."""
    assert isinstance(est, PairEstimate) and est.found, est.lost
    truth = _truth(info)
    for k in (0, 1):
        own = np.linalg.norm(est[k].center - truth[k][1])
        other = np.linalg.norm(est[k].center - truth[1 - k][1])
        assert own <= atol_px and own < other, (k, own, other)


@pytest.mark.parametrize("seed", [3, 4, 5])  # (in 0, 2 and 6 a shaft hides part of a jaw)
def test_both_tips_are_found_each_as_its_own_instrument(env, seed):
    obs, info = env.reset(seed=seed)
    assert all(v for v, _ in _truth(info))
    _check_pair(PairTipTracker().update(obs), info, 2.5)


@pytest.mark.parametrize(
    "features,visible",
    [
        ([[-0.3, 0.1, 0.15], [1.3, 0.0, 0.15]], "left"),
        ([[-1.3, 0.0, 0.15], [0.3, 0.1, 0.15]], "right"),
    ],
)
def test_a_tip_out_of_view_is_lost_alone(features, visible):
    focus = gym.make("lapctl/LapRecover-v0", instruments=2, scenario="C", focus=visible)
    obs, info = focus.reset(seed=0, options={"features": features})
    k = ("left", "right").index(visible)
    truth = _truth(info)
    assert truth[k][0] and not truth[1 - k][0]
    est = PairTipTracker().update(obs)
    assert est.lost == (("right",) if visible == "left" else ("left",))
    assert np.linalg.norm(est[k].center - truth[k][1]) < 2.0
    focus.close()


def test_identity_holds_while_one_tip_passes_close_by_the_other(env):
    tracker = PairTipTracker()
    for x in np.linspace(0.2, -0.2, 5):  # the right tip passes 19 px from the left one
        obs, info = env.reset(seed=0, options={"features": [[-0.2, 0.0, 0.15], [x, -0.3, 0.15]]})
        _check_pair(tracker.update(obs), info, 3.0)


def test_identity_comes_from_the_shafts_not_from_a_side_of_the_image(env):
    # the right instrument's tip left of the left one's: its shaft still comes from its side
    obs, info = env.reset(seed=0, options={"features": [[0.3, 0.0, 0.15], [-0.3, 0.1, 0.15]]})
    truth = _truth(info)
    assert truth[1][1][0] < truth[0][1][0]
    _check_pair(PairTipTracker().update(obs), info, 2.5)


def test_find_instrument_tips_starts_with_the_one_tip_finder_would_take(env):
    obs, _ = env.reset(seed=2)
    regions = find_instrument_tips(obs)
    assert len(regions) == 2 and regions[0].area_px >= regions[1].area_px
    assert regions[0].window == find_instrument_tip(obs)
    assert not (regions[0].mask & regions[1].mask).any()
    assert find_instrument_tips(np.full((32, 32, 3), (200, 30, 30), np.uint8)) == ()
    with pytest.raises(VisionError, match="max_count"):
        find_instrument_tips(obs, max_count=0)


@pytest.mark.parametrize(
    "kwargs,needle",
    [
        ({"geometry": "x"}, "geometry must be"),
        ({"shaft_angles_deg": (1.0,)}, "shaft_angles_deg"),
        # a string or a truth value is not an angle (float() parsed "30" and read True as 1)
        ({"shaft_angles_deg": ("30", 150.0)}, "shaft_angles_deg must be two angles"),
        ({"shaft_angles_deg": (True, 150.0)}, "shaft_angles_deg must be two angles"),
        ({"shaft_angles_deg": (30.0, float("nan"))}, "two finite angles"),
        ({"max_angle_deg": 0.0}, "max_angle_deg"),
        ({"adapt": 2.0}, "adapt must be"),
        ({"search_margni": 1.0}, "search_margni"),
    ],
)
def test_bad_options_are_refused(kwargs, needle):
    with pytest.raises(ConfigurationError, match=needle):
        PairTipTracker(**kwargs)


@pytest.mark.parametrize("controller", ["ibvs", "ibvs-discrete"])
def test_the_pair_ibvs_recovers_in_scenario_c_on_both_tips(controller):
    pair = {"instruments": 2, "focus": "midpoint"}
    cells = make_cells([controller], ["recover"], ["C"], [], pair)
    (batch,) = make_batches(cells, lambda c: 2, 0, 10, None, 128)
    _, results = run_batch(batch)
    assert [r.success for r in results] == [True, True]


def _errors(est: PairEstimate, info) -> list[float]:
    """Each instrument's distance (px) from its own marker point; ``inf`` if not found."""
    truth = _truth(info)
    return [
        float(np.linalg.norm(est[k].center - truth[k][1])) if est[k].found else np.inf
        for k in (0, 1)
    ]


@pytest.mark.parametrize("seed", [2, 6, 9])
def test_a_jaw_cut_by_the_other_shaft_is_fitted_as_a_whole(env, seed):
    # the left shaft hides the right jaw's shaft end: only its tip is seen beyond it
    # (fitted from that part alone, the right's marker point was 14 to 20 px off)
    obs, info = env.reset(seed=seed)
    _check_pair(PairTipTracker().update(obs), info, 5.0)


def test_a_jaw_passing_under_the_other_shaft_stays_on_its_marker():
    # the right jaw passes under the left shaft in the first steps of this episode (its
    # visible part alone put the right's marker point 20 to 25 px off)
    pol, mode = build_controller("ibvs-oracle", "track", "C", env_options={"instruments": 2})
    track = gym.make(
        "lapctl/LapTrack-v0", instruments=2, scenario="C", action_mode=mode, trajectory="curve",
        focus="left",
    )  # fmt: skip
    obs, info = track.reset(seed=1000)
    pol.reset(seed=0)
    tracker = PairTipTracker()
    worst = [0.0, 0.0]
    for _ in range(10):
        errors = _errors(tracker.update(obs), info)
        worst = [max(w, e) for w, e in zip(worst, errors, strict=True)]
        obs, _, _, _, info = track.step(pol.act(obs, info))
    track.close()
    assert max(worst) < 6.0, worst


@pytest.mark.parametrize(
    "left,right",
    [
        ([-0.2, 0.0, 0.15], [-0.25, 0.15, 0.15]),
        ([-0.2, 0.0, 0.15], [-0.2, 0.15, 0.15]),
        ([0.0, 0.1, 0.15], [-0.05, 0.25, 0.15]),
        ([0.0, 0.1, 0.15], [0.0, 0.25, 0.15]),
    ],
)
def test_two_touching_tips_are_split_between_the_instruments(env, left, right):
    # the tips touch: one grey blob, which went to one instrument, the other read as lost
    obs, info = env.reset(seed=0, options={"features": [left, right]})
    _check_pair(PairTipTracker().update(obs), info, 5.0)
