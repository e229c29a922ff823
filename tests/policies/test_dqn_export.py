"""The ONNX export of the DQN network (torch.onnx.export) and acting through ONNX Runtime."""

import builtins
import os

import numpy as np
import pytest
import torch

from lapctl import cli
from lapctl.errors import CheckpointError, ConfigurationError, VisionError
from lapctl.policies import make_policy
from lapctl.policies.dqn import export
from lapctl.policies.dqn.checkpoint import save_model
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.export import OnnxNetwork, export_onnx, onnx_available, to_onnx
from lapctl.policies.dqn.network import QMoveNetwork
from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH, DQNController
from lapctl.task import make_env


@pytest.fixture
def model(tmp_path):
    torch.manual_seed(0)
    net = QMoveNetwork(n_actions=7).eval()
    return save_model(tmp_path / "m.safetensors", net, DQNConfig(task="track")), net


def block_imports(monkeypatch, *names):
    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name in names:
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)


def frames(n, size=128, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def test_the_extra_is_installed_where_the_tests_run():
    # make venv installs the onnx extra; without it every test below would fail
    assert onnx_available()


def test_graph_gives_torchs_outputs_for_any_batch(model):
    _, net = model
    onnx_net = OnnxNetwork(to_onnx(net))
    assert (onnx_net.n_actions, onnx_net.image_size) == (7, 128)
    for n in (1, 3):
        x = frames(n, seed=n)
        q, move = onnx_net(x)
        with torch.no_grad():
            ref = net(torch.from_numpy(x))
        assert q.shape == (n, 7) and move.shape == (n, 2) and q.dtype == np.float32
        np.testing.assert_allclose(q, ref.q.numpy(), atol=1e-5, rtol=1e-5)
        np.testing.assert_allclose(move, ref.move_logits.numpy(), atol=1e-5, rtol=1e-5)
        assert np.array_equal(q.argmax(1), ref.q.numpy().argmax(1))


def test_graph_of_a_smaller_network_and_its_weights_not_a_copy_of_an_old_state():
    torch.manual_seed(1)
    net = QMoveNetwork(n_actions=6, image_size=64).eval()
    before = OnnxNetwork(to_onnx(net))
    with torch.no_grad():
        net.q_head[2].bias.add_(1.0)  # the export copies the weights of the moment
    after = OnnxNetwork(to_onnx(net))
    x = frames(2, 64)
    np.testing.assert_allclose(after(x)[0] - before(x)[0], 1.0, atol=1e-4)


@pytest.mark.parametrize(("runtime", "scenario"), [("onnxruntime", "A"), ("onnxruntime", "B")])
def test_the_shipped_model_acts_alike_on_each_runtime_and_torch_over_real_episodes(
    runtime, scenario
):
    torch_policy = DQNController(num_threads=1)
    onnx_policy = make_policy("dqn", runtime=runtime)
    assert onnx_policy.runtime == runtime and torch_policy.runtime == "torch"
    env = make_env("recover", scenario, "discrete", 128)
    steps = 0
    try:
        for seed in (3, 4):
            obs, info = env.reset(seed=seed)
            torch_policy.reset()
            onnx_policy.reset()
            for _ in range(25):
                a = torch_policy.act(obs, info)
                assert onnx_policy.act(obs, info) == a
                dt, do = torch_policy.last_decision, onnx_policy.last_decision
                assert dt is not None and do is not None
                np.testing.assert_allclose(do.q_values, dt.q_values, atol=1e-4)
                assert do.move == dt.move and do.blocked == dt.blocked
                steps += 1
                obs, _, terminated, truncated, info = env.step(a)
                if terminated or truncated:
                    break
    finally:
        env.close()
    assert steps >= 10


def test_export_writes_a_checked_file_with_its_provenance(model, tmp_path):
    path, net = model
    out = export_onnx(path, tmp_path / "deploy" / "m.onnx")
    assert out == tmp_path / "deploy" / "m.onnx" and out.is_file()
    assert sorted(os.listdir(out.parent)) == ["m.onnx"]  # no temporary file left
    loaded = OnnxNetwork(out)
    assert loaded.metadata["lapctl.source"] == "m.safetensors"
    assert len(loaded.metadata["lapctl.source_sha256"]) == 64
    assert DQNConfig.from_json(loaded.metadata["lapctl.config"]).n_actions == 7
    x = frames(1)
    with torch.no_grad():
        ref = net(torch.from_numpy(x)).q.numpy()
    np.testing.assert_allclose(loaded(x)[0], ref, atol=1e-5, rtol=1e-5)


def test_export_refuses_a_check_that_fails_and_writes_nothing(model, tmp_path, monkeypatch):
    path, _ = model
    real = export.OnnxNetwork.__call__

    def off_by_one(self, x):
        q, move = real(self, x)
        return q + 1.0, move

    monkeypatch.setattr(export.OnnxNetwork, "__call__", off_by_one)
    with pytest.raises(ConfigurationError, match="differ from torch"):
        export_onnx(path, tmp_path / "bad.onnx")
    assert not (tmp_path / "bad.onnx").exists()


def test_bad_files_inputs_and_options_are_lapctl_errors(model, tmp_path):
    path, net = model
    with pytest.raises(ConfigurationError, match=r"\.onnx"):
        export_onnx(path, tmp_path / "m.bin")
    (tmp_path / "dir.onnx").mkdir()
    with pytest.raises(ConfigurationError, match="folder"):
        export_onnx(path, tmp_path / "dir.onnx")
    with pytest.raises(CheckpointError):
        export_onnx(tmp_path / "missing.safetensors", tmp_path / "x.onnx")
    with pytest.raises(CheckpointError, match="does not exist"):
        OnnxNetwork(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"\x08\x07junk, not protobuf" * 10)
    with pytest.raises(CheckpointError, match="not a loadable ONNX model"):
        OnnxNetwork(tmp_path / "junk.onnx")
    # a valid ONNX model that is not the DQN's graph
    from onnx import TensorProto, helper

    other = helper.make_model(
        helper.make_graph(
            [helper.make_node("Relu", ["x"], ["y"])],
            "g",
            [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 4])],
            [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 4])],
        ),
        opset_imports=[helper.make_opsetid("", 17)],
    )
    other.ir_version = 9
    with pytest.raises(CheckpointError, match="not a lapctl DQN graph"):
        OnnxNetwork(other.SerializeToString())
    onnx_net = OnnxNetwork(to_onnx(net))
    for bad in (
        np.zeros((128, 128, 3), np.uint8),
        np.zeros((1, 64, 64, 3), np.uint8),
        np.zeros((1, 128, 128, 3), np.float32),
        np.zeros((0, 128, 128, 3), np.uint8),
    ):
        with pytest.raises(VisionError):
            onnx_net(bad)
    for bad_threads in (0, 1.5, True):
        with pytest.raises(ConfigurationError):
            OnnxNetwork(to_onnx(net), num_threads=bad_threads)
    with pytest.raises(ConfigurationError):
        OnnxNetwork(12)
    with pytest.raises(ConfigurationError):
        to_onnx("not a network")
    with pytest.raises(ConfigurationError):
        to_onnx(net, {"k": 1})
    with torch.no_grad():
        broken = QMoveNetwork(n_actions=6, image_size=32)
        broken.trunk[0].weight[0, 0, 0, 0] = float("nan")
    with pytest.raises(ConfigurationError, match="finite"):
        to_onnx(broken)


