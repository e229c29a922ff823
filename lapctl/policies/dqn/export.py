"""The DQN network as an ONNX graph (``torch.onnx.export``), and acting through ONNX Runtime.

The graph takes uint8 frames ``(B, H, W, 3)`` and gives the Q values
``(B, n_actions)`` and the move logits ``(B, 2)``: the network's own forward,
traced. Needs the ``onnx`` extra (``pip install 'lapctl[onnx]'``).

>>> from lapctl.policies.dqn.network import QMoveNetwork
>>> import numpy as np, torch
>>> net = QMoveNetwork(n_actions=6, image_size=32)
>>> onnx_net = OnnxNetwork(to_onnx(net))
>>> q, move_logits = onnx_net(np.zeros((2, 32, 32, 3), np.uint8))
>>> q.shape, move_logits.shape
((2, 6), (2, 2))
>>> with torch.no_grad():
...     ref = net(torch.zeros(2, 32, 32, 3, dtype=torch.uint8))
>>> bool(np.allclose(q, ref.q.numpy(), atol=1e-5))
True
"""

from __future__ import annotations

import copy
import hashlib
import logging
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from lapctl._files import atomic_write_file
from lapctl._validation import check_int
from lapctl.errors import CheckpointError, ConfigurationError, VisionError

__all__ = [
    "RUNTIMES",
    "ONNX_OPSET",
    "onnx_available",
    "check_runtime",
    "to_onnx",
    "export_onnx",
    "OnnxNetwork",
]

#: What can run the network when acting (``DQNController``'s ``runtime``).
RUNTIMES: tuple[str, ...] = ("torch", "onnxruntime")

#: The ONNX operator set of the exported graph.
ONNX_OPSET: int = 18

#: The graph's input and outputs, by name.
_INPUT, _Q, _MOVE = "frames", "q", "move_logits"

_EXTRA_HINT = "pip install 'lapctl[onnx]' (the onnx, onnxscript and onnxruntime packages)"


