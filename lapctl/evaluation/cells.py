"""Benchmark cells (controller × task × scenario × trajectory) and their seeds."""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import cast

import numpy as np

from lapctl._validation import check_seed, choice
from lapctl.errors import ConfigurationError
from lapctl.task import SCENARIOS, TASKS, TRAJECTORIES

__all__ = ["Cell", "make_cells", "episode_seeds"]


@dataclass(frozen=True)
class Cell:
    """One benchmark cell. ``trajectory`` is ``"-"`` for the recovery task."""

    controller: str
    task: str
    scenario: str
    trajectory: str = "-"

    @property
    def key(self) -> str:
        """A stable text key, e.g. ``ibvs/track/B/line``."""
        return f"{self.controller}/{self.task}/{self.scenario}/{self.trajectory}"

    @property
    def env_key(self) -> str:
        """The key of the episodes (without the controller): every controller sees the same starts."""
        return f"{self.task}/{self.scenario}/{self.trajectory}"


def make_cells(
    controllers: list[str], tasks: list[str], scenarios: list[str], trajectories: list[str]
) -> list[Cell]:
    """All combinations, with validated names (recovery has no trajectory)."""
    for t in tasks:
        choice(t, TASKS, "task")
    for s in scenarios:
        choice(s, SCENARIOS, "scenario")
    for tr in trajectories:
        choice(tr, TRAJECTORIES, "trajectory")
    if not controllers or not tasks or not scenarios:
        raise ConfigurationError("need at least one controller, task and scenario")
    cells = []
    for c in controllers:
        for t in tasks:
            for s in scenarios:
                if t == "recover":
                    cells.append(Cell(c, t, s))
                else:
                    if not trajectories:
                        raise ConfigurationError("the track task needs at least one trajectory")
                    cells.extend(Cell(c, t, s, tr) for tr in trajectories)
    return cells


def episode_seeds(seed: int, cell: Cell, n: int) -> list[int]:
    """Seeds of a cell's ``n`` episodes, derived from one ``seed``.

    They depend on the task, scenario and trajectory but not on the
    controller, so every controller faces the same start states; and not on
    which other cells run, nor on the back-end.

    >>> episode_seeds(0, Cell("a", "recover", "A"), 3) == episode_seeds(0, Cell("b", "recover", "A"), 3)
    True
    """
    root = cast(int, check_seed(seed, "the seed", allow_none=False))  # never None here
    ss = np.random.SeedSequence([root, zlib.crc32(cell.env_key.encode())])
    return [int(s) for s in ss.generate_state(n, dtype=np.uint32)]
