import functools
import os
import signal

import pytest

from lapctl._validation import as_finite_vector
from lapctl.errors import ConfigurationError
from lapctl.evaluation.backends import BACKENDS, WorkerLostError, run_tasks

# top-level, picklable callables (the test module itself is not importable in a worker)
_vector3 = functools.partial(as_finite_vector, length=3, name="v")


def test_one_worker_runs_in_this_process_in_order():
    seen = []
    calls = []
    pids = []

    def fn(x):  # a closure: it could not be sent to another process
        pids.append(os.getpid())
        calls.append(x)
        return 10 * x

    out = run_tasks(fn, [3, 1, 2], on_result=lambda i, r: seen.append((i, r)))
    assert out == [30, 10, 20]
    assert calls == [3, 1, 2] and seen == [(0, 30), (1, 10), (2, 20)]
    assert set(pids) == {os.getpid()}
    assert run_tasks(fn, []) == []


def test_pool_keeps_the_order_of_items_and_reports_each_index_once():
    items = list(range(-7, 0))
    seen = {}
    out = run_tasks(abs, items, workers=2, on_result=lambda i, r: seen.setdefault(i, r))
    assert out == [7, 6, 5, 4, 3, 2, 1]
    assert seen == {i: abs(x) for i, x in enumerate(items)}


def test_a_lapctl_error_in_a_worker_reaches_the_caller_as_itself():
    with pytest.raises(ConfigurationError, match=r"v must have shape \(3,\)"):
        run_tasks(_vector3, [[1, 2, 3], [1, 2]], workers=2)
    with pytest.raises(ConfigurationError, match=r"v must have shape \(3,\)"):
        run_tasks(_vector3, [[1, 2]], workers=1)


def test_a_worker_killed_by_a_signal_names_the_lost_item():
    with pytest.raises(WorkerLostError, match=r"item\(s\) 0 are lost") as info:
        run_tasks(signal.raise_signal, [int(signal.SIGKILL)], workers=2)
    assert info.value.indices == (0,)


@pytest.mark.parametrize(
    "kwargs,needle",
    [
        ({"backend": "dask"}, "unknown backend 'dask'; allowed: local, ray"),
        ({"workers": 0}, "workers must be an integer >= 1, got 0"),
        ({"workers": True}, "workers must be an integer >= 1, got True"),
        ({"address": "localhost:1"}, "needs backend='ray'"),
    ],
)
def test_bad_arguments(kwargs, needle):
    with pytest.raises(ConfigurationError, match=needle.replace("(", r"\(")):
        run_tasks(abs, [1], **kwargs)
    assert BACKENDS == ("local", "ray")


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_ray_keeps_the_order_and_passes_lapctl_errors(local_ray):
    seen = {}
    items = [-3, 4, -5, 6]
    out = run_tasks(abs, items, backend="ray", on_result=lambda i, r: seen.setdefault(i, r))
    assert out == [3, 4, 5, 6] and seen == {0: 3, 1: 4, 2: 5, 3: 6}
    with pytest.raises(ConfigurationError, match=r"v must have shape \(3,\)"):
        run_tasks(_vector3, [[1, 2, 3], [1]], backend="ray")
    assert local_ray.is_initialized()  # a Ray started by the caller is left running
