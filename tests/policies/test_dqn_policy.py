import warnings

import numpy as np
import pytest
import torch

from lapctl.errors import ActionError, CheckpointError, ConfigurationError, VisionError
from lapctl.kinematics.arm import LaparoscopeArm
from lapctl.policies import make_policy
from lapctl.policies.dqn import agent as agent_mod
from lapctl.policies.dqn.checkpoint import save_model, save_training_state
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.network import QMoveNetwork
from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH, DQNController


@pytest.fixture
def model_path(tmp_path):
    torch.manual_seed(0)
    net = QMoveNetwork(n_actions=6)
    return save_model(tmp_path / "m.safetensors", net, DQNConfig()), net


def frames(n=5):
    return np.random.default_rng(0).integers(0, 256, (n, 128, 128, 3), dtype=np.uint8)


def test_make_policy_loads_the_model_and_acts_greedily(model_path):
    path, net = model_path
    policy = make_policy("dqn", model_path=path)
    assert isinstance(policy, DQNController)
    policy.reset(seed=0)
    with torch.no_grad():
        out = net.eval()(torch.from_numpy(frames()))
    for i, f in enumerate(frames()):
        action = policy.act(f, {})
        assert isinstance(action, int) and 0 <= action < 6
        assert action == int(out.q[i].argmax())
        d = policy.last_decision
        assert d is not None and d.action == action
        assert d.move == bool(out.move_logits[i].argmax() == 1)
        assert 0.0 <= d.move_probability <= 1.0
        assert policy.should_move(f) == d.move
    policy.reset()
    assert policy.last_decision is None


def test_policy_loads_a_training_checkpoint(tmp_path, model_path):
    _, net = model_path
    save_training_state(
        tmp_path / "c.pt", {"agent": {"online": net.state_dict()}, "config": DQNConfig().to_json()}
    )
    policy = DQNController(tmp_path / "c.pt", num_threads=1)
    assert policy.act(frames(1)[0], {}) == DQNController(model_path[0]).act(frames(1)[0], {})


def test_policy_refuses_bad_frames_and_files(tmp_path, model_path):
    policy = DQNController(model_path[0])
    for bad in (np.zeros((64, 64, 3), np.uint8), np.zeros((128, 128, 3), np.float32)):
        with pytest.raises(VisionError):
            policy.act(bad, {})
    (tmp_path / "junk.safetensors").write_bytes(b"not a model")
    with pytest.raises(CheckpointError):
        make_policy("dqn", model_path=tmp_path / "junk.safetensors")


def test_default_model_path():
    assert DEFAULT_MODEL_PATH.name == "dqn_recover.safetensors"
    assert DEFAULT_MODEL_PATH.parent.name == "models"
    if not DEFAULT_MODEL_PATH.exists():  # not shipped yet: a clear error, not a crash
        with pytest.raises(CheckpointError, match="does not exist"):
            DQNController()
    else:
        assert DQNController().n_actions in (6, 7)


def _policy_preferring(tmp_path, order):
    """A policy whose Q values rank the actions as ``order`` (best first) on any frame."""
    torch.manual_seed(0)
    net = QMoveNetwork(n_actions=6)
    with torch.no_grad():
        last = net.q_head[-1]
        last.weight.zero_()
        last.bias.copy_(torch.tensor([-float(order.index(a)) for a in range(6)]))
    return DQNController(save_model(tmp_path / "pref.safetensors", net, DQNConfig()))


def test_blocked_actions_at_joint_limits_and_after_a_refused_motion(tmp_path):
    arm = LaparoscopeArm()
    policy = _policy_preferring(tmp_path, [5, 4, 0, 1, 2, 3])  # prefers joint8-
    f = frames(1)[0]
    q = arm.home().copy()
    policy.reset()
    assert policy.act(f, {"q": q}) == 5  # room to retract: the favourite
    q_low = q.copy()
    q_low[3] = arm.lower[3] + 0.004  # less than half a 10 mm step above the limit
    policy.reset()
    assert policy.blocked_actions(q_low) == (5,)
    assert policy.act(f, {"q": q_low}) == 4  # the next best
    assert policy.last_decision.blocked == (5,)
    assert policy.last_decision.q_values.argmax() == 5  # recorded unmasked
    # a motion that left q unchanged (refused) is not tried again until q moves
    policy.reset()
    assert policy.act(f, {"q": q}) == 5
    assert policy.act(f, {"q": q}) == 4
    assert policy.last_decision.blocked == (5,)
    q_moved = q.copy()
    q_moved[0] += 0.01
    assert policy.act(f, {"q": q_moved}) == 5
    # no q, or masking off: the plain greedy action
    assert policy.act(f, {}) == 5
    off = DQNController(policy.model_path, mask_blocked=False)
    assert off.act(f, {"q": q_low}) == 5


