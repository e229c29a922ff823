"""``lapctl export MODEL --out model.onnx``: write a trained DQN as an ONNX graph.

The graph takes uint8 frames ``(B, H, W, 3)`` and gives the Q values and the
move head's logits (:mod:`lapctl.policies.dqn.export`), for ONNX Runtime or
any other ONNX runtime. Before the file is written, the graph is run once in
ONNX Runtime and compared with torch on a seeded random frame; the file is
written whole or not at all. Needs the ``onnx`` extra
(``pip install 'lapctl[onnx]'``).
"""

from __future__ import annotations

import argparse
import os
from typing import Any

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """Add the ``export`` sub-command."""
    p = sub.add_parser(
        "export",
        help="write a trained DQN model as an ONNX graph",
        description=__doc__.splitlines()[0],
    )
    p.add_argument(
        "model",
        nargs="?",
        help="a .safetensors model or a training checkpoint (default: the shipped model)",
    )
    p.add_argument("--out", default="dqn.onnx", help="the .onnx file to write (default dqn.onnx)")
    p.add_argument(
        "--no-check",
        action="store_true",
        help="skip the comparison with torch before writing",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Export the model and print where it went."""
    from lapctl.errors import ConfigurationError
    from lapctl.policies.dqn.export import export_onnx
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    model = DEFAULT_MODEL_PATH if args.model is None else args.model
    if os.path.isdir(model):
        raise ConfigurationError(f"model {str(model)!r} is a folder, not a model file")
    out = export_onnx(model, args.out, check=not args.no_check)
    # read back with onnx alone: --no-check needs no onnxruntime
    import onnx

    graph = onnx.load(str(out)).graph
    size = graph.input[0].type.tensor_type.shape.dim[1].dim_value
    n_actions = graph.output[0].type.tensor_type.shape.dim[1].dim_value
    checked = "" if args.no_check else "; outputs checked against torch"
    print(
        f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB): uint8 frames (B, {size}, {size}, 3) "
        f"-> q (B, {n_actions}), move_logits (B, 2){checked}"
    )
    return 0
