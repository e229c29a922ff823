"""Run independent work items on a local process pool or on Ray: the one home of both back-ends.

``"local"`` is a ``spawn`` process pool of ``workers`` processes, each with one
torch / OpenMP thread and ended when its parent dies (``workers=1`` runs the
items in this process); ``"ray"`` runs one Ray task per item (``num_cpus=1``,
no retries), in a local Ray of ``workers`` CPUs unless ``address`` names a
running cluster (Ray is the ``ray`` extra). A :class:`~lapctl.errors.LapctlError`
raised in a worker reaches the caller as itself; a worker killed by a signal raises :class:`WorkerLostError`. This
module imports neither torch nor ray (docs: "Scaling out with Ray").

>>> run_tasks(abs, [-2, 3, -1])
[2, 3, 1]
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from lapctl.errors import ConfigurationError, LapctlError, MissingDependencyError

__all__ = ["BACKENDS", "WorkerLostError", "run_tasks"]

BACKENDS: tuple[str, ...] = ("local", "ray")

T = TypeVar("T")
R = TypeVar("R")

# the worker side of the local pool: indices of the items running, one slot per item
_started: Any = None


class WorkerLostError(LapctlError):
    """A worker died without raising (killed by a signal); its items' results are lost.

    Attributes:
        indices: The indices (into the items) of the items that were lost.
    """

    def __init__(self, message: str, indices: Sequence[int] = ()) -> None:
        super().__init__(message)
        self.indices = tuple(indices)


def _die_with_parent() -> None:
    """Linux: end this worker when the process that started it dies (even by SIGKILL)."""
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


def _init_worker(started: Any = None) -> None:
    global _started
    _started = started
    _die_with_parent()
    # one thread per worker process: the workers are the parallelism
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass


def _call_local(fn: Callable[[T], R], index: int, item: T) -> R:
    """Run one item in a pool worker, marking it as running while it runs."""
    if _started is None:
        return fn(item)
    _started[index] = 1
    try:
        return fn(item)
    finally:
        _started[index] = 0


def _call_ray(fn: Callable[[T], R], item: T) -> R:
    _init_worker()
    return fn(item)


def _lost(indices: Sequence[int], how: str) -> WorkerLostError:
    which = ", ".join(str(i) for i in indices) or "unknown"
    return WorkerLostError(
        f"a worker process died without an error ({how}; killed by a signal, e.g. the "
        f"out-of-memory killer); the results of item(s) {which} are lost",
        indices,
    )


def run_tasks(
    fn: Callable[[T], R],
    items: Sequence[T],
    *,
    backend: str = "local",
    workers: int = 1,
    address: str | None = None,
    on_result: Callable[[int, R], None] | None = None,
) -> list[R]:
    """Run ``fn`` on every item; return the results in the order of ``items``.

    Args:
        fn: A picklable top-level function of one item.
        items: Picklable work items.
        backend: ``"local"`` (process pool) or ``"ray"``.
        workers: Local: worker processes (``1`` runs the items in this process,
            in order). Ray: CPUs of a local Ray when ``address`` is ``None``.
        address: Address of a running Ray cluster (Ray only).
        on_result: Called in this process with ``(index, result)`` as each item
            finishes, in the order they finish.

    Returns:
        ``[fn(item) for item in items]``.

    Raises:
        ConfigurationError: For an unknown ``backend``, ``workers < 1`` or an
            ``address`` without the Ray back-end.
        WorkerLostError: A worker died without an exception; the error names
            the items that were running.
        LapctlError: Whatever ``fn`` raised in a worker, as itself.
    """
    if backend not in BACKENDS:
        raise ConfigurationError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigurationError(f"workers must be an integer >= 1, got {workers!r}")
    if address is not None and backend != "ray":
        raise ConfigurationError("address names a Ray cluster; it needs backend='ray'")
    out: list[Any] = [None] * len(items)

    def done(index: int, result: R) -> None:
        out[index] = result
        if on_result is not None:
            on_result(index, result)

    if backend == "ray":
        _run_ray(fn, items, workers, address, done)
    elif workers == 1:
        for i, item in enumerate(items):
            done(i, fn(item))
    else:
        _run_pool(fn, items, workers, done)
    return out


def _run_pool(
    fn: Callable[[T], R], items: Sequence[T], workers: int, done: Callable[[int, R], None]
) -> None:
    ctx = mp.get_context("spawn")
    started = ctx.Array("b", len(items), lock=False)
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(started,)
    ) as pool:
        futures: dict[Future[R], int] = {
            pool.submit(_call_local, fn, i, item): i for i, item in enumerate(items)
        }
        pending = set(futures)
        try:
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in sorted(finished, key=futures.__getitem__):
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        running = [i for i in range(len(items)) if started[i]]
                        raise _lost(running, "the process pool broke") from None
                    done(futures[fut], result)
        except BaseException:
            for f in pending:
                f.cancel()
            raise


def _run_ray(
    fn: Callable[[T], R],
    items: Sequence[T],
    workers: int,
    address: str | None,
    done: Callable[[int, R], None],
) -> None:
    try:
        import ray
    except ImportError as exc:
        raise MissingDependencyError("ray", "ray") from exc
    started_here = not ray.is_initialized()  # a Ray the caller started is left running
    if started_here and address is None:
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    elif started_here:
        ray.init(address=address, log_to_driver=False)
    pending: list[Any] = []
    try:
        remote: Any = ray.remote(num_cpus=1, max_retries=0)(_call_ray)
        index_of = {remote.remote(fn, item): i for i, item in enumerate(items)}
        pending = list(index_of)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            ref = ready[0]
            try:
                result = ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                if isinstance(exc.cause, LapctlError):  # one clear line, not a traceback
                    raise exc.cause from None
                raise
            except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError):
                raise _lost([index_of[ref]], "a Ray worker crashed") from None
            done(index_of[ref], result)
    except BaseException:
        for ref in pending:
            with contextlib.suppress(Exception):  # best effort: the session ends anyway
                ray.cancel(ref, force=True)
        raise
    finally:
        if started_here:
            ray.shutdown()
