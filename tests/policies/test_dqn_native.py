"""The DQN network on lapctl's native AVX2/FMA kernels (lapctl.policies.dqn.native)."""

import shutil
import sysconfig
import threading

import numpy as np
import pytest
import torch

from lapctl.errors import ConfigurationError, VisionError
from lapctl.policies import make_policy
from lapctl.policies.dqn import native
from lapctl.policies.dqn.export import check_runtime
from lapctl.policies.dqn.native import NativeNetwork, native_available
from lapctl.policies.dqn.network import QNetwork
from lapctl.policies.dqn.policy import DQNPolicy


def smooth_frames(n, size, seed=0):
    """Frames with structure (a blurred random field), which drive the trunk's channels."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (n, size // 8, size // 8, 3)).astype(np.float64)
    up = coarse.repeat(8, axis=1).repeat(8, axis=2)
    noise = rng.normal(0, 20, up.shape)
    return np.clip(up + noise, 0, 255).astype(np.uint8)


def net_of(n_actions, size, seed):
    torch.manual_seed(seed)
    return QNetwork(n_actions=n_actions, image_size=size).eval()


def test_the_kernels_are_built_and_run_where_a_compiler_and_avx2_are():
    # pip install builds the module wherever a C compiler is found; on this x86-64
    # machine family (AVX2) the runtime must then be usable, or CI fails here
    compiler = sysconfig.get_config_var("CC") or "cc"
    if shutil.which(compiler.split()[0]) is None and shutil.which("cc") is None:
        pytest.skip("no C compiler: the optional module is not built")
    assert native._native is not None, native_available()[1]
    ok, why = native_available()
    if not sysconfig.get_platform().startswith("linux"):
        return  # the CPU's flags are read from /proc/cpuinfo below
    flags = open("/proc/cpuinfo").read().split()
    if "avx2" in flags and "fma" in flags:
        assert ok and why == "", why
    else:
        assert not ok and "AVX2" in why


# on each test that runs the kernels (not module-wide: the build test above must run)
needs_native = pytest.mark.skipif(not native_available()[0], reason=native_available()[1])


@needs_native
@pytest.mark.parametrize(
    ("n_actions", "size", "batch"), [(6, 128, 1), (7, 128, 3), (6, 96, 2), (6, 64, 2), (7, 32, 4)]
)
def test_outputs_are_torchs_for_every_size_and_batch(n_actions, size, batch):
    net = net_of(n_actions, size, seed=size + n_actions)
    fast = NativeNetwork(net)
    assert (fast.n_actions, fast.image_size) == (n_actions, size)
    x = smooth_frames(batch, size, seed=batch)
    q, move = fast(x)
    with torch.no_grad():
        ref = net(torch.from_numpy(x))
    assert q.shape == (batch, n_actions) and move.shape == (batch, 2)
    assert q.dtype == move.dtype == np.float32
    np.testing.assert_allclose(q, ref.q.numpy(), atol=2e-5, rtol=1e-4)
    np.testing.assert_allclose(move, ref.move_logits.numpy(), atol=2e-5, rtol=1e-4)
    # the frames differ, and so do their outputs (not a constant path)
    assert batch == 1 or np.ptp(q, axis=0).max() > 1e-4
    # each frame of a batch alone gives its row
    for i in range(batch):
        np.testing.assert_allclose(fast(x[i : i + 1])[0][0], q[i], atol=1e-6)


@needs_native
def test_every_pixel_and_weight_reaches_the_outputs():
    # a change at any corner pixel, or in any block's weights, moves the Q values:
    # the borders, the remainder columns and every block are computed
    net = net_of(6, 64, seed=3)
    x = smooth_frames(1, 64, seed=5)
    base = NativeNetwork(net)(x)[0]
    for y, xx in ((0, 0), (0, 63), (63, 0), (63, 63), (31, 62)):
        x2 = x.copy()
        x2[0, y, xx] = 255 - x2[0, y, xx]
        with torch.no_grad():
            ref = net(torch.from_numpy(x2)).q.numpy()
        np.testing.assert_allclose(NativeNetwork(net)(x2)[0], ref, atol=2e-5, rtol=1e-4)
    for conv in net._convs:
        with torch.no_grad():
            conv.bias.add_(0.05)
        moved = NativeNetwork(net)(x)[0]
        assert np.abs(moved - base).max() > 1e-6
        base = moved


@needs_native
def test_weights_are_copied_when_made():
    net = net_of(6, 32, seed=1)
    fast = NativeNetwork(net)
    x = smooth_frames(2, 32)
    before = fast(x)[0].copy()
    with torch.no_grad():
        net.q_head[2].bias.add_(1.0)
    np.testing.assert_array_equal(fast(x)[0], before)
    np.testing.assert_allclose(NativeNetwork(net)(x)[0] - before, 1.0, atol=1e-5)


@needs_native
def test_frames_of_any_memory_layout_are_read_as_frames():
    net = net_of(6, 32, seed=2)
    fast = NativeNetwork(net)
    x = smooth_frames(2, 32)
    view = np.ascontiguousarray(x.transpose(0, 2, 1, 3)).transpose(0, 2, 1, 3)  # not C-contiguous
    assert not view.flags.c_contiguous
    np.testing.assert_array_equal(fast(view)[0], fast(x)[0])


@needs_native
@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((1, 32, 32, 3), np.float32),
        np.zeros((32, 32, 3), np.uint8),
        np.zeros((1, 64, 64, 3), np.uint8),
        np.zeros((1, 32, 32, 4), np.uint8),
        np.zeros((0, 32, 32, 3), np.uint8),
    ],
)
def test_bad_frames_get_a_vision_error(bad):
    with pytest.raises(VisionError, match=r"uint8 frames of shape \(B, 32, 32, 3\)"):
        NativeNetwork(net_of(6, 32, seed=0))(bad)


@needs_native
def test_bad_networks_get_configuration_errors():
    with pytest.raises(ConfigurationError, match="QNetwork"):
        NativeNetwork(torch.nn.Linear(2, 2))
    net = net_of(6, 32, seed=0)
    with torch.no_grad():
        net._convs[2].weight[0, 0, 0, 0] = float("nan")
    with pytest.raises(ConfigurationError, match="conv2 weights are not all finite"):
        NativeNetwork(net)


@needs_native
def test_the_compiled_functions_refuse_wrong_buffers():
    # the module's own guards, below the Python checks
    mod = native._native
    fast = NativeNetwork(net_of(6, 32, seed=0))
    x = smooth_frames(2, 32)
    with pytest.raises(ValueError, match="out must be float32"):
        mod.forward(fast._capsule, x, np.empty((1, 8), np.float32))
    with pytest.raises(ValueError, match="out must be float32"):
        mod.forward(fast._capsule, x, np.empty((2, 8), np.float64))
    with pytest.raises(ValueError, match="frames must be uint8"):
        mod.forward(fast._capsule, np.ascontiguousarray(x[:, :, :31]), np.empty((2, 8), np.float32))
    # the same bytes in another shape are refused, not read as frames
    for wrong in (np.ascontiguousarray(x.transpose(0, 3, 1, 2)), x.tobytes()):
        with pytest.raises(ValueError, match="frames must be uint8"):
            mod.forward(fast._capsule, wrong, np.empty((2, 8), np.float32))
    with pytest.raises(ValueError, match="out must be float32"):
        mod.forward(fast._capsule, x, np.empty((16,), np.float32))
    ws = tuple(
        np.zeros(9 * a * b, np.float32)
        for a, b in ((3, 16), (16, 16), (16, 32), (32, 32), (32, 64))
    )
    bs = tuple(np.zeros(c, np.float32) for c in (16, 16, 32, 32, 64))
    w1, b1 = np.zeros((384, 64), np.float32), np.zeros(384, np.float32)
    w2, b2 = np.zeros((8, 384), np.float32), np.zeros(8, np.float32)
    assert mod.prepare(32, ws, bs, w1, b1, w2, b2, 384, 8) is not None
    with pytest.raises(ValueError, match="a conv weight has"):
        mod.prepare(32, (ws[1], *ws[1:]), bs, w1, b1, w2, b2, 384, 8)
    with pytest.raises(ValueError, match="float32"):
        mod.prepare(32, ws, bs, w1.astype(np.float64), b1, w2, b2, 384, 8)
    with pytest.raises(ValueError, match="multiple of 32"):
        mod.prepare(48, ws, bs, w1, b1, w2, b2, 384, 8)


@needs_native
def test_threads_take_turns_and_get_their_own_answers():
    net = net_of(6, 64, seed=4)
    fast = NativeNetwork(net)
    xs = [smooth_frames(1, 64, seed=s) for s in range(4)]
    expected = [fast(x)[0].copy() for x in xs]
    errors: list[str] = []

    def work(i):
        for _ in range(30):
            if not np.array_equal(fast(xs[i])[0], expected[i]):
                errors.append(f"thread {i}")

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors


# the shipped model on native and torch over real episodes: tests/policies/test_dqn_export.py


def test_runtime_native_refuses_other_precisions_and_missing_support(monkeypatch):
    with pytest.raises(ConfigurationError, match="'native' runs float32 only"):
        DQNPolicy(runtime="native", precision="bf16")

    class NoAvx2:  # the module as it answers on a CPU without AVX2/FMA
        @staticmethod
        def available():
            return False, "this CPU (or its operating system) lacks AVX2/FMA"

    monkeypatch.setattr(native, "_native", NoAvx2)
    with pytest.raises(ConfigurationError, match="runtime 'native' cannot run here: this CPU"):
        make_policy("dqn", runtime="native")
    with pytest.raises(ConfigurationError, match="lacks AVX2/FMA"):
        NativeNetwork(net_of(6, 32, seed=0))
    monkeypatch.setattr(native, "_native", None)
    monkeypatch.setattr(native, "_IMPORT_ERROR", "No module named 'lapctl.policies.dqn._native'")
    assert native_available()[0] is False and "C compiler" in native_available()[1]
    with pytest.raises(ConfigurationError, match="runtime 'native' cannot run here.*C compiler"):
        check_runtime("native")
    with pytest.raises(ConfigurationError, match="cannot run here"):
        DQNPolicy(runtime="native")
    with pytest.raises(ConfigurationError, match="cannot run here"):
        NativeNetwork(net_of(6, 32, seed=0))
