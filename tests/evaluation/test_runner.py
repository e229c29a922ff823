import json

import numpy as np
import pytest

from lapctl.cli import main
from lapctl.errors import ConfigurationError
from lapctl.evaluation.cells import Cell, episode_seeds, make_cells
from lapctl.evaluation.runner import make_batches, run_cells
from lapctl.evaluation.summary import summarise


def test_seeds_shared_across_controllers_and_independent_of_other_cells():
    a = episode_seeds(7, Cell("ibvs", "track", "B", "line"), 5)
    b = episode_seeds(7, Cell("random", "track", "B", "line"), 5)
    c = episode_seeds(7, Cell("random", "track", "B", "curve"), 5)
    assert a == b and a != c
    assert (
        episode_seeds(7, Cell("x", "recover", "A"), 3)
        == episode_seeds(7, Cell("x", "recover", "A"), 10)[:3]
    )


def test_make_cells_validates_names():
    cells = make_cells(["random"], ["recover", "track"], ["A"], ["line", "curve"])
    assert [c.key for c in cells] == [
        "random/recover/A/-",
        "random/track/A/line",
        "random/track/A/curve",
    ]
    with pytest.raises(ConfigurationError, match="scenario"):
        make_cells(["random"], ["recover"], ["Z"], [])
    with pytest.raises(ConfigurationError, match="task"):
        make_cells(["random"], ["fly"], ["A"], [])


@pytest.mark.parametrize(
    ("lists", "what"),
    [
        ((["ibvs", "ibvs"], ["recover"], ["A"], []), "controllers name 'ibvs' more than once"),
        ((["ibvs"], ["recover", "recover"], ["A"], []), "tasks name 'recover' more than once"),
        ((["ibvs"], ["recover"], ["A", "B", "A"], []), "scenarios name 'A' more than once"),
        ((["ibvs"], ["track"], ["A"], ["line", "line"]), "trajectories name 'line' more than once"),
    ],
)
def test_make_cells_refuses_a_repeated_name(lists, what):
    # a repeat would play the same seeds twice and count them as new episodes
    with pytest.raises(ConfigurationError, match=what):
        make_cells(*lists)
    with pytest.raises(ConfigurationError, match="the controllers must be names"):
        make_cells([["ibvs"]], ["recover"], ["A"], [])


def _run(workers, batch_size, backend="local"):
    cells = make_cells(["random", "ibvs-oracle"], ["recover"], ["A"], [])
    batches = make_batches(cells, lambda c: 4, 3, batch_size, None, 64)
    reported = {}
    res = run_cells(
        batches,
        backend=backend,
        workers=workers,
        on_batch=lambda i, results: reported.setdefault(i, list(results)),
    )
    # every back-end reports each batch once, under its index, with its results
    assert sorted(reported) == list(range(len(batches)))
    assert all(reported[i] == res[i] for i in reported)
    assert all([r.seed for r in res[b.index]] == list(b.seeds) for b in batches)
    return [r.to_dict() for rs in res for r in rs]


def _strip(rows):  # timings differ run to run; everything else must be identical
    return [{k: v for k, v in r.items() if not k.endswith("_ms")} for r in rows]


def test_same_seed_same_results_any_workers_or_batching():
    one = _run(workers=1, batch_size=4)
    assert _strip(one) == _strip(_run(workers=2, batch_size=1))
    assert len(one) == 8


def test_oracle_ibvs_recovers_and_keeps_the_rcm():
    cells = make_cells(["ibvs-oracle"], ["recover"], ["A"], [])
    batches = make_batches(cells, lambda c: 5, 11, 5, None, 128)
    (results,) = run_cells(batches, workers=1)
    s = summarise(cells[0], results, 128)
    assert s.successes == 5
    assert s.max_rcm_error_m < 1e-9 and s.limit_violations == 0
    assert s.ci95[0] < 1.0 == s.ci95[1]


