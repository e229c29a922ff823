"""Demonstrations for learning from demonstrations (DQfD, Hester et al., 2018).

With ``DQNConfig.demo_episodes`` the trainer first lets a demonstrator play that
many episodes in the envs it trains in (the same scenario mix, arm, scope and
instruments, uniform starts), and keeps the **successful** ones in a replay
buffer of their own (:class:`~lapctl.policies.dqn.replay.ReplayBuffer`, sized to
hold them all, so never overwritten), with the same move labels and features as
the agent's own replay. The agent's updates then mix them in
(``demo_fraction``) and add DQfD's large-margin loss on them
(:func:`~lapctl.policies.dqn.agent.large_margin_loss`).

The default demonstrator (:func:`make_demonstrator`) is the IBVS-QP quantised to
the DQN's discrete actions, reading the **ground-truth** features
(:class:`~lapctl.policies.ibvs.feature_source.OracleFeatureSource`; the pair's
:class:`~lapctl.policies.ibvs.feature_source.PairOracleFeatureSource`); for one
instrument with the safety margin :data:`DEMO_SAFETY_MARGIN`. Like the
move labels (:mod:`lapctl.policies.dqn.labels`), it is a privileged signal of
training time only: the trained network still acts from the image alone.

Each demonstration's env seed and scenario draw come from the run's seed and the
demonstration's number (:func:`demo_seed`), a stream of its own, apart from the
training episodes' (:func:`~lapctl.policies.dqn.trainer.episode_seed`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lapctl.errors import ConfigurationError
from lapctl.evaluation.episode import policy_seed
from lapctl.policies.dqn.config import DQNConfig, draw_scenario
from lapctl.policies.dqn.labels import episode_success, feature_target, move_label
from lapctl.policies.dqn.replay import ReplayBuffer

__all__ = [
    "DEMO_SAFETY_MARGIN",
    "DemonstratorFactory",
    "Demonstrations",
    "make_demonstrator",
    "demo_seed",
    "play_demonstrations",
]

#: The one-instrument demonstrator's ``safety_margin`` (image units, size) of
#: :class:`~lapctl.policies.ibvs.policy.DiscreteIBVSPolicy`: a move predicted to end
#: within 0.1 of the image's failure border or 0.03 of the size's is passed over for
#: the next nearest. On the same 500 recovery episodes per scenario it recovers 1999
#: of 2000 in A-D where the nearest rule alone recovers 1972 (482 of 500 in D):
#: ``benchmarks/results/demonstrator_margin/``.
DEMO_SAFETY_MARGIN: tuple[float, float] = (0.1, 0.03)

#: Builds the demonstrator of one scenario's env: ``(scenario, env) -> policy``
#: (``reset(seed=None)`` and ``act(observation, info)`` giving a discrete action).
DemonstratorFactory = Callable[[str, Any], Any]


@dataclass(frozen=True)
class Demonstrations:
    """The demonstrations of a run.

    Attributes:
        buffer: The kept episodes' transitions (its capacity is their frames).
        played: Demonstration episodes played.
        kept: Of those, the successful ones, which ``buffer`` holds.
    """

    buffer: ReplayBuffer
    played: int
    kept: int


def make_demonstrator(config: DQNConfig, env: Any = None) -> Any:
    """The ground-truth discrete IBVS for ``config``'s task (the default demonstrator).

    ``make_policy("ibvs-discrete")`` with 6 actions (recovery) or 7 (tracking,
    with hold), the oracle feature source, the pair's policy for two
    instruments, and the scope model of ``config.scope_angle_deg``, as
    ``lapctl bench`` builds its discrete IBVS (it never rolls: with ``roll``
    its actions keep their indices), and for one instrument
    :data:`DEMO_SAFETY_MARGIN` (``lapctl bench``'s ``ibvs-discrete`` has none).
    ``env`` is unused (a :data:`DemonstratorFactory` receives it).
    """
    from lapctl.evaluation.controllers import quantised_actions, scope_model
    from lapctl.policies import make_policy
    from lapctl.policies.ibvs.feature_source import OracleFeatureSource, PairOracleFeatureSource

    model = scope_model(config.scope_angle_deg)
    n_actions = quantised_actions(config.task)
    if config.instruments == 2:
        return make_policy(
            "ibvs-discrete",
            instruments=2,
            n_actions=n_actions,
            feature_source=PairOracleFeatureSource(),
            **model,
        )
    return make_policy(
        "ibvs-discrete",
        n_actions=n_actions,
        feature_source=OracleFeatureSource(),
        safety_margin=DEMO_SAFETY_MARGIN,
        **model,
    )


def demo_seed(seed: int, demo: int) -> tuple[int, int]:
    """Env reset seed and scenario draw of demonstration ``demo`` of the run with ``seed``.

    >>> from lapctl.policies.dqn.trainer import episode_seed
    >>> demo_seed(0, 5) == demo_seed(0, 5), demo_seed(0, 5) != episode_seed(0, 5)
    (True, True)
    """
    rng = np.random.default_rng([int(seed), int(demo), 0xDE30])
    env_seed, draw = rng.integers(0, 2**31 - 1, size=2)
    return int(env_seed), int(draw)


@dataclass
class _Episode:
    frames: list[np.ndarray]
    labels: list[int]
    features: list[np.ndarray]
    steps: list[tuple[int, float, bool, bool]]


def _play(env: Any, policy: Any, env_seed: int) -> tuple[_Episode, bool]:
    obs, info = env.reset(seed=env_seed)
    policy.reset(seed=policy_seed(env_seed))  # the policy's own stream, as run_episode's
    ep = _Episode([obs], [move_label(info)], [feature_target(info)], [])
    terminated = truncated = False
    reward = 0.0
    while not (terminated or truncated):
        action = int(policy.act(obs, info))
        obs, reward, terminated, truncated, info = env.step(action)
        reward = float(reward)
        ep.steps.append((action, reward, bool(terminated), bool(truncated)))
        ep.frames.append(obs)
        ep.labels.append(move_label(info))
        ep.features.append(feature_target(info))
    return ep, episode_success(info, terminated, reward)


def play_demonstrations(
    config: DQNConfig,
    seed: int,
    env_for: Callable[[str], Any],
    demonstrator: DemonstratorFactory,
    frame_shape: Sequence[int],
    on_episode: Callable[[int, int], None] | None = None,
) -> Demonstrations:
    """Play ``config.demo_episodes`` demonstrations; keep the successful ones in a buffer.

    Args:
        config: The run's config (``demo_episodes``, ``scenario``).
        seed: The run's seed (:func:`demo_seed`).
        env_for: ``scenario -> env`` (the trainer's envs).
        demonstrator: Builds each scenario's demonstrator once.
        frame_shape: The frames' shape (the replay's).
        on_episode: Called after each demonstration with ``(played, kept)``.

    Raises:
        ConfigurationError: The demonstrator succeeded in none of the episodes.
    """
    policies: dict[str, Any] = {}
    kept: list[_Episode] = []
    for k in range(config.demo_episodes):
        env_seed, draw = demo_seed(seed, k)
        scenario = draw_scenario(config.scenario, draw)
        env = env_for(scenario)
        if scenario not in policies:
            policies[scenario] = demonstrator(scenario, env)
        episode, success = _play(env, policies[scenario], env_seed)
        if success:
            kept.append(episode)
        if on_episode is not None:
            on_episode(k + 1, len(kept))
    if not kept:
        raise ConfigurationError(
            f"the demonstrator succeeded in none of {config.demo_episodes} demonstration "
            f"episode(s) of scenario {config.scenario!r}: there is nothing to learn from"
        )
    n_kept = len(kept)
    buffer = ReplayBuffer(sum(len(ep.frames) for ep in kept), frame_shape)
    queue = deque(kept)
    del kept
    while queue:  # each episode's frames are dropped once copied: one copy of them at a time
        ep = queue.popleft()
        buffer.start_episode(ep.frames[0], ep.labels[0], ep.features[0])
        for i, (action, reward, terminated, truncated) in enumerate(ep.steps, 1):
            buffer.add(
                action, reward, ep.frames[i], terminated, truncated, ep.labels[i], ep.features[i]
            )
    return Demonstrations(buffer, config.demo_episodes, n_kept)
