"""``lapctl bench --instruments 2``: the pair's cells end to end, and what it refuses."""

import argparse
import json

import pytest

from lapctl.cli import main
from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

#: The shipped DQN trained on the pair (in scenario A).
PAIR_MODEL = DEFAULT_MODEL_PATH.parent / "dqn_recover_pair.safetensors"


def test_a_pair_bench_writes_time_in_view_and_marks_the_privileged_rule(tmp_path, capsys):
    out = tmp_path / "pair"
    args = ["bench", "--instruments", "2", "--controllers", "autocamera,ibvs-discrete"]
    args += ["--scenarios", "A", "--trajectories", "bimanual", "--episodes", "2"]
    args += ["--track-episodes", "1", "--image-size", "64", "--workers", "1", "--quiet"]
    assert main([*args, "--no-plots", "--out", str(out)]) == 0
    data = json.loads((out / "results.json").read_text())
    assert {(d["controller"], d["task"], d["trajectory"]) for d in data} == {
        (c, t, tr)
        for c in ("autocamera", "ibvs-discrete")
        for t, tr in (("recover", "-"), ("track", "bimanual"))
    }
    for d in data:
        assert d["episodes"] == (2 if d["task"] == "recover" else 1)
        assert 0.0 <= d["time_in_view"] <= 1.0
        assert d["camera_moves_per_min"] is not None and d["camera_path_m"] is not None
    meta = json.loads((out / "meta.json").read_text())
    assert meta["instruments"] == 2 and meta["focus"] == "midpoint"
    md = (out / "results.md").read_text()
    assert "| spread err |" in md and "| autocamera (privileged) | recover | A |" in md
    assert "| autocamera |" not in md
    printed = capsys.readouterr().out
    assert "| autocamera (privileged) | track | A | bimanual |" in printed


def test_scenario_c_runs_the_ibvs_on_both_tips(tmp_path):
    out = tmp_path / "c"
    args = ["bench", "--instruments", "2", "--controllers", "random,ibvs", "--tasks", "recover"]
    args += ["--scenarios", "A,C", "--episodes", "1", "--image-size", "64", "--workers", "1"]
    assert main([*args, "--quiet", "--no-plots", "--out", str(out)]) == 0
    data = json.loads((out / "results.json").read_text())
    assert [(d["controller"], d["scenario"]) for d in data] == [
        ("random", "A"),
        ("random", "C"),
        ("ibvs", "A"),
        ("ibvs", "C"),
    ]


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--instruments", "3"], "--instruments must be 1 or 2 (instruments in the scene), got 3"),
        (
            ["--instruments", "2", "--controllers", "ibvs,dqn"],
            "was trained on one instrument, but the env has two instruments (focus 'midpoint')",
        ),
        (["--controllers", "autocamera"], "--instruments 1: controller 'autocamera' steers"),
        (["--focus", "left"], "--focus left chooses which of two instruments"),
        (["--trajectories", "bimanual"], "unknown trajectory 'bimanual'"),
        (
            ["--instruments", "2", "--focus", "left", "--controllers", "autocamera"],
            "no cell left to run: controller 'autocamera' serves the pair's midpoint",
        ),
        (["--instruments", "2", "--suite", "table2"], "drop --instruments 2, or --suite"),
        (["--suite", "table2", "--controllers", "autocamera"], "pair of instruments: it needs two"),
        (
            ["--instruments", "2", "--controllers", "dqn", "--scenarios", "C"]
            + ["--dqn-model", str(PAIR_MODEL)],
            "no cell left to run: controller 'dqn' does not run two instruments in scenario C",
        ),
    ],
)
def test_bad_pair_options_exit_2_with_one_clear_line(args, needle, capsys, tmp_path):
    base = ["bench", "--controllers", "random", "--quiet", "--out", str(tmp_path / "o")]
    assert main(base + args) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if not line.startswith("note:")]
    assert len(err) == 1 and needle in err[-1], err
    assert not (tmp_path / "o").exists()


def _plan(argv):
    from lapctl.commands import bench

    parser = argparse.ArgumentParser()
    bench.add_parser(parser.add_subparsers())
    args = parser.parse_args(["bench", *argv])
    args.env_options = bench._env_options(args)
    args.hardware = bench._hardware(args)
    args.record_plan = None
    return bench._bench_plan(args)


def test_one_instrument_plans_keep_the_journal_they_had():
    """No env option in the journal's plan nor in its keys: journals written before resume."""
    plan = _plan(["--controllers", "random,ibvs", "--scenarios", "A"])
    assert "env_options" not in plan.journal and "instruments" not in plan.meta
    assert plan.journal["cells"][:2] == ["random/recover/A/-", "random/track/A/random"]
    assert plan.keys[0].text.startswith("|random/recover/A/-|None|")
    pair = _plan(["--instruments", "2", "--controllers", "random", "--scenarios", "A"])
    assert pair.journal["env_options"] == {"instruments": 2, "focus": "midpoint"}
    assert pair.journal["cells"][-1] == "random/track/A/bimanual/instruments=2"
    # default controllers with two instruments: the pair's, without the DQN
    default = _plan(["--instruments", "2", "--scenarios", "A"])
    assert sorted({c.controller for _, c in default.cells}) == [
        "autocamera",
        "ibvs",
        "ibvs-discrete",
        "ibvs-gated",
        "random",
    ]


def _shipped_pair_model():
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    return str(DEFAULT_MODEL_PATH.with_name("dqn_recover_pair.safetensors"))


@pytest.mark.parametrize(
    "args,needle",
    [
        (  # a suite plays one instrument: the pair's model is refused while planning
            ["--suite", "scenarios", "--controllers", "dqn", "--scenarios", "A"],
            "was trained on two instruments (focus 'midpoint'), but the env has one instrument",
        ),
        (
            ["--suite", "table2", "--controllers", "random,dqn", "--trajectories", "line"],
            "was trained on two instruments (focus 'midpoint'), but the env has one instrument",
        ),
        (  # the plain bench: the same check (another focus than the model's)
            ["--instruments", "2", "--focus", "left", "--controllers", "dqn"],
            "was trained on two instruments (focus 'midpoint'), but the env has two "
            "instruments (focus 'left')",
        ),
    ],
)
def test_a_dqn_model_for_another_task_is_refused_before_any_episode(args, needle, capsys, tmp_path):
    out = tmp_path / "o"
    argv = ["bench", *args, "--dqn-model", _shipped_pair_model(), "--episodes", "1"]
    assert main([*argv, "--workers", "1", "--quiet", "--out", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if not line.startswith("note:")]
    assert len(err) == 1 and needle in err[-1], err
    assert not out.exists()  # refused while planning: no journal, no episode


def test_eval_plays_the_shipped_pair_model(tmp_path):
    out = tmp_path / "e"
    argv = ["eval", _shipped_pair_model(), "--scenarios", "A", "--episodes", "1"]
    assert main([*argv, "--workers", "1", "--quiet", "--out", str(out)]) == 0
    (cell,) = json.loads((out / "results.json").read_text())
    assert cell["env_options"]["instruments"] == 2
    assert (cell["controller"], cell["task"], cell["episodes"]) == ("dqn", "recover", 1)
