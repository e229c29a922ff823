"""The DQN network as an ONNX graph, and acting through ONNX Runtime.

:func:`to_onnx` writes the network of Table 1 as an ONNX graph built node by
node from the trained weights (no tracing, no exporter): uint8 frames
``(B, H, W, 3)`` in, exactly as the envs render them; the Q values
``(B, n_actions)`` and the move head's logits ``(B, 2)`` out. The graph is
the network's own computation: the 1/255 scaling folded into the first
convolution's weights, five blocks of conv 3×3 → ReLU → max-pool 2×2 (ReLU
before the pooling is the same function as after it), then the two heads
joined as in :meth:`QNetwork.forward <lapctl.policies.dqn.network.QNetwork.forward>`.

:class:`OnnxNetwork` runs such a graph on ONNX Runtime's CPU kernels. For one
frame at a time on one core it takes about 0.6 of torch's time on an AVX2
CPU (``benchmarks/dqn_precision.py``, the docs' *The learned controller*
page): torch's eager calls cost several microseconds each, and its
convolutions at batch 1 are not its fastest. The outputs agree with torch's
to about 1e-5 (float32 sums in another order), so on a near tie between two
actions the two can choose differently. ``DQNPolicy(runtime="onnxruntime")``
(``make_policy("dqn", runtime="onnxruntime")``) acts through it;
:func:`export_onnx` and ``lapctl export`` write the graph to a file for use
outside lapctl (any ONNX runtime, C++ included).

Needs the ``onnx`` extra (``pip install 'lapctl[onnx]'``: the ``onnx`` and
``onnxruntime`` packages); without it these functions raise a
:class:`~lapctl.errors.ConfigurationError` that says so.

>>> from lapctl.policies.dqn.network import QNetwork
>>> import numpy as np, torch
>>> net = QNetwork(n_actions=6, image_size=32)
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

import hashlib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from lapctl._files import atomic_write_file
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

#: What can run the network when acting (``DQNPolicy``'s ``runtime``): torch,
#: ONNX Runtime (:class:`OnnxNetwork`) or lapctl's own AVX2 kernels
#: (:class:`~lapctl.policies.dqn.native.NativeNetwork`).
RUNTIMES: tuple[str, ...] = ("torch", "onnxruntime", "native")

#: The ONNX operator set of the exported graph (Conv, Relu, MaxPool, Gemm and
#: Split with sizes as an input are all in opset 13 and later).
ONNX_OPSET: int = 17

#: The graph's input and outputs, by name.
_INPUT, _Q, _MOVE = "frames", "q", "move_logits"

_EXTRA_HINT = "pip install 'lapctl[onnx]' (the onnx and onnxruntime packages)"


def onnx_available() -> bool:
    """Whether the ``onnx`` and ``onnxruntime`` packages can be imported."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def check_runtime(runtime: Any, precision: Any = "fp32", name: str = "runtime") -> None:
    """ConfigurationError unless ``runtime`` can run the network in ``precision`` here.

    ``runtime`` must be one of :data:`RUNTIMES`; ``"onnxruntime"`` and
    ``"native"`` run float32 only; ``"onnxruntime"`` needs the ``onnx`` extra,
    ``"native"`` the compiled module and an AVX2/FMA CPU
    (:func:`~lapctl.policies.dqn.native.native_available`). ``name`` is what
    the message calls the option (``"--dqn-runtime"``, ``"dqn_runtime"``, ...).
    """
    if runtime not in RUNTIMES:
        raise ConfigurationError(
            f"{name} must be one of {', '.join(map(repr, RUNTIMES))}, got {runtime!r}"
        )
    if runtime == "onnxruntime":
        if precision != "fp32":
            raise ConfigurationError(f"{name} 'onnxruntime' runs float32 only (precision 'fp32')")
        if not onnx_available():
            raise ConfigurationError(f"{name} 'onnxruntime' needs {_EXTRA_HINT}")
    if runtime == "native":
        from lapctl.policies.dqn.native import native_available

        if precision != "fp32":
            raise ConfigurationError(f"{name} 'native' runs float32 only (precision 'fp32')")
        ok, why = native_available()
        if not ok:
            raise ConfigurationError(f"{name} 'native' cannot run here: {why}")