def test_policy_runtime_options_are_checked(model):
    path, _ = model
    with pytest.raises(ConfigurationError, match="runtime"):
        DQNController(path, runtime="tensorrt")
    with pytest.raises(ConfigurationError, match="float32"):
        DQNController(path, runtime="onnxruntime", precision="bf16")
    policy = DQNController(path, runtime="onnxruntime")
    with pytest.raises(VisionError):
        policy.act(np.zeros((64, 64, 3), np.uint8), {})


def test_a_model_file_is_exported_once_per_process_until_it_changes(model, monkeypatch):
    from lapctl.policies.dqn import policy as policy_module

    path, _ = model
    calls = []
    real = policy_module.to_onnx
    monkeypatch.setattr(policy_module, "to_onnx", lambda *a, **k: calls.append(1) or real(*a, **k))
    monkeypatch.setattr(policy_module, "_ONNX_GRAPHS", {})
    DQNController(path, runtime="onnxruntime")
    DQNController(path, runtime="onnxruntime")
    assert len(calls) == 1
    torch.manual_seed(1)
    changed = QMoveNetwork(n_actions=7).eval()
    save_model(path, changed, DQNConfig(task="track"))
    os.utime(path, ns=(1, 1))  # a new stamp even where the clock's resolution is coarse
    controller = DQNController(path, runtime="onnxruntime")
    assert len(calls) == 2
    x = frames(2, seed=3)
    q, _ = controller._onnx(x)
    with torch.inference_mode():
        want = changed(torch.from_numpy(x)).q.numpy()
    np.testing.assert_allclose(q, want, atol=1e-4)


