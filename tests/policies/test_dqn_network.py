import numpy as np
import pytest
import torch

from lapctl.errors import ConfigurationError
from lapctl.policies.dqn.network import QNetwork


def table1_parameter_count(n_actions: int) -> int:
    convs = [(3, 16), (16, 16), (16, 32), (32, 32), (32, 64)]
    conv = sum(cin * cout * 9 + cout for cin, cout in convs)
    q_head = 1024 * 256 + 256 + 256 * n_actions + n_actions
    move_head = 1024 * 128 + 128 + 128 * 2 + 2
    return conv + q_head + move_head


def test_block_shapes_follow_table1():
    net = QNetwork(n_actions=6)
    x = torch.zeros(2, 3, 128, 128).to(memory_format=torch.channels_last)
    shapes = []
    for layer in net.trunk:
        x = layer(x)
        if isinstance(layer, torch.nn.ReLU):
            shapes.append(tuple(x.shape[1:]))
    assert shapes == [(16, 64, 64), (16, 32, 32), (32, 16, 16), (32, 8, 8), (64, 4, 4)]
    assert net.feature_dim == 4 * 4 * 64 == 1024
    convs = [m for m in net.trunk if isinstance(m, torch.nn.Conv2d)]
    assert all(c.kernel_size == (3, 3) and c.padding == (1, 1) for c in convs)
    assert [m.out_features for m in net.q_head if isinstance(m, torch.nn.Linear)] == [256, 6]
    assert [m.out_features for m in net.move_head if isinstance(m, torch.nn.Linear)] == [128, 2]


@pytest.mark.parametrize("n_actions", [6, 7])
def test_outputs_and_parameter_count(n_actions):
    net = QNetwork(n_actions=n_actions)
    out = net(torch.zeros(3, 128, 128, 3, dtype=torch.uint8))
    assert out.q.shape == (3, n_actions) and out.move_logits.shape == (3, 2)
    assert net.parameter_count() == table1_parameter_count(n_actions)
    q_path = net.parameter_count("trunk") + net.parameter_count("q_head")
    assert 0.29e6 < q_path < 0.31e6  # the paper's ~0.3 M (trunk + Q head)
    assert net.parameter_count() < 0.45e6


def test_uint8_input_is_normalised_inside_and_channels_last():
    torch.manual_seed(0)
    net = QNetwork()
    frames = torch.randint(0, 256, (2, 128, 128, 3), dtype=torch.uint8)
    manual = frames.permute(0, 3, 1, 2).float().contiguous() / 255.0
    ref = net.q_head(net.trunk(manual).flatten(1))
    torch.testing.assert_close(net.q_values(frames), ref, rtol=1e-4, atol=1e-5)
    conv = net.trunk[0]
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    # the NHWC uint8 frame viewed as NCHW is already channels-last: no copy needed
    assert frames.permute(0, 3, 1, 2).is_contiguous(memory_format=torch.channels_last)


def test_other_image_sizes_and_bad_arguments():
    net = QNetwork(n_actions=6, image_size=64)
    assert net.feature_dim == 2 * 2 * 64
    assert net(torch.zeros(1, 64, 64, 3, dtype=torch.uint8)).q.shape == (1, 6)
    for kwargs in ({"n_actions": 0}, {"image_size": 100}, {"n_actions": True}):
        with pytest.raises(ConfigurationError):
            QNetwork(**kwargs)
    with pytest.raises(ConfigurationError):
        net.parameter_count("head")


def test_forward_is_deterministic_given_seed():
    torch.manual_seed(3)
    a = QNetwork()
    torch.manual_seed(3)
    b = QNetwork()
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.integers(0, 256, (1, 128, 128, 3), dtype=np.uint8))
    assert torch.equal(a.q_values(x), b.q_values(x))


@pytest.mark.parametrize("layout", ["channels_last", "nchw"])
def test_fast_pool_without_grad_equals_max_pool_and_training_keeps_its_gradient(layout):
    from lapctl.policies.dqn.network import MaxPool2x2

    torch.manual_seed(1)
    x = torch.randn(3, 5, 12, 10)
    if layout == "channels_last":
        x = x.to(memory_format=torch.channels_last)
    pool = MaxPool2x2()
    with torch.no_grad():
        fast = pool(x)
    assert torch.equal(fast, torch.nn.functional.max_pool2d(x, 2))
    xg = x.clone().requires_grad_(True)
    pool(xg).sum().backward()  # the autograd path: one unit of gradient per window
    assert xg.grad is not None and float(xg.grad.sum()) == 3 * 5 * 6 * 5
    assert set(torch.unique(xg.grad).tolist()) == {0.0, 1.0}
    # the network's outputs agree between the two paths
    net = QNetwork(n_actions=6, image_size=64)
    frames = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    with torch.no_grad():
        q_fast = net(frames).q
    torch.testing.assert_close(net(frames).q.detach(), q_fast)