def onnx_available() -> bool:
    """Whether the ``onnx``, ``onnxscript`` and ``onnxruntime`` packages can be imported."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError:
        return False
    return True


def check_runtime(runtime: Any, precision: Any = "fp32", name: str = "runtime") -> None:
    """ConfigurationError (calling it ``name``) unless ``runtime`` can run ``precision`` here."""
    if runtime not in RUNTIMES:
        raise ConfigurationError(
            f"{name} must be one of {', '.join(map(repr, RUNTIMES))}, got {runtime!r}"
        )
    if runtime == "onnxruntime":
        if precision != "fp32":
            raise ConfigurationError(f"{name} 'onnxruntime' runs float32 only (precision 'fp32')")
        if not onnx_available():
            raise ConfigurationError(f"{name} 'onnxruntime' needs {_EXTRA_HINT}")


def _import(name: str, why: str) -> Any:
    try:
        return __import__(name)
    except ImportError as exc:
        raise ConfigurationError(f"{why} needs the {name} package: {_EXTRA_HINT}") from exc


def to_onnx(network: Any, metadata: Mapping[str, str] | None = None) -> bytes:
    """The serialised ONNX model of a :class:`~lapctl.policies.dqn.network.QMoveNetwork`.

    Exported from a copy, with a free batch dimension; ``metadata`` (strings)
    goes into ``metadata_props``.

    Raises:
        ConfigurationError: Another network, weights not finite, bad metadata, a
            missing package, or a failed export.
    """
    import torch

    from lapctl.policies.dqn.network import QMoveNetwork

    if not isinstance(network, QMoveNetwork):
        raise ConfigurationError(f"network must be a QMoveNetwork, got {type(network).__name__}")
    meta = dict(metadata or {})
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items()):
        raise ConfigurationError("metadata must map strings to strings")
    for name, p in network.named_parameters():
        if not bool(torch.isfinite(p).all()):
            raise ConfigurationError(f"the network's {name} are not all finite")
    onnx = _import("onnx", "ONNX export")
    _import("onnxscript", "ONNX export")

    class FramesToOutputs(torch.nn.Module):  # the exporter needs plain tensors out
        def __init__(self) -> None:
            super().__init__()
            self.network = copy.deepcopy(network).cpu().float()

        def forward(self, frames: Any) -> tuple[Any, Any]:
            out = self.network(frames)
            return out.q, out.move_logits

    size = network.image_size
    example = (torch.zeros(2, size, size, 3, dtype=torch.uint8),)  # batch 2: not specialised
    quiet = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # "torchvision is not installed": no torchvision ops here
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*LeafSpec.*")  # inside torch itself
            program = torch.onnx.export(
                FramesToOutputs().eval(),
                example,
                input_names=[_INPUT],
                output_names=[_Q, _MOVE],
                dynamic_shapes=({0: torch.export.Dim("batch")},),
                opset_version=ONNX_OPSET,
                dynamo=True,
                optimize=True,
                verbose=False,
            )
    except Exception as exc:  # torch raises its own exporter errors
        raise ConfigurationError(f"torch.onnx.export failed: {exc}") from exc
    finally:
        quiet.setLevel(level)
    if program is None:  # only without dynamo; here for the type checker
        raise ConfigurationError("torch.onnx.export returned no program")
    model = program.model_proto
    model.producer_name = "lapctl"
    model.doc_string = "Yu et al. (2022), Table 1: uint8 frames (B, H, W, 3) -> q, move_logits"
    props = {**meta, "lapctl.n_actions": str(network.n_actions), "lapctl.image_size": str(size)}
    del model.metadata_props[:]
    onnx.helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    return bytes(model.SerializeToString())


def export_onnx(
    model_path: str | os.PathLike[str], out: str | os.PathLike[str], check: bool = True
) -> Path:
    """Write the ONNX graph of a model (or checkpoint) file to ``out`` (``.onnx``), atomically.

    The metadata records the source's name, SHA-256 and config. With ``check``
    nothing is written when ONNX Runtime differs from torch by more than 1e-3 on
    a seeded random frame.

    Raises:
        CheckpointError: A missing, corrupt or unsafe model file.
        ConfigurationError: A bad ``out``, a missing package, or a failed check.
    """
    from lapctl.policies.dqn.checkpoint import _read_bytes, load_model

    target = Path(out)
    if target.suffix != ".onnx":
        raise ConfigurationError(f"the exported file must end in .onnx, got {str(out)!r}")
    if target.is_dir():
        raise ConfigurationError(f"{str(out)!r} is a folder, not a file")
    loaded = load_model(model_path, "cpu")
    meta = {
        "lapctl.source": Path(model_path).name,
        "lapctl.source_sha256": hashlib.sha256(_read_bytes(model_path)).hexdigest(),
    }
    if loaded.config is not None:
        meta["lapctl.config"] = loaded.config.to_json()
    data = to_onnx(loaded.network, meta)
    if check:
        _check_against_torch(loaded.network, OnnxNetwork(data))
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        return atomic_write_file(target, lambda fh: fh.write(data))
    except OSError as exc:
        raise ConfigurationError(f"cannot write {target}: {exc}") from exc


def _check_against_torch(network: Any, onnx_net: OnnxNetwork, tolerance: float = 1e-3) -> None:
    """Raise ConfigurationError when the two disagree on a seeded random frame."""
    import torch

    size = network.image_size
    frame = np.random.default_rng(0).integers(0, 256, (1, size, size, 3), dtype=np.uint8)
    with torch.inference_mode():
        ref = network(torch.from_numpy(frame))
    q, move = onnx_net(frame)
    err = max(
        float(np.max(np.abs(q - ref.q.numpy()))),
        float(np.max(np.abs(move - ref.move_logits.numpy()))),
    )
    if not err <= tolerance:
        raise ConfigurationError(
            f"the ONNX graph's outputs differ from torch's by {err:.3g} (> {tolerance})"
        )


class OnnxNetwork:
    """An exported DQN network on ONNX Runtime's CPU kernels (``n_actions``, ``image_size``).

    Args:
        model: The serialised model (:func:`to_onnx`), or an ``.onnx`` file's path.
        num_threads: ONNX Runtime's threads for one call (1: fastest for one frame).

    Raises:
        CheckpointError: A missing file, or not a lapctl DQN graph.
        ConfigurationError: A bad thread count or a missing package.
    """

    def __init__(self, model: bytes | str | os.PathLike[str], num_threads: int = 1) -> None:
        num_threads = check_int(num_threads, "num_threads", 1)
        ort = _import("onnxruntime", "runtime 'onnxruntime'")
        if isinstance(model, (bytes, bytearray)):
            data, source = bytes(model), "the ONNX model"
        elif isinstance(model, (str, os.PathLike)):
            source = str(model)
            if not Path(model).is_file():
                raise CheckpointError(f"ONNX model {source} does not exist")
            try:
                data = Path(model).read_bytes()
            except OSError as exc:
                raise CheckpointError(f"cannot read ONNX model {source}: {exc}") from exc
        else:
            raise ConfigurationError(f"model must be bytes or a path, got {type(model).__name__}")
        options = ort.SessionOptions()
        options.intra_op_num_threads = num_threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3  # errors only
        # idle threads sleep instead of spinning on the env's cores
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self._session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # ORT raises its own exception types for bad graphs
            raise CheckpointError(f"{source} is not a loadable ONNX model: {exc}") from exc
        inputs, outputs = self._session.get_inputs(), self._session.get_outputs()
        shape = inputs[0].shape if len(inputs) == 1 else None
        if (
            shape is None
            or inputs[0].name != _INPUT
            or inputs[0].type != "tensor(uint8)"
            or len(shape) != 4
            or shape[3] != 3
            or not isinstance(shape[1], int)
            or shape[1] != shape[2]
            or [o.name for o in outputs] != [_Q, _MOVE]
            or any(o.type != "tensor(float)" or len(o.shape) != 2 for o in outputs)
            or not isinstance(outputs[0].shape[1], int)
            or outputs[1].shape[1] != 2
        ):
            raise CheckpointError(
                f"{source} is not a lapctl DQN graph (uint8 '{_INPUT}' (B, S, S, 3) in, "
                f"'{_Q}' and '{_MOVE}' out)"
            )
        self.image_size: int = int(shape[1])
        self.n_actions: int = int(outputs[0].shape[1])
        self.metadata: dict[str, str] = dict(self._session.get_modelmeta().custom_metadata_map)

    def __call__(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Q values ``(B, n_actions)`` and move logits ``(B, 2)`` of uint8 ``(B, S, S, 3)`` frames."""
        frames = np.asarray(frames)
        size = self.image_size
        if frames.dtype != np.uint8 or frames.shape[1:] != (size, size, 3) or len(frames) < 1:
            raise VisionError(
                f"the ONNX network expects uint8 frames of shape (B, {size}, {size}, 3), B >= 1, "
                f"got {frames.dtype} {frames.shape}"
            )
        return self._run(frames)

    def _run(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`__call__` without the check of ``frames`` (the policy checks them itself)."""
        q, move = self._session.run([_Q, _MOVE], {_INPUT: np.ascontiguousarray(frames)})
        return q, move
