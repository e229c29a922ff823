"""Training configuration of the DQN and its two presets, ``paper`` and ``improved``.

``paper`` is Sect. 6.1 of Yu et al. (2022) exactly; the docs' *The learned
controller* page explains ``improved``. This module does not import torch.

>>> paper = DQNConfig.from_preset("paper")
>>> (paper.learning_rate, paper.gamma, paper.epsilon_end, paper.batch_size)
(0.002, 0.9, 0.1, 64)
>>> paper.with_overrides(episodes=10).episodes
10
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from dataclasses import dataclass
from typing import Any

from lapctl._validation import check_int, choice, finite
from lapctl.errors import ConfigurationError
from lapctl.task import SCENARIOS as _TASK_SCENARIOS
from lapctl.task import TASKS, check_hardware, check_instruments

__all__ = [
    "DQNConfig",
    "PRESETS",
    "DEMO_FLAGS",
    "TASKS",
    "SCENARIOS",
    "OPTIMIZERS",
    "LOSSES",
    "PRECISIONS",
    "scenario_pool",
    "draw_scenario",
]

#: The task's scenarios and ``"mixed"`` (training draws one per episode). A config's
#: ``scenario`` may also be a mix written out (:func:`scenario_pool`), e.g. ``"A,B,C,D"``.
SCENARIOS: tuple[str, ...] = (*_TASK_SCENARIOS, "mixed")
#: What ``"mixed"`` draws from: A, B and C, as the shipped models were trained (never D).
_MIXED: tuple[str, ...] = ("A", "B", "C")
OPTIMIZERS: tuple[str, ...] = ("rmsprop", "adam")
LOSSES: tuple[str, ...] = ("mse", "huber")
PRECISIONS: tuple[str, ...] = ("fp32", "bf16")


#: Fields of earlier versions' configs that :meth:`DQNConfig.from_dict` drops.
_RETIRED_FIELDS: frozenset[str] = frozenset(
    "checkpoint_every checkpoint_replay snapshot_every tensorboard prioritized_replay "
    "priority_alpha priority_beta_start priority_beta_steps priority_epsilon".split()
)

#: Largest ``image_size`` a config or a model may name (the paper's is 128).
MAX_IMAGE_SIZE = 1024

#: Largest ``replay_capacity``: ten million frames, 490 GB of 128 px frames.
MAX_REPLAY_CAPACITY = 10_000_000

#: The integer fields :meth:`DQNConfig.__post_init__` checks: ``(name, low, high)``.
_INT_FIELDS: tuple[tuple[str, int, int | None], ...] = (
    ("max_steps", 1, None),
    ("episodes", 1, None),
    ("batch_size", 1, None),
    ("replay_capacity", 2, MAX_REPLAY_CAPACITY),
    ("learning_starts", 0, None),
    ("train_every", 1, None),
    ("target_update_every", 1, None),
    ("epsilon_decay_steps", 0, None),
    ("n_step", 1, None),
    ("num_threads", 1, None),
    ("demo_episodes", 0, None),
    ("pretrain_updates", 0, None),
)
#: The float fields it checks: ``(name, low, high, strict)`` (``strict``: ``> low``).
_FLOAT_FIELDS: tuple[tuple[str, float, float | None, bool], ...] = (
    ("learning_rate", 0.0, None, True),
    ("gamma", 0.0, 1.0, False),
    ("epsilon_start", 0.0, 1.0, False),
    ("epsilon_end", 0.0, 1.0, False),
    ("move_loss_weight", 0.0, None, False),
    ("feature_loss_weight", 0.0, None, False),
    ("failed_start_replay", 0.0, 1.0, False),
    ("hard_start_fraction", 0.0, 1.0, False),
    ("max_grad_norm", 0.0, None, True),
    ("demo_fraction", 0.0, 1.0, False),
    ("demo_margin", 0.0, None, False),
    ("demo_loss_weight", 0.0, None, False),
    ("expert_label_weight", 0.0, None, False),
)
#: Of those, the ones that may be ``None``.
_OPTIONAL_FIELDS: frozenset[str] = frozenset({"max_steps", "num_threads", "max_grad_norm"})


#: The demonstrations' and expert labels' settings (fixed for a run), and their
#: ``lapctl train`` flags.
DEMO_FLAGS = {
    "demo_episodes": "--demo-episodes",
    "demo_fraction": "--demo-fraction",
    "demo_margin": "--demo-margin",
    "demo_loss_weight": "--demo-loss-weight",
    "pretrain_updates": "--pretrain-updates",
    "expert_label_weight": "--expert-label-weight",
}


@dataclass(frozen=True)
class DQNConfig:
    """Every hyperparameter of one DQN training run.

    Attributes:
        preset: Name of the preset the values came from (``"paper"``,
            ``"improved"`` or ``"custom"``); informative only.
        task: ``"recover"`` (``lapctl/LapRecover-v0``, six actions) or
            ``"track"`` (``lapctl/LapTrack-v0``, seven actions with hold).
        scenario: ``"A"``, ``"B"``, ``"C"``, ``"D"``, ``"mixed"`` (one of A, B
            and C drawn at random for every episode), or a mix written out: two or
            more scenarios joined by commas in the order A, B, C, D, e.g.
            ``"A,B,C,D"`` (:func:`scenario_pool`).
        image_size: Side of the square observation in pixels (a multiple of 32).
        max_steps: Episode step limit passed to the env; ``None`` keeps the
            env's default.
        episodes: Number of training episodes.
        optimizer: ``"rmsprop"`` or ``"adam"`` (torch defaults otherwise).
        learning_rate: Optimiser step size.
        gamma: Discount factor.
        batch_size: Transitions per update.
        replay_capacity: Frames the replay buffer holds (one slot per frame).
        learning_starts: Environment steps before the first update.
        train_every: Environment steps between two updates.
        target_update_every: Updates between two copies of the online network
            into the target network.
        epsilon_start: Exploration probability at step 0.
        epsilon_end: Exploration probability after the decay.
        epsilon_decay_steps: Environment steps of the linear decay from
            ``epsilon_start`` to ``epsilon_end`` (0: constant ``epsilon_end``).
        double_dqn: Select the bootstrap action with the online network
            (van Hasselt et al., 2016) instead of the target's own max.
        n_step: Length of the multi-step return.
        loss: TD loss, ``"mse"`` (the paper's squared error) or ``"huber"``.
        max_grad_norm: Clip the global gradient norm to this value; ``None``
            disables clipping.
        move_loss_weight: Weight of the move head's cross-entropy against the
            threshold decision's labels; 0 leaves the move head untrained.
        num_threads: ``torch.set_num_threads`` for training; ``None`` keeps
            torch's default.
        failed_start_replay: Probability that an episode starts again from a
            start an earlier episode failed from (up to 512 kept, each
            replayed once); 0: every start is fresh.
        hard_start_fraction: Probability that an episode starts from a hard
            start (:func:`~lapctl.policies.dqn.labels.is_hard_start`) of the
            env's own distribution; recover task only. With
            ``failed_start_replay`` too, this draw comes second and wins.
        random_warmup: Act uniformly at random until ``learning_starts`` steps.
        feature_loss_weight: Weight of an auxiliary, training-only linear head
            on the trunk regressing the ground-truth features
            (:func:`~lapctl.policies.dqn.labels.feature_target`); 0: off.
        precision: ``"fp32"`` or ``"bf16"``: the update's network passes in
            bfloat16 mixed precision (``torch.autocast``); acting is float32.
        arm: The arm holding the scope (:data:`lapctl.kinematics.ARM_NAMES`),
            passed to the env as ``arm=``.
        scope_angle_deg: The scope's angle, 0, 30 or 45 (the env's
            ``scope_angle_deg=``).
        roll: Whether roll+ and roll- join the discrete actions (the env's
            ``roll=``, passed explicitly: a config never leaves it to the env's
            default, so a 30° scope trains without roll unless ``roll`` is true).
        instruments: Tracked instruments in the scene, 1 (the paper's task) or
            2 (the pair: the env's ``instruments=``).
        focus: With two instruments, what the camera serves: ``"midpoint"``
            (the pair's features), ``"left"`` or ``"right"`` (the env's ``focus=``).
        randomize: Scenario D's appearance randomisation (the env's
            ``randomize=True``: a look, light, noise, smoke, lens and marker hue
            drawn at each reset from its seed, :mod:`lapctl.sim.appearance`) in
            every D episode, the in-training evaluation's too; needs D in
            ``scenario`` (A to C have no randomisation and are made as without it).
        augment_shift: DrQ's random shift (Kostrikov, Yarats and Fergus, 2021) in
            every gradient update: each sampled observation and, independently,
            each next observation is padded by this many pixels (its border
            repeated) and cropped back at a random offset
            (:func:`~lapctl.policies.dqn.augment.random_shift`); at most
            ``image_size // 8``; 0: off (the update without augmentation). Acting
            and evaluation see the frames unshifted.
        demo_episodes: Demonstration episodes (DQfD, Hester et al., 2018) played
            before the first training episode by the ground-truth discrete IBVS
            (:func:`~lapctl.policies.dqn.demos.make_demonstrator`, training only);
            the successful ones are kept in a replay buffer of their own, never
            overwritten (:mod:`lapctl.policies.dqn.demos`). 0: off, and the
            four fields below are unused.
        demo_fraction: Share of every update's batch drawn from the
            demonstrations (rounded to whole transitions), the rest from the
            agent's own replay; 0 to 1.
        demo_margin: The large-margin loss's margin ``l`` (Q units): the
            demonstrator's action must beat every other by this much (the
            expert labels' loss too).
        demo_loss_weight: Weight of the large-margin loss on the batch's
            demonstration part (0: TD only, on the demonstrations too).
        pretrain_updates: Updates on demonstrations alone before the first
            environment step (needs ``demo_episodes``).
        expert_label_weight: Expert labels on the agent's own states (DAgger's
            labelling, Ross et al., 2011): in every training episode the
            demonstrator is asked what it would do in each state the agent
            visits (never executed), its action is stored with the frame, and
            the update adds this weight times the large-margin loss
            (``demo_margin``) on the batch's agent transitions that carry one.
            A privileged signal of training time only, with or without
            ``demo_episodes``; 0: off.
    """

    preset: str = "paper"
    task: str = "recover"
    scenario: str = "A"
    image_size: int = 128
    max_steps: int | None = None
    episodes: int = 8000
    optimizer: str = "rmsprop"
    learning_rate: float = 0.002
    gamma: float = 0.9
    batch_size: int = 64
    replay_capacity: int = 20000
    learning_starts: int = 200
    train_every: int = 5
    target_update_every: int = 200
    epsilon_start: float = 0.1
    epsilon_end: float = 0.1
    epsilon_decay_steps: int = 0
    double_dqn: bool = False
    n_step: int = 1
    loss: str = "mse"
    max_grad_norm: float | None = None
    move_loss_weight: float = 1.0
    num_threads: int | None = None
    failed_start_replay: float = 0.0
    hard_start_fraction: float = 0.0
    random_warmup: bool = False
    feature_loss_weight: float = 0.0
    precision: str = "fp32"
    arm: str = "lapctl-8"
    scope_angle_deg: int = 0
    roll: bool = False
    instruments: int = 1
    focus: str = "midpoint"
    randomize: bool = False
    augment_shift: int = 0
    demo_episodes: int = 0
    demo_fraction: float = 0.25
    demo_margin: float = 0.8
    demo_loss_weight: float = 1.0
    pretrain_updates: int = 0
    expert_label_weight: float = 0.0

    def __post_init__(self) -> None:
        choice(self.task, TASKS, "task")
        pool = scenario_pool(self.scenario)
        choice(self.optimizer, OPTIMIZERS, "optimizer")
        choice(self.loss, LOSSES, "loss")
        choice(self.precision, PRECISIONS, "precision")
        # the checked values are stored: a numpy number becomes the Python one JSON takes
        store = functools.partial(object.__setattr__, self)
        store("image_size", check_image_size(self.image_size))
        store("scope_angle_deg", _check_arm_and_scope(self.arm, self.scope_angle_deg))
        store("instruments", check_instruments(self.instruments, self.focus))
        for name, low, high in _INT_FIELDS:
            value = getattr(self, name)
            if value is not None or name not in _OPTIONAL_FIELDS:
                store(name, check_int(value, name, low, high))
        for name, bottom, top, strict in _FLOAT_FIELDS:
            value = getattr(self, name)
            if value is not None or name not in _OPTIONAL_FIELDS:
                store(name, finite(value, name, bottom, strict, top, numbers_only=True))
        if self.failed_start_replay >= 1.0:
            raise ConfigurationError(
                f"failed_start_replay must be in [0, 1), got {self.failed_start_replay}"
            )
        if self.hard_start_fraction > 0 and self.task != "recover":
            raise ConfigurationError(
                "hard_start_fraction is for the recover task (a tracking episode starts "
                f"centred, never hard), got task {self.task!r}"
            )
        if self.hard_start_fraction > 0 and self.instruments != 1:
            raise ConfigurationError(
                "hard_start_fraction is for one instrument (a hard start is one marker's: "
                f"large and near the border), got instruments={self.instruments}"
            )
        for field in dataclasses.fields(self):
            if field.type in ("bool", bool) and not isinstance(getattr(self, field.name), bool):
                raise ConfigurationError(
                    f"{field.name} must be true or false, got {getattr(self, field.name)!r}"
                )
        if self.randomize and "D" not in pool:
            raise ConfigurationError(
                "randomize is scenario D's appearance randomisation: it needs D in the "
                f"scenario ('D' or a mix such as 'A,B,C,D'), got scenario {self.scenario!r}"
            )
        store(
            "augment_shift", check_int(self.augment_shift, "augment_shift", 0, self.image_size // 8)
        )
        if self.demo_episodes == 0:  # a demonstration setting without demonstrations does nothing
            unused = ["demo_fraction", "demo_loss_weight"]
            if self.expert_label_weight == 0:  # the expert labels' loss has this margin too
                unused.insert(1, "demo_margin")
            given = [
                f"{name}={getattr(self, name)!r}"
                for name in unused
                if getattr(self, name) != getattr(type(self), name)
            ]
            if given:
                raise ConfigurationError(
                    f"{', '.join(given)} set without demonstrations: it needs demo_episodes > 0"
                )
        if self.pretrain_updates > 0 and self.demo_episodes == 0:
            raise ConfigurationError(
                f"pretrain_updates ({self.pretrain_updates}) trains on demonstrations: it "
                "needs demo_episodes > 0"
            )
        if self.demo_episodes > 0 and self.demo_fraction > 0 and self.demo_batch_size == 0:
            raise ConfigurationError(
                f"demo_fraction {self.demo_fraction} of batch_size {self.batch_size} is no whole "
                f"transition: give at least {1 / self.batch_size:.4g} (1 / batch_size), or 0 "
                "(demonstrations in pretraining only)"
            )
        if self.demo_episodes > 0 and self.demo_batch_size == 0 and self.pretrain_updates == 0:
            raise ConfigurationError(
                "demo_episodes > 0 with demo_fraction 0 and no pretrain_updates: the "
                "demonstrations would never be learnt from; give demo_fraction > 0 or "
                "pretrain_updates > 0"
            )
        if self.batch_size > self.replay_capacity:
            raise ConfigurationError(
                f"batch_size ({self.batch_size}) must not exceed replay_capacity "
                f"({self.replay_capacity})"
            )

    @property
    def n_actions(self) -> int:
        """Discrete actions of the task: 6 for recovery, 7 (with hold) for tracking, +2 with roll.

        The env's own count (:class:`lapctl.sim.action_maps.DiscreteActionMap`).
        """
        from lapctl.sim.action_maps import DiscreteActionMap

        return int(DiscreteActionMap(with_hold=self.task == "track", roll=self.roll).space.n)

    @property
    def demo_batch_size(self) -> int:
        """Transitions of each update's batch drawn from the demonstrations (0 without them).

        ``batch_size * demo_fraction`` rounded half up; the rest come from the replay.

        >>> DQNConfig(batch_size=32, demo_episodes=10).demo_batch_size, DQNConfig().demo_batch_size
        (8, 0)
        """
        if self.demo_episodes == 0:
            return 0
        return int(math.floor(self.batch_size * self.demo_fraction + 0.5))

    def epsilon(self, step: int) -> float:
        """Exploration probability after ``step`` environment steps (linear decay).

        >>> cfg = DQNConfig.from_preset("improved")
        >>> cfg.epsilon(0) == cfg.epsilon_start, cfg.epsilon(10**9) == cfg.epsilon_end
        (True, True)
        """
        if self.epsilon_decay_steps <= 0:
            return self.epsilon_end
        frac = max(step, 0) / self.epsilon_decay_steps
        if frac >= 1.0:
            return self.epsilon_end
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)

    @classmethod
    def from_preset(cls, name: str, **overrides: Any) -> DQNConfig:
        """Return the preset ``name`` (``"paper"`` or ``"improved"``) with ``overrides``."""
        if not isinstance(name, str) or name not in PRESETS:
            raise ConfigurationError(f"unknown preset {name!r}; allowed: {', '.join(PRESETS)}")
        return PRESETS[name].with_overrides(**overrides)

    def with_overrides(self, **overrides: Any) -> DQNConfig:
        """Return a copy with the given fields replaced (and validated)."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ConfigurationError(
                f"unknown DQN config field(s) {', '.join(unknown)}; "
                f"allowed: {', '.join(sorted(names))}"
            )
        return dataclasses.replace(self, **overrides)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON dictionary of every field."""
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        """The configuration as a JSON string (sorted keys)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DQNConfig:
        """Inverse of :meth:`to_dict`; earlier versions' retired fields are dropped.

        Raises:
            ConfigurationError: Not a mapping of known fields, or prioritised replay.
        """
        if not isinstance(data, dict):
            raise ConfigurationError(f"a DQN config must be a dict, got {type(data).__name__}")
        if not all(isinstance(k, str) for k in data):
            raise ConfigurationError(f"a DQN config's keys must be field names, got {list(data)!r}")
        if data.get("prioritized_replay", False) is not False:
            raise ConfigurationError(
                "this config asks for prioritized_replay, which lapctl no longer has (the "
                "prioritised replay buffer was removed: no recorded result used it)"
            )
        kept = {k: v for k, v in data.items() if k not in _RETIRED_FIELDS}
        return cls().with_overrides(**kept)

    @classmethod
    def from_json(cls, text: str) -> DQNConfig:
        """Inverse of :meth:`to_json`."""
        try:
            data = json.loads(text)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(f"a DQN config must be JSON: {exc}") from exc
        return cls.from_dict(data)


