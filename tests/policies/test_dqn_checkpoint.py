import os
import pickle
import zipfile

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from lapctl.errors import CheckpointError, ConfigurationError
from lapctl.policies.dqn.checkpoint import (
    _atomic_write,
    load_arrays,
    load_model,
    load_training_state,
    save_arrays,
    save_model,
    save_training_state,
)
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.network import QMoveNetwork

RNG = np.random.default_rng(0)
FRAMES = torch.from_numpy(RNG.integers(0, 256, (2, 128, 128, 3), dtype=np.uint8))


class Evil:
    """Unpickling this object would run a shell command."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_model_round_trip(tmp_path):
    torch.manual_seed(0)
    net = QMoveNetwork(n_actions=7)
    cfg = DQNConfig.from_preset("improved", task="track")
    path = save_model(tmp_path / "m.safetensors", net, cfg, {"git_commit": "abc"})
    loaded = load_model(path)
    assert loaded.config == cfg and loaded.metadata["git_commit"] == "abc"
    assert loaded.network.n_actions == 7 and not loaded.network.training
    torch.testing.assert_close(loaded.network(FRAMES).q, net.eval()(FRAMES).q)
    assert not list(tmp_path.glob(".*tmp"))  # no temporary file left
    assert path.stat().st_mode & 0o777 == 0o666 & ~_umask()  # not mkstemp's private 0o600


def test_training_state_round_trip(tmp_path):
    net = QMoveNetwork()
    state = {
        "agent": {"online": net.state_dict()},
        "config": DQNConfig().to_json(),
        "counters": {"episode": 3},
        "rng": torch.get_rng_state(),
        "vals": [1.0, 2.0],
    }
    save_training_state(tmp_path / "c.pt", state)
    back = load_training_state(tmp_path / "c.pt")
    assert back["counters"] == {"episode": 3} and back["vals"] == [1.0, 2.0]
    assert torch.equal(back["rng"], state["rng"])
    # a training checkpoint also loads as a model
    loaded = load_model(tmp_path / "c.pt").network
    torch.testing.assert_close(loaded(FRAMES).q, net.eval()(FRAMES).q)


@pytest.mark.parametrize("cut", [0, 7, 100, 5000, -10])
def test_truncated_files_are_refused(tmp_path, cut):
    good = save_model(tmp_path / "m.safetensors", QMoveNetwork()).read_bytes()
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(good[:cut])
    with pytest.raises(CheckpointError):
        load_model(bad)
    save_training_state(tmp_path / "c.pt", {"x": torch.zeros(1000)})
    blob = (tmp_path / "c.pt").read_bytes()
    (tmp_path / "c_bad.pt").write_bytes(blob[: max(cut, 0) or len(blob) // 2])
    with pytest.raises(CheckpointError):
        load_training_state(tmp_path / "c_bad.pt")


def test_corrupt_and_missing_files_are_refused(tmp_path):
    good = bytearray(save_model(tmp_path / "m.safetensors", QMoveNetwork()).read_bytes())
    good[10:60] = b"\xff" * 50  # garble the JSON header
    (tmp_path / "garbled.safetensors").write_bytes(bytes(good))
    (tmp_path / "noise.bin").write_bytes(np.random.default_rng(0).bytes(4096))
    for name in ("garbled.safetensors", "noise.bin", "missing.safetensors"):
        with pytest.raises(CheckpointError):
            load_model(tmp_path / name)


def test_an_onnx_graph_is_refused_with_what_to_pass_instead(tmp_path):
    from lapctl.policies.dqn.export import to_onnx

    path = tmp_path / "ship.onnx"
    path.write_bytes(to_onnx(QMoveNetwork()))
    with pytest.raises(CheckpointError, match=r"ONNX graph .* pass the \.safetensors model"):
        load_model(path)


def test_other_architecture_is_refused(tmp_path):
    path = save_model(tmp_path / "m7.safetensors", QMoveNetwork(n_actions=7))
    blob = path.read_bytes()
    # same tensors but metadata claiming six actions
    n = int.from_bytes(blob[:8], "little")
    header = blob[8 : 8 + n].replace(b'"n_actions":"7"', b'"n_actions":"6"')
    assert header != blob[8 : 8 + n]
    lie = len(header).to_bytes(8, "little") + header + blob[8 + n :]
    (tmp_path / "lie.safetensors").write_bytes(lie)
    with pytest.raises(CheckpointError, match="architecture"):
        load_model(tmp_path / "lie.safetensors")
    # a safetensors file of some other network
    save_file(
        {"w": torch.zeros(3)},
        str(tmp_path / "other.safetensors"),
        metadata={"format": "lapctl-dqn-model", "n_actions": "6", "image_size": "128"},
    )
    with pytest.raises(CheckpointError, match="architecture"):
        load_model(tmp_path / "other.safetensors")
    # a training checkpoint with a 64-pixel network but a 128-pixel config
    state = {
        "agent": {"online": QMoveNetwork(image_size=64).state_dict()},
        "config": DQNConfig().to_json(),
    }
    save_training_state(tmp_path / "c.pt", state)
    with pytest.raises(CheckpointError, match="architecture"):
        load_model(tmp_path / "c.pt")


@pytest.mark.parametrize("container", ["raw-pickle", "torch-zip"])
def test_pickle_payload_is_refused_without_running_it(tmp_path, container):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    if container == "raw-pickle":
        path.write_bytes(pickle.dumps({"agent": Evil(str(marker))}))
    else:
        torch.save({"format": "lapctl-dqn-training", "agent": Evil(str(marker))}, path)
        assert zipfile.is_zipfile(path)
    # sanity: the payload really would run if unpickled without restrictions
    if container == "raw-pickle":
        probe = tmp_path / "probe"
        pickle.loads(pickle.dumps(Evil(str(probe))))
        assert probe.exists()
    for loader in (load_model, load_training_state):
        with pytest.raises(CheckpointError):
            loader(path)
    assert not marker.exists()


def test_arrays_round_trip_and_object_arrays_refused(tmp_path):
    arrays = {"a": np.arange(5, dtype=np.uint8), "b": np.ones((2, 3), dtype=np.float32)}
    back = load_arrays(save_arrays(tmp_path / "r.npz", arrays))
    assert all(np.array_equal(back[k], arrays[k]) for k in arrays)
    np.savez(tmp_path / "obj.npz", a=np.array([Evil(str(tmp_path / "x"))], dtype=object))
    with pytest.raises(CheckpointError):
        load_arrays(tmp_path / "obj.npz")
    assert not (tmp_path / "x").exists()
    with pytest.raises(CheckpointError):
        save_arrays(tmp_path / "o2.npz", {"a": np.array([None], dtype=object)})


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    target = tmp_path / "f.bin"
    _atomic_write(target, lambda fh: fh.write(b"old"))

    def boom(fh):
        fh.write(b"partial")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError):
        _atomic_write(target, boom)
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.bin"]


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def test_weights_that_are_not_finite_floats_are_refused(tmp_path):
    net = QMoveNetwork()
    good = save_model(tmp_path / "good.safetensors", net, DQNConfig.from_preset("paper"))
    meta = load_model(good).metadata
    for name, change in (
        ("nan", lambda t: t.fill_(float("nan"))),
        ("inf", lambda t: t.fill_(float("inf"))),
        ("int", lambda t: t.to(torch.int64)),
    ):
        tensors = {k: v.detach().contiguous().clone() for k, v in net.state_dict().items()}
        key = "q_head.0.weight" if "q_head.0.weight" in tensors else sorted(tensors)[-2]
        tensors[key] = change(tensors[key])
        path = tmp_path / f"{name}.safetensors"
        save_file(tensors, str(path), metadata=meta)
        with pytest.raises(CheckpointError, match="NaN or infinite|not floats"):
            load_model(path)


def test_a_stored_config_that_contradicts_the_network_is_refused(tmp_path):
    track = DQNConfig.from_preset("paper", task="track")
    with pytest.raises(ConfigurationError, match="contradicts the network"):
        save_model(tmp_path / "m.safetensors", QMoveNetwork(n_actions=6), track)
    assert not (tmp_path / "m.safetensors").exists()
    # a file written elsewhere with the contradiction is refused on loading
    net = QMoveNetwork(n_actions=6)
    good = load_model(save_model(tmp_path / "g.safetensors", net, DQNConfig())).metadata
    tensors = {k: v.detach().contiguous() for k, v in net.state_dict().items()}
    meta = {**good, "config": track.to_json()}
    save_file(tensors, str(tmp_path / "bad.safetensors"), metadata=meta)
    with pytest.raises(CheckpointError, match="stored config .*contradicts the network"):
        load_model(tmp_path / "bad.safetensors")


def test_a_bad_device_is_a_configuration_error(tmp_path):
    path = save_model(tmp_path / "m.safetensors", QMoveNetwork(), DQNConfig.from_preset("paper"))
    with pytest.raises(ConfigurationError, match="device"):
        load_model(path, device="bogus")


def test_bad_preset_names_config_keys_and_weight_containers(tmp_path):
    with pytest.raises(ConfigurationError, match="unknown preset"):
        DQNConfig.from_preset(["paper"])
    with pytest.raises(ConfigurationError, match="field names"):
        DQNConfig.from_dict({1: 2})
    state = {"config": DQNConfig.from_preset("paper").to_json(), "agent": {"online": 5}}
    path = save_training_state(tmp_path / "c.pt", state)
    with pytest.raises(CheckpointError, match="no network weights"):
        load_model(path)
