"""Run benchmark cells: batches of episodes on a local process pool or on Ray.

A batch is (cell, a slice of its episode seeds). Each batch builds its own env
and controller, so batches are independent and the same seed gives the same
results whatever the back-end, the number of workers or the batch size.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from lapctl.errors import ConfigurationError
from lapctl.evaluation.cells import Cell, episode_seeds
from lapctl.evaluation.controllers import build_controller
from lapctl.evaluation.episode import EpisodeResult, run_episode
from lapctl.evaluation.ray_session import ray_session
from lapctl.task import make_env

__all__ = ["Batch", "make_batches", "run_batch", "run_cells", "BACKENDS"]

BACKENDS: tuple[str, ...] = ("local", "ray")


@dataclass(frozen=True)
class Batch:
    """Episodes ``seeds`` of ``cell`` (``index`` orders the results)."""

    index: int
    cell: Cell
    seeds: tuple[int, ...]
    dqn_model: str | None = None
    image_size: int = 128
    keep_trace_first: bool = False
    dqn_precision: str = "fp32"
    dqn_runtime: str = "torch"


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
    )
    env = make_env(cell.task, cell.scenario, action_mode, batch.image_size, cell.trajectory)
    try:
        results = [
            run_episode(env, policy, s, cell.task, keep_trace=batch.keep_trace_first and i == 0)
            for i, s in enumerate(batch.seeds)
        ]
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

    ``dqn_model`` is one model for every cell, or a mapping of scenarios to
    models (one fine-tuned per scenario); ``None`` is the shipped model.

    Raises:
        ConfigurationError: For a bad ``batch_size``, ``dqn_precision`` or
            ``dqn_runtime`` (``"torch"``, ``"onnxruntime"`` or ``"native"``; the
            last two float32 only),
            or a mapping without a model for the scenario of a DQN cell.
    """
    from lapctl.policies.dqn.export import check_runtime

    if batch_size < 1:
        raise ConfigurationError(f"batch_size must be >= 1, got {batch_size}")
    if dqn_precision not in ("fp32", "bf16"):
        raise ConfigurationError(f"dqn_precision must be 'fp32' or 'bf16', got {dqn_precision!r}")
    check_runtime(dqn_runtime, dqn_precision, "dqn_runtime")  # in the driver, not every worker
    batches: list[Batch] = []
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
            batches.append(
                Batch(
                    len(batches),
                    cell,
                    tuple(seeds[start : start + batch_size]),
                    model,
                    image_size,
                    start == 0,
                    dqn_precision,
                    dqn_runtime,
                )
            )
    return batches


def _die_with_parent() -> None:
    """Linux: end this worker when the process that started it dies (even by SIGKILL).

    Without it, a pool worker whose parent was killed waits for work forever.
    """
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - no prctl: best effort
        return
    if os.getppid() == 1:  # the parent died before prctl took effect
        os._exit(1)


def _init_worker() -> None:
    _die_with_parent()
    # one thread per worker process: the workers are the parallelism
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass


def run_cells(
    batches: Sequence[Batch],
    backend: str = "local",
    workers: int = 2,
    address: str | None = None,
    progress: Callable[[int], None] | None = None,
    on_batch: Callable[[int, list[EpisodeResult]], None] | None = None,
) -> list[list[EpisodeResult]]:
    """Run all batches; returns the results in batch order.

    Args:
        batches: From :func:`make_batches`.
        backend: ``"local"`` (process pool; ``workers=1`` runs in this process)
            or ``"ray"`` (Ray tasks; a local Ray unless ``address`` is given).
        workers: Processes of the local pool, or CPUs of a local Ray.
        address: Address of a running Ray cluster.
        progress: Called with the number of episodes each finished batch held.
        on_batch: Called with ``(batch.index, results)`` as each batch finishes
            (in the order they finish), e.g. to journal them
            (:class:`lapctl.evaluation.journal.RunJournal`).
    """
    if backend not in BACKENDS:
        raise ConfigurationError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")
    if workers < 1:
        raise ConfigurationError(f"workers must be >= 1, got {workers}")
    out: list[list[EpisodeResult] | None] = [None] * len(batches)

    def done(index: int, results: list[EpisodeResult]) -> None:
        out[index] = results
        if on_batch is not None:
            on_batch(index, results)
        if progress is not None:
            progress(len(results))

    if backend == "ray":
        _run_ray(batches, workers, address, done)
    elif workers == 1:
        for b in batches:
            done(*run_batch(b))
    else:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_init_worker
        ) as pool:
            futures = [pool.submit(run_batch, b) for b in batches]
            try:
                for fut in as_completed(futures):
                    done(*fut.result())
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
    return [r if r is not None else [] for r in out]


def _run_ray(
    batches: Sequence[Batch],
    workers: int,
    address: str | None,
    done: Callable[[int, list[EpisodeResult]], None],
) -> None:
    with ray_session(workers, address) as ray:
        remote = ray.remote(num_cpus=1)(_ray_batch)
        pending = [remote.remote(b) for b in batches]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            done(*ray.get(ready[0]))


def _ray_batch(batch: Batch) -> tuple[int, list[EpisodeResult]]:
    _init_worker()
    return run_batch(batch)
