"""IBVS-QP policies for the lapctl environments: continuous, discrete and oracle.

All three read the joint encoders ``info["q"]`` and the goal
``info["target_features"]``, get an :class:`~lapctl.vision.InstrumentEstimate`
from a :class:`~lapctl.policies.ibvs.feature_source.FeatureSource` (or are given
one: ``act_on``) and solve one
:class:`~lapctl.policies.ibvs.controller.IBVSController` step. The tracker's
readings go through a
:class:`~lapctl.policies.ibvs.feature_source.ConsistencyGate` first (the law's arm
and camera predict where the marker can be): an estimate of a marker partly
hidden by another instrument is rejected and the policy holds, as it does when
the marker is lost. The docs page "IBVS as a quadratic program" describes the
actions and what each does when the marker is lost.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import as_finite_vector, check_keywords, check_seed
from lapctl.decision import DEFAULT_TOLERANCE, Thresholds
from lapctl.errors import ConfigurationError
from lapctl.kinematics.actions import (
    ACTION_OF_STEP,
    CONTINUOUS_JOINTS,
    CONTINUOUS_JOINTS_ROLL,
    DISCRETE_ACTIONS,
    STEP_LIMITS,
    STEP_LIMITS_ROLL,
    action_delta,
)
from lapctl.policies.ibvs.clearance import InstrumentClearanceLimit
from lapctl.policies.ibvs.controller import IBVSController, IBVSSolution
from lapctl.policies.ibvs.feature_source import (
    ConsistencyGate,
    FeatureSource,
    OracleFeatureSource,
    PairConsistencyGate,
    PairOracleFeatureSource,
    TrackerFeatureSource,
    feature_source_or_tracker,
)
from lapctl.task import HOLD_ACTION, TaskSpec
from lapctl.vision.estimate import InstrumentEstimate
from lapctl.vision.frames import MIN_FRAME_SIZE

__all__ = [
    "DEFAULT_TARGET_FEATURES",
    "DEFAULT_TOLERANCE",
    "IBVSPolicy",
    "DiscreteIBVSPolicy",
    "OracleIBVSPolicy",
]

#: The environments' goal ``(x0, y0, size0)`` (the task spec's) when ``info`` gives none.
DEFAULT_TARGET_FEATURES = Thresholds().target
#: Indices of joint5, joint6, joint8: the continuous action's components (and the
#: discrete quantisation's joints).
_ACTION_JOINTS = np.array(CONTINUOUS_JOINTS)
_ACTION_SCALE = STEP_LIMITS[_ACTION_JOINTS]
_ACTION_OF = ACTION_OF_STEP
_N_ACTIONS = len(DISCRETE_ACTIONS)  # the paper's six; HOLD_ACTION comes after them
_RETRACT = _ACTION_OF[(3, False)]
_ACTION_COLUMN = {int(j): c for c, j in enumerate(_ACTION_JOINTS)}  # joint index -> column of u


def check_observation(observation: Any) -> np.ndarray:
    """``observation`` if it is a uint8 RGB frame the tracker can read, else a ConfigurationError."""
    if not isinstance(observation, np.ndarray):
        raise ConfigurationError(
            f"observation must be a uint8 RGB array (H, W, 3), got {type(observation).__name__}"
        )
    if observation.ndim != 3 or observation.shape[2] != 3 or observation.dtype != np.uint8:
        raise ConfigurationError(
            "observation must be a uint8 RGB array (H, W, 3), got "
            f"{observation.dtype} array of shape {observation.shape}"
        )
    if min(observation.shape[:2]) < MIN_FRAME_SIZE:  # the tracker would call it "not found"
        raise ConfigurationError(
            f"observation must be at least {MIN_FRAME_SIZE}x{MIN_FRAME_SIZE} pixels, "
            f"got shape {observation.shape}"
        )
    return observation


def check_info(info: Any) -> Mapping[str, Any]:
    """``info`` if it is a mapping with the joint encoders ``q``, else a ConfigurationError."""
    if not isinstance(info, Mapping):
        raise ConfigurationError(f"info must be a mapping (the env's info dict), got {info!r}")
    if "q" not in info:
        raise ConfigurationError(
            "info must hold 'q' (the joint encoders, shape (4,)); "
            f"info has: {', '.join(map(str, info)) or 'nothing'}"
        )
    return info


class _IBVSBase:
    """What the IBVS policies share: inputs, feature source, controller, target."""

    def __init__(
        self,
        *,
        feature_source: FeatureSource | None = None,
        controller: IBVSController | None = None,
        target_features: ArrayLike | None = None,
        consistency_gate: ConsistencyGate | bool | str = "auto",
        **controller_options: Any,
    ) -> None:
        if controller is not None and controller_options:
            raise ConfigurationError("give either controller or controller options, not both")
        if controller is not None and not isinstance(controller, IBVSController):
            raise ConfigurationError(f"controller must be an IBVSController, got {controller!r}")
        self.controller = (
            controller if controller is not None else self._build_controller(controller_options)
        )
        self.feature_source: Any = (
            self._default_source() if feature_source is None else self._check_source(feature_source)
        )
        self.target_features = (
            None
            if target_features is None
            else as_finite_vector(target_features, 3, "target_features")
        )
        #: The validation gate of the feature source's readings (``None``: none).
        self.consistency_gate: Any = self._gate(consistency_gate)
        self.last_solution: IBVSSolution | None = None
        #: The estimate the last action was computed on (``None`` before the first); a recorder reads it.
        self.last_estimate: InstrumentEstimate | None = None

    def _gate(self, consistency_gate: Any) -> Any:
        if isinstance(consistency_gate, (ConsistencyGate, PairConsistencyGate)):
            return self._own_gate(consistency_gate)
        auto = isinstance(consistency_gate, str) and consistency_gate == "auto"
        if consistency_gate is False or (
            (auto or consistency_gate is True)
            and isinstance(self.feature_source, (OracleFeatureSource, PairOracleFeatureSource))
        ):
            return None  # ground truth needs no validation
        if auto or consistency_gate is True:
            return self._own_gate(
                ConsistencyGate.for_controller(
                    self.controller, endoscope_only=auto, **self._gate_options
                )
            )
        raise ConfigurationError(
            "consistency_gate must be 'auto', True, False or a ConsistencyGate "
            f"(or a PairConsistencyGate for two instruments), got {consistency_gate!r:.60}"
        )

    #: Options of the default gate beyond the rule (the pair's: its nominal size).
    _gate_options: dict[str, Any] = {}

    def _own_gate(self, gate: Any) -> ConsistencyGate:
        """A given gate as this policy's (the pair's policies make a pair gate of it)."""
        if not isinstance(gate, ConsistencyGate):
            raise ConfigurationError(
                "one instrument's consistency_gate must be a ConsistencyGate, "
                f"got {type(gate).__name__}"
            )
        return gate

    def _default_source(self) -> Any:
        """The tracker's source, with the controller's lens when it has one."""
        if self.controller.interaction.intrinsics.lens is not None:
            # the same calibration for the law and the tracker's undistortion
            return TrackerFeatureSource(camera=self.controller.interaction.intrinsics)
        return feature_source_or_tracker(None)

    def _check_source(self, feature_source: Any) -> Any:
        return feature_source_or_tracker(feature_source)

    def _build_controller(self, options: dict[str, Any]) -> IBVSController:
        check_keywords(IBVSController, options, "IBVS controller")
        return IBVSController(**options)

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: forget the tracker, the gate and the last solution (nothing is random)."""
        check_seed(seed)  # unused, but checked as every lapctl seed is
        self.feature_source.reset()
        if self.consistency_gate is not None:
            self.consistency_gate.reset()
        self.last_solution = None
        self.last_estimate = None

    def _target(self, info: Mapping[str, Any]) -> Any:
        if self.target_features is not None:
            return self.target_features
        return info.get("target_features", DEFAULT_TARGET_FEATURES)

    def _solve(
        self, observation: Any, info: Any, estimate: InstrumentEstimate | None = None
    ) -> tuple[Mapping[str, Any], IBVSSolution | None]:
        obs = check_observation(observation)
        inf = check_info(info)
        if estimate is None:
            reading = self.feature_source.read(obs, inf)
            gate = self.consistency_gate
            if gate is not None and gate.applies(inf):
                reading = gate.check(reading, inf["q"])
        elif isinstance(estimate, InstrumentEstimate):
            reading = estimate
        else:
            raise ConfigurationError(
                f"estimate must be an InstrumentEstimate, got {type(estimate).__name__}"
            )
        self.last_estimate = reading
        if not reading.found:
            self.last_solution = None
            return inf, None
        self.last_solution = self.controller.solve(
            inf["q"],
            reading.features,
            self._target(inf),
            world_T_instrument=self._instrument_pose(inf),
        )
        return inf, self.last_solution

    def _instrument_pose(self, info: Mapping[str, Any]) -> np.ndarray | None:
        return None  # ground truth: only the oracle reads it