def check_frames(frames: Any, size: int, who: str) -> np.ndarray:
    """``frames`` as an array, or a VisionError unless uint8 ``(B, size, size, 3)``, B >= 1."""
    frames = np.asarray(frames)
    if (
        frames.dtype != np.uint8
        or frames.ndim != 4
        or frames.shape[1:] != (size, size, 3)
        or frames.shape[0] < 1
    ):
        raise VisionError(
            f"{who} expects uint8 frames of shape (B, {size}, {size}, 3), B >= 1, "
            f"got {frames.dtype} {frames.shape}"
        )
    return frames


def _import_onnx() -> Any:
    try:
        import onnx
    except ImportError as exc:
        raise ConfigurationError(f"ONNX export needs the onnx package: {_EXTRA_HINT}") from exc
    return onnx


def _import_onnxruntime() -> Any:
    try:
        import onnxruntime
    except ImportError as exc:
        raise ConfigurationError(
            f"runtime 'onnxruntime' needs the onnxruntime package: {_EXTRA_HINT}"
        ) from exc
    return onnxruntime


class FramesNetwork:
    """What :class:`OnnxNetwork` and the native network share: checked uint8 frames in.

    Subclasses set :attr:`image_size`, :attr:`n_actions` and ``_who`` (the
    name the error gives) and implement :meth:`_run`.
    """

    image_size: int
    n_actions: int
    _who: str = "the network"

    def __call__(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Q values ``(B, n_actions)`` and move logits ``(B, 2)`` (float32) of uint8 frames.

        Raises:
            VisionError: When ``frames`` is not uint8 ``(B, S, S, 3)`` of the
                network's size.
        """
        return self._run(check_frames(frames, self.image_size, self._who))

    def _run(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`__call__` on frames already checked (the policy's path)."""
        raise NotImplementedError


def _array(t: Any) -> np.ndarray:
    """A float32 numpy copy of a torch tensor (any device)."""
    return np.ascontiguousarray(t.detach().float().cpu().numpy(), dtype=np.float32)


def to_onnx(network: Any, metadata: Mapping[str, str] | None = None) -> bytes:
    """The serialised ONNX model of ``network`` (a :class:`~lapctl.policies.dqn.network.QNetwork`).

    The batch dimension is free (named ``batch``); height and width are the
    network's ``image_size``.

    Args:
        network: The network; its current weights are copied into the graph.
        metadata: Strings stored in the model's ``metadata_props``, e.g.
            where the weights came from.

    Raises:
        ConfigurationError: When ``network`` is not a ``QNetwork``, its
            weights are not finite, ``metadata`` is not a mapping of strings,
            or the ``onnx`` package is missing.
    """
    from lapctl.policies.dqn.network import QNetwork

    if not isinstance(network, QNetwork):
        raise ConfigurationError(f"network must be a QNetwork, got {type(network).__name__}")
    meta = dict(metadata or {})
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items()):
        raise ConfigurationError("metadata must map strings to strings")
    onnx = _import_onnx()
    helper, numpy_helper = onnx.helper, onnx.numpy_helper
    import torch

    initializers: list[Any] = []

    def constant(name: str, value: np.ndarray) -> str:
        if not np.all(np.isfinite(value)):
            raise ConfigurationError(f"the network's {name} are not all finite")
        initializers.append(numpy_helper.from_array(value, name))
        return name

    size = network.image_size
    nodes = [
        helper.make_node("Cast", [_INPUT], ["pixels"], to=onnx.TensorProto.FLOAT),
        helper.make_node("Transpose", ["pixels"], ["x0"], perm=[0, 3, 1, 2]),
    ]
    x = "x0"
    with torch.no_grad():
        for i, conv in enumerate(network._convs):
            weight = _array(conv.weight)
            if i == 0:
                weight = weight / np.float32(255.0)  # the network's 1/255, folded
            w = constant(f"conv{i}.weight", weight)
            b = constant(f"conv{i}.bias", _array(conv.bias))
            nodes += [
                helper.make_node(
                    "Conv", [x, w, b], [f"conv{i}"], kernel_shape=[3, 3], pads=[1, 1, 1, 1]
                ),
                helper.make_node("Relu", [f"conv{i}"], [f"relu{i}"]),
                helper.make_node(
                    "MaxPool", [f"relu{i}"], [f"pool{i}"], kernel_shape=[2, 2], strides=[2, 2]
                ),
            ]
            x = f"pool{i}"
        w1, b1, w2, b2 = (_array(t) for t in network._joined_heads())
    n = network.n_actions
    nodes += [
        helper.make_node("Flatten", [x], ["features"], axis=1),
        helper.make_node(
            "Gemm", ["features", constant("heads.0.weight", w1), constant("heads.0.bias", b1)],
            ["hidden"], transB=1,
        ),
        helper.make_node("Relu", ["hidden"], ["hidden_relu"]),
        helper.make_node(
            "Gemm", ["hidden_relu", constant("heads.1.weight", w2), constant("heads.1.bias", b2)],
            ["heads"], transB=1,
        ),
        helper.make_node(
            "Split", ["heads", constant("split", np.array([n, 2], np.int64))], [_Q, _MOVE], axis=1
        ),
    ]  # fmt: skip
    graph = helper.make_graph(
        nodes,
        "lapctl_dqn",
        [helper.make_tensor_value_info(_INPUT, onnx.TensorProto.UINT8, ["batch", size, size, 3])],
        [
            helper.make_tensor_value_info(_Q, onnx.TensorProto.FLOAT, ["batch", n]),
            helper.make_tensor_value_info(_MOVE, onnx.TensorProto.FLOAT, ["batch", 2]),
        ],
        initializer=initializers,
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
        producer_name="lapctl",
        doc_string="Yu et al. (2022), Table 1: uint8 frames (B, H, W, 3) -> q, move_logits",
    )
    model.ir_version = min(model.ir_version, 9)  # readable by ONNX Runtime 1.16 and later
    helper.set_model_props(
        model,
        {**meta, "lapctl.n_actions": str(n), "lapctl.image_size": str(size)},
    )
    onnx.checker.check_model(model)
    return bytes(model.SerializeToString())


