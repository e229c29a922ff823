"""The paper's DQN: network, replay buffer, agent, trainer and its callbacks, checkpoints, policy.

The sub-modules that need torch import it themselves; importing this package
does not, so ``lapctl.policies.dqn.config`` stays light (the ``lapctl train``
command reads its presets when the command line is built). The public names
are loaded on first use:

>>> from lapctl.policies.dqn import DQNConfig
>>> DQNConfig.from_preset("paper").gamma
0.9
"""

from __future__ import annotations

import importlib
from typing import Any

#: The public names of each sub-module.
_EXPORTS: dict[str, tuple[str, ...]] = {
    "config": ("DQNConfig", "PRESETS"),
    "network": ("QMoveNetwork", "NetworkOutput"),
    "replay": ("ReplayBuffer", "ReplayBatch"),
    "agent": ("DQNAgent", "UpdateStats"),
    "trainer": ("Trainer", "TrainResult"),
    "callbacks": ("Callback", "CheckpointCallback", "EvalCallback", "TensorBoardCallback"),
    "policy": ("DQNController", "DQNDecision"),
    "checkpoint": ("save_model", "load_model", "save_training_state", "load_training_state"),
    "curves": ("plot_training_curves", "load_training_log"),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = list(_WHERE)


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        module = importlib.import_module(f"lapctl.policies.dqn.{_WHERE[name]}")
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