class IBVSPolicy(_IBVSBase):
    """IBVS-QP with the continuous action of the envs (``action_mode="continuous"``).

    The features it servoes on are those of the pinhole camera: the default
    tracker source undistorts what it measures behind a lens, with the
    calibration in ``info["appearance"]`` or, without one, the lens of the
    controller's ``intrinsics``
    (:class:`~lapctl.policies.ibvs.feature_source.TrackerFeatureSource`). An
    estimate given to :meth:`act_on` must be in the pinhole camera too
    (:func:`~lapctl.policies.ibvs.feature_source.undistort_estimate`).

    Args:
        feature_source: Where the features come from; a
            :class:`~lapctl.policies.ibvs.feature_source.TrackerFeatureSource` (the
            vision pipeline, built on the first frame, with the controller's
            camera) by default.
        controller: The IBVS-QP law; built from ``controller_options`` by default.
        target_features: A fixed goal ``(x, y, size)``; ``None`` reads
            ``info["target_features"]`` (or :data:`DEFAULT_TARGET_FEATURES`).
        consistency_gate: The validation gate of the feature source's
            readings: ``"auto"`` (default) a
            :class:`~lapctl.policies.ibvs.feature_source.ConsistencyGate` of the
            controller's arm and camera for the endoscopic world's frames
            (scenario D, where a second instrument passes), ``True`` the same
            for every frame, ``False`` none, or a gate. Ground truth (an
            :class:`~lapctl.policies.ibvs.feature_source.OracleFeatureSource`)
            is not gated but by a gate given. A
            rejected reading holds, as a lost one does; an estimate given to
            :meth:`act_on` is used as it is (its giver validates it).
        **controller_options: Keyword arguments of
            :class:`~lapctl.policies.ibvs.controller.IBVSController` (``gain``,
            ``damping``, ``solver``, ``marker_diameter_m``, ...).

    Example:
        >>> import numpy as np
        >>> from lapctl.policies.ibvs.feature_source import OracleFeatureSource
        >>> policy = IBVSPolicy(feature_source=OracleFeatureSource())
        >>> frame = np.zeros((128, 128, 3), np.uint8)
        >>> a = policy.act(frame, {"q": [0.0, 0.0, 0.0, 0.05], "features": [0.0, 0.0, 0.3]})
        >>> a.dtype, a.shape, float(a[2]) < 0      # too close: pull the scope back
        (dtype('float32'), (3,), True)
    """

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> np.ndarray:
        """Continuous action (3,) float32 in [-1, 1]; zeros while the marker is lost (or rejected).

        With roll free in the controller (``step_limits`` with a roll step, e.g.
        :data:`~lapctl.kinematics.STEP_LIMITS_ROLL`: an env with ``roll=True``) the
        action has four components, roll the fourth
        (:data:`~lapctl.kinematics.CONTINUOUS_JOINTS_ROLL`).
        """
        return self.act_on(None, observation, info)

    @property
    def action_joints(self) -> tuple[int, ...]:
        """The joints of the continuous action's components, in the env's order."""
        return CONTINUOUS_JOINTS_ROLL if self.controller.step_limits[2] > 0 else CONTINUOUS_JOINTS

    def act_on(
        self, estimate: InstrumentEstimate | None, observation: Any, info: Any
    ) -> np.ndarray:
        """As :meth:`act`, on ``estimate`` instead of the feature source's reading."""
        _, sol = self._solve(observation, info, estimate)
        joints = np.array(self.action_joints)
        if sol is None:
            return np.zeros(len(joints), dtype=np.float32)
        u = sol.dq[joints] / STEP_LIMITS_ROLL[joints]
        return np.clip(u, -1.0, 1.0).astype(np.float32)


