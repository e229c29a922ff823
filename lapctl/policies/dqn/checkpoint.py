"""Safe, atomic saving and loading of DQN models and training checkpoints.

A **model** is a safetensors file (the online network's tensors and string
metadata); a **training checkpoint** is a ``torch.save`` archive of tensors,
numbers and strings read back with ``weights_only=True``; replay arrays go in
an ``.npz`` read with ``allow_pickle=False``. So reading runs no code. Every
file is written to a temporary file and renamed over the target; anything
unreadable raises :class:`~lapctl.errors.CheckpointError`.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import torch

from lapctl._files import atomic_write_file
from lapctl.errors import CheckpointError, ConfigurationError
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.network import QMoveNetwork

__all__ = [
    "LoadedModel",
    "MODEL_FORMAT",
    "TRAINING_FORMAT",
    "save_model",
    "load_model",
    "save_training_state",
    "load_training_state",
    "save_arrays",
    "load_arrays",
    "run_exists_error",
    "check_resume_total",
]

MODEL_FORMAT = "lapctl-dqn-model"
TRAINING_FORMAT = "lapctl-dqn-training"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class LoadedModel:
    """A network read from a model or training checkpoint.

    Attributes:
        network: The :class:`QMoveNetwork` in eval mode, weights loaded.
        config: The training configuration stored with it, if any.
        metadata: The file's string metadata.
    """

    network: QMoveNetwork
    config: DQNConfig | None
    metadata: dict[str, str]


def _atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], object]) -> Path:
    """Write a file through ``write(fileobj)`` atomically (CheckpointError when it cannot)."""
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        return atomic_write_file(target, write)
    except OSError as exc:
        raise CheckpointError(f"cannot write {target}: {exc}") from exc


def _read_bytes(path: str | os.PathLike[str]) -> bytes:
    p = Path(path)
    try:
        return p.read_bytes()
    except FileNotFoundError as exc:
        raise CheckpointError(f"checkpoint {p} does not exist") from exc
    except OSError as exc:
        raise CheckpointError(f"cannot read checkpoint {p}: {exc}") from exc


def save_model(
    path: str | os.PathLike[str],
    network: QMoveNetwork,
    config: DQNConfig | None = None,
    metadata: dict[str, str] | None = None,
) -> Path:
    """Save ``network``'s weights as a safetensors model file (atomically).

    Args:
        path: Target file (``.safetensors``).
        network: The network to save.
        config: Training configuration to store beside the weights.
        metadata: Extra string metadata (e.g. the git commit).

    Raises:
        ConfigurationError: When ``config`` names another action count or
            image size than ``network`` has (the file could not be loaded).
    """
    from safetensors.torch import save

    mismatch = _config_mismatch(config, network)
    if mismatch:
        raise ConfigurationError(f"the config {mismatch}")
    meta = {str(k): str(v) for k, v in (metadata or {}).items()}
    meta.update(
        format=MODEL_FORMAT,
        version=str(FORMAT_VERSION),
        n_actions=str(network.n_actions),
        image_size=str(network.image_size),
        config=config.to_json() if config is not None else "",
    )
    tensors = {k: v.detach().cpu().contiguous() for k, v in network.state_dict().items()}
    blob = save(tensors, metadata=meta)
    return _atomic_write(path, lambda fh: fh.write(blob))


def _config_mismatch(config: DQNConfig | None, net: QMoveNetwork) -> str | None:
    """How ``config`` contradicts ``net``'s action count or image size, or ``None``."""
    if config is None or (config.n_actions, config.image_size) == (net.n_actions, net.image_size):
        return None
    return (
        f"(task {config.task!r}: {config.n_actions} actions, {config.image_size} px) "
        f"contradicts the network ({net.n_actions} actions, {net.image_size} px)"
    )


def _build_network(n_actions: Any, image_size: Any, source: str) -> QMoveNetwork:
    try:
        return QMoveNetwork(int(n_actions), int(image_size))
    except (TypeError, ValueError, ConfigurationError) as exc:
        raise CheckpointError(f"{source}: bad architecture metadata: {exc}") from exc


def _load_weights(network: QMoveNetwork, tensors: dict[str, Any], source: str) -> None:
    expected = network.state_dict()
    if not isinstance(tensors, dict):
        raise CheckpointError(f"{source} carries no network weights (got {type(tensors).__name__})")
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise CheckpointError(
            f"{source} is of another architecture: missing {missing[:3]}, "
            f"unexpected {unexpected[:3]}"
        )
    for name, ref in expected.items():
        t = tensors[name]
        if not isinstance(t, torch.Tensor) or tuple(t.shape) != tuple(ref.shape):
            shape = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
            raise CheckpointError(
                f"{source} is of another architecture: {name} has shape {shape}, "
                f"expected {tuple(ref.shape)}"
            )
        if not t.is_floating_point():
            raise CheckpointError(f"{source}: {name} holds {t.dtype} values, not floats")
        if not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise CheckpointError(f"{source}: {name} holds {bad} NaN or infinite weight(s)")
    network.load_state_dict(tensors)


def _parse_config(text: str | None, source: str) -> DQNConfig | None:
    if not text:
        return None
    try:
        return DQNConfig.from_json(text)
    except ConfigurationError as exc:
        raise CheckpointError(f"{source}: stored config is invalid: {exc}") from exc


def run_exists_error(folder: str | os.PathLike[str]) -> ConfigurationError:
    """The error for a new run asked to start in a folder that already holds one."""
    return ConfigurationError(
        f"{folder} already holds a training run: resume it (lapctl train --resume, "
        "Trainer.resume) or give another folder"
    )