def scenario_pool(scenario: str) -> tuple[str, ...]:
    """The scenarios a config's ``scenario`` draws its episodes from, in draw order.

    One scenario draws only itself; ``"mixed"`` draws A, B and C; a mix written
    out, two or more of :data:`lapctl.task.SCENARIOS` joined by commas in that
    order (no spaces), draws those. A, B and C together are spelled ``"mixed"``
    only, so that every mix has one name.

    >>> scenario_pool("B"), scenario_pool("mixed"), scenario_pool("A,B,C,D")
    (('B',), ('A', 'B', 'C'), ('A', 'B', 'C', 'D'))

    Raises:
        ConfigurationError: Anything else, saying what is allowed.
    """
    if scenario == "mixed":
        return _MIXED
    if scenario in _TASK_SCENARIOS:
        return (scenario,)
    allowed = (
        f"allowed: {', '.join(SCENARIOS)} (A, B and C), or two or more of "
        f"{', '.join(_TASK_SCENARIOS)} joined by commas in that order, e.g. 'A,B,C,D'"
    )
    if not isinstance(scenario, str) or "," not in scenario:
        raise ConfigurationError(f"unknown scenario {scenario!r}; {allowed}")
    parts = tuple(scenario.split(","))
    if not all(p in _TASK_SCENARIOS for p in parts):
        raise ConfigurationError(
            f"scenario {scenario!r}: {', '.join(repr(p) for p in parts if p not in _TASK_SCENARIOS)}"
            f" is no scenario; {allowed}"
        )
    ordered = tuple(s for s in _TASK_SCENARIOS if s in parts)
    if parts != ordered:
        raise ConfigurationError(
            f"scenario {scenario!r}: name each scenario of a mix once, in the order "
            f"{', '.join(_TASK_SCENARIOS)}: {','.join(ordered)!r}"
        )
    if parts == _MIXED:
        raise ConfigurationError(
            f"scenario {scenario!r} is named 'mixed' (as the shipped models were trained): "
            "pass 'mixed'"
        )
    return parts