def test_bench_command_writes_results(tmp_path, capsys):
    out = tmp_path / "bench"
    args = ["--controllers", "random,ibvs-oracle", "--tasks", "recover,track", "--scenarios", "A"]
    args += ["--trajectories", "line", "--episodes", "2", "--track-episodes", "1"]
    args += ["--workers", "1", "--image-size", "64", "--out", str(out), "--quiet"]
    code = main(["bench", *args])
    assert code == 0
    data = json.loads((out / "results.json").read_text())
    assert {d["controller"] for d in data} == {"random", "ibvs-oracle"}
    required = {
        "controller",
        "task",
        "scenario",
        "trajectory",
        "episodes",
        "successes",
        "success_rate",
        "ci95",
        "mean_steps",
        "center_error_px",
        "size_error",
        "time_in_tolerance",
        "max_rcm_error_m",
        "step_ms",
    }
    for d in data:
        assert required <= set(d)
        assert d["successes"] == sum(d["episode_success"])
        assert np.isclose(d["success_rate"], d["successes"] / d["episodes"])
    for name in ("results.csv", "results.md", "success.png", "errors.png", "meta.json"):
        assert (out / name).stat().st_size > 0
    assert "| ibvs-oracle | recover |" in capsys.readouterr().out
    assert not list(out.glob(".*.tmp"))


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--controllers", "nope"], "unknown controller"),
        (["--tasks", "fly"], "unknown task"),
        (["--scenarios", "Q"], "unknown scenario"),
        (["--episodes", "0"], "--episodes must be in [1, 100000]"),
        (["--out", "/proc/lapctl-cannot-write"], "cannot write"),
        (["--seed", "-1"], "--seed must be an integer >= 0"),
        (["--address", "localhost:1"], "it needs --backend ray"),
        (["--dqn-model", "/tmp"], "is a folder, not a model file"),
        (["--batch-size", "0"], "--batch-size must be >= 1, got 0"),
        (["--dqn-models", "a=b.safetensors"], "it needs --suite"),
        (["--suite", "scenarios", "--tasks", "track"], "plays the recover task; drop --tasks"),
        (["--suite", "scenarios", "--trajectories", "line"], "--suite scenarios plays recovery"),
        (["--suite", "table2", "--controllers", "nope"], "unknown controller 'nope'"),
        (["--suite", "scenarios", "--controllers", "ibvs-gated"], "does not run the 'recover'"),
        (["--suite", "table2", "--controllers", "dqn-fine-tuned"], "needs --dqn-fine-tuned"),
        (
            ["--suite", "table2", "--controllers", "dqn", "--dqn-models", "a=/no.st"],
            "does not exist",
        ),
        (["--suite", "table2", "--dqn-models", "a=x,a=y"], "names 'a' twice"),
    ],
)
def test_bench_bad_input_is_one_clear_line(args, needle, capsys, tmp_path):
    base = ["bench", "--controllers", "random", "--quiet", "--out", str(tmp_path / "o")]
    code = main(base + args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and needle in err[0]
    assert not (tmp_path / "o" / "results.json").exists()
    if args[0] != "--out":
        assert not (tmp_path / "o").exists()  # refused before anything was written


def test_ray_backend_agrees_with_local():
    pytest.importorskip("ray")
    assert _strip(_run(workers=2, batch_size=2, backend="ray")) == _strip(_run(1, 4))


def test_parse_dqn_model_one_path_or_one_per_scenario():
    from lapctl.evaluation.controllers import parse_dqn_model

    assert parse_dqn_model("runs/x=y/model.safetensors") == "runs/x=y/model.safetensors"
    assert parse_dqn_model(" A=a.st , B = b.st ") == {"A": "a.st", "B": "b.st"}
    for bad, needle in (
        ("", "needs a PATH"),
        ("A=a.st,B=b.st,A=c.st", "names scenario A twice"),
        ("A=", "no path for scenario A"),
        ("A=a.st,other.st", "mixes a path"),
    ):
        with pytest.raises(ConfigurationError, match=needle):
            parse_dqn_model(bad)


def test_make_batches_routes_one_model_per_scenario():
    cells = make_cells(["dqn", "random"], ["recover"], ["A", "B"], [])
    batches = make_batches(cells, lambda c: 3, 0, 2, {"A": "a.st", "B": "b.st"}, 128)
    models = {(b.cell.controller, b.cell.scenario, b.dqn_model) for b in batches}
    assert ("dqn", "A", "a.st") in models and ("dqn", "B", "b.st") in models
    assert {m for c, s, m in models if c == "dqn" and s == "A"} == {"a.st"}
    with pytest.raises(ConfigurationError, match="no DQN model for scenario B"):
        make_batches(cells, lambda c: 3, 0, 2, {"A": "a.st"}, 128)


def test_bench_with_a_model_per_scenario(tmp_path, capsys):
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    if not DEFAULT_MODEL_PATH.is_file():
        pytest.skip("no shipped model")
    out = tmp_path / "per"
    base = ["bench", "--controllers", "dqn", "--tasks", "recover", "--episodes", "1"]
    base += ["--workers", "1", "--quiet", "--no-plots"]
    spec = f"A={DEFAULT_MODEL_PATH},B={DEFAULT_MODEL_PATH}"
    assert main([*base, "--scenarios", "A,B", "--dqn-model", spec, "--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["dqn_model"] == {"A": str(DEFAULT_MODEL_PATH), "B": str(DEFAULT_MODEL_PATH)}
    assert [d["scenario"] for d in json.loads((out / "results.json").read_text())] == ["A", "B"]
    capsys.readouterr()
    for args, needle in (
        (
            ["--scenarios", "A,B", "--dqn-model", f"A={DEFAULT_MODEL_PATH}"],
            "no model for scenario B",
        ),
        (
            ["--scenarios", "A", "--dqn-model", "A=/nope.safetensors"],
            "'A=/nope.safetensors' does not exist",
        ),
    ):
        assert main([*base, *args, "--out", str(tmp_path / "bad")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0]


def test_bench_dqn_fine_tuned_runs_each_scenarios_model(tmp_path, capsys, monkeypatch):
    from lapctl.policies.dqn.checkpoint import load_model
    from lapctl.policies.dqn.policy import (
        DEFAULT_MODEL_PATH,
        FINE_TUNED_MODEL_PATHS,
        shipped_model_path,
    )

    c_model = FINE_TUNED_MODEL_PATHS["C"]
    assert c_model.is_file() and shipped_model_path("C") == c_model
    for s in ("A", "B"):
        assert shipped_model_path(s) == FINE_TUNED_MODEL_PATHS[s] != DEFAULT_MODEL_PATH
        assert FINE_TUNED_MODEL_PATHS[s].is_file()
    assert shipped_model_path() == DEFAULT_MODEL_PATH
    # a scenario whose fine-tuned file is not there gets the shipped model
    gone = dict(FINE_TUNED_MODEL_PATHS, A=tmp_path / "missing.safetensors")
    with monkeypatch.context() as m:
        m.setattr("lapctl.policies.dqn.policy.FINE_TUNED_MODEL_PATHS", gone)
        assert shipped_model_path("A") == DEFAULT_MODEL_PATH
    assert load_model(c_model).network.n_actions == 6
    card = json.loads(c_model.with_suffix(".json").read_text())
    assert card["scenario"] == "C" and card["evaluation"]
    out = tmp_path / "ft"
    base = ["bench", "--controllers", "dqn", "--tasks", "recover", "--episodes", "1"]
    base += ["--workers", "1", "--quiet", "--no-plots", "--scenarios", "A,C"]
    assert main([*base, "--dqn-fine-tuned", "--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["dqn_model"] == {"A": str(FINE_TUNED_MODEL_PATHS["A"]), "C": str(c_model)}
    capsys.readouterr()
    bad = [*base, "--dqn-fine-tuned", "--dqn-model", str(c_model), "--out", str(tmp_path / "x")]
    assert main(bad) == 2
    assert "exclusive" in capsys.readouterr().err


def test_bench_resume_plays_only_the_missing_batches(tmp_path, capsys, monkeypatch):
    """A cut-off `lapctl bench` keeps its finished batches; --resume gives the same record."""
    import lapctl.evaluation.runner as runner

    base = ["bench", "--controllers", "random", "--tasks", "recover", "--scenarios", "A"]
    base += ["--episodes", "6", "--batch-size", "2", "--workers", "1", "--image-size", "64"]
    base += ["--no-plots", "--quiet"]
    assert main([*base, "--out", str(tmp_path / "whole")]) == 0
    whole = json.loads((tmp_path / "whole" / "results.json").read_text())

    played = []
    real = runner.run_batch

    def cut_after_two(batch):
        if len(played) == 2:
            raise KeyboardInterrupt  # Ctrl-C while the third batch plays
        played.append(batch.seeds)
        return real(batch)

    monkeypatch.setattr(runner, "run_batch", cut_after_two)
    out = tmp_path / "cut"
    assert main([*base, "--out", str(out)]) == 130  # Ctrl-C's status
    assert "--resume" in capsys.readouterr().err
    assert (out / "partial.jsonl").read_text().count('"batch"') == 2
    assert not (out / "results.json").exists()
    assert main([*base, "--out", str(out)]) == 2  # not overwritten without --resume

    played.clear()
    monkeypatch.setattr(runner, "run_batch", lambda b: (played.append(b.seeds), real(b))[1])
    assert main([*base, "--out", str(out), "--resume"]) == 0
    assert len(played) == 1  # the two saved batches did not play again
    assert "resuming: 2 of 3 batches" in capsys.readouterr().err
    resumed = json.loads((out / "results.json").read_text())
    for key in ("episode_success", "episode_center_error_px", "successes"):
        assert resumed[0][key] == whole[0][key]
    meta = json.loads((out / "meta.json").read_text())
    assert len(meta["segments"]) == 2 and "--resume" not in meta["command"]
    assert not (out / "partial.jsonl").exists()
