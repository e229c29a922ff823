"""The paper's tables as benchmark suites (``lapctl bench --suite scenarios|table2``).

A suite's columns are :class:`Entry` objects (DQN checkpoints side by side as
``dqn-<name>``); it adds ``suite.json`` and ``suite.md`` to the bench records.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lapctl.evaluation.cells import TRAJECTORIES, Cell
from lapctl.evaluation.episode import EpisodeResult
from lapctl.evaluation.report import format_figure
from lapctl.evaluation.summary import CellResult, summarise

__all__ = ["Suite", "SUITES", "Entry", "suite_results", "suite_table", "suite_markdown"]


@dataclass(frozen=True)
class Suite:
    """One of the paper's tables: its name in the records, its task and trajectories."""

    name: str
    task: str
    trajectories: tuple[str, ...]


#: The suites by their ``--suite`` name.
SUITES: dict[str, Suite] = {
    "scenarios": Suite("suite_scenarios", "recover", ()),
    "table2": Suite("suite_table2", "track", TRAJECTORIES),
}


@dataclass(frozen=True)
class Entry:
    """A column: its label, the controller it builds, its model(s) (``None``: the shipped one)."""

    label: str
    controller: str
    dqn_model: str | dict[str, str] | None = None


#: The per-cell figures of :class:`~lapctl.evaluation.summary.CellResult` that suite rows leave out.
_NOT_IN_ROWS = frozenset(
    "min_clearance_tissue_m image_size sample_trace_xy episode_success episode_center_error_px".split()
)


def suite_results(
    cells: Sequence[tuple[str, Cell]],
    results: Mapping[tuple[str, Cell], Sequence[EpisodeResult]],
    image_size: int,
) -> tuple[list[CellResult], list[dict[str, Any]]]:
    """Summaries (labelled) and the rows of ``suite.json``, one per ``(label, cell)``.

    A row is the summary's figures less the per-episode lists, with the median
    steps to success after ``ci95``.
    """
    summaries, rows = [], []
    for label, cell in cells:
        played = list(results[(label, cell)])
        s = dataclasses.replace(summarise(cell, played, image_size), controller=label)
        summaries.append(s)
        steps_ok = [r.steps for r in played if r.success]
        row: dict[str, Any] = {}
        for k, v in s.to_dict().items():
            if k not in _NOT_IN_ROWS:
                row[k] = v
            if k == "ci95":
                row["median_steps_to_success"] = float(np.median(steps_ok)) if steps_ok else None
        rows.append(row)
    return summaries, rows


def suite_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """Markdown table of the suite rows, with the comparisons the paper did not make."""
    recover = all(r["task"] == "recover" for r in rows)
    head = (
        "| controller | scen. | traj. | n | success | 95 % CI "
        + ("| steps to success (median) " if recover else "")
        + "| centre err px | size err | in tol. | camera moves | joint travel rad "
        "| joint travel m | ctrl ms/step |\n"
        "|---|---|---|---:|---:|---|" + ("---:|" if recover else "") + "---:|" * 7 + "\n"
    )
    lines = [
        f"| {r['controller']} | {r['scenario']} | {r['trajectory']} | {r['episodes']} "
        f"| {100 * r['success_rate']:.2f} % | [{100 * r['ci95'][0]:.2f}, {100 * r['ci95'][1]:.2f}] "
        + (f"| {format_figure(r['median_steps_to_success'], '.0f')} " if recover else "")
        + f"| {format_figure(r['center_error_px'], '.2f')} "
        f"| {format_figure(r['size_error'], '.3f')} | {100 * r['time_in_tolerance']:.0f} % "
        f"| {r['camera_moves']:.1f} | {r['joint_travel_rad']:.3f} | {r['joint_travel_m']:.4f} "
        f"| {r['step_ms']:.3f} |"
        for r in rows
    ]
    return head + "\n".join(lines) + "\n"


def suite_markdown(name: str, meta: Mapping[str, Any], table: str) -> str:
    """The recorded Markdown page: command, commit, machine(s), then the table.

    >>> m = {"platform": "Linux", "cpu_model": "CPU", "cpu_count": 2, "python": "3.11"}
    >>> meta = {"command": "lapctl bench --suite table2", "commit": "abc", "machine": m,
    ...         "backend": "local", "workers": 2, "wall_s": 1.0}
    >>> print(suite_markdown("suite_table2", meta, "TABLE"))
    # suite_table2
    <BLANKLINE>
    Command: `lapctl bench --suite table2`
    <BLANKLINE>
    Commit: `abc`; machine: Linux, CPU, 2 CPUs, Python 3.11; local back-end, 2 workers, wall time 1.0 s.
    <BLANKLINE>
    TABLE
    """
    if meta.get("machines"):
        where = (
            "machines: "
            + "; ".join(_machine_text(m) if m else "not recorded" for m in meta["machines"])
            + " (each once, in the order of the starts; see `segments` in meta.json)"
        )
    else:
        where = f"machine: {_machine_text(meta['machine'])}"
    return (
        f"# {name}\n\n"
        f"Command: `{meta['command']}`\n\n"
        + (
            f"Commits: {', '.join(f'`{c}`' for c in meta['commits'])} (the run was resumed at "
            "another commit; see `segments` in meta.json); "
            if meta.get("commits")
            else f"Commit: `{meta['commit']}`; "
        )
        + f"{where}; {meta['backend']} back-end, "
        f"{meta['workers']} worker{'s' * (meta['workers'] != 1)}, wall time {meta['wall_s']:.1f} s.\n\n"
        f"{table}"
    )


def _machine_text(m: Mapping[str, Any]) -> str:
    return (
        f"{m.get('platform')}, {m.get('cpu_model') or m.get('processor')}, "
        f"{m.get('cpu_count')} CPUs, Python {m.get('python')}"
    )