def check_resume_total(state: dict[str, Any], episodes: int | None, folder: object) -> None:
    """Refuse a new total ``episodes`` below the episodes the checkpoint ``state`` has played.

    Run before anything of the resumed run is touched (its log, its replay).
    """
    try:
        played = int(state["counters"]["episode"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint in {folder} has no episode counter: {exc}") from exc
    if episodes is not None and episodes < played:
        raise ConfigurationError(
            f"episodes {episodes} is below the {played} episodes the run in {folder} has "
            "played; the total must be at least that"
        )


def load_model(path: str | os.PathLike[str], device: str | torch.device = "cpu") -> LoadedModel:
    """Load a network from a safetensors model or a training checkpoint.

    Raises:
        CheckpointError: For a missing, corrupt, truncated or unsafe file, or
            weights of another architecture.
    """
    data = _read_bytes(path)
    source = f"checkpoint {path}"
    if str(path).lower().endswith(".onnx") and not _looks_like_safetensors(data):
        raise CheckpointError(
            f"{path} is an ONNX graph (as lapctl export writes), not a model lapctl loads: pass "
            "the .safetensors model it was exported from, and choose ONNX Runtime to act "
            "(DQNController(runtime='onnxruntime'); lapctl eval --runtime, bench --dqn-runtime)"
        )
    if not _looks_like_safetensors(data) and (data[:2] == b"PK" or data[:1] == b"\x80"):
        # a torch zip archive or a legacy pickle: the restricted unpickler only
        state = _torch_load(data, source)
        config = _parse_config(state.get("config"), source)
        if config is None:
            raise CheckpointError(f"{source} carries no config")
        net = _build_network(config.n_actions, config.image_size, source)
        agent = state.get("agent")
        if not isinstance(agent, dict) or "online" not in agent:
            raise CheckpointError(f"{source} carries no network weights")
        _load_weights(net, agent["online"], source)
        meta = {"format": TRAINING_FORMAT, "config": config.to_json()}
        return LoadedModel(_to_device(net, device), config, meta)
    from safetensors import SafetensorError
    from safetensors.torch import load

    try:
        tensors = load(data)
        meta = _safetensors_metadata(data)
    except (SafetensorError, ValueError, RuntimeError, OSError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{source} is corrupt or not a model file: {exc}") from exc
    if meta.get("format") != MODEL_FORMAT:
        raise CheckpointError(f"{source} is not a lapctl DQN model (format {meta.get('format')!r})")
    net = _build_network(meta.get("n_actions"), meta.get("image_size"), source)
    _load_weights(net, tensors, source)
    config = _parse_config(meta.get("config"), source)
    mismatch = _config_mismatch(config, net)
    if mismatch:
        raise CheckpointError(f"{source}: its stored config {mismatch}")
    return LoadedModel(_to_device(net, device), config, meta)


def _to_device(net: QMoveNetwork, device: str | torch.device) -> QMoveNetwork:
    from lapctl.policies.dqn.agent import resolve_device  # ConfigurationError for a bad one

    return net.to(resolve_device(device)).eval()


def _looks_like_safetensors(data: bytes) -> bool:
    n = int.from_bytes(data[:8], "little") if len(data) >= 8 else 0
    return 0 < n <= len(data) - 8 and data[8:9] == b"{"


def _safetensors_metadata(data: bytes) -> dict[str, str]:
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + n].decode("utf-8"))
    meta = header.get("__metadata__", {}) if isinstance(header, dict) else {}
    return {str(k): str(v) for k, v in meta.items()}


def save_training_state(path: str | os.PathLike[str], state: dict[str, Any]) -> Path:
    """Save a training checkpoint (tensors, numbers, strings) atomically."""
    payload = dict(state, format=TRAINING_FORMAT, version=FORMAT_VERSION)
    return _atomic_write(path, lambda fh: torch.save(payload, fh))


def _torch_load(data: bytes, source: str) -> dict[str, Any]:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "unusual pickle protocol" notes
            state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(
            f"{source} is corrupt, truncated or holds objects other than weights "
            f"(refused, nothing was executed): {first}"
        ) from exc
    except Exception as exc:  # any other unpickling failure of a hostile file
        raise CheckpointError(f"{source} cannot be read safely: {exc}") from exc
    if not isinstance(state, dict):
        raise CheckpointError(f"{source} does not hold a dictionary")
    if state.get("format") != TRAINING_FORMAT:
        raise CheckpointError(f"{source} is not a lapctl DQN training checkpoint")
    return state


def load_training_state(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a training checkpoint written by :func:`save_training_state`.

    Raises:
        CheckpointError: For a missing, corrupt, truncated or unsafe file, or
            one of another format.
    """
    source = f"checkpoint {path}"
    state = _torch_load(_read_bytes(path), source)
    if state.get("version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{source} has format version {state.get('version')!r}, expected {FORMAT_VERSION}"
        )
    return state


def save_arrays(path: str | os.PathLike[str], arrays: dict[str, np.ndarray]) -> Path:
    """Save numeric arrays as an uncompressed ``.npz`` file (atomically)."""
    for name, arr in arrays.items():
        if np.asarray(arr).dtype == object:
            raise CheckpointError(f"array {name!r} has dtype object; only numeric arrays are saved")
    payload: dict[str, Any] = dict(arrays)
    return _atomic_write(path, lambda fh: np.savez(fh, **payload))


def load_arrays(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read a ``.npz`` file of numeric arrays without unpickling anything.

    Raises:
        CheckpointError: For a missing, corrupt or truncated file, or one
            holding pickled objects.
    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as npz:
            return {name: npz[name] for name in npz.files}
    except FileNotFoundError as exc:
        raise CheckpointError(f"replay file {p} does not exist") from exc
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise CheckpointError(f"replay file {p} is corrupt or unsafe: {exc}") from exc