def draw_scenario(scenario: str, draw: int) -> str:
    """The scenario of the episode (or evaluation episode) with number ``draw``: ``pool[draw % n]``.

    ``draw`` is the episode's draw (:func:`~lapctl.policies.dqn.trainer.episode_seed`),
    or an evaluation episode's index, which so takes the mix's scenarios in turn.

    >>> [draw_scenario("mixed", i) for i in range(4)], draw_scenario("C", 7)
    (['A', 'B', 'C', 'A'], 'C')
    """
    pool = scenario_pool(scenario)
    return pool[int(draw) % len(pool)]


def _check_arm_and_scope(arm: Any, scope_angle_deg: Any) -> int:
    """The scope angle as an int; refuse an unknown arm or scope angle.

    (The kinematics is imported only for another arm.)
    """
    if not isinstance(arm, str):
        raise ConfigurationError(f"arm must be an arm's name, got {arm!r}")
    angle = check_int(scope_angle_deg, "scope_angle_deg", 0)
    check_hardware(arm, angle)
    return angle


def check_image_size(value: Any) -> int:
    """``value`` as an int image side: a multiple of 32 in ``[32, MAX_IMAGE_SIZE]``, else raise."""
    check_int(value, "image_size", 32, high=MAX_IMAGE_SIZE)
    if value % 32:
        raise ConfigurationError(
            f"image_size must be a multiple of 32 (five 2x2 poolings), got {value}"
        )
    return int(value)


#: The two presets. ``paper`` is Sect. 6.1 of the paper exactly.
PRESETS: dict[str, DQNConfig] = {
    "paper": DQNConfig(),
    "improved": DQNConfig(
        preset="improved",
        episodes=1000,
        optimizer="adam",
        learning_rate=5e-4,
        gamma=0.95,
        batch_size=32,
        replay_capacity=20000,
        learning_starts=500,
        train_every=2,
        target_update_every=200,
        epsilon_start=1.0,
        epsilon_end=0.0,
        epsilon_decay_steps=5000,
        double_dqn=True,
        n_step=3,
        loss="huber",
        max_grad_norm=10.0,
        move_loss_weight=0.5,
        feature_loss_weight=1.0,
    ),
}