class DiscreteIBVSPolicy(_IBVSBase):
    """IBVS-QP quantised to the paper's actions (``action_mode="discrete"``).

    Rule: with ``u`` the QP step of (joint5, joint6, joint8) divided by the step
    limits, the action is the one of the six whose step is nearest to ``u``
    (Euclidean, in these units): the joint with the largest ``|u_i|``, moved in the
    sign of ``u_i`` (ties: the lower joint). With ``n_actions=7`` (the tracking
    task) the policy holds (action 6) while every feature error is inside the
    tolerance box (``|x - x0| ≤ t_x/2``, ``|y - y0| ≤ t_y/2``, ``|size - size0| ≤
    t_size/2``, with ``t`` from ``info["tolerance"]`` or :data:`DEFAULT_TOLERANCE`)
    or when the QP asks for no motion at all.

    With ``safety_margin=(m_xy, m_size)`` the chosen move must also keep the
    features inside the task's failure box (:class:`~lapctl.task.TaskSpec`:
    ``|x - x0|, |y - y0| ≤ 0.9``, size in (0.05, 0.25)) shrunk by those margins,
    as predicted by the QP's linearisation ``e + L J Δq`` of that action. When
    the nearest move's prediction leaves the shrunk box, the next nearest that
    keeps it is taken (when none does: the nearest; with ``n_actions=7`` the
    hold action is not among the fallbacks). This guards the rule's
    known failure: a large marker near the border, where the nearest move (a
    rotation towards the centre, the lower joint of a tie between clipped
    components) takes the size past its failure bound. ``None`` (the default,
    as every recorded ``ibvs-discrete`` result) is the nearest rule alone. The
    DQN's demonstrator takes
    :data:`~lapctl.policies.dqn.demos.DEMO_SAFETY_MARGIN`.

    Args:
        n_actions: 6 (recovery: the paper's actions) or 7 (tracking, with hold).
        safety_margin: ``(m_xy, m_size)``, each ≥ 0 and smaller than the failure
            box's half-widths less the tolerance's, or ``None`` (off).
        **kwargs: As :class:`IBVSPolicy`.

    Example:
        >>> from lapctl.policies.ibvs.feature_source import OracleFeatureSource
        >>> import numpy as np
        >>> policy = DiscreteIBVSPolicy(n_actions=7, feature_source=OracleFeatureSource())
        >>> frame = np.zeros((128, 128, 3), np.uint8)
        >>> policy.act(frame, {"q": [0, 0, 0, 0.05], "features": [0.0, 0.0, 0.3]})  # joint8-
        5
        >>> policy.act(frame, {"q": [0, 0, 0, 0.05], "features": [0.05, 0.0, 0.16]})  # hold
        6
    """

    #: The failure box's full widths ``m_i`` (:class:`~lapctl.task.TaskSpec`) that ``safety_margin`` shrinks.
    _failure_widths: np.ndarray = TaskSpec().max_error

    def __init__(
        self, *, n_actions: int = 6, safety_margin: ArrayLike | None = None, **kwargs: Any
    ) -> None:
        if isinstance(n_actions, bool) or n_actions not in (_N_ACTIONS, _N_ACTIONS + 1):
            raise ConfigurationError(
                f"n_actions must be {_N_ACTIONS} (recovery) or {_N_ACTIONS + 1} (tracking, with hold), "
                f"got {n_actions!r}"
            )
        self.safety_margin = self._check_safety_margin(safety_margin)
        super().__init__(**kwargs)
        self.n_actions = int(n_actions)

    @classmethod
    def _check_safety_margin(cls, margin: ArrayLike | None) -> np.ndarray | None:
        if margin is None:
            return None
        m = as_finite_vector(margin, 2, "safety_margin")
        half = cls._failure_widths / 2 - TaskSpec().tolerance / 2  # the room outside tolerance
        room = np.array([min(half[0], half[1]), half[2]])
        if np.any(m < 0) or np.any(m >= room):
            raise ConfigurationError(
                f"safety_margin (m_xy, m_size) must be >= 0 and below {room.tolist()} "
                f"(the failure box's half-widths less the tolerance's), got {m.tolist()}"
            )
        return m

    @property
    def can_hold(self) -> bool:
        """Whether the action space has the hold action (6)."""
        return self.n_actions > _N_ACTIONS

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> int:
        """Discrete action (an int in ``0..n_actions-1``), by the rule of the class docstring."""
        return self.act_on(None, observation, info)

    def act_on(self, estimate: InstrumentEstimate | None, observation: Any, info: Any) -> int:
        """As :meth:`act`, on ``estimate`` instead of the feature source's reading."""
        inf, sol = self._solve(observation, info, estimate)
        if sol is None:
            return HOLD_ACTION if self.can_hold else _RETRACT
        if self.can_hold and self._inside_tolerance(sol, inf):
            return HOLD_ACTION
        u = sol.dq[_ACTION_JOINTS] / _ACTION_SCALE
        k = int(np.argmax(np.abs(u)))
        if u[k] == 0.0 and self.can_hold:
            return HOLD_ACTION
        nearest = _ACTION_OF[(int(_ACTION_JOINTS[k]), bool(u[k] > 0.0))]
        if self.safety_margin is None or self._keeps_margin(nearest, sol, inf):
            return nearest
        # the other moves, nearest to u first: |u - s_a|^2 = |u|^2 + 1 - 2 u.s_a for the unit
        # step s_a of each move, so the order is that of -u.s_a (ties: the lower index)
        dot = [u[_ACTION_COLUMN[a.joint_index]] * np.sign(a.delta) for a in DISCRETE_ACTIONS]
        for a in sorted(range(len(DISCRETE_ACTIONS)), key=lambda i: (-dot[i], i)):
            if a != nearest and self._keeps_margin(a, sol, inf):
                return a
        return nearest

    def _keeps_margin(self, action: int, sol: IBVSSolution, info: Mapping[str, Any]) -> bool:
        """Whether ``action``'s linearised next features stay inside the failure box less ``safety_margin``."""
        assert self.safety_margin is not None
        target = as_finite_vector(self._target(info), 3, "target_features")
        e = sol.error + sol.task_jacobian @ action_delta(action)  # (x, y, log size) after the move
        off = np.abs([e[0], e[1], target[2] * np.exp(e[2]) - target[2]])
        m_xy, m_size = self.safety_margin
        half = self._failure_widths / 2
        return bool(
            off[0] <= half[0] - m_xy and off[1] <= half[1] - m_xy and off[2] <= half[2] - m_size
        )

    def _inside_tolerance(self, sol: IBVSSolution, info: Mapping[str, Any]) -> bool:
        tol = as_finite_vector(info.get("tolerance", DEFAULT_TOLERANCE), 3, "info['tolerance']")
        target = as_finite_vector(self._target(info), 3, "target_features")
        e = sol.error
        size = target[2] * np.exp(e[2])
        return bool(
            abs(e[0]) <= tol[0] / 2
            and abs(e[1]) <= tol[1] / 2
            and abs(size - target[2]) <= tol[2] / 2
        )


