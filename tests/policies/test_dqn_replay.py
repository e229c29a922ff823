import numpy as np
import pytest

from lapctl.errors import CheckpointError, ConfigurationError
from lapctl.policies.dqn.replay import ReplayBuffer

SHAPE = (2, 2, 3)


def frame(v: int) -> np.ndarray:
    return np.full(SHAPE, v % 256, dtype=np.uint8)


def fill(buf: ReplayBuffer, episodes: list[tuple[int, bool]]) -> dict[int, tuple]:
    """Write episodes of (length, terminated); frame value = a global counter.

    Returns {first-frame value: (action, reward, next-frame value, terminated, truncated)}.
    """
    truth = {}
    v = 1
    for length, terminated in episodes:
        buf.start_episode(frame(v), move_label=v % 2)
        for t in range(length):
            last = t == length - 1
            term, trunc = (terminated and last), (not terminated and last)
            buf.add(v % 6, float(v), frame(v + 1), term, trunc, next_move_label=(v + 1) % 2)
            truth[v] = (v % 6, float(v), v + 1, term, trunc)
            v += 1
        v += 1  # the next episode starts with a fresh value
    return truth


def test_next_observation_within_and_at_episode_ends():
    buf = ReplayBuffer(capacity=64, frame_shape=SHAPE)
    truth = fill(buf, [(3, True), (4, False), (2, True)])
    assert len(buf) == 9  # transitions, not frames (12 frames are stored)
    assert buf.frames_written == 12
    batch = buf.sample(256, np.random.default_rng(0), n_step=1, gamma=0.5)
    for i in range(256):
        v = int(batch.observations[i, 0, 0, 0])
        action, reward, nxt, term, trunc = truth[v]
        assert batch.actions[i] == action and batch.returns[i] == reward
        assert int(batch.next_observations[i, 0, 0, 0]) == nxt  # never the next episode's frame
        assert batch.discounts[i] == (0.0 if term else 0.5)
        assert batch.move_labels[i] == v % 2


def test_wrap_around_keeps_only_consistent_transitions_and_memory_bound():
    cap = 7
    buf = ReplayBuffer(capacity=cap, frame_shape=SHAPE)
    nbytes = buf.nbytes
    # frame, action (int64), reward (f32), flags, label, features (3 f32), expert action (int8)
    assert nbytes == cap * (int(np.prod(SHAPE)) + 8 + 4 + 1 + 1 + 12 + 1)
    truth = fill(buf, [(5, False), (4, True), (6, False), (3, True)])
    assert buf.frames_written == 22 and len(buf) <= cap - 1
    assert buf.nbytes == nbytes
    stored = set(int(v) for v in buf.frames[:, 0, 0, 0])
    batch = buf.sample(500, np.random.default_rng(1), n_step=1, gamma=0.9)
    seen = set()
    for i in range(500):
        v = int(batch.observations[i, 0, 0, 0])
        seen.add(v)
        assert v in truth and v in stored
        assert int(batch.next_observations[i, 0, 0, 0]) == truth[v][2]
    # the newest transitions (last episode: 3 steps) must all be there; the oldest are gone
    assert {19, 20, 21} <= seen and 1 not in seen


def brute_n_step(truth, v, n, gamma):
    ret, disc = 0.0, 1.0
    for _ in range(n):
        action, reward, nxt, term, trunc = truth[v]
        ret += disc * reward
        disc *= gamma
        if term:
            return ret, nxt, 0.0
        if trunc or nxt not in truth:
            return ret, nxt, disc
        v = nxt
    return ret, v, disc


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_n_step_returns_match_brute_force(n):
    buf = ReplayBuffer(capacity=100, frame_shape=SHAPE)
    truth = fill(buf, [(4, True), (6, False), (2, True)])
    # an episode still running: its newest frame starts no transition yet
    buf.start_episode(frame(200))
    buf.add(1, 0.5, frame(201), False, False)
    buf.add(2, 0.25, frame(202), False, False)
    truth[200] = (1, 0.5, 201, False, False)
    truth[201] = (2, 0.25, 202, False, False)
    batch = buf.sample(400, np.random.default_rng(2), n_step=n, gamma=0.9)
    for i in range(400):
        v = int(batch.observations[i, 0, 0, 0])
        ret, nxt, disc = brute_n_step(truth, v, n, 0.9)
        assert batch.returns[i] == pytest.approx(ret, rel=1e-6)
        assert int(batch.next_observations[i, 0, 0, 0]) == nxt
        assert batch.discounts[i] == pytest.approx(disc, rel=1e-6)


