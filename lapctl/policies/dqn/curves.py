"""A run's ``log.csv`` read back, and the training curves of the paper's Fig. 8 over seeds.

:func:`read_log_rows` is the one reader of a training log that checks it: the
trainer's resume and :func:`load_training_log` use it.
"""

from __future__ import annotations

import csv
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lapctl._files import atomic_write_file
from lapctl._validation import check_int
from lapctl.errors import ConfigurationError, LapctlError, LapctlWarning

__all__ = ["TrainingLog", "load_training_log", "read_log_rows", "windowed", "plot_training_curves"]

#: The one text column of a training log; every other holds a number (or is empty).
_TEXT_COLUMNS = frozenset({"scenario"})


@dataclass(frozen=True)
class TrainingLog:
    """Per-episode columns of one run's ``log.csv``: numbers (from 1), returns, successes (0/1)."""

    episodes: np.ndarray
    returns: np.ndarray
    successes: np.ndarray


def _header_problem(fields: list[str]) -> str | None:
    if "episode" not in fields or "" in fields or len(set(fields)) != len(fields):
        return "not the header of a training log (the column names, episode among them)"
    return None


def _row_problem(header: list[str], fields: list[str], expected: int) -> str | None:
    if len(fields) != len(header):
        return f"{len(fields)} fields where the header names {len(header)}"
    row = dict(zip(header, fields, strict=True))
    try:
        episode = int(row["episode"])
    except ValueError:
        return f"the episode {row['episode']!r} is not a whole number"
    if episode != expected:
        return f"episode {episode} where episode {expected} comes next"
    for column, value in row.items():
        if column in _TEXT_COLUMNS or column == "episode" or value == "":
            continue
        try:
            float(value)
        except ValueError:
            return f"{column} {value!r} is not a number"
    return None


def read_log_rows(
    path: str | os.PathLike[str], error: type[LapctlError] = ConfigurationError
) -> list[dict[str, str]]:
    """The rows of a run's ``log.csv`` (strings by column), checked.

    A torn or garbage last line (a run cut off while writing it) is dropped with
    a :class:`~lapctl.errors.LapctlWarning`. Every line before it must be whole:
    the header, then episodes 1, 2, 3, ..., numbers in every column but ``scenario``.

    Raises:
        error: A file that cannot be read, or a damaged line before the last.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise error(f"cannot read the training log {p}: {exc.strerror or exc}") from exc
    lines = data.split(b"\n")
    torn = lines[-1] != b""  # no newline after the last line: cut off while written
    if not torn:
        lines.pop()
    header: list[str] | None = None
    rows: list[dict[str, str]] = []
    for n, raw in enumerate(lines, 1):
        problem: str | None = None
        fields: list[str] = []
        try:
            fields = next(csv.reader([raw.decode("utf-8")]), [])
        except (UnicodeDecodeError, csv.Error) as exc:
            problem = f"not a line of text ({exc})"
        if problem is None:
            problem = (
                _header_problem(fields)
                if header is None
                else _row_problem(header, fields, len(rows) + 1)
            )
        if n == len(lines) and (torn or problem is not None):
            why = "no newline: the run stopped while writing it" if torn else problem
            warnings.warn(
                f"{p}, line {n}: the last line is torn or garbage ({why}); it is dropped",
                LapctlWarning,
                stacklevel=2,
            )
            break
        if problem is not None:
            raise error(
                f"{p}, line {n}: {problem}; the log is damaged before its last line (only a "
                "torn last line is dropped): repair or remove that line"
            )
        if header is None:
            header = fields
        else:
            rows.append(dict(zip(header, fields, strict=True)))
    return rows


def load_training_log(path: str | os.PathLike[str]) -> TrainingLog:
    """Read a run's ``log.csv`` (or the run folder holding it) with :func:`read_log_rows`."""
    p = Path(path)
    if p.is_dir():
        p = p / "log.csv"
    if not p.is_file():
        raise ConfigurationError(f"no training log at {p}")
    rows = read_log_rows(p)
    try:
        episodes = np.array([int(r["episode"]) for r in rows], dtype=np.int64)
        returns = np.array([float(r["return"]) for r in rows], dtype=np.float64)
        successes = np.array([float(r["success"]) for r in rows], dtype=np.float64)
    except (KeyError, ValueError) as exc:
        raise ConfigurationError(f"{p} is not a lapctl training log: {exc}") from exc
    return TrainingLog(episodes, returns, successes)


