import json
import shlex
import subprocess
import sys

import pytest
import torch

from lapctl.cli import _build_parser, main
from lapctl.commands.train import _config
from lapctl.policies.dqn.checkpoint import load_training_state
from lapctl.policies.dqn.trainer import read_log


def test_bad_episodes_exit_2_with_one_line(tmp_path, capsys):
    assert main(["train", "--episodes", "0", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--episodes must be >= 1" in err[0]
    assert not (tmp_path / "x").exists()


def test_unwritable_out_exit_2_with_one_line(tmp_path, capsys):
    blocker = tmp_path / "file.txt"
    blocker.write_text("a file, not a folder")
    assert main(["train", "--episodes", "1", "--out", str(blocker / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "file.txt is a file, not a folder" in err[0]


def test_resume_without_checkpoint_exit_2(tmp_path, capsys):
    assert main(["train", "--resume", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0]


def test_unknown_preset_is_an_argparse_error(tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--preset", "fast", "--out", str(tmp_path)])
    assert exc.value.code == 2


def test_train_tiny_budget_and_resume(tmp_path, capsys):
    out = tmp_path / "run"
    args = [
        "train",
        "--preset",
        "paper",
        "--episodes",
        "2",
        "--max-steps",
        "4",
        "--seed",
        "1",
        "--out",
        str(out),
        "--no-progress",
        "--threads",
        "1",
    ]
    assert main(args) == 0
    assert "trained 2 episodes" in capsys.readouterr().out
    for name in ("config.json", "log.csv", "checkpoint.pt", "model.safetensors", "model.json"):
        assert (out / name).exists()
    assert main(args) == 2  # the folder holds a run: refuse, do not overwrite
    err = capsys.readouterr().err
    assert "already holds a training run: resume it (lapctl train --resume" in err
    assert main(["train", "--episodes", "2", "--out", str(out / "model.json")]) == 2
    assert "model.json is a file, not a folder" in capsys.readouterr().err
    assert main(["train", "--resume", "--episodes", "3", "--out", str(out), "--no-progress"]) == 0
    assert [r["episode"] for r in read_log(out / "log.csv")] == ["1", "2", "3"]
    # a total below what the run has played is refused, not taken as "nothing to do",
    # before the log (or anything else of the run) is touched
    log = (out / "log.csv").read_bytes()
    (out / "log.csv").write_bytes(
        log + log.splitlines(keepends=True)[-1]
    )  # a row past the checkpoint
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert main(["train", "--resume", "--episodes", "2", "--out", str(out), "--no-progress"]) == 2
    assert "episodes 2 is below the 3 episodes the run" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    (out / "log.csv").write_bytes(log)
    # fine-tuning: the scenario may change on --resume, and the record says so
    resume = ["train", "--resume", "--episodes", "4", "--out", str(out), "--no-progress"]
    assert main([*resume, "--scenario", "C"]) == 0
    assert [r["scenario"] for r in read_log(out / "log.csv")] == ["A", "A", "A", "C"]
    command = json.loads((out / "model.json").read_text())["command"]
    assert command.endswith(f"; then lapctl train --resume --out {out} --episodes 4 --scenario C")
    assert "--scenario A" in command.split("; then ")[0]
    # and so may the learning rate and the final epsilon (a lower rate fine-tunes)
    resume = ["train", "--resume", "--episodes", "5", "--out", str(out), "--no-progress"]
    assert main([*resume, "--learning-rate", "1e-4", "--epsilon-end", "0.05"]) == 0
    assert [float(r["epsilon"]) for r in read_log(out / "log.csv")] == [0.1] * 4 + [0.05]
    state = load_training_state(out / "checkpoint.pt")
    assert [g["lr"] for g in state["agent"]["optimizer"]["param_groups"]] == [1e-4]
    assert json.loads(state["config"])["learning_rate"] == 1e-4
    command = json.loads((out / "model.json").read_text())["command"]
    assert command.endswith(
        f"; then lapctl train --resume --out {out} --episodes 5 --learning-rate 0.0001 "
        "--epsilon-end 0.05"
    )
    assert "--learning-rate" not in command.split("; then ")[0]
    resume = ["train", "--resume", "--episodes", "6", "--out", str(out), "--no-progress"]
    assert main([*resume, "--snapshot-every", "3"]) == 0  # changes nothing learnt: allowed
    assert [p.name for p in (out / "snapshots").iterdir()] == ["ep6.safetensors"]
    capsys.readouterr()
    assert main([*resume, "--learning-rate", "0"]) == 2  # validated like the config field
    assert "learning_rate" in capsys.readouterr().err
    for flag, value in (("--scenario", "B"), ("--learning-rate", "1e-4")):
        resume_seeds = ["train", "--resume", "--seeds", "1,2", "--out", str(tmp_path)]
        assert main([*resume_seeds, flag, value]) == 2
        assert "with --resume needs a single run" in capsys.readouterr().err


def test_command_module_and_presets_do_not_import_torch():
    code = (
        "import sys, lapctl.commands.train, lapctl.policies.dqn.config, lapctl.policies; "
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_cuda_without_gpu_exit_2(tmp_path, capsys):
    if torch.cuda.is_available():
        pytest.skip("a CUDA GPU is present")
    assert main(["train", "--device", "cuda", "--episodes", "1", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cuda" in err[0].lower()


@pytest.mark.filterwarnings("ignore:precision=.bf16. on a:RuntimeWarning")
def test_precision_recorded_and_fixed_on_resume_and_callback_flags(tmp_path, capsys):
    out = tmp_path / "bf16"
    base = ["train", "--episodes", "2", "--max-steps", "3", "--out", str(out), "--no-progress"]
    flags = ["--precision", "bf16", "--threads", "1", "--checkpoint-every", "1"]
    assert main([*base, *flags, "--eval-every", "2", "--eval-episodes", "1", "--tensorboard"]) == 0
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert cfg["precision"] == "bf16" and "checkpoint_every" not in cfg
    command = json.loads((out / "model.json").read_text())["command"]
    assert "--precision bf16" in command and "--checkpoint-every" not in command  # not learnt
    assert [r["episode"] for r in read_log(out / "eval.csv")] == ["2"]
    assert list((out / "tb").glob("events.*"))
    capsys.readouterr()
    assert main(["train", "--resume", "--out", str(out), "--precision", "fp32"]) == 2
    assert "--precision cannot change" in capsys.readouterr().err
    resume = ["train", "--resume", "--episodes", "3", "--out", str(out), "--no-progress"]
    assert main([*resume, "--checkpoint-every", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--checkpoint-every must be >= 1" in err[0]
    assert main(resume) == 0
    seeds = ["train", "--seeds", "1,2", "--out", str(tmp_path / "s"), "--eval-every", "1"]
    assert main(seeds) == 2
    assert "need a single run" in capsys.readouterr().err


def test_a_resume_keeps_the_runs_callbacks_unless_told_otherwise(tmp_path, capsys):
    out = tmp_path / "run"
    tiny = ["--preset", "paper", "--max-steps", "2", "--threads", "1", "--no-progress"]
    start = ["--checkpoint-every", "1", "--snapshot-every", "2", "--eval-every", "2"]
    start += ["--eval-episodes", "1", "--keep-best"]
    assert main(["train", *tiny, *start, "--episodes", "2", "--seed", "1", "--out", str(out)]) == 0
    recorded = json.loads((out / "callbacks.json").read_text())
    assert recorded == {
        "checkpoint_every": 1,
        "snapshot_every": 2,
        "eval_every": 2,
        "eval_episodes": 1,
        "keep_best": True,
        "eval_rules": False,
        "tensorboard": False,
    }
    capsys.readouterr()
    resume = ["train", "--resume", "--threads", "1", "--no-progress", "--out", str(out)]
    assert main([*resume, "--episodes", "4"]) == 0  # no callback flags: the recorded ones
    printed = capsys.readouterr().out
    assert "resuming with the run's callbacks" in printed
    assert "--eval-every 2 --eval-episodes 1 --keep-best" in printed
    assert [r["episode"] for r in read_log(out / "eval.csv")] == ["2", "4"]
    assert sorted(p.name for p in (out / "snapshots").iterdir()) == [
        "ep2.safetensors",
        "ep4.safetensors",
    ]
    # a flag given on --resume changes it from there on, and is recorded
    assert main([*resume, "--episodes", "6", "--eval-every", "3"]) == 0
    assert [r["episode"] for r in read_log(out / "eval.csv")] == ["2", "4", "6"]
    assert json.loads((out / "callbacks.json").read_text())["eval_every"] == 3
    # a run without the file (started before it was written) resumes on the command's flags
    (out / "callbacks.json").unlink()
    capsys.readouterr()
    assert main([*resume, "--episodes", "7"]) == 0
    assert "callbacks.json does not exist" in capsys.readouterr().out
    assert [r["episode"] for r in read_log(out / "eval.csv")] == ["2", "4", "6"]
    assert json.loads((out / "callbacks.json").read_text())["eval_every"] is None
    bad_values = ('{"snapshot_every": "5"}', '{"checkpoint_every": 0}', '{"tensorboard": "no"}')
    bad_values += ('{"eval_every": true}', '{"eval_episodes": null}')
    for bad in ("{not json", '{"eval_every": 2, "color": 1}', "[1]", *bad_values):
        (out / "callbacks.json").write_text(bad)
        capsys.readouterr()
        assert main([*resume, "--episodes", "8"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "does not hold the run's callback flags" in err[0]
    assert [r["episode"] for r in read_log(out / "log.csv")][-1] == "7"


def test_set_overrides_any_field_and_the_card_command_rebuilds_the_config(tmp_path, capsys):
    out = tmp_path / "set"
    args = ["train", "--episodes", "1", "--max-steps", "3", "--out", str(out), "--no-progress",
            "--set", "gamma=0.9", "--set", "train_every=3", "--set", "loss=mse", "--threads", "1"]  # fmt: skip
    assert main(args) == 0
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert (cfg["gamma"], cfg["train_every"], cfg["loss"]) == (0.9, 3, "mse")
    command = json.loads((out / "model.json").read_text())["command"]
    rebuilt = _config(_build_parser().parse_args(shlex.split(command)[1:]))
    assert rebuilt.to_dict() == cfg
    capsys.readouterr()
    for bad, message in (
        (["--set", "gamma"], "FIELD=VALUE"),
        (["--set", "gamma=2.0"], "gamma must be"),
        (["--set", "no_such_field=1"], "unknown DQN config field"),
        (["--episodes", "1", "--set", "episodes=5"], "--set episodes= and --episodes both set"),
        (["--scenario", "B", "--set", "scenario=C"], "--set scenario= and --scenario both set"),
        (["--task", "track", "--set", "task=recover"], "--set task= and --task both set"),
    ):
        assert main(["train", "--out", str(tmp_path / "bad"), *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err
    assert main(["train", "--resume", "--out", str(out), "--set", "gamma=0.5"]) == 2
    assert "--set cannot change" in capsys.readouterr().err
    assert main(["train", "--resume", "--out", str(out), "--task", "track"]) == 2
    assert "--task, --instruments and --focus cannot change on --resume" in capsys.readouterr().err


def test_init_from_and_hard_starts_flags(tmp_path, capsys):
    base = ["train", "--episodes", "1", "--max-steps", "3", "--no-progress", "--threads", "1"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    model = tmp_path / "a" / "model.safetensors"
    out = tmp_path / "b"
    args = [*base, "--out", str(out), "--init-from", str(model), "--hard-starts", "0.5"]
    assert main(args) == 0
    run = json.loads((out / "config.json").read_text())
    assert run["config"]["hard_start_fraction"] == 0.5 and run["init_from"]["path"] == str(model)
    command = json.loads((out / "model.json").read_text())["command"]
    assert "--hard-starts 0.5" in command and f"--init-from {model}" in command
    capsys.readouterr()
    for bad, message in (
        (["--resume", "--out", str(out), "--hard-starts", "0.2"], "start a new run"),
        (["--resume", "--out", str(out), "--init-from", str(model)], "start a new run"),
        (["--seeds", "1,2", "--out", str(tmp_path / "c"), "--init-from", str(model)], "--seed"),
        (["--out", str(tmp_path / "d"), "--hard-starts", "2"], "hard_start_fraction"),
        (["--out", str(tmp_path / "e"), "--init-from", str(tmp_path / "none.safetensors")], ""),
    ):
        assert main(["train", *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "e").exists()