def test_blocked_actions_refuse_bad_q_and_options(tmp_path, model_path):
    policy = DQNController(model_path[0])
    for bad in ([0.0, 0.0], [0.0, np.nan, 0.0, 0.05]):
        with pytest.raises(ConfigurationError, match="info\\['q'\\]"):
            policy.act(frames(1)[0], {"q": bad})
    with pytest.raises(ConfigurationError, match="mask_blocked"):
        DQNController(model_path[0], mask_blocked="yes")
    with pytest.raises(ConfigurationError, match="arm"):
        DQNController(model_path[0], arm=object())


def test_a_revisited_state_tries_the_next_best_action(tmp_path):
    """joint6+ then joint6- would cycle forever in a static scene; the revisit breaks it."""
    policy = _policy_preferring(tmp_path, [2, 3, 0, 1, 4, 5])
    arm = LaparoscopeArm()
    f0, f1 = frames(2)
    q0 = arm.home().copy()
    q1 = q0.copy()
    q1[1] += 0.0349
    policy.reset()
    assert policy.act(f0, {"q": q0}) == 2
    assert policy.act(f1, {"q": q1}) == 2  # a new state: the favourite
    assert policy.act(f0, {"q": q0}) == 3  # back where it chose 2: the next best
    assert policy.last_decision.blocked == (2,)
    assert policy.act(f0, {"q": q0}) == 0  # and again: the next one
    assert policy.act(f0.copy(), {"q": q0 + 1e-6}) == 2  # another state is not a revisit
    policy.reset()  # the memory is per episode
    assert policy.act(f0, {"q": q0}) == 2
    off = DQNController(policy.model_path, avoid_loops=False, mask_blocked=False)
    assert [off.act(f0, {"q": q0}) for _ in range(3)] == [2, 2, 2]
    with pytest.raises(ConfigurationError, match="avoid_loops"):
        DQNController(policy.model_path, avoid_loops=1)


def test_in_a_recovery_env_the_pose_alone_is_the_state(tmp_path):
    """Scenario D's noise and breathing make every frame new; the pose still repeats."""
    import gymnasium as gym

    path = _policy_preferring(tmp_path, [2, 3, 0, 1, 4, 5]).model_path
    policy = DQNController(path, mask_blocked=False)  # the same q again is no refused motion here
    q0 = LaparoscopeArm().home().copy()
    f0, f1 = frames(2)  # two frames of one pose
    assert policy.loop_state == "auto"
    assert [policy.act(f, {"q": q0}) for f in (f0, f1)] == [2, 2]  # no env seen: frames key
    recover = gym.make("lapctl/LapRecover-v0", scenario="A")
    track = gym.make("lapctl/LapTrack-v0", scenario="A")
    try:
        for env, second in ((recover, 3), (track, 2)):
            policy.check_env(env)
            policy.reset()
            assert [policy.act(f, {"q": q0}) for f in (f0, f1)] == [2, second]
        pose = DQNController(path, mask_blocked=False, loop_state="pose")
        assert [pose.act(f, {"q": q0}) for f in (f0, f1)] == [2, 3]
        frame = DQNController(path, mask_blocked=False, loop_state="frame")
        frame.check_env(recover)
        assert [frame.act(f, {"q": q0}) for f in (f0, f1)] == [2, 2]
    finally:
        recover.close()
        track.close()
    with pytest.raises(ConfigurationError, match="loop_state"):
        DQNController(path, loop_state="q")


