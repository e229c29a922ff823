"""Benchmark cells (controller × task × scenario × trajectory, with env options) and their seeds."""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from lapctl._validation import check_seed, check_unique, choice
from lapctl.errors import ConfigurationError
from lapctl.task import (
    ENV_OPTION_DEFAULTS,
    PAIR_TRAJECTORIES,
    SCENARIOS,
    TASKS,
    TRAJECTORIES,
    check_hardware,
    check_instruments,
)

__all__ = ["Cell", "make_cells", "episode_seeds", "cell_options", "ENV_OPTION_DEFAULTS"]


def cell_options(options: Mapping[str, Any] | None = None) -> tuple[tuple[str, Any], ...]:
    """``options`` as a cell stores them: the non-default ones, sorted by name.

    >>> cell_options({"instruments": 2, "focus": "midpoint"})
    (('instruments', 2),)
    >>> cell_options({"instruments": 1})
    ()

    Raises:
        ConfigurationError: An option not in :data:`~lapctl.task.ENV_OPTION_DEFAULTS`, a bad
            instrument count or focus, a focus other than ``"midpoint"`` with one
            instrument, a ``randomize`` or ``appearance_edges`` that is not a bool, or
            ``appearance_edges`` without ``randomize``.
    """
    given = dict(options or {})
    for name in given:
        choice(name, tuple(ENV_OPTION_DEFAULTS), "env option")
    merged = {**ENV_OPTION_DEFAULTS, **given}
    check_instruments(merged["instruments"], merged["focus"])  # the env's own rule
    merged["arm"], merged["scope_angle_deg"] = check_hardware(
        merged["arm"], merged["scope_angle_deg"]
    )
    for flag in ("randomize", "appearance_edges"):
        if not isinstance(merged[flag], bool):
            raise ConfigurationError(f"{flag} must be true or false, got {merged[flag]!r}")
    if merged["appearance_edges"] and not merged["randomize"]:
        raise ConfigurationError(
            "appearance_edges draws the randomisation at its ranges' ends: it needs randomize"
        )
    return tuple(sorted((k, v) for k, v in merged.items() if v != ENV_OPTION_DEFAULTS[k]))


@dataclass(frozen=True)
class Cell:
    """One benchmark cell. ``trajectory`` is ``"-"`` for the recovery task.

    ``options`` are further env keyword arguments (:func:`cell_options`: those
    that differ from :data:`~lapctl.task.ENV_OPTION_DEFAULTS`, sorted), e.g.
    ``(("instruments", 2),)`` for the two-instrument task.
    """

    controller: str
    task: str
    scenario: str
    trajectory: str = "-"
    options: tuple[tuple[str, Any], ...] = ()

    @property
    def _suffix(self) -> str:
        return "".join(f"/{k}={v}" for k, v in self.options)

    @property
    def key(self) -> str:
        """A stable text key, e.g. ``ibvs/track/B/line`` or ``ibvs/track/B/line/instruments=2``."""
        return f"{self.controller}/{self.task}/{self.scenario}/{self.trajectory}{self._suffix}"

    @property
    def env_key(self) -> str:
        """The key of the episodes (without the controller): every controller sees the same starts."""
        return f"{self.task}/{self.scenario}/{self.trajectory}{self._suffix}"

    @property
    def env_options(self) -> dict[str, Any]:
        """The env keyword arguments of :attr:`options`, e.g. ``{"instruments": 2}``."""
        return dict(self.options)

    def option(self, name: str) -> Any:
        """The value of env option ``name`` (its default unless the cell sets it).

        >>> Cell("ibvs", "recover", "A", options=(("instruments", 2),)).option("instruments")
        2
        """
        return dict(self.options).get(name, ENV_OPTION_DEFAULTS[name])


def make_cells(
    controllers: list[str],
    tasks: list[str],
    scenarios: list[str],
    trajectories: list[str],
    options: Mapping[str, Any] | None = None,
) -> list[Cell]:
    """All combinations, with validated names (recovery has no trajectory).

    ``options`` are env options every cell carries (:func:`cell_options`); with
    ``instruments=2`` the trajectories are those of :data:`lapctl.task.PAIR_TRAJECTORIES`;
    ``randomize=True`` (scenario D's appearance randomisation) runs only scenario D.
    """
    stored = cell_options(options)
    if dict(stored).get("randomize", False):
        others = [s for s in scenarios if s != "D"]
        if others:
            raise ConfigurationError(
                "randomize is scenario D's appearance randomisation; scenario "
                f"{', '.join(dict.fromkeys(others))} has none: run those cells without it"
            )
    allowed = PAIR_TRAJECTORIES if dict(stored).get("instruments", 1) == 2 else TRAJECTORIES
    for t in tasks:
        choice(t, TASKS, "task")
    for s in scenarios:
        choice(s, SCENARIOS, "scenario")
    for tr in trajectories:
        choice(tr, allowed, "trajectory")
    for what, items in (
        ("controllers", controllers),
        ("tasks", tasks),
        ("scenarios", scenarios),
        ("trajectories", trajectories),
    ):
        check_unique(items, what)  # (after the names: unhashable ones are refused above)
    if not controllers or not tasks or not scenarios:
        raise ConfigurationError("need at least one controller, task and scenario")
    cells = []
    for c in controllers:
        for t in tasks:
            for s in scenarios:
                if t == "recover":
                    cells.append(Cell(c, t, s, options=stored))
                else:
                    if not trajectories:
                        raise ConfigurationError("the track task needs at least one trajectory")
                    cells.extend(Cell(c, t, s, tr, stored) for tr in trajectories)
    return cells


def episode_seeds(seed: int, cell: Cell, n: int) -> list[int]:
    """Seeds of a cell's ``n`` episodes, derived from one ``seed``.

    They depend on the task, scenario, trajectory and env options (:attr:`Cell.env_key`)
    but not on the controller, so every controller faces the same start states; and not on
    which other cells run, nor on the back-end.

    >>> episode_seeds(0, Cell("a", "recover", "A"), 3) == episode_seeds(0, Cell("b", "recover", "A"), 3)
    True
    """
    root = cast(int, check_seed(seed, "the seed", allow_none=False))  # never None here
    ss = np.random.SeedSequence([root, zlib.crc32(cell.env_key.encode())])
    return [int(s) for s in ss.generate_state(n, dtype=np.uint32)]
