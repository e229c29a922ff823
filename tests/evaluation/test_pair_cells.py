"""Benchmark cells with two instruments: keys, seeds, controllers, refusals."""

import dataclasses

import pytest

from lapctl.errors import ConfigurationError
from lapctl.evaluation.cells import Cell, cell_options, episode_seeds, make_cells
from lapctl.evaluation.controllers import build_controller, unsupported
from lapctl.evaluation.runner import make_batches, run_batch

PAIR = {"instruments": 2, "focus": "midpoint"}


def test_one_instrument_cells_keep_their_keys_and_seeds():
    cells = make_cells(["ibvs"], ["recover", "track"], ["B"], ["line"], {"instruments": 1})
    assert [c.key for c in cells] == ["ibvs/recover/B/-", "ibvs/track/B/line"]
    assert cells == make_cells(["ibvs"], ["recover", "track"], ["B"], ["line"])
    assert cells[1].options == () and cells[1].env_options == {}
    # the seeds of every journal and record so far (cell key without options)
    assert episode_seeds(0, cells[1], 2) == episode_seeds(0, Cell("x", "track", "B", "line"), 2)


def test_pair_cells_name_the_count_and_draw_other_seeds():
    one = make_cells(["ibvs"], ["recover", "track"], ["A"], ["line"])
    two = make_cells(["ibvs"], ["recover", "track"], ["A"], ["line", "bimanual"], PAIR)
    assert [c.key for c in two] == [
        "ibvs/recover/A/-/instruments=2",
        "ibvs/track/A/line/instruments=2",
        "ibvs/track/A/bimanual/instruments=2",
    ]
    assert two[0].env_key == "recover/A/-/instruments=2"
    assert two[0].env_options == {"instruments": 2} and two[0].option("focus") == "midpoint"
    for a, b in zip(one, two[:2], strict=True):
        assert episode_seeds(0, a, 5) != episode_seeds(0, b, 5)
    # still shared across controllers
    other = dataclasses.replace(two[0], controller="random")
    assert episode_seeds(0, two[0], 3) == episode_seeds(0, other, 3)
    left = make_cells(["ibvs"], ["recover"], ["A"], [], {"instruments": 2, "focus": "left"})
    assert left[0].key == "ibvs/recover/A/-/focus=left/instruments=2"


@pytest.mark.parametrize(
    "options,needle",
    [
        ({"instruments": 3}, "instruments must be 1 or 2"),
        ({"instruments": 2, "focus": "centre"}, "unknown focus"),
        ({"focus": "left"}, "needs instruments=2"),
        ({"arms": "panda"}, "unknown env option 'arms'"),
    ],
)
def test_bad_options_are_refused(options, needle):
    with pytest.raises(ConfigurationError, match=needle):
        cell_options(options)


def test_bimanual_needs_two_instruments():
    with pytest.raises(ConfigurationError, match="unknown trajectory 'bimanual'"):
        make_cells(["ibvs"], ["track"], ["A"], ["bimanual"])


@pytest.mark.parametrize(
    "name,task,policy_type,mode",
    [
        ("ibvs", "recover", "PairIBVSPolicy", "continuous"),
        ("ibvs-oracle", "recover", "PairOracleIBVSPolicy", "continuous"),
        ("ibvs-discrete", "track", "PairDiscreteIBVSPolicy", "discrete"),
        ("autocamera", "track", "AutocameraPolicy", "continuous"),
    ],
)
def test_the_pair_controllers_are_built_for_two_instruments(name, task, policy_type, mode):
    policy, action_mode = build_controller(name, task, "A", env_options=PAIR)
    assert type(policy).__name__ == policy_type and action_mode == mode
    one, _ = build_controller(name, task, "A") if name != "autocamera" else (None, None)
    assert one is None or not type(one).__name__.startswith("Pair")


def test_the_gate_runs_the_pair_thresholds():
    from lapctl.decision import Thresholds
    from lapctl.task import PAIR_TASK

    gate, mode = build_controller("ibvs-gated", "track", "B", env_options=PAIR)
    assert type(gate.policy).__name__ == "PairDiscreteIBVSPolicy" and mode == "discrete"
    assert gate.decider._thresholds == Thresholds.from_task(PAIR_TASK)
    assert type(gate.feature_source).__name__ == "PairTrackerFeatureSource"


def test_what_cannot_run_is_refused_with_the_reason():
    with pytest.raises(
        ConfigurationError, match="was trained on one instrument, but the env has two"
    ):
        build_controller("dqn", "recover", "A", env_options=PAIR)  # the shipped model
    with pytest.raises(ConfigurationError, match="'autocamera' .* needs two"):
        build_controller("autocamera", "recover", "A")
    with pytest.raises(ConfigurationError, match="'autocamera' serves the pair's midpoint, not"):
        build_controller("autocamera", "track", "A", env_options={**PAIR, "focus": "left"})
    assert build_controller("random", "track", "A", env_options={**PAIR, "focus": "left"})
    with pytest.raises(
        ConfigurationError, match="'dqn' does not run two instruments in scenario C"
    ):
        build_controller("dqn", "recover", "C", env_options=PAIR)
    # in C the controllers that read no image run the pair, and the IBVS ones on both tips
    for name in ("random", "autocamera", "ibvs-oracle", "ibvs", "ibvs-discrete"):
        assert unsupported(Cell(name, "recover", "C", options=(("instruments", 2),))) is None
    assert unsupported(Cell("ibvs-gated", "track", "C", options=(("instruments", 2),))) is None
    assert "does not run the 'recover'" in unsupported(Cell("ibvs-gated", "recover", "A"))
    # the tip tracker's shaft directions are the default arm's with a 0 deg scope: elsewhere
    # the IBVS controllers are refused in pair C (the ground-truth ones still run)
    for arm, angle in (("lbr-iiwa", 30), ("panda", 0)):
        options = cell_options({**PAIR, "arm": arm, "scope_angle_deg": angle})
        why = unsupported(Cell("ibvs-discrete", "recover", "C", options=options))
        assert why is not None and "shafts' directions" in why and arm in why
        assert unsupported(Cell("ibvs-discrete", "recover", "A", options=options)) is None
        assert unsupported(Cell("random", "recover", "C", options=options)) is None


def test_a_pair_batch_plays_both_instruments():
    cells = make_cells(["ibvs-discrete"], ["track"], ["A"], ["bimanual"], PAIR)
    (batch,) = make_batches(cells, lambda c: 1, 0, 10, None, 64)
    _, (result,) = run_batch(batch)
    assert result.steps > 0 and result.time_in_view is not None
    assert 0.0 <= result.time_in_view <= 1.0


def test_the_ibvs_controllers_serve_a_focus():
    from lapctl.decision import Thresholds

    left = {**PAIR, "focus": "left"}
    for name in ("ibvs", "ibvs-discrete", "ibvs-oracle"):
        policy, _ = build_controller(name, "track", "A", env_options=left)
        assert type(policy).__name__.startswith("Pair")
    gate, _ = build_controller("ibvs-gated", "track", "B", env_options={**PAIR, "focus": "right"})
    assert gate.focus == "right" and gate.decider._thresholds == Thresholds()
