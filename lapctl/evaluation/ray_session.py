"""A Ray session for the evaluation runner and multi-seed training (one place for ``ray.init``)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from lapctl.errors import MissingDependencyError

__all__ = ["ray_session"]


@contextmanager
def ray_session(workers: int, address: str | None = None) -> Iterator[Any]:
    """Yield the ``ray`` module with Ray running; shut it down on exit if started here.

    Args:
        workers: CPUs of a local Ray (ignored when ``address`` is given).
        address: Address of a running Ray cluster; a local Ray when ``None``.

    Raises:
        MissingDependencyError: When Ray is not installed (extra ``ray``).
    """
    try:
        import ray
    except ImportError as exc:
        raise MissingDependencyError("ray", "ray") from exc
    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        yield ray
    finally:
        if started_here:
            ray.shutdown()