def test_hold_is_never_treated_as_a_loop(tmp_path):
    torch.manual_seed(0)
    net = QMoveNetwork(n_actions=7)
    with torch.no_grad():
        net.q_head[-1].weight.zero_()
        net.q_head[-1].bias.copy_(torch.tensor([0.0, 0, 0, 0, 0, 0, 1.0]))
    policy = DQNController(save_model(tmp_path / "hold.safetensors", net, DQNConfig(task="track")))
    q = LaparoscopeArm().home()
    f = frames(1)[0]
    assert [policy.act(f, {"q": q}) for _ in range(4)] == [6, 6, 6, 6]


@pytest.mark.filterwarnings("ignore:precision=.bf16. on a:RuntimeWarning")
def test_bf16_precision_acts_on_the_same_model_within_a_few_thousandths(model_path):
    path, _ = model_path
    fp32 = make_policy("dqn", model_path=path)
    bf16 = make_policy("dqn", model_path=path, precision="bf16")
    assert bf16.precision == "bf16" and fp32.precision == "fp32"
    for f in frames(4):
        a, b = fp32.decide(f), bf16.decide(f)
        assert not np.array_equal(a.q_values, b.q_values)
        assert np.allclose(a.q_values, b.q_values, atol=0.02)
        assert abs(a.move_probability - b.move_probability) < 0.02
    with pytest.raises(ConfigurationError, match="precision"):
        DQNController(path, precision="float16")


def test_extreme_move_logits_give_probabilities_not_overflow(tmp_path):
    net = QMoveNetwork(n_actions=6)
    with torch.no_grad():
        net.move_head[2].weight.zero_()
        net.move_head[2].bias.copy_(torch.tensor([0.0, -1e4]))
    policy = DQNController(save_model(tmp_path / "x.safetensors", net))
    d = policy.decide(frames(1)[0])
    assert 0.0 <= d.move_probability < 1e-300 and d.move is False
    with torch.no_grad():
        policy.network.move_head[2].bias.copy_(torch.tensor([-1e4, 0.0]))
    d = policy.decide(frames(1)[0])
    assert d.move_probability == 1.0 and d.move is True


def test_bf16_acting_on_a_cpu_that_emulates_it_is_warned_about(model_path, monkeypatch):
    path, _ = model_path
    monkeypatch.setattr(agent_mod, "bf16_is_native", lambda device="cpu": False)
    with pytest.warns(RuntimeWarning, match="acting runs several times slower") as w:
        DQNController(path, precision="bf16")
    # the warning points at the user's line, also through make_policy
    assert w[0].filename == __file__
    with pytest.warns(RuntimeWarning, match="acting") as w:
        make_policy("dqn", model_path=path, precision="bf16")
    assert w[0].filename == __file__
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        DQNController(path)


def test_bad_blocked_actions_and_info_are_lapctl_errors(model_path):
    path, _ = model_path
    policy = make_policy("dqn", model_path=path)
    frame = frames(1)[0]
    assert policy.decide(frame, blocked=(5, np.int64(0))).blocked == (5, 0)
    for bad in ((99,), (-1,), (2.5,), (True,), None, 3):
        with pytest.raises(ActionError, match="blocked"):
            policy.decide(frame, blocked=bad)
    for info in ([1, 2], "s"):
        with pytest.raises(ConfigurationError, match="info must be a mapping"):
            policy.act(frame, info)
    with pytest.raises(ConfigurationError, match="joint positions"):
        policy.act(frame, {"q": "abcd"})


def test_unknown_policy_options_and_names_are_configuration_errors():
    for name, kwargs in (
        ("random", {"bogus": 1}),
        ("dqn", {"bogus": 1}),
        ("ibvs", {"bogus": 1}),
        ("ibvs-discrete", {"bogus": 1}),
        ("ibvs", {"controller": "x"}),
        ("ibvs", {"damping": "a"}),
    ):
        with pytest.raises(ConfigurationError, match="bogus|controller|damping"):
            make_policy(name, **kwargs)
    with pytest.raises(ConfigurationError, match="unknown policy"):
        make_policy(["dqn"])


@pytest.mark.parametrize("bad", [123, 1.5, b"model.safetensors", ["m.safetensors"], object()])
def test_a_model_path_that_is_not_a_path_is_a_configuration_error(bad):
    with pytest.raises(ConfigurationError, match="model_path must be"):
        make_policy("dqn", model_path=bad)
