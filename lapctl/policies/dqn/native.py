"""The DQN network on lapctl's own AVX2/FMA kernels, for acting on one core.

:class:`NativeNetwork` runs the network of Table 1 in a small compiled module
(``lapctl/policies/dqn/_native.c``, built by ``pip install``) written for its
shapes: channels-last throughout, as the envs render their uint8 frames; each
block's convolution, ReLU and max-pooling fused so that the convolution's
output stays in the L1 cache (two rows at a time); a register-blocked
micro-kernel of 2 rows × 3 columns × 16 channels; the heads as two
matrix-vector products. It computes the network's own function, the 1/255
folded into the first weights as in the ONNX graph: every output is the
float32 sum of torch's products in another order, so the outputs agree with
torch's to about 1e-5 and on a near tie two actions can swap.

For one 128 px frame on one core it takes about 0.7 of ONNX Runtime's time
and 0.4 of torch's on an AVX2 CPU, under 1 ms per ``act`` (0.82 ms interleaved
with the other two, 0.64 ms alone; ``benchmarks/results/dqn_runtime_native_amd.md``,
the docs' *The learned controller* page).
``DQNPolicy(runtime="native")`` (``make_policy("dqn", runtime="native")``,
``lapctl eval --runtime native``) acts through it.

It needs an x86-64 CPU with AVX2 and FMA (most since 2013-2015) and the module
built at install time (a C compiler and Python's headers); :func:`native_available` says whether
both hold, and the runtime's errors say which is missing. Weights are copied
when the network is made: later training steps do not reach it.

>>> from lapctl.policies.dqn.network import QNetwork
>>> import numpy as np, torch
>>> net = QNetwork(n_actions=6, image_size=32)
>>> if native_available()[0]:
...     q, move_logits = NativeNetwork(net)(np.zeros((2, 32, 32, 3), np.uint8))
...     with torch.no_grad():
...         ref = net(torch.zeros(2, 32, 32, 3, dtype=torch.uint8))
...     assert np.allclose(q, ref.q.numpy(), atol=1e-5), (q, ref.q)
...     assert q.shape == (2, 6) and move_logits.shape == (2, 2)
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from lapctl.errors import ConfigurationError
from lapctl.policies.dqn.export import FramesNetwork, _array

__all__ = ["native_available", "NativeNetwork"]

try:
    from lapctl.policies.dqn import _native  # type: ignore[attr-defined]
except ImportError as exc:  # not built: no C compiler at install time
    _native = None
    _IMPORT_ERROR = str(exc)
else:
    _IMPORT_ERROR = ""


def native_available() -> tuple[bool, str]:
    """Whether the native kernels can run here, and if not, why not.

    Returns:
        ``(True, "")``, or ``(False, reason)`` when the compiled module is
        missing (it is built by ``pip install`` where a C compiler is found)
        or this CPU lacks AVX2/FMA.
    """
    if _native is None:
        return False, (
            "lapctl's compiled module lapctl.policies.dqn._native is missing (it is built "
            "when lapctl is installed where a C compiler and Python's headers are found: "
            "reinstall with gcc or clang on the PATH and the python3-dev package); import "
            f"error: {_IMPORT_ERROR}"
        )
    ok, why = _native.available()
    return bool(ok), str(why)


def _require() -> Any:
    ok, why = native_available()
    if not ok:
        raise ConfigurationError(f"runtime 'native' cannot run here: {why}")
    return _native


def _packed(t: Any, name: str) -> np.ndarray:
    a = _array(t)
    if not np.all(np.isfinite(a)):
        raise ConfigurationError(f"the network's {name} are not all finite")
    return a


class NativeNetwork(FramesNetwork):
    """A copy of a :class:`~lapctl.policies.dqn.network.QNetwork` on the native kernels.

    Args:
        network: The network; its current weights are copied (packed for the
            kernels), so later changes to it do not reach this copy.

    Attributes:
        n_actions: Outputs of the Q head.
        image_size: Side of the square input frames.

    Raises:
        ConfigurationError: When ``network`` is not a ``QNetwork`` or has
            weights that are not finite, or the kernels cannot run here
            (:func:`native_available`).

    Calls from several threads are safe; they take turns (one workspace).
    """

    _who = "the native network"

    def __init__(self, network: Any) -> None:
        from lapctl.policies.dqn.network import TRUNK_CHANNELS, QNetwork

        if not isinstance(network, QNetwork):
            raise ConfigurationError(f"network must be a QNetwork, got {type(network).__name__}")
        native = _require()
        if tuple(TRUNK_CHANNELS) != (16, 16, 32, 32, 64):
            raise ConfigurationError("the native kernels are written for Table 1's channels")
        import torch

        with torch.no_grad():
            weights, biases = [], []
            for i, conv in enumerate(network._convs):
                w = _packed(conv.weight, f"conv{i} weights")  # (co, ci, ky, kx)
                if i == 0:
                    w = w / np.float32(255.0)  # the network's 1/255, folded as in the ONNX graph
                weights.append(np.ascontiguousarray(w.transpose(2, 3, 1, 0)))  # [ky][kx][ci][co]
                biases.append(_packed(conv.bias, f"conv{i} biases"))
            w1, b1, w2, b2 = network._joined_heads()
            w1n = _packed(w1, "first head layers' weights")
            side = network.image_size // 2 ** len(TRUNK_CHANNELS)
            c = TRUNK_CHANNELS[-1]
            # torch flattens (C, H, W); the kernels' features are (H, W, C)
            w1n = np.ascontiguousarray(
                w1n.reshape(-1, c, side, side).transpose(0, 2, 3, 1).reshape(w1n.shape[0], -1)
            )
            b1n = _packed(b1, "first head layers' biases")
            w2n = _packed(w2, "second head layers' weights")
            b2n = _packed(b2, "second head layers' biases")
        self.n_actions: int = network.n_actions
        self.image_size: int = network.image_size
        self._n_out = int(w2n.shape[0])
        self._capsule = native.prepare(
            self.image_size,
            tuple(weights),
            tuple(biases),
            w1n,
            b1n,
            w2n,
            b2n,
            int(w1n.shape[0]),
            self._n_out,
        )
        self._forward = native.forward
        self._lock = threading.Lock()

    def _run(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`__call__` on frames already checked (the policy's path)."""
        out = np.empty((frames.shape[0], self._n_out), np.float32)
        with self._lock:
            self._forward(self._capsule, np.ascontiguousarray(frames), out)
        return out[:, : self.n_actions], out[:, self.n_actions :]