def test_state_round_trip_only_written_slots():
    buf = ReplayBuffer(capacity=50, frame_shape=SHAPE)
    fill(buf, [(3, True), (2, False)])
    state = buf.state_dict()
    assert state["frames"].shape[0] == buf.frames_written == 7
    other = ReplayBuffer(capacity=50, frame_shape=SHAPE)
    other.load_state_dict({k: np.array(v) for k, v in state.items()})
    a = buf.sample(32, np.random.default_rng(5), n_step=2, gamma=0.9)
    b = other.sample(32, np.random.default_rng(5), n_step=2, gamma=0.9)
    assert np.array_equal(a.observations, b.observations)
    assert np.array_equal(a.returns, b.returns)
    with pytest.raises(CheckpointError):
        ReplayBuffer(capacity=40, frame_shape=SHAPE).load_state_dict(state)
    bad = dict(state, frames=state["frames"][:3])
    with pytest.raises(CheckpointError):
        ReplayBuffer(capacity=50, frame_shape=SHAPE).load_state_dict(bad)


def test_errors():
    buf = ReplayBuffer(capacity=4, frame_shape=SHAPE)
    with pytest.raises(ConfigurationError):
        buf.add(0, 0.0, frame(1), False, False)  # no episode started
    with pytest.raises(ConfigurationError):
        buf.sample(1, np.random.default_rng(0))  # empty
    with pytest.raises(ConfigurationError):
        buf.start_episode(np.zeros((3, 3, 3), dtype=np.uint8))
    with pytest.raises(ConfigurationError):
        buf.start_episode(np.zeros(SHAPE, dtype=np.float32))
    with pytest.raises(ConfigurationError):
        ReplayBuffer(capacity=1, frame_shape=SHAPE)
    buf.start_episode(frame(1))
    buf.add(0, 0.0, frame(2), True, False)
    with pytest.raises(ConfigurationError):
        buf.add(0, 0.0, frame(3), False, False)  # the episode ended


def test_features_are_stored_with_their_frames_and_optional_in_old_states():
    buf = ReplayBuffer(8, SHAPE)
    buf.start_episode(frame(1), features=[0.1, 0.2, 0.3])
    buf.add(0, -0.1, frame(2), False, False, next_features=[0.4, 0.5, 0.6])
    buf.add(1, -0.1, frame(3), True, False)  # no features: NaN
    batch = buf.sample(64, np.random.default_rng(0))
    for v, f in zip(batch.observations[:, 0, 0, 0], batch.features, strict=True):
        expected = {1: [0.1, 0.2, 0.3], 2: [0.4, 0.5, 0.6]}[int(v)]
        np.testing.assert_allclose(f, expected, rtol=1e-6)
    assert np.isnan(buf.features[2]).all()
    before = buf.state_dict()
    with pytest.raises(ConfigurationError, match="features must have shape"):
        buf.start_episode(frame(4), features=[1.0, 2.0])
    with pytest.raises(ConfigurationError, match="frame must have shape"):
        buf.start_episode(np.zeros((3, 3, 3), np.uint8))
    after = buf.state_dict()  # a refused write changed nothing
    assert all(np.array_equal(before[k], after[k], equal_nan=True) for k in before)
    # a state saved before features existed loads, with NaN features
    state = {k: v for k, v in buf.state_dict().items() if k != "features"}
    other = ReplayBuffer(8, SHAPE)
    other.load_state_dict(state)
    assert len(other) == 2 and np.isnan(other.features).all()
    back = ReplayBuffer(8, SHAPE)
    back.load_state_dict(buf.state_dict())
    np.testing.assert_array_equal(back.features[:2], buf.features[:2])