def windowed(values: np.ndarray, window: int = 100) -> np.ndarray:
    """Means over consecutive, non-overlapping windows (a shorter last one is dropped).

    >>> windowed(np.arange(10.0), window=5).tolist()
    [2.0, 7.0]
    """
    window = check_int(window, "window", 1)
    n = len(values) // window
    return np.asarray(values[: n * window], dtype=np.float64).reshape(n, window).mean(axis=1)


def plot_training_curves(
    runs: Sequence[str | os.PathLike[str]] | Mapping[str, Sequence[str | os.PathLike[str]]],
    out_path: str | os.PathLike[str],
    window: int = 100,
    title: str | None = None,
) -> Path:
    """Plot Fig. 8 (success and mean return per ``window`` episodes) to ``out_path``.

    ``runs`` are ``log.csv`` files or run folders, one per seed, or a mapping of
    labels to such lists (one colour each).

    Raises:
        ConfigurationError: A label without runs, runs shorter than a window, or
            a suffix matplotlib cannot write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    out = Path(out_path)
    fmt = out.suffix.lstrip(".").lower()
    formats = sorted(set(FigureCanvasAgg.get_supported_filetypes()) - {"pgf"})  # pgf needs LaTeX
    if fmt not in formats:
        raise ConfigurationError(
            f"cannot write a plot to {out}: the name must end in one of "
            + ", ".join(f".{k}" for k in formats)
        )

    groups = dict(runs) if isinstance(runs, Mapping) else {"": list(runs)}
    if not groups:
        raise ConfigurationError("plot_training_curves needs at least one run")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
    try:
        for i, (name, members) in enumerate(groups.items()):
            logs = [load_training_log(r) for r in members]
            if not logs:
                raise ConfigurationError(
                    f"plot_training_curves needs at least one run{f' for {name!r}' if name else ''}"
                )
            succ = [windowed(lg.successes, window) for lg in logs]
            rets = [windowed(lg.returns, window) for lg in logs]
            n = min(len(s) for s in succ)
            if n == 0:
                raise ConfigurationError(f"every run needs at least {window} episodes to plot")
            x = (np.arange(n) + 1) * window
            color = f"C{i}"
            prefix = f"{name}: " if name else ""
            for ax, series in ((axes[0], succ), (axes[1], rets)):
                data = np.stack([s[:n] for s in series])
                mean, std = data.mean(axis=0), data.std(axis=0)
                ax.plot(x, mean, color=color, label=f"{prefix}mean of {len(logs)} run(s)")
                if len(logs) > 1:
                    ax.fill_between(
                        x,
                        data.min(axis=0),
                        data.max(axis=0),
                        color=color,
                        alpha=0.12,
                        label=f"{prefix}min–max",
                    )
                    ax.fill_between(
                        x, mean - std, mean + std, color=color, alpha=0.3, label=f"{prefix}± 1 s.d."
                    )
        for ax, label in (
            (axes[0], f"success rate per {window} episodes"),
            (axes[1], f"mean return per {window} episodes"),
        ):
            ax.set_xlabel("episode")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            ax.legend(loc="lower right", fontsize="small" if len(groups) > 1 else None)
        axes[0].set_ylim(-0.02, 1.02)
        if title:
            fig.suptitle(title)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_file(out, lambda fh: fig.savefig(fh, format=fmt, dpi=120))
    finally:
        plt.close(fig)
    return out
