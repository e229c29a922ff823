"""Bad input given to the commands: one clear error (exit status 2), nothing written (issue 26)."""

import pytest
import torch

from lapctl._validation import SEED_MAX, check_seed
from lapctl.cli import main
from lapctl.errors import ConfigurationError
from lapctl.policies.dqn.checkpoint import save_model
from lapctl.policies.dqn.network import QMoveNetwork

TOO_BIG = "99999999999999999999999"


@pytest.fixture
def model(tmp_path):
    torch.manual_seed(0)
    return str(save_model(tmp_path / "m.safetensors", QMoveNetwork(6)))


def _argv(command, out, model):
    return {
        "train": ["train", "--episodes", "1", "--out", str(out)],
        "bench": ["bench", "--controllers", "random", "--episodes", "1", "--out", str(out)],
        "eval": ["eval", model, "--episodes", "1", "--out", str(out)],
        "render": ["render", "--controller", "random", "--out", str(out) + ".gif"],
    }[command]


@pytest.mark.parametrize("command", ["train", "bench", "eval", "render"])
@pytest.mark.parametrize("seed", [TOO_BIG, str(SEED_MAX + 1), "-1"])
def test_one_seed_rule_for_every_command(command, seed, tmp_path, model, capsys):
    out = tmp_path / "out"
    assert main([*_argv(command, out, model), "--seed", seed]) == 2
    err = capsys.readouterr().err
    assert "--seed must be" in err and "<= 2**64 - 1" in err and "Traceback" not in err
    assert not out.exists() and not (tmp_path / "out.gif").exists()


def test_the_seed_rule_takes_torchs_whole_range():
    assert check_seed(SEED_MAX) == SEED_MAX == 2**64 - 1
    torch.manual_seed(SEED_MAX)  # the largest seed is one torch takes
    with pytest.raises(ConfigurationError, match=r"<= 2\*\*64 - 1"):
        check_seed(SEED_MAX + 1)


def test_seeds_out_of_range_are_refused_before_a_range_is_built():
    from lapctl.policies.dqn.multiseed import parse_seeds

    with pytest.raises(ConfigurationError, match="every seed of --seeds"):
        parse_seeds(f"1,{SEED_MAX + 1}")
    with pytest.raises(ConfigurationError, match="every seed of --seeds"):
        parse_seeds(f"{SEED_MAX}-{SEED_MAX + 10**30}")  # refused, not a list of 10**30 seeds


@pytest.mark.parametrize("flag", ["--episodes", "--track-episodes"])
@pytest.mark.parametrize("count", ["99999999999999999999", "1000000000", "100001", "0"])
@pytest.mark.parametrize("suite", [[], ["--suite", "scenarios"]])
def test_episode_counts_are_bounded(flag, count, suite, tmp_path, capsys):
    from lapctl.commands.bench import MAX_EPISODES

    out = tmp_path / "out"
    argv = ["bench", *suite, "--controllers", "random", flag, count, "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{flag} must be in [1, {MAX_EPISODES}]" in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["bench", "--controllers", "ibvs,ibvs", "--tasks", "recover"],
        ["bench", "--controllers", "ibvs", "--scenarios", "A,A"],
        ["eval", "MODEL", "--scenarios", "A,A"],
    ],
)
def test_a_repeated_name_in_a_list_is_refused(argv, tmp_path, model, capsys):
    out = tmp_path / "out"
    argv = [model if a == "MODEL" else a for a in argv]
    assert main([*argv, "--episodes", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "more than once; name each once" in err and "Traceback" not in err
    assert not out.exists()


def test_a_one_line_error_keeps_the_spaces_of_the_paths_it_names(tmp_path, capsys):
    out = tmp_path / "two  spaces"
    assert main(["train", "--resume", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(out) in err


def test_eval_episode_counts_are_bounded(tmp_path, model, capsys):
    out = tmp_path / "out"
    assert main(["eval", model, "--episodes", "1000000000", "--out", str(out)]) == 2
    assert "--episodes must be in [1, 100000]" in capsys.readouterr().err
    assert not out.exists()


def test_a_seed_range_is_bounded_before_it_is_built(tmp_path, capsys):
    from lapctl.policies.dqn.multiseed import MAX_SEEDS, parse_seeds

    assert len(parse_seeds(f"0-{MAX_SEEDS - 1}")) == MAX_SEEDS
    with pytest.raises(ConfigurationError, match=f"more than {MAX_SEEDS} seeds"):
        parse_seeds("0-99999999999")
    with pytest.raises(ConfigurationError, match=f"more than {MAX_SEEDS} seeds"):
        parse_seeds(f"0-{MAX_SEEDS - 1},5000")
    assert main(["train", "--seeds", "0-99999999999", "--out", str(tmp_path / "run")]) == 2
    assert "more than" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_a_refused_device_leaves_no_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--device", "cuda", "--episodes", "2", "--out", str(out)]) == 2
    assert "no CUDA GPU" in capsys.readouterr().err
    assert not out.exists()
