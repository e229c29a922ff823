"""``lapctl bench --arms --scope-angles``: cells on other arms and scopes, and what it refuses."""

import json

import pytest

from lapctl.cli import main
from lapctl.evaluation.cells import Cell, cell_options, episode_seeds, make_cells
from lapctl.evaluation.controllers import unsupported


def test_arm_and_scope_cells_have_their_own_keys_and_seeds_the_default_keeps_its_own():
    default = make_cells(
        ["ibvs"], ["recover"], ["A"], [], {"arm": "lapctl-8", "scope_angle_deg": 0}
    )
    assert default == [Cell("ibvs", "recover", "A")]  # the default arm and scope: no option
    iiwa = make_cells(["ibvs"], ["recover"], ["A"], [], {"arm": "lbr-iiwa", "scope_angle_deg": 30})
    assert iiwa[0].key == "ibvs/recover/A/-/arm=lbr-iiwa/scope_angle_deg=30"
    assert episode_seeds(0, iiwa[0], 3) != episode_seeds(0, default[0], 3)
    with pytest.raises(Exception, match="unknown arm 'ur5'"):
        cell_options({"arm": "ur5"})
    with pytest.raises(Exception, match="scope_angle_deg must be one of 0, 30, 45"):
        cell_options({"scope_angle_deg": 20})


def test_a_bench_on_two_arms_and_scopes_names_them_and_refuses_what_cannot_roll(tmp_path):
    out = tmp_path / "arms"
    args = ["bench", "--arms", "lapctl-8,lbr-iiwa", "--scope-angles", "0,30", "--tasks", "recover"]
    args += ["--controllers", "random,ibvs-discrete,ibvs", "--scenarios", "A"]
    args += ["--episodes", "1"]
    args += ["--image-size", "64", "--workers", "1", "--quiet", "--no-plots", "--out", str(out)]
    assert main(args) == 0
    data = json.loads((out / "results.json").read_text())
    got = {
        (d["controller"], d["env_options"].get("arm"), d["env_options"].get("scope_angle_deg"))
        for d in data
    }
    assert got == {
        (c, arm, angle)
        for c in ("random", "ibvs-discrete", "ibvs")
        for arm in (None, "lbr-iiwa")
        for angle in (None, 30)
    }
    for d in data:
        assert d["limit_violations"] == 0
        if d["env_options"].get("arm") == "lbr-iiwa":
            assert 0 < d["max_rcm_error_m"] < 5e-4  # the software RCM, measured on the arm
    assert json.loads((out / "meta.json").read_text())["hardware"][-1] == {
        "arm": "lbr-iiwa",
        "scope_angle_deg": 30,
    }
    assert "| ibvs-discrete | recover | A, lbr-iiwa 30° |" in (out / "results.md").read_text()
    oblique = cell_options({"scope_angle_deg": 30})
    assert "its model has no roll actions" in unsupported(
        Cell("dqn", "recover", "A", options=oblique)
    )
    assert unsupported(Cell("dqn", "recover", "A", options=oblique), dqn_roll=True) is None
    assert "its model has the roll actions" in unsupported(
        Cell("dqn", "recover", "A"), dqn_roll=True
    )
    assert unsupported(Cell("ibvs", "recover", "A", options=oblique)) is None  # it rolls


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--arms", "ur5"], "unknown arm 'ur5'; allowed: lapctl-8, lbr-iiwa, panda"),
        (["--scope-angles", "20"], "scope_angle_deg must be one of 0, 30, 45 (degrees), got 20"),
        (["--scope-angles", "thirty"], "--scope-angles takes whole degrees (0, 30, 45)"),
        (["--suite", "table2", "--arms", "panda"], "drop --arms/--scope-angles, or --suite"),
        # a repeat would play its cells twice and count the same seeds as new episodes
        (["--arms", "panda,panda"], "the arms name 'panda' more than once"),
        (["--scope-angles", "0,00"], "the scope angles name 0 more than once"),
    ],
)
def test_bad_arm_options_exit_2_with_one_clear_line(args, needle, capsys, tmp_path):
    base = ["bench", "--controllers", "random", "--quiet", "--out", str(tmp_path / "o")]
    assert main(base + args) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if not line.startswith("note:")]
    assert len(err) == 1 and needle in err[-1], err
    assert not (tmp_path / "o").exists()


def test_a_roll_model_plays_the_oblique_cells_and_eval_its_own_arm(tmp_path, capsys) -> None:
    import torch

    from lapctl.policies.dqn.checkpoint import save_model
    from lapctl.policies.dqn.config import DQNConfig
    from lapctl.policies.dqn.network import QMoveNetwork

    torch.manual_seed(0)
    cfg = DQNConfig(image_size=32, arm="lbr-iiwa", scope_angle_deg=30, roll=True)
    model = save_model(tmp_path / "m.safetensors", QMoveNetwork(8, 32), cfg, {"episodes": "0"})
    out = tmp_path / "b"
    base = ["--tasks", "recover", "--scenarios", "A", "--episodes", "2", "--workers", "1"]
    argv = ["bench", "--controllers", "dqn,ibvs", "--dqn-model", str(model), "--arms", "lbr-iiwa"]
    assert main([*argv, "--scope-angles", "0,30", *base, "--image-size", "32", "--quiet",
                 "--no-plots", "--out", str(out)]) == 0  # fmt: skip
    err = capsys.readouterr().err
    assert "its model has the roll actions, which that scope's env has not" in err
    assert "trained on lbr-iiwa with a 30 deg scope; it also plays" not in err  # its own cell
    data = json.loads((out / "results.json").read_text())
    hw = {(d["controller"], d["env_options"].get("scope_angle_deg", 0)) for d in data}
    assert hw == {("dqn", 30), ("ibvs", 0), ("ibvs", 30)}  # the roll model: the 30 deg cell only
    ev = tmp_path / "e"
    assert main(["eval", str(model), "--scenarios", "A", "--episodes", "2", "--workers", "1",
                 "--quiet", "--out", str(ev)]) == 0  # fmt: skip
    (cell,) = json.loads((ev / "results.json").read_text())
    assert cell["env_options"] == {"arm": "lbr-iiwa", "scope_angle_deg": 30}
    other = tmp_path / "o"
    argv = ["bench", "--controllers", "dqn", "--dqn-model", str(model), "--arms", "panda"]
    assert main([*argv, "--scope-angles", "30", *base, "--image-size", "32", "--quiet",
                 "--no-plots", "--out", str(other)]) == 0  # fmt: skip
    assert "trained on lbr-iiwa with a 30 deg scope; it also plays panda with a 30 deg" in (
        capsys.readouterr().err
    )
    assert cell["episodes"] == 2 and cell["max_rcm_error_m"] < 5e-4
