import json

import torch

from lapctl.cli import main
from lapctl.policies.dqn.checkpoint import save_model
from lapctl.policies.dqn.network import QNetwork


def test_eval_runs_a_model_through_the_benchmark(tmp_path, capsys):
    torch.manual_seed(0)
    model = save_model(tmp_path / "m.safetensors", QNetwork(6))
    out = tmp_path / "ev"
    code = main(
        [
            "eval",
            str(model),
            "--scenarios",
            "A",
            "--episodes",
            "2",
            "--workers",
            "1",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    data = json.loads((out / "results.json").read_text())
    assert [(d["controller"], d["task"], d["episodes"]) for d in data] == [("dqn", "recover", 2)]
    assert "| dqn | recover | A |" in capsys.readouterr().out


def test_eval_missing_model(tmp_path, capsys):
    assert main(["eval", str(tmp_path / "nope.safetensors"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