def test_a_missing_package_is_a_configuration_error_naming_the_extra(model, monkeypatch):
    path, net = model
    block_imports(monkeypatch, "onnx", "onnxruntime", "onnxscript")
    assert not onnx_available()
    with pytest.raises(ConfigurationError, match=r"lapctl\[onnx\]"):
        to_onnx(net)
    with pytest.raises(ConfigurationError, match=r"lapctl\[onnx\]"):
        DQNController(path, runtime="onnxruntime")
    assert DQNController(path).runtime == "torch"  # the default needs neither


def test_lapctl_export_command(model, tmp_path, capsys):
    path, _ = model
    out = tmp_path / "cli.onnx"
    assert cli.main(["export", str(path), "--out", str(out)]) == 0
    assert OnnxNetwork(out).n_actions == 7
    assert str(out) in capsys.readouterr().out
    assert cli.main(["export", str(tmp_path / "nope.safetensors"), "--out", str(out)]) == 2
    assert "nope.safetensors does not exist" in capsys.readouterr().err
    assert cli.main(["export", str(DEFAULT_MODEL_PATH), "--out", str(tmp_path / "x.txt")]) == 2
    assert "must end in .onnx" in capsys.readouterr().err and not (tmp_path / "x.txt").exists()
    # a folder that cannot be made: one error line, nothing written
    (tmp_path / "a_file").write_text("")
    assert cli.main(["export", str(path), "--out", str(tmp_path / "a_file" / "m.onnx")]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_export_without_the_check_needs_no_onnxruntime(model, tmp_path, monkeypatch, capsys):
    path, net = model
    block_imports(monkeypatch, "onnxruntime")
    out = tmp_path / "m.onnx"
    assert cli.main(["export", str(path), "--out", str(out), "--no-check"]) == 0
    assert "q (B, 7)" in capsys.readouterr().out
    assert cli.main(["export", str(path), "--out", str(tmp_path / "b.onnx")]) == 2  # the check
    assert "onnxruntime" in capsys.readouterr().err and not (tmp_path / "b.onnx").exists()
    monkeypatch.undo()
    x = frames(1)
    with torch.no_grad():
        ref = net(torch.from_numpy(x)).q.numpy()
    np.testing.assert_allclose(OnnxNetwork(out)(x)[0], ref, atol=1e-5, rtol=1e-5)


def test_graphs_with_other_outputs_are_refused():
    from onnx import TensorProto, helper

    def graph(q_type, q_shape, move_shape):
        nodes = [
            helper.make_node("Cast", ["frames"], ["q"], to=q_type),
            helper.make_node("Cast", ["frames"], ["move_logits"], to=TensorProto.FLOAT),
        ]
        g = helper.make_graph(
            nodes,
            "g",
            [helper.make_tensor_value_info("frames", TensorProto.UINT8, ["batch", 8, 8, 3])],
            [
                helper.make_tensor_value_info("q", q_type, q_shape),
                helper.make_tensor_value_info("move_logits", TensorProto.FLOAT, move_shape),
            ],
        )
        m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
        m.ir_version = 9
        return m.SerializeToString()

    for q_type, q_shape, move_shape in (
        (TensorProto.UINT8, ["batch", 6], ["batch", 2]),  # integer Q values
        (TensorProto.FLOAT, ["batch"], ["batch", 2]),  # rank 1
        (TensorProto.FLOAT, ["batch", 6], ["batch", 3]),  # three move logits
    ):
        with pytest.raises(CheckpointError, match="not a lapctl DQN graph"):
            OnnxNetwork(graph(q_type, q_shape, move_shape))
