"""Run independent work items on a local process pool or on Ray: the one home of both back-ends.

``"local"``: a ``spawn`` pool of one-thread workers that end with their parent
(``workers=1`` runs in this process); ``"ray"``: one Ray task per item, on a
local Ray or the cluster at ``address`` (docs: "Scaling out with Ray"). A
:class:`~lapctl.errors.LapctlError` in a worker reaches the caller as itself.
This module imports neither torch nor ray.

>>> run_tasks(abs, [-2, 3, -1])
[2, 3, 1]
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing as mp
import os
import socket
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from lapctl._validation import check_int
from lapctl.errors import ConfigurationError, LapctlError, MissingDependencyError

__all__ = ["BACKENDS", "DEFAULT_CONNECT_TIMEOUT_S", "WorkerLostError", "probe_cluster", "run_tasks"]

BACKENDS: tuple[str, ...] = ("local", "ray")

#: Seconds to reach a running Ray cluster (``address``) before giving up.
DEFAULT_CONNECT_TIMEOUT_S = 30.0

T = TypeVar("T")
R = TypeVar("R")

# the worker side of the local pool: indices of the items running, one slot per item
_started: Any = None


class WorkerLostError(LapctlError):
    """A worker died without raising (killed by a signal); ``indices``: the items lost."""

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
    connect_timeout: float = DEFAULT_CONNECT_TIMEOUT_S,
) -> list[R]:
    """``[fn(item) for item in items]``, run on ``backend``.

    Args:
        fn: A picklable top-level function of one item.
        items: Picklable work items.
        backend: ``"local"`` (process pool) or ``"ray"``.
        workers: Local processes (1: in this process), or a local Ray's CPUs.
        address: Address of a running Ray cluster (Ray only).
        on_result: Called here with ``(index, result)`` as each item finishes.
        connect_timeout: Seconds (> 0) that bound reaching the cluster at ``address``.

    Raises:
        ConfigurationError: Bad arguments, or a cluster that cannot be reached.
        WorkerLostError: A worker died without an exception (naming the items).
        LapctlError: Whatever ``fn`` raised in a worker.
    """
    if backend not in BACKENDS:
        raise ConfigurationError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")
    workers = check_int(workers, "workers", 1)
    if address is not None and backend != "ray":
        raise ConfigurationError("address names a Ray cluster; it needs backend='ray'")
    if (
        isinstance(connect_timeout, bool)
        or not isinstance(connect_timeout, (int, float))
        or not math.isfinite(connect_timeout)
        or connect_timeout <= 0
    ):
        raise ConfigurationError(
            f"connect_timeout must be a finite number of seconds > 0, got {connect_timeout!r}"
        )
    out: list[Any] = [None] * len(items)

    def done(index: int, result: R) -> None:
        out[index] = result
        if on_result is not None:
            on_result(index, result)

    if backend == "ray":
        _run_ray(fn, items, workers, address, float(connect_timeout), done)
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
                broken = False
                for fut in sorted(finished, key=futures.__getitem__):
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        broken = True  # the results that did come are reported first
                        continue
                    done(futures[fut], result)
                if broken:
                    running = [i for i in range(len(items)) if started[i]]
                    raise _lost(running, "the process pool broke")
        except BaseException:
            for f in pending:
                f.cancel()
            raise


#: Ray's settings (``RAY_<name>`` variables) that bound its waits while it joins a
#: cluster: the GCS connection and its pubsub (each), the cluster's id. Ray's C++ core
#: reads them when ``ray`` is first imported; the number of attempts, at ``ray.init``.
_RAY_WAITS = ("RAY_gcs_rpc_server_connect_timeout_s", "RAY_py_gcs_connect_timeout_s")


@contextlib.contextmanager
def _bounded_ray_waits(timeout: float) -> Iterator[None]:
    """Within the block Ray joins a cluster in about ``timeout`` s (not 13 minutes).

    The caller's own ``RAY_*`` settings win; the environment is restored after.
    """
    settings = dict.fromkeys(_RAY_WAITS, str(max(1, int(timeout // 3))))
    settings["RAY_gcs_server_port_wait_time_s"] = "1"  # one attempt
    added = [name for name in settings if name not in os.environ]
    os.environ.update({name: settings[name] for name in added})
    try:
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)


def _unreachable(address: str, why: object) -> ConfigurationError:
    return ConfigurationError(
        f"cannot reach the Ray cluster at {address} ({why}); check the address (a head "
        "node's GCS port, 6379 unless it was changed) and that the cluster runs"
    )


def probe_cluster(address: str, timeout: float = DEFAULT_CONNECT_TIMEOUT_S) -> None:
    """Refuse within ``timeout`` s a ``host:port`` (or ``ray://``) where nothing accepts a connection.

    Other forms (``auto``, ``local``) are left to Ray.

    >>> probe_cluster("127.0.0.1:1", timeout=2)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    lapctl.errors.ConfigurationError: cannot reach the Ray cluster at 127.0.0.1:1 (connection refused); ...

    Raises:
        ConfigurationError: Naming the address, when no connection opens in time.
    """
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        return
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except TimeoutError:
        why = f"no answer within {timeout:g} s; a slow network needs a longer connect timeout"
        raise _unreachable(address, why) from None
    except OSError as exc:
        raise _unreachable(address, str(exc.strerror or exc).lower()) from None


def _not_sigterm_note(record: logging.LogRecord) -> bool:
    # lapctl's own SIGTERM handling stays (a stop that journals), as it should
    return not record.getMessage().startswith("SIGTERM handler is not set")


def _join_ray(ray: Any, address: str) -> None:
    """``ray.init(address=...)`` in a daemon thread (so that Ctrl-C stops it), or a clear error."""
    outcome: list[BaseException | None] = []

    def join() -> None:
        try:
            ray.init(address=address, log_to_driver=False)
            outcome.append(None)
        except BaseException as exc:  # handed to the waiting thread
            outcome.append(exc)

    log = logging.getLogger("ray._private.worker")
    log.addFilter(_not_sigterm_note)
    try:
        thread = threading.Thread(target=join, name="lapctl-ray-join", daemon=True)
        thread.start()
        while thread.is_alive():
            thread.join(0.1)  # Ctrl-C lands here (the attempt ends in the background)
    finally:
        log.removeFilter(_not_sigterm_note)
    exc = outcome[0] if outcome else None
    if isinstance(exc, (ConnectionError, ValueError)):  # (Ray's AuthenticationError is one)
        with contextlib.suppress(Exception):
            ray.shutdown()  # whatever half of a session the attempt left
        why = str(exc).strip() or type(exc).__name__
        raise ConfigurationError(f"cannot connect to the Ray cluster at {address}: {why}") from None
    if exc is not None:
        raise exc


def _run_ray(
    fn: Callable[[T], R],
    items: Sequence[T],
    workers: int,
    address: str | None,
    connect_timeout: float,
    done: Callable[[int, R], None],
) -> None:
    if address is not None:
        probe_cluster(address, connect_timeout)  # before Ray is imported: fast, and clear
    waits = _bounded_ray_waits(connect_timeout) if address else contextlib.nullcontext()
    with waits:  # (set before ray is imported, where they take effect)
        try:
            import ray
        except ImportError as exc:
            raise MissingDependencyError("ray", "ray") from exc
        started_here = not ray.is_initialized()  # a Ray the caller started is left running
        if started_here and address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        elif started_here and address is not None:
            _join_ray(ray, address)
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
