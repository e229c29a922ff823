"""Write benchmark results: JSON, CSV, Markdown and plots, each file atomically."""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lapctl._files import atomic_write_file, atomic_write_text
from lapctl.errors import ConfigurationError
from lapctl.evaluation.summary import CellResult
from lapctl.task import ENV_OPTION_DEFAULTS

__all__ = [
    "write_results",
    "markdown_table",
    "results_json",
    "check_out_dir",
    "format_figure",
    "CSV_FIELDS",
]
# atomic_write_text (lapctl._files) stays importable from here for the benchmark scripts

#: Columns of ``results.csv``, in order.
CSV_FIELDS: tuple[str, ...] = (
    "controller", "task", "scenario", "trajectory", "episodes", "successes", "success_rate",
    "ci95_low", "ci95_high", "mean_steps", "center_error_px", "size_error", "time_in_tolerance",
    "camera_moves", "joint_travel_rad", "joint_travel_m", "max_rcm_error_m", "limit_violations",
    "min_clearance_tissue_m", "step_ms", "env_step_ms", "image_size", "camera_moves_per_min",
    "camera_path_m", "time_in_view", "mean_rcm_error_m", "max_horizon_error_deg",
    "min_clearance_arm_tissue_m", "min_clearance_self_m",
)  # fmt: skip


def check_out_dir(out: str | os.PathLike[str], name: str = "the folder") -> Path:
    """Create the output folder ``out`` if needed and check it is writable.

    Raises:
        ConfigurationError: When it cannot be made or written to (the message
            calls it ``name``, e.g. the flag that gave it).
    """
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, prefix=".lapctl-probe-", delete=True)
        probe.close()
    except OSError as exc:
        raise ConfigurationError(
            f"cannot write to {name} {str(path)!r}: {exc.strerror or exc}"
        ) from exc
    return path


def results_json(cells: Sequence[dict[str, Any]]) -> str:
    """The text of ``results.json``: a JSON list with one cell per line.

    A cell's per-episode lists make it long; one line each keeps the file
    small and a diff of two records readable cell by cell.

    >>> print(results_json([{"a": 1, "b": [1, 2]}, {"a": 2, "b": []}]), end="")
    [
    {"a":1,"b":[1,2]},
    {"a":2,"b":[]}
    ]
    """
    return "[\n" + ",\n".join(json.dumps(c, separators=(",", ":")) for c in cells) + "\n]\n"


def format_figure(v: float | None, spec: str) -> str:
    """A table's figure: ``v`` formatted by ``spec``, or – when it is missing (None or NaN).

    >>> format_figure(1.234, ".1f"), format_figure(None, ".1f"), format_figure(float("nan"), ".1f")
    ('1.2', '–', '–')
    """
    return "–" if v is None or v != v else format(v, spec)