class OracleIBVSPolicy(IBVSPolicy):
    """IBVS-QP on ground truth: ``info["features"]`` and ``info["world_T_instrument"]``.

    The upper bound of the vision pipeline (named oracle: it reads ground truth).
    Besides the default limits it keeps the scope ``instrument_margin_m`` clear of
    the instrument shaft, whose pose only the oracle may read.

    Ground truth needs no validation: it has no ``consistency_gate``.

    Args:
        instrument_margin_m: Smallest allowed scope-to-instrument distance (m).
        **kwargs: As :class:`IBVSPolicy` (a given ``feature_source`` is refused).
    """

    #: The ground-truth source it reads (the pair's oracle reads both instruments').
    _oracle_source: type = OracleFeatureSource
    #: What it reads, for the message that refuses a ``feature_source``.
    _oracle_reads = "the oracle reads info['features']"

    def __init__(self, *, instrument_margin_m: float = 0.005, **kwargs: Any) -> None:
        if kwargs.pop("feature_source", None) is not None:
            raise ConfigurationError(f"{self._oracle_reads}; it takes no feature_source")
        self._instrument_margin_m = instrument_margin_m
        super().__init__(feature_source=self._oracle_source(), **kwargs)

    def _build_controller(self, options: dict[str, Any]) -> IBVSController:
        ctrl = super()._build_controller(options)
        if "limits" not in options:  # the defaults (with the horizon's where roll is free) and
            ctrl.limits = [*ctrl.limits, *self._clearance_limits()]  # the instruments' clearance
        return ctrl

    def _clearance_limits(self) -> list[InstrumentClearanceLimit]:
        """The clearance of the instrument, whose pose only the oracle reads."""
        return [InstrumentClearanceLimit(margin_m=self._instrument_margin_m)]

    def _instrument_pose(self, info: Mapping[str, Any]) -> np.ndarray | None:
        return instrument_pose(info.get("world_T_instrument"), "info['world_T_instrument']")


def instrument_pose(pose: Any, name: str) -> np.ndarray | None:
    """``pose`` as a finite 4x4 matrix (``None`` stays ``None``), else a ConfigurationError naming ``name``."""
    if pose is None:
        return None
    try:
        arr = np.asarray(pose, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be a finite 4x4 matrix, got {pose!r:.60}") from exc
    if arr.shape != (4, 4) or not np.isfinite(arr).all():
        raise ConfigurationError(f"{name} must be a finite 4x4 matrix, got shape {arr.shape}")
    return arr