def test_no_grad_path_matches_the_module_path_and_follows_copies():
    import copy

    torch.manual_seed(3)
    net = QNetwork(7)
    frames = torch.randint(0, 256, (4, 128, 128, 3), dtype=torch.uint8)
    with_grad = net(frames)
    z = net.features(frames)
    with torch.inference_mode():
        fast = net(frames)
        # the trunk as plain calls is the modules' computation exactly
        assert torch.equal(net.features(frames), z.detach())
    # the joined heads are the same sums of the same products; the BLAS may block
    # the longer product differently (last-bit differences on an AMD EPYC)
    torch.testing.assert_close(fast.q, with_grad.q.detach(), rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(
        fast.move_logits, with_grad.move_logits.detach(), rtol=1e-6, atol=1e-7
    )
    assert torch.equal(fast.q.argmax(1), with_grad.q.argmax(1))
    # a deep copy (the target network) runs its own weights on the fast path
    twin = copy.deepcopy(net)
    own = [m for m in twin.trunk if isinstance(m, torch.nn.Conv2d)]
    assert len(own) == 5 and all(a is b for a, b in zip(twin._convs, own, strict=True))
    assert twin._convs[0] is not net._convs[0]
    with torch.no_grad():
        twin.trunk[0].weight.add_(1.0)
        assert not torch.equal(twin.q_values(frames), net.q_values(frames))
        net.load_state_dict(twin.state_dict())
        assert torch.equal(twin.q_values(frames), net.q_values(frames))


def test_joined_heads_follow_every_change_of_the_head_weights():
    import copy

    torch.manual_seed(4)
    net = QNetwork(6)
    frames = torch.randint(0, 256, (3, 128, 128, 3), dtype=torch.uint8)

    def separate(n: QNetwork) -> tuple[torch.Tensor, torch.Tensor]:
        z = n.features(frames)
        return n.q_head(z), n.move_head(z)

    with torch.no_grad():
        before = net(frames)
        q, m = separate(net)
        assert torch.allclose(before.q, q, atol=1e-6) and torch.allclose(
            before.move_logits, m, atol=1e-6
        )
        # an in-place write (as an optimiser step does) rebuilds the joined weights
        net.q_head[2].bias.add_(1.0)
        net.move_head[0].weight.mul_(0.5)
        after = net(frames)
        assert torch.allclose(after.q, before.q + 1.0, atol=1e-5)
        q, m = separate(net)
        assert torch.allclose(after.move_logits, m, atol=1e-6)
        # a parameter replaced outright, and load_state_dict
        net.q_head[0].weight = torch.nn.Parameter(torch.zeros_like(net.q_head[0].weight))
        zeroed = net(frames).q
        assert torch.allclose(zeroed, net.q_head(torch.zeros(1, 1024)).expand(3, 6), atol=1e-6)
        assert not torch.allclose(zeroed, after.q, atol=1e-3)
        # new storage under the same parameter, as module.to(...) does
        net.q_head[2].bias.data = net.q_head[2].bias.data + 3.0
        assert torch.allclose(net(frames).q, zeroed + 3.0, atol=1e-5)
        net.q_head[2].bias.data = net.q_head[2].bias.data - 3.0
        assert torch.allclose(net(frames).q, zeroed, atol=1e-5)
        twin = copy.deepcopy(net)
        twin.q_head[2].bias.add_(2.0)
        net.load_state_dict(twin.state_dict())
        assert torch.allclose(net(frames).q, zeroed + 2.0, atol=1e-5)
        assert torch.equal(twin(frames).q, net(frames).q)
    # training: an optimiser step changes what acting sees
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    with torch.no_grad():
        q0 = net(frames).q.clone()
    net(frames).q.sum().backward()
    opt.step()
    with torch.no_grad():
        assert not torch.allclose(net(frames).q, q0)
        assert torch.allclose(net(frames).q, separate(net)[0], atol=1e-5)


def test_bf16_trunk_is_close_to_fp32_for_acting_only():
    torch.manual_seed(5)
    net = QNetwork(6)
    frames = torch.randint(0, 256, (4, 128, 128, 3), dtype=torch.uint8)
    with torch.inference_mode():
        z32 = net.features(frames)
        z16 = net.features(frames, "bf16")
        out = net(frames, "bf16")
    assert z16.dtype == torch.float32 and z16.shape == z32.shape
    assert not torch.equal(z16, z32)  # it really ran in another precision
    assert (z16 - z32).abs().max() <= 0.02 * z32.abs().max()
    assert out.q.dtype == torch.float32 and torch.allclose(out.q, net(frames).q.detach(), atol=0.02)
    # the bf16 weights follow a change of the float32 ones
    with torch.no_grad():
        net.trunk[0].bias.add_(0.5)
        assert not torch.allclose(net.features(frames, "bf16"), z16)
    with pytest.raises(ConfigurationError, match="autograd"):
        net.features(frames, "bf16")
    with pytest.raises(ConfigurationError, match="precision"):
        net.features(frames, "fp16")
