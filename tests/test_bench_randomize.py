"""``lapctl bench --randomize``: scenario D's cells with appearance randomisation."""

import json

import pytest

from lapctl.cli import main
from lapctl.errors import ConfigurationError
from lapctl.evaluation import runner
from lapctl.evaluation.cells import Cell, cell_options, episode_seeds, make_cells
from lapctl.evaluation.report import markdown_table
from lapctl.evaluation.summary import summarise


def test_randomised_cells_name_it_and_draw_their_own_seeds():
    plain = make_cells(["ibvs"], ["recover"], ["D"], [])
    assert plain == make_cells(["ibvs"], ["recover"], ["D"], [], {"randomize": False})
    assert plain[0].key == "ibvs/recover/D/-" and cell_options({"randomize": False}) == ()
    rand = make_cells(["ibvs"], ["recover", "track"], ["D"], ["line"], {"randomize": True})
    assert [c.key for c in rand] == [
        "ibvs/recover/D/-/randomize=True",
        "ibvs/track/D/line/randomize=True",
    ]
    assert rand[0].env_options == {"randomize": True} and rand[0].option("randomize") is True
    assert episode_seeds(0, plain[0], 4) != episode_seeds(0, rand[0], 4)
    assert episode_seeds(0, plain[0], 4) == episode_seeds(0, Cell("x", "recover", "D"), 4)


@pytest.mark.parametrize(
    "scenarios, options, needle",
    [
        (["A", "D"], {"randomize": True}, "scenario A has none"),
        (["D"], {"randomize": "yes"}, "randomize must be true or false"),
    ],
)
def test_randomize_off_d_is_refused(scenarios, options, needle):
    with pytest.raises(ConfigurationError) as err:
        make_cells(["ibvs"], ["recover"], scenarios, [], options)
    assert needle in str(err.value)


def test_a_randomised_batch_makes_its_env_with_randomize_and_the_table_says_so(monkeypatch):
    made = []
    real = runner.make_env

    def spy(*args, **kwargs):
        made.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(runner, "make_env", spy)
    (cell,) = make_cells(["random"], ["recover"], ["D"], [], {"randomize": True})
    (batch,) = runner.make_batches([cell], lambda c: 1, 0, 1, None, 32)
    _, results = runner.run_batch(batch)
    assert made == [{"randomize": True}] and len(results) == 1
    table = markdown_table([summarise(cell, results, 32)])
    assert "| random | recover | D, randomised |" in table


def test_bench_randomize_records_it_and_refuses_other_scenarios(tmp_path, capsys):
    out = tmp_path / "r"
    args = ["bench", "--controllers", "random", "--tasks", "recover", "--scenarios", "D"]
    args += ["--randomize", "--episodes", "1", "--image-size", "32", "--workers", "1"]
    assert main([*args, "--quiet", "--no-plots", "--out", str(out)]) == 0
    (cell,) = json.loads((out / "results.json").read_text())
    assert cell["scenario"] == "D" and cell["env_options"] == {"randomize": True}
    assert json.loads((out / "meta.json").read_text())["randomize"] is True
    for bad, needle in (
        (["--scenarios", "A,D"], "scenario A has none: pass --scenarios D"),
        (["--suite", "scenarios"], "--randomize (scenario D's appearance randomisation)"),
    ):
        refused = tmp_path / "no"
        argv = ["bench", "--controllers", "random", "--randomize", *bad, "--quiet"]
        assert main([*argv, "--out", str(refused)]) == 2
        assert needle in capsys.readouterr().err and not refused.exists()


def test_bench_randomize_edges_plays_the_ranges_corners(tmp_path):
    out = tmp_path / "e"
    args = ["bench", "--controllers", "random", "--tasks", "recover", "--scenarios", "D"]
    args += ["--randomize-edges", "--episodes", "1", "--image-size", "32", "--workers", "1"]
    assert main([*args, "--quiet", "--no-plots", "--out", str(out)]) == 0
    (cell,) = json.loads((out / "results.json").read_text())
    assert cell["env_options"] == {"randomize": True, "appearance_edges": True}
    assert "D, randomised at the ranges' edges" in (out / "results.md").read_text()
    (edge,) = make_cells(["random"], ["recover"], ["D"], [], cell["env_options"])
    (uniform,) = make_cells(["random"], ["recover"], ["D"], [], {"randomize": True})
    assert edge.key == "random/recover/D/-/appearance_edges=True/randomize=True"
    assert edge.key != uniform.key  # seeds of their own
    with pytest.raises(ConfigurationError, match="it needs randomize"):
        cell_options({"appearance_edges": True})


def test_the_env_draws_at_the_edges_only_when_randomised():
    import gymnasium as gym

    from lapctl.sim.appearance import AppearanceRanges

    with pytest.raises(ConfigurationError, match="needs randomize=True"):
        gym.make("lapctl/LapRecover-v0", scenario="D", appearance_edges=True)
    env = gym.make(
        "lapctl/LapRecover-v0", scenario="D", image_size=32, randomize=True, appearance_edges=True
    )
    ranges = AppearanceRanges()
    _, info = env.reset(seed=5)
    env.close()
    for name in ("light_gain", "ambient", "noise_std", "fov_y_deg", "lens_k1"):
        assert info["appearance"][name] in getattr(ranges, name), name
