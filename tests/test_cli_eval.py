import json

import pytest
import torch

from lapctl.cli import main
from lapctl.policies.dqn.checkpoint import save_model
from lapctl.policies.dqn.network import QMoveNetwork


def test_eval_runs_a_model_through_the_benchmark(tmp_path, capsys):
    torch.manual_seed(0)
    model = save_model(tmp_path / "m.safetensors", QMoveNetwork(6))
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
    printed = capsys.readouterr().out
    assert "| dqn | recover | A |" in printed
    assert (
        "2 episodes in " in printed and "(local, 1 worker); results in" in printed
    )  # not "1 workers"


def test_eval_missing_model(tmp_path, capsys):
    assert main(["eval", str(tmp_path / "nope.safetensors"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.filterwarnings("ignore:precision=.bf16. on a:RuntimeWarning")
def test_eval_precision_reaches_the_policy_and_the_record(tmp_path):
    import pytest

    from lapctl.errors import ConfigurationError
    from lapctl.evaluation.cells import Cell
    from lapctl.evaluation.controllers import build_controller
    from lapctl.evaluation.runner import make_batches

    torch.manual_seed(0)
    model = save_model(tmp_path / "m.safetensors", QMoveNetwork(6))
    out = tmp_path / "ev16"
    args = ["eval", str(model), "--scenarios", "B", "--episodes", "1", "--workers", "1"]
    assert main([*args, "--precision", "bf16", "--out", str(out), "--quiet"]) == 0
    assert json.loads((out / "meta.json").read_text())["dqn_precision"] == "bf16"
    batches = make_batches([Cell("dqn", "recover", "A")], lambda c: 3, 0, 2, model, 128, "bf16")
    assert [b.dqn_precision for b in batches] == ["bf16", "bf16"]
    policy, _ = build_controller("dqn", "recover", "A", dqn_model=model, dqn_precision="bf16")
    assert policy.precision == "bf16"  # type: ignore[attr-defined]
    with pytest.raises(ConfigurationError, match="dqn_precision"):
        make_batches([Cell("dqn", "recover", "A")], lambda c: 1, 0, 1, model, 128, "int8")


def test_eval_refuses_a_folder_and_a_negative_seed(tmp_path, capsys):
    assert main(["eval", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "is a folder, not a model file" in capsys.readouterr().err
    model = save_model(tmp_path / "m.safetensors", QMoveNetwork(), None)
    assert main(["eval", str(model), "--seed", "-1", "--out", str(tmp_path / "o")]) == 2
    assert "seed must be an integer >= 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_eval_on_onnx_runtime_plays_the_episodes_torch_plays(tmp_path, monkeypatch, capsys):
    from lapctl.errors import ConfigurationError
    from lapctl.evaluation.cells import Cell
    from lapctl.evaluation.controllers import build_controller
    from lapctl.evaluation.runner import make_batches
    from lapctl.policies.dqn import export

    torch.manual_seed(0)
    model = save_model(tmp_path / "m.safetensors", QMoveNetwork(6))
    args = ["eval", str(model), "--scenarios", "A", "--episodes", "3", "--workers", "1", "--quiet"]
    records = {}
    runtimes = ["torch", "onnxruntime"]
    for runtime in runtimes:
        out = tmp_path / runtime
        assert main([*args, "--runtime", runtime, "--out", str(out)]) == 0
        meta = json.loads((out / "meta.json").read_text())
        assert meta["dqn_runtime"] == runtime
        (row,) = json.loads((out / "results.json").read_text())
        records[runtime] = row
    # the same seeds, the same actions: every episode ends alike
    t = records["torch"]
    for o in (records[r] for r in runtimes[1:]):
        assert t["episodes"] == o["episodes"] == 3 and t["mean_steps"] == o["mean_steps"]
        assert t["episode_success"] == o["episode_success"]
        assert t["episode_center_error_px"] == pytest.approx(o["episode_center_error_px"], abs=1e-6)
    batches = make_batches(
        [Cell("dqn", "recover", "A")], lambda c: 3, 0, 2, model, 128, "fp32", "onnxruntime"
    )
    assert [b.dqn_runtime for b in batches] == ["onnxruntime", "onnxruntime"]
    policy, _ = build_controller("dqn", "recover", "A", dqn_model=model, dqn_runtime="onnxruntime")
    assert policy.runtime == "onnxruntime"  # type: ignore[attr-defined]
    cell = [Cell("dqn", "recover", "A")]
    with pytest.raises(ConfigurationError, match="dqn_runtime"):
        make_batches(cell, lambda c: 1, 0, 1, model, 128, "fp32", "tensorrt")
    with pytest.raises(ConfigurationError, match="float32 only"):
        make_batches(cell, lambda c: 1, 0, 1, model, 128, "bf16", "onnxruntime")
    # without the package: one clear error before --out is made
    monkeypatch.setattr(export, "onnx_available", lambda: False)
    out = tmp_path / "never"
    assert main([*args, "--runtime", "onnxruntime", "--out", str(out)]) == 2
    assert "lapctl[onnx]" in capsys.readouterr().err and not out.exists()
    # a runtime that is gone (lapctl's former native kernels) is refused by argparse
    with pytest.raises(SystemExit):
        main([*args, "--runtime", "native", "--out", str(out)])
    assert not out.exists()


def test_eval_plays_a_pair_model_on_two_instruments(tmp_path):
    import json

    import torch

    from lapctl.cli import main
    from lapctl.policies.dqn.checkpoint import save_model
    from lapctl.policies.dqn.config import DQNConfig
    from lapctl.policies.dqn.network import QMoveNetwork

    torch.manual_seed(0)
    cfg = DQNConfig(image_size=32, instruments=2)
    model = save_model(tmp_path / "p.safetensors", QMoveNetwork(6, 32), cfg, {"episodes": "0"})
    out = tmp_path / "e"
    argv = ["eval", str(model), "--scenarios", "A", "--episodes", "1", "--workers", "1"]
    assert main([*argv, "--quiet", "--out", str(out)]) == 0
    (cell,) = json.loads((out / "results.json").read_text())
    assert cell["env_options"]["instruments"] == 2 and cell["episodes"] == 1
