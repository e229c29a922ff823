"""Run benchmark cells: batches of episodes on a local process pool or on Ray.

A batch is (cell, a slice of its episode seeds). Each batch builds its own env
(with the cell's env options, e.g. ``instruments=2``) and controller, so
batches are independent and the same seed gives the same results whatever the
back-end, the number of workers or the batch size.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from lapctl.errors import ConfigurationError
from lapctl.evaluation.backends import DEFAULT_CONNECT_TIMEOUT_S, run_tasks
from lapctl.evaluation.cells import Cell, episode_seeds
from lapctl.evaluation.controllers import build_controller
from lapctl.evaluation.episode import EpisodeResult, run_episode
from lapctl.task import make_env

__all__ = ["Batch", "make_batches", "run_batch", "run_cells"]


@dataclass(frozen=True)
class Batch:
    """Episodes ``seeds`` of ``cell`` (``index`` orders the results).

    ``record`` names a bag folder for each of the first ``len(record)`` episodes,
    played through :func:`lapctl.runtime.recording.record_episode`.
    """

    index: int
    cell: Cell
    seeds: tuple[int, ...]
    dqn_model: str | None = None
    image_size: int = 128
    keep_trace_first: bool = False
    dqn_precision: str = "fp32"
    dqn_runtime: str = "torch"
    record: tuple[str, ...] = ()
    record_format: str = "raw"


def run_batch(batch: Batch) -> tuple[int, list[EpisodeResult]]:
    """Play the batch's episodes; returns ``(batch.index, results)``."""
    import lapctl  # noqa: F401  (registers the envs in a fresh worker)

    cell = batch.cell
    policy, action_mode = build_controller(
        cell.controller,
        cell.task,
        cell.scenario,
        dqn_model=batch.dqn_model,
        dqn_precision=batch.dqn_precision,
        dqn_runtime=batch.dqn_runtime,
        env_options=cell.env_options,
    )
    env = make_env(
        cell.task, cell.scenario, action_mode, batch.image_size, cell.trajectory, **cell.env_options
    )
    try:
        results = []
        for i, s in enumerate(batch.seeds):
            trace = batch.keep_trace_first and i == 0
            if i < len(batch.record):
                from lapctl.runtime.recording import record_episode

                recorded = record_episode(
                    env, policy, s, cell.task, batch.record[i],
                    image_format=batch.record_format,  # type: ignore[arg-type]
                    overwrite=True, keep_trace=trace,
                )  # fmt: skip
                results.append(recorded.result)
            else:
                results.append(run_episode(env, policy, s, cell.task, keep_trace=trace))
    finally:
        env.close()
    return batch.index, results


def make_batches(
    cells: Sequence[Cell],
    episodes_of: Callable[[Cell], int],
    seed: int,
    batch_size: int,
    dqn_model: str | Path | Mapping[str, str | Path] | None,
    image_size: int,
    dqn_precision: str = "fp32",
    dqn_runtime: str = "torch",
) -> list[Batch]:
    """Split every cell's episodes into batches of at most ``batch_size``.

    ``dqn_model`` is one model, or one per scenario; ``None`` is the shipped model.

    Raises:
        ConfigurationError: A bad ``batch_size``, ``dqn_precision`` or
            ``dqn_runtime``, or no model for a DQN cell's scenario.
    """
    from lapctl.policies.dqn.config import PRECISIONS
    from lapctl.policies.dqn.export import check_runtime

    if batch_size < 1:
        raise ConfigurationError(f"batch_size must be >= 1, got {batch_size}")
    if dqn_precision not in PRECISIONS:
        allowed = " or ".join(map(repr, PRECISIONS))
        raise ConfigurationError(f"dqn_precision must be {allowed}, got {dqn_precision!r}")
    check_runtime(dqn_runtime, dqn_precision, "dqn_runtime")  # in the driver, not every worker
    batches: list[Batch] = []
    settings = (dqn_precision, dqn_runtime)
    for cell in cells:
        if isinstance(dqn_model, Mapping):
            if cell.controller == "dqn" and cell.scenario not in dqn_model:
                raise ConfigurationError(
                    f"no DQN model for scenario {cell.scenario} (models given for "
                    f"{', '.join(sorted(dqn_model))})"
                )
            chosen = dqn_model.get(cell.scenario)
        else:
            chosen = dqn_model
        model = None if chosen is None else str(chosen)
        seeds = episode_seeds(seed, cell, episodes_of(cell))
        for start in range(0, len(seeds), batch_size):
            chunk = tuple(seeds[start : start + batch_size])
            batches.append(
                Batch(len(batches), cell, chunk, model, image_size, start == 0, *settings)
            )
    return batches


def run_cells(
    batches: Sequence[Batch],
    backend: str = "local",
    workers: int = 2,
    address: str | None = None,
    progress: Callable[[int], None] | None = None,
    on_batch: Callable[[int, list[EpisodeResult]], None] | None = None,
    connect_timeout: float = DEFAULT_CONNECT_TIMEOUT_S,
) -> list[list[EpisodeResult]]:
    """Run all batches on :func:`~lapctl.evaluation.backends.run_tasks`; results in batch order.

    ``progress`` is called with each finished batch's episode count, and
    ``on_batch`` with ``(batch.index, results)`` (to journal them).

    Raises:
        WorkerLostError: A worker was killed; ``indices`` are positions in ``batches``.
    """

    def done(index: int, result: tuple[int, list[EpisodeResult]]) -> None:
        if on_batch is not None:
            on_batch(*result)
        if progress is not None:
            progress(len(result[1]))

    # run_batch is looked up here, at call time, so that a test can replace it
    played = run_tasks(
        run_batch,
        batches,
        backend=backend,
        workers=workers,
        address=address,
        on_result=done,
        connect_timeout=connect_timeout,
    )
    return [results for _, results in played]
