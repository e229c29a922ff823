import numpy as np
import pytest
import torch

from lapctl.errors import ConfigurationError
from lapctl.policies.dqn.network import QMoveNetwork


def table1_parameter_count(n_actions: int) -> int:
    convs = [(3, 16), (16, 16), (16, 32), (32, 32), (32, 64)]
    conv = sum(cin * cout * 9 + cout for cin, cout in convs)
    q_head = 1024 * 256 + 256 + 256 * n_actions + n_actions
    move_head = 1024 * 128 + 128 + 128 * 2 + 2
    return conv + q_head + move_head


def test_block_shapes_follow_table1():
    net = QMoveNetwork(n_actions=6)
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
    net = QMoveNetwork(n_actions=n_actions)
    out = net(torch.zeros(3, 128, 128, 3, dtype=torch.uint8))
    assert out.q.shape == (3, n_actions) and out.move_logits.shape == (3, 2)
    assert net.parameter_count() == table1_parameter_count(n_actions)
    q_path = net.parameter_count("trunk") + net.parameter_count("q_head")
    assert 0.29e6 < q_path < 0.31e6  # the paper's ~0.3 M (trunk + Q head)
    assert net.parameter_count() < 0.45e6


def test_uint8_input_is_normalised_inside_and_channels_last():
    torch.manual_seed(0)
    net = QMoveNetwork()
    frames = torch.randint(0, 256, (2, 128, 128, 3), dtype=torch.uint8)
    manual = frames.permute(0, 3, 1, 2).float().contiguous() / 255.0
    ref = net.q_head(net.trunk(manual).flatten(1))
    torch.testing.assert_close(net.q_values(frames), ref, rtol=1e-4, atol=1e-5)
    conv = net.trunk[0]
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    # the NHWC uint8 frame viewed as NCHW is already channels-last: no copy needed
    assert frames.permute(0, 3, 1, 2).is_contiguous(memory_format=torch.channels_last)


def test_other_image_sizes_and_bad_arguments():
    net = QMoveNetwork(n_actions=6, image_size=64)
    assert net.feature_dim == 2 * 2 * 64
    assert net(torch.zeros(1, 64, 64, 3, dtype=torch.uint8)).q.shape == (1, 6)
    for kwargs in ({"n_actions": 0}, {"image_size": 100}, {"n_actions": True}):
        with pytest.raises(ConfigurationError):
            QMoveNetwork(**kwargs)
    with pytest.raises(ConfigurationError):
        net.parameter_count("head")


def test_forward_is_deterministic_given_seed():
    torch.manual_seed(3)
    a = QMoveNetwork()
    torch.manual_seed(3)
    b = QMoveNetwork()
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.integers(0, 256, (1, 128, 128, 3), dtype=np.uint8))
    assert torch.equal(a.q_values(x), b.q_values(x))
