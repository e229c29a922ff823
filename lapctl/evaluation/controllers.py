"""The controllers the benchmark compares, and how each is built for a cell.

==================  ===========  ===========================================================
name                action mode  what it is
==================  ===========  ===========================================================
``random``          discrete     uniform random actions (the floor)
``ibvs``            continuous   IBVS-QP on the vision tracker's features
``ibvs-discrete``   discrete     the same QP step quantised to the paper's six actions
``ibvs-gated``      discrete     vision → threshold decision → discrete IBVS (track only)
``ibvs-oracle``     continuous   IBVS-QP on ground-truth features (a reference, not a
                                 controller one could deploy)
``dqn``             discrete     the DQN from raw images; in tracking it holds while its
                                 move head says "no move" (the paper's test procedure; the
                                 shipped model's move head always says "move", see its card)
``autocamera``      continuous   the dVRK autocamera rule (two instruments only); privileged:
                                 it reads the tool tips' ground-truth positions
==================  ===========  ===========================================================

With two instruments (a cell with ``instruments=2``,
:data:`PAIR_CONTROLLERS`) the IBVS controllers are built with
``instruments=2`` (the pair's features from the two-colour tracker); the DQN
runs a model trained on the pair (``--dqn-model``; a model trained for another
instrument count or focus is refused, by its stored config); the autocamera
rule runs only there. The pair tracker follows the two markers; in scenario C (no marker)
the IBVS controllers track both instruments' tips instead
(:class:`lapctl.vision.PairTipTracker`), and the DQN does not run the pair
(:data:`PAIR_C_CONTROLLERS` do).

On another arm or scope (a cell with ``arm=`` or ``scope_angle_deg=``), the
model-based controllers compute with the env's scope model (a
:class:`~lapctl.kinematics.LaparoscopeArm` with the cell's scope angle: the
camera Jacobian, the horizon); an oblique scope's env adds the roll actions
(``roll`` on), which the discrete controllers and ``random`` play from the env's
own action list. The continuous IBVS controllers and the autocamera rule do not
roll yet, except the IBVS-QP with one instrument (its fourth component): on an
oblique scope the others are refused (:func:`unsupported`). The DQN runs the
cells whose env has its model's actions: the shipped model (no roll) a 0° scope,
a model trained with ``roll=True`` (``lapctl train --set roll=true``) an oblique
one (:func:`dqn_model_hardware` reads what a model was trained with).

In scenario C (no marker) the vision-based controllers track the instrument
tip (:class:`lapctl.vision.InstrumentTipTracker`) and convert the jaw to the
point where the marker would be (:class:`lapctl.vision.InstrumentGeometry`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from lapctl.errors import ConfigurationError
from lapctl.policies.base import Policy, make_policy
from lapctl.task import ENV_OPTION_DEFAULTS, HOLD_ACTION, SCENARIOS, default_roll

__all__ = [
    "CONTROLLERS",
    "DEFAULT_CONTROLLERS",
    "build_controller",
    "dqn_model_hardware",
    "parse_dqn_model",
    "supports",
    "unsupported",
    "PAIR_CONTROLLERS",
    "PAIR_DEFAULT_CONTROLLERS",
    "PAIR_ONLY_CONTROLLERS",
    "FOCUS_CONTROLLERS",
    "GROUND_TRUTH_CONTROLLERS",
    "PAIR_C_CONTROLLERS",
    "PRIVILEGED_CONTROLLERS",
    "ROLL_LESS_CONTINUOUS",
    "DQNTrackPolicy",
    "dqn_image_size",
    "check_dqn_instruments",
    "quantised_actions",
    "scope_model",
]


def quantised_actions(task: str) -> int:
    """The discrete IBVS's action count: the paper's six, and hold in tracking."""
    return 7 if task == "track" else 6


def scope_model(scope_angle_deg: int) -> dict[str, Any]:
    """The IBVS policies' scope model of an env with this scope angle, as keyword arguments.

    ``{}`` (the policies' default arm) at 0°, else ``{"arm": LaparoscopeArm(...)}`` with the
    angle: the camera Jacobian and horizon of the env's scope.
    """
    if scope_angle_deg == 0:
        return {}
    from lapctl.kinematics import LaparoscopeArm

    return {"arm": LaparoscopeArm(scope_angle_deg=scope_angle_deg)}


CONTROLLERS: tuple[str, ...] = (
    "random",
    "ibvs",
    "ibvs-discrete",
    "ibvs-gated",
    "ibvs-oracle",
    "dqn",
    "autocamera",
)
#: The controllers of ``lapctl bench`` without ``--controllers`` (the DQN joins when its model exists).
DEFAULT_CONTROLLERS: tuple[str, ...] = ("random", "ibvs", "ibvs-discrete", "ibvs-gated", "dqn")
#: The controllers that run two instruments (the DQN with a model trained on the pair,
#: ``--dqn-model``: the shipped models see one instrument).
PAIR_CONTROLLERS: tuple[str, ...] = (
    "random",
    "autocamera",
    "ibvs",
    "ibvs-discrete",
    "ibvs-gated",
    "ibvs-oracle",
    "dqn",
)
#: ``lapctl bench --instruments 2`` without ``--controllers``.
PAIR_DEFAULT_CONTROLLERS: tuple[str, ...] = (
    "random",
    "autocamera",
    "ibvs",
    "ibvs-discrete",
    "ibvs-gated",
)
#: The pair's controllers that serve ``focus="left"|"right"`` (the focused instrument centred at
#: the paper's size, the other kept in view where possible): every pair controller but autocamera.
FOCUS_CONTROLLERS: tuple[str, ...] = tuple(c for c in PAIR_CONTROLLERS if c != "autocamera")
#: The controllers that run only two instruments.
PAIR_ONLY_CONTROLLERS: tuple[str, ...] = ("autocamera",)
#: The controllers that read no image.
GROUND_TRUTH_CONTROLLERS: tuple[str, ...] = ("random", "autocamera", "ibvs-oracle")
#: The controllers that run the pair in scenario C (no marker): those that read no image and
#: the IBVS controllers on both tips (:class:`lapctl.vision.PairTipTracker`; on the default
#: arm with a 0° scope only); not the DQN (the bench plays it where the markers are).
PAIR_C_CONTROLLERS: tuple[str, ...] = (
    *GROUND_TRUTH_CONTROLLERS,
    "ibvs",
    "ibvs-discrete",
    "ibvs-gated",
)
#: The controllers that read ground truth as a deployed system could (the tips' positions from
#: the instrument arms' kinematics, as the dVRK does): every table marks them "(privileged)".
PRIVILEGED_CONTROLLERS: frozenset[str] = frozenset({"autocamera"})
#: Continuous controllers whose action has no roll component: an oblique scope's env
#: (roll on) refuses their three-component actions (the IBVS-QP rolls with one instrument).
ROLL_LESS_CONTINUOUS: tuple[str, ...] = ("autocamera",)


def dqn_image_size(model_path: str | Path | None = None) -> int:
    """Input image size of a DQN model file (the shipped one when ``None``).

    Raises:
        CheckpointError: When the file is missing or not a lapctl model.
    """
    from lapctl.policies.dqn.checkpoint import load_model
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    return int(
        load_model(DEFAULT_MODEL_PATH if model_path is None else model_path).network.image_size
    )


#: The env options :func:`dqn_model_hardware` reads (a model's task and hardware, not its look).
_HARDWARE: tuple[str, ...] = ("instruments", "focus", "arm", "scope_angle_deg")


def dqn_model_hardware(model_path: str | Path | None = None) -> dict[str, Any]:
    """The ``arm``, ``scope_angle_deg``, ``roll``, ``instruments`` and ``focus`` of a DQN model.

    From the model's stored config (the shipped model when ``None``): what it was
    trained on. A model whose file carries no config is the paper's (lapctl-8, 0°,
    no roll, one instrument).

    Raises:
        CheckpointError: When the file is missing or not a lapctl model.
    """
    from lapctl.policies.dqn.checkpoint import load_model
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    config = load_model(DEFAULT_MODEL_PATH if model_path is None else model_path).config
    if config is None:  # the envs' defaults, without roll
        return {**{k: ENV_OPTION_DEFAULTS[k] for k in _HARDWARE}, "roll": False}
    return {k: getattr(config, k) for k in (*_HARDWARE, "roll")}


def check_dqn_instruments(
    model_path: str | Path | None, instruments: int, focus: str = "midpoint"
) -> None:
    """Refuse a DQN model (the shipped one when ``None``) trained for another instrument count or focus.

    Raises:
        CheckpointError: When the file is missing or not a lapctl model.
        ConfigurationError: As :func:`lapctl.policies.dqn.policy.check_trained_instruments`.
    """
    from lapctl.policies.dqn.checkpoint import load_model
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH, check_trained_instruments

    path = DEFAULT_MODEL_PATH if model_path is None else model_path
    check_trained_instruments(load_model(path).config, path, instruments, focus)


def parse_dqn_model(spec: str) -> str | dict[str, str]:
    """A ``--dqn-model`` value: one model ``PATH``, or one per scenario ``A=PATH,...,D=PATH``.

    >>> parse_dqn_model("runs/dqn/model.safetensors")
    'runs/dqn/model.safetensors'
    >>> parse_dqn_model("A=a.safetensors,C=c.safetensors")
    {'A': 'a.safetensors', 'C': 'c.safetensors'}

    A value whose parts are not all ``SCENARIO=`` entries (A to D) is one path.

    Raises:
        ConfigurationError: An empty value or path, a path mixed with
            ``SCENARIO=PATH`` entries, or a scenario named twice.
    """
    spec = spec.strip()
    if not spec:
        raise ConfigurationError("--dqn-model needs a PATH or A=PATH,B=PATH,C=PATH")
    parts = [part.strip() for part in spec.split(",")]
    if not all("=" in part and part.split("=", 1)[0].strip() in SCENARIOS for part in parts):
        if any(part.split("=", 1)[0].strip() in SCENARIOS for part in parts if "=" in part):
            raise ConfigurationError(
                f"--dqn-model {spec!r} mixes a path with SCENARIO=PATH entries; give one "
                "PATH, or A=PATH,B=PATH,C=PATH"
            )
        return spec
    models: dict[str, str] = {}
    for part in parts:
        scenario, path = (x.strip() for x in part.split("=", 1))
        if scenario in models:
            raise ConfigurationError(f"--dqn-model names scenario {scenario} twice")
        if not path:
            raise ConfigurationError(f"--dqn-model gives no path for scenario {scenario}")
        models[scenario] = path
    return models


def supports(controller: str, task: str) -> bool:
    """Whether ``controller`` runs on ``task`` (the gate needs the hold action of tracking)."""
    return not (controller == "ibvs-gated" and task != "track")


def unsupported(cell: Any, dqn_roll: bool = False) -> str | None:
    """Why ``cell`` (a :class:`~lapctl.evaluation.cells.Cell`) cannot run, or ``None`` if it can.

    ``dqn_roll``: whether the cell's DQN model has the roll actions
    (:func:`dqn_model_hardware`); it runs the cells whose env has them (an oblique
    scope's, roll on) and no other.

    Besides :func:`supports`: the autocamera rule
    steers a pair only and serves its midpoint, not ``focus="left"`` or ``"right"``
    (:data:`FOCUS_CONTROLLERS` serve those); with two instruments scenario C (no
    marker) runs only :data:`PAIR_C_CONTROLLERS`, and those that read an image only on
    the default arm with a 0° scope (the tip tracker's shaft directions).

    >>> from lapctl.evaluation.cells import Cell
    >>> unsupported(Cell("autocamera", "recover", "A"))
    "controller 'autocamera' steers the camera to a pair of instruments: it needs two"
    >>> unsupported(Cell("ibvs", "recover", "A")) is None
    True
    """
    name, pair = cell.controller, cell.option("instruments") == 2
    if not supports(name, cell.task):
        return f"controller {name!r} does not run the {cell.task!r} task"
    if pair and name not in PAIR_CONTROLLERS:
        return f"controller {name!r} does not run two instruments"
    if not pair and name in PAIR_ONLY_CONTROLLERS:
        return f"controller {name!r} steers the camera to a pair of instruments: it needs two"
    focus = cell.option("focus")
    if pair and focus != "midpoint" and name not in FOCUS_CONTROLLERS:
        return (
            f"controller {name!r} serves the pair's midpoint, not focus {focus!r} (the "
            f"controllers that serve a focus: {', '.join(FOCUS_CONTROLLERS)})"
        )
    angle = cell.option("scope_angle_deg")
    if name == "dqn" and default_roll(angle) != dqn_roll:
        if dqn_roll:
            return (
                f"controller 'dqn' does not run a {angle} deg scope: its model has the roll "
                "actions, which that scope's env has not"
            )
        return (
            f"controller 'dqn' does not run a {angle} deg scope (the roll actions are on "
            "there): its model has no roll actions (give one trained with roll, --dqn-model)"
        )
    rolls_not = (*ROLL_LESS_CONTINUOUS, *(("ibvs", "ibvs-oracle") if pair else ()))
    if angle != 0 and name in rolls_not:
        return (
            f"controller {name!r} does not run a {angle} deg scope (the roll actions are on "
            "there): its continuous action has no roll component yet"
        )
    if pair and cell.scenario == "C" and name not in PAIR_C_CONTROLLERS:
        return (
            f"controller {name!r} does not run two instruments in scenario C: the bench "
            "plays the pair's DQN in the scenarios with markers (in C "
            f"{', '.join(PAIR_C_CONTROLLERS)} run the pair)"
        )
    hardware = (cell.option("arm"), angle) != (ENV_OPTION_DEFAULTS["arm"], 0)
    if pair and cell.scenario == "C" and name not in GROUND_TRUTH_CONTROLLERS and hardware:
        return (
            f"controller {name!r} does not run two instruments in scenario C on the "
            f"{cell.option('arm')} arm with a {angle} deg scope: the pair's tip tracker tells "
            "the instruments apart by their shafts' directions in the image, measured on "
            f"the {ENV_OPTION_DEFAULTS['arm']} arm with a 0 deg scope only"
        )
    return None


def _tracker_source(scenario: str) -> Any:
    from lapctl.policies.ibvs.feature_source import TrackerFeatureSource

    if scenario == "C":
        from lapctl.vision import InstrumentGeometry, InstrumentTipTracker

        geometry = InstrumentGeometry()  # converts the tracked jaw to the marker point

        def factory(frame: np.ndarray) -> Any:
            return InstrumentTipTracker.from_reference(frame, geometry=geometry)

        return TrackerFeatureSource(tracker_factory=factory)
    return TrackerFeatureSource()


class DQNTrackPolicy:
    """The DQN in the tracking task: hold (action 6) unless the move head says move.

    Args:
        dqn: A :class:`lapctl.policies.dqn.policy.DQNController` with six Q outputs.
    """

    def __init__(self, dqn: Any) -> None:
        self.dqn = dqn

    def reset(self, seed: int | None = None) -> None:
        """Reset the inner policy."""
        self.dqn.reset(seed=seed)

    @property
    def last_decision(self) -> Any:
        """The DQN's decision on the frame it last saw (both heads), for a recorder."""
        return self.dqn.last_decision

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> int:
        """Hold, or the greedy Q action."""
        d = self.dqn.decide(observation)
        if self.dqn.n_actions > HOLD_ACTION:  # a model trained with the hold action decides itself
            return int(d.action)
        return int(d.action) if d.move else HOLD_ACTION


def build_controller(
    name: str,
    task: str,
    scenario: str,
    dqn_model: str | Path | None = None,
    seed: int = 0,
    dqn_precision: str = "fp32",
    dqn_runtime: str = "torch",
    env_options: Mapping[str, Any] | None = None,
) -> tuple[Policy, str]:
    """Build controller ``name`` for a cell; returns ``(policy, action_mode)``.

    ``dqn_precision`` and ``dqn_runtime`` are :class:`~lapctl.policies.dqn.policy.DQNController`'s;
    ``env_options`` are the cell's env options (:attr:`~lapctl.evaluation.cells.Cell.env_options`),
    from which the controller takes what it must match (``instruments``).

    Raises:
        ConfigurationError: An unknown controller, or a cell it cannot run (:func:`unsupported`).
    """
    from lapctl.evaluation.cells import Cell, cell_options

    if name not in CONTROLLERS:
        raise ConfigurationError(f"unknown controller {name!r}; allowed: {', '.join(CONTROLLERS)}")
    cell = Cell(name, task, scenario, options=cell_options(env_options))
    dqn: Any = None
    if name == "dqn":  # loaded once: its stored config says which cells it runs
        dqn = make_policy(
            "dqn", model_path=dqn_model, num_threads=1, precision=dqn_precision, runtime=dqn_runtime
        )
    why = unsupported(cell, dqn_roll=dqn is not None and bool(getattr(dqn.config, "roll", False)))
    if why is not None:
        raise ConfigurationError(why)
    from lapctl.sim.action_maps import DiscreteActionMap

    angle = cell.option("scope_angle_deg")
    roll = default_roll(angle)  # the envs' default
    n_actions = quantised_actions(task)  # the paper's actions (and hold) the QP quantises to
    if name == "random":
        n_all = len(DiscreteActionMap(task == "track", roll=roll).names)
        return make_policy("random", n_actions=n_all, seed=seed), "discrete"
    model = scope_model(angle)  # the camera Jacobian and horizon of the cell's scope
    # the continuous IBVS-QP rolls where the env does (its fourth action component)
    rolling: dict[str, Any] = {}
    if roll and name in ("ibvs", "ibvs-oracle"):
        from lapctl.kinematics import STEP_LIMITS_ROLL

        rolling = {"step_limits": STEP_LIMITS_ROLL}
    if name == "autocamera":
        return make_policy("autocamera", action_mode="continuous", **model), "continuous"
    if cell.option("instruments") == 2 and name != "dqn":  # the DQN's model knows its task
        return _pair_controller(name, n_actions, model, cell.option("focus"), scenario)
    if name == "ibvs":
        source = _tracker_source(scenario)
        return make_policy("ibvs", feature_source=source, **model, **rolling), "continuous"
    if name == "ibvs-oracle":
        return make_policy("ibvs-oracle", **model, **rolling), "continuous"
    if name == "ibvs-discrete":
        return (
            make_policy(
                "ibvs-discrete",
                n_actions=n_actions,
                feature_source=_tracker_source(scenario),
                **model,
            ),
            "discrete",
        )
    if name == "ibvs-gated":
        from lapctl.policies.gated import GatedController

        inner = make_policy("ibvs-discrete", n_actions=n_actions, **model)
        return GatedController(inner, feature_source=_tracker_source(scenario)), "discrete"
    # dqn: a model trained on one instrument plays one, a pair's the pair (its stored config says)
    dqn.check_instruments(cell.option("instruments"), cell.option("focus"))
    return (DQNTrackPolicy(dqn) if task == "track" else dqn), "discrete"


def _pair_tracker_source(scenario: str) -> dict[str, Any]:
    """The pair's feature source for ``scenario``, as keyword arguments of the policy.

    ``{}`` (the policies' default: the two markers' colours), but in C, where
    :class:`lapctl.vision.PairTipTracker` tracks both tips.
    """
    if scenario != "C":
        return {}
    from lapctl.policies.ibvs.feature_source import PairTrackerFeatureSource
    from lapctl.vision import PairTipTracker

    def factory(frame: np.ndarray) -> Any:
        return PairTipTracker()  # each tip converted to its hidden marker's point

    return {"feature_source": PairTrackerFeatureSource(tracker_factory=factory)}


def _pair_controller(
    name: str, n_actions: int, model: dict[str, Any], focus: str, scenario: str
) -> tuple[Policy, str]:
    """The IBVS controllers on two instruments (their pair tracker is their default source).

    The IBVS policies read the focus from the env's ``info``; the gate decides for ``focus``.
    """
    if name == "ibvs-oracle":
        return make_policy(name, instruments=2, **model), "continuous"
    source = _pair_tracker_source(scenario)
    if name == "ibvs":
        return make_policy(name, instruments=2, **source, **model), "continuous"
    gated = {"focus": focus} if name == "ibvs-gated" else {}
    return (
        make_policy(name, instruments=2, n_actions=n_actions, **gated, **source, **model),
        "discrete",
    )