def markdown_table(cells: Sequence[CellResult], spread: bool = False) -> str:
    """The comparison table (one row per cell).

    ``in view``: the share of steps with both instruments in view (– with one); ``moves/min``:
    the steps in which the camera moved, per minute of simulated time; ``horizon
    max °``: the largest horizon error (:mod:`lapctl.kinematics.horizon`). ``spread``:
    the size column is the pair's ``spread err`` (``size_error`` on the pair's
    features, :func:`lapctl.task.pair_features`: two instruments, focus on their
    midpoint). A controller that reads ground truth
    (:data:`~lapctl.evaluation.controllers.PRIVILEGED_CONTROLLERS`) is marked
    ``(privileged)``. A cell on another arm or scope than the default names them
    beside its scenario (``A, lbr-iiwa 30°``).
    """
    from lapctl.evaluation.controllers import PRIVILEGED_CONTROLLERS

    def name(c: CellResult) -> str:
        marked = c.controller in PRIVILEGED_CONTROLLERS
        return f"{c.controller} (privileged)" if marked else c.controller

    size = "spread err" if spread else "size err"
    head = (
        "| controller | task | scen. | traj. | n | success | 95 % CI | steps | centre err px "
        f"| {size} | in tol. | in view | moves/min | RCM max m | horizon max ° | ctrl ms |\n"
        "|---|---|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )

    def scenario(c: CellResult) -> str:  # with the arm, scope and look, where not the default
        text = c.scenario
        if "arm" in c.env_options or "scope_angle_deg" in c.env_options:
            o = {**ENV_OPTION_DEFAULTS, **c.env_options}
            text += f", {o['arm']} {o['scope_angle_deg']}°"
        if c.env_options.get("appearance_edges"):
            return text + ", randomised at the ranges' edges"
        return text + (", randomised" if c.env_options.get("randomize") else "")

    rows = []
    for c in cells:
        rows.append(
            f"| {name(c)} | {c.task} | {scenario(c)} | {c.trajectory} | {c.episodes} "
            f"| {100 * c.success_rate:.1f} % | [{100 * c.ci95[0]:.1f}, {100 * c.ci95[1]:.1f}] "
            f"| {c.mean_steps:.1f} | {format_figure(c.center_error_px, '.2f')} "
            f"| {format_figure(c.size_error, '.3f')} "
            f"| {100 * c.time_in_tolerance:.0f} % | {format_figure(100 * c.time_in_view, '.0f')}"
            f"{'' if c.time_in_view != c.time_in_view else ' %'} "
            f"| {format_figure(c.camera_moves_per_min, '.0f')} | {c.max_rcm_error_m:.1e} "
            f"| {format_figure(c.max_horizon_error_deg, '.1f')} | {c.step_ms:.3f} |"
        )
    return head + "\n".join(rows) + "\n"


def _csv_text(cells: Sequence[CellResult]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(CSV_FIELDS))
    w.writeheader()
    for c in cells:
        d = c.to_dict()
        d["ci95_low"], d["ci95_high"] = c.ci95
        w.writerow({k: d[k] for k in CSV_FIELDS})
    return buf.getvalue()


def _plots(cells: Sequence[CellResult], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    # 1. success rate with Wilson intervals: controllers x (task, scenario, trajectory)
    controllers = sorted({c.controller for c in cells})
    colours = {name: plt.get_cmap("tab10")(i) for i, name in enumerate(controllers)}
    columns = sorted(
        {(c.task, c.scenario, c.trajectory) for c in cells}, key=lambda k: (k[0] != "recover", k)
    )
    grid = np.full((len(controllers), len(columns)), np.nan)
    text = [["" for _ in columns] for _ in controllers]
    for c in cells:
        i, j = controllers.index(c.controller), columns.index((c.task, c.scenario, c.trajectory))
        grid[i, j] = 100 * c.success_rate
        text[i][j] = f"{100 * c.success_rate:.0f}\n[{100 * c.ci95[0]:.0f},{100 * c.ci95[1]:.0f}]"
    fig, ax = plt.subplots(figsize=(max(6, 0.8 * len(columns) + 2), 0.6 * len(controllers) + 1.8))
    im = ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=100, aspect="auto")
    for i in range(len(controllers)):
        for j in range(len(columns)):
            ax.text(j, i, text[i][j], ha="center", va="center", fontsize=6)
    ax.set_yticks(range(len(controllers)), controllers, fontsize=8)
    ax.set_xticks(
        range(len(columns)),
        [f"{t}\n{s}{'' if tr == '-' else ' ' + tr}" for t, s, tr in columns],
        fontsize=7,
        rotation=45,
        ha="right",
    )
    fig.colorbar(im, ax=ax, label="success (%)")
    ax.set_title("success per cell, with 95 % Wilson interval", fontsize=9)
    fig.tight_layout()
    _save(fig, out / "success.png")
    plt.close(fig)
    # 2. distributions of the centring error per controller and task
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, task in zip(axes, ("recover", "track"), strict=True):
        data, names = [], []
        for name in controllers:
            vals = [v for c in cells if c.controller == name and c.task == task
                    for v in c.episode_center_error_px if v == v and v != float("inf")]  # fmt: skip
            if vals:
                data.append(vals)
                names.append(name)
        if data:
            ax.boxplot(data, showfliers=False)
            ax.set_xticks(range(1, len(names) + 1), names, rotation=30, fontsize=8)
        ax.set_title(f"{task}: {'final' if task == 'recover' else 'mean'} centring error")
        ax.set_ylabel("px")
    fig.tight_layout()
    _save(fig, out / "errors.png")
    plt.close(fig)
    # 3. sample trajectories in the image plane (tracking cells)
    track = [c for c in cells if c.task == "track" and c.sample_trace_xy]
    if track:
        fig, ax = plt.subplots(figsize=(5, 5))
        for c in track:
            xy = np.array(c.sample_trace_xy)
            ax.plot(xy[:, 0], xy[:, 1], lw=0.8, color=colours[c.controller], alpha=0.7)
        for name in controllers:
            ax.plot([], [], color=colours[name], label=name)
        ax.add_patch(plt.Rectangle((-0.1, -0.1), 0.2, 0.2, fill=False, ls="--", color="k"))
        ax.set_xlim(-1, 1)
        ax.set_ylim(1, -1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (normalised)")
        ax.set_ylabel("y (normalised)")
        ax.set_title("marker in the image, first episode per tracking cell")
        ax.legend(fontsize=7)
        fig.tight_layout()
        _save(fig, out / "trajectories.png")
        plt.close(fig)


def _save(fig: Any, path: Path) -> Path:
    return atomic_write_file(path, lambda fh: fig.savefig(fh, format="png", dpi=120))


def write_results(
    cells: Sequence[CellResult], out: Path, meta: dict[str, Any], plots: bool = True
) -> None:
    """Write ``results.json`` (a list of cells), ``results.csv``, ``results.md``, ``meta.json`` and plots.

    With ``meta["instruments"] == 2`` and ``meta["focus"] == "midpoint"`` the size column
    of ``results.md`` is the pair's spread error (:func:`markdown_table`).
    """
    out = check_out_dir(out)
    atomic_write_text(out / "results.csv", _csv_text(cells))
    pair = meta.get("instruments") == 2 and meta.get("focus") == "midpoint"
    table = markdown_table(cells, spread=pair)
    md = f"# lapctl bench\n\nCommand: `{meta.get('command', '')}`\n\n" + table
    atomic_write_text(out / "results.md", md)
    atomic_write_text(out / "meta.json", json.dumps(meta, indent=2) + "\n")
    if plots:
        _plots(cells, out)
    # results.json last: its presence means the run completed
    atomic_write_text(out / "results.json", results_json([c.to_dict() for c in cells]))