def export_onnx(
    model_path: str | os.PathLike[str], out: str | os.PathLike[str], check: bool = True
) -> Path:
    """Write the ONNX graph of a lapctl model file to ``out``, atomically.

    The metadata records the source file's name and SHA-256 and, when the
    model has one, its DQN config (JSON).

    Args:
        model_path: A ``.safetensors`` model or a training ``checkpoint.pt``.
        out: The ``.onnx`` file to write (its folder is created).
        check: Run the written graph once in ONNX Runtime on a seeded random
            frame and refuse it (nothing written) when its Q values differ
            from torch's by more than 1e-3.

    Returns:
        ``out``.

    Raises:
        CheckpointError: For a missing, corrupt or unsafe model file.
        ConfigurationError: When ``out`` does not end in ``.onnx``, a package
            is missing, or the check fails.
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


class OnnxNetwork(FramesNetwork):
    """An exported DQN network on ONNX Runtime's CPU kernels.

    Args:
        model: The serialised model (:func:`to_onnx`), or the path of an
            ``.onnx`` file written by :func:`export_onnx`.
        num_threads: ONNX Runtime's threads for one call (its own setting,
            not torch's); ``1`` is the fastest for one frame at a time.

    Attributes:
        n_actions: Outputs of the Q head.
        image_size: Side of the square input frames.
        metadata: The model's ``metadata_props``.

    Raises:
        CheckpointError: For a file that is missing, is not an ONNX model, or
            is not a lapctl DQN graph (other inputs or outputs).
        ConfigurationError: For a bad thread count or a missing package.
    """

    _who = "the ONNX network"

    def __init__(self, model: bytes | str | os.PathLike[str], num_threads: int = 1) -> None:
        if isinstance(num_threads, bool) or not isinstance(num_threads, int) or num_threads < 1:
            raise ConfigurationError(f"num_threads must be an integer >= 1, got {num_threads!r}")
        ort = _import_onnxruntime()
        if isinstance(model, (bytes, bytearray)):
            data, source = bytes(model), "the ONNX model"
        elif isinstance(model, (str, os.PathLike)):
            path = Path(model)
            source = str(path)
            if not path.is_file():
                raise CheckpointError(f"ONNX model {source} does not exist")
            try:
                data = path.read_bytes()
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
        self._outputs = [_Q, _MOVE]

    def _run(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`__call__` on frames already checked (the policy's path)."""
        q, move = self._session.run(self._outputs, {_INPUT: np.ascontiguousarray(frames)})
        return q, move
