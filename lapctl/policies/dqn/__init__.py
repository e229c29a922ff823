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

__all__ = [
    "DQNConfig",
    "PRESETS",
    "QMoveNetwork",
    "NetworkOutput",
    "ReplayBuffer",
    "ReplayBatch",
    "DQNAgent",
    "UpdateStats",
    "Trainer",
    "TrainResult",
    "Callback",
    "CheckpointCallback",
    "EvalCallback",
    "TensorBoardCallback",
    "DQNController",
    "DQNDecision",
    "save_model",
    "load_model",
    "save_training_state",
    "load_training_state",
    "plot_training_curves",
    "load_training_log",
]

_WHERE: dict[str, str] = {
    "DQNConfig": "config",
    "PRESETS": "config",
    "QMoveNetwork": "network",
    "NetworkOutput": "network",
    "ReplayBuffer": "replay",
    "ReplayBatch": "replay",
    "DQNAgent": "agent",
    "UpdateStats": "agent",
    "Trainer": "trainer",
    "TrainResult": "trainer",
    "Callback": "callbacks",
    "CheckpointCallback": "callbacks",
    "EvalCallback": "callbacks",
    "TensorBoardCallback": "callbacks",
    "DQNController": "policy",
    "DQNDecision": "policy",
    "save_model": "checkpoint",
    "load_model": "checkpoint",
    "save_training_state": "checkpoint",
    "load_training_state": "checkpoint",
    "plot_training_curves": "curves",
    "load_training_log": "curves",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        module = importlib.import_module(f"lapctl.policies.dqn.{_WHERE[name]}")
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
