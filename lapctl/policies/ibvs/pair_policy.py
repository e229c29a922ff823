r"""IBVS-QP on two instruments: the pair's midpoint and spread (``make_policy("ibvs", instruments=2)``).

The features are the pair's ``(m_x, m_y, spread)`` (midpoint of the two markers
and half their distance, :func:`lapctl.task.pair_features`), servoed as ``(m_x, m_y,
log spread)`` by the same :class:`~lapctl.policies.ibvs.controller.IBVSController`,
with the same limits (joint limits, tissue clearance) and the same RCM, on the
interaction matrix of :class:`~lapctl.policies.ibvs.interaction.PairInteraction`:
the policy binds this step's two markers to it before each solve, and the
controller reads it as it reads one marker's matrix.

The goal is ``info["target_features"]`` (the pair task's ``(0, 0, 0.5)`` in an
env made with ``instruments=2, focus="midpoint"``), or :data:`PAIR_TARGET_FEATURES`.

With a focus (the env's ``info["focus"]`` is ``"left"`` or ``"right"``) the
policy serves that instrument as the single-instrument law does: its ``(x, y,
log size)`` to ``info["target_features"]`` (the paper's ``(0, 0, 0.15)``, or
:data:`~lapctl.policies.ibvs.policy.DEFAULT_TARGET_FEATURES`), and keeps the
other in view where possible with a soft term of the same QP, active only
while the other's marker is outside a band of the image and the focused one
inside its tolerance box (``info["tolerance"]``), which hard rows then keep it
in (:class:`~lapctl.policies.ibvs.in_view.InViewTerm`: the primary task fixes
the three free joints' step, so it has no null space to put the other in).

The tracker's readings go through a
:class:`~lapctl.policies.ibvs.feature_source.PairConsistencyGate` first (one
:class:`~lapctl.policies.ibvs.feature_source.ConsistencyGate` per instrument,
by the single-instrument policies' rule: ``consistency_gate="auto"`` checks
scenario D's frames, where the untracked clutter instrument passes in front of
the markers): a reading of one marker that the camera's motion cannot explain
reads as that marker lost, and the policy holds that step, as the
single-instrument policies do (it does not take the fallback below: the camera
stays still while the hidden marker's gate widens); with a focus, only a
rejected focused marker holds, a rejected other one reads as lost.

When one instrument is lost (out of view, or the tracker lost it) the policy
falls back to the visible one: it re-centres it and zooms out, i.e. servoes
that marker's ``(x, y, log size)`` to ``(0, 0, log(lost_zoom_out · size))``
(by default a fifth smaller each step, so the scope retracts until the other
marker comes back into view and the pair law takes over). Both lost: as one
lost marker today (zeros; the discrete policy holds or retracts).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from lapctl._validation import as_finite_vector, finite
from lapctl.errors import ConfigurationError
from lapctl.policies.ibvs.clearance import InstrumentClearanceLimit
from lapctl.policies.ibvs.controller import IBVSController, IBVSSolution, SecondaryTask
from lapctl.policies.ibvs.feature_source import (
    PairConsistencyGate,
    PairFeatureSource,
    PairOracleFeatureSource,
    PairTrackerFeatureSource,
)
from lapctl.policies.ibvs.in_view import (
    DEFAULT_IN_VIEW_BAND,
    DEFAULT_IN_VIEW_WEIGHT,
    DEFAULT_KEEP_MARGIN,
    InViewTerm,
)
from lapctl.policies.ibvs.interaction import PairInteraction
from lapctl.policies.ibvs.limits import ArmState, QPInequalities
from lapctl.policies.ibvs.policy import (
    DEFAULT_TARGET_FEATURES,
    DEFAULT_TOLERANCE,
    DiscreteIBVSPolicy,
    IBVSPolicy,
    OracleIBVSPolicy,
    check_info,
    check_observation,
    instrument_pose,
)
from lapctl.task import FOCUSES, INSTRUMENT_NAMES, PAIR_TASK
from lapctl.vision.pair_estimate import PairEstimate

__all__ = [
    "PAIR_TARGET_FEATURES",
    "DEFAULT_LOST_ZOOM_OUT",
    "PairIBVSPolicy",
    "PairDiscreteIBVSPolicy",
    "PairOracleIBVSPolicy",
]

#: The pair's goal ``(m_x, m_y, spread)`` when ``info`` gives none: the target of
#: :data:`lapctl.task.PAIR_TASK`, ``(0, 0, 0.5)``.
PAIR_TARGET_FEATURES: tuple[float, ...] = tuple(float(v) for v in PAIR_TASK.target)
#: Size ratio the visible marker is servoed to per step while the other is lost.
DEFAULT_LOST_ZOOM_OUT = 0.8


class _PairIBVS:
    """What the pair policies share; mixed in before an IBVS policy class."""

    controller: IBVSController
    feature_source: Any
    consistency_gate: Any
    target_features: np.ndarray | None
    last_solution: IBVSSolution | None
    last_estimate: Any

    def _init_pair(self, lost_zoom_out: float, in_view: InViewTerm) -> None:
        z = finite(lost_zoom_out, "lost_zoom_out", 0.0, strict=True)
        if not z < 1.0:
            raise ConfigurationError(f"lost_zoom_out must be in (0, 1), got {lost_zoom_out!r}")
        self.lost_zoom_out = z
        #: The other instrument's soft in-view term with a focus (``focus="left"|"right"``).
        self.in_view = in_view
        self._serving = False  # whether the last step served the task (not the fallback)
        inner = self.controller.interaction
        self.pair_interaction = PairInteraction(inner.intrinsics, inner.marker_diameter_m)
        # the controller reads the bound pair's matrix as it reads one marker's
        self.controller.interaction = self.pair_interaction  # type: ignore[assignment]

    #: The pair's markers are seen at other depths than the paper's one marker (near ones
    #: larger and faster): the default gate's motion allowance scales with the size above 0.15.
    _gate_options: dict[str, Any] = {"nominal_size": float(DEFAULT_TARGET_FEATURES[2])}

    def _own_gate(self, gate: Any) -> Any:
        """A given gate as the pair's: a :class:`PairConsistencyGate`, or one made of a single gate."""
        if isinstance(gate, PairConsistencyGate):
            return gate
        return PairConsistencyGate(gate)  # the right's: a fresh copy of it

    def _default_source(self) -> Any:
        intrinsics = self.controller.interaction.intrinsics
        return PairTrackerFeatureSource(camera=intrinsics if intrinsics.lens is not None else None)

    def _check_source(self, feature_source: Any) -> Any:
        if not isinstance(feature_source, PairFeatureSource):
            raise ConfigurationError(
                "feature_source must have reset() and read(observation, info) giving a "
                f"PairEstimate, got {feature_source!r:.80}"
            )
        return feature_source

    def _target(self, info: Mapping[str, Any], focused: bool = False) -> Any:
        if self.target_features is not None:
            return self.target_features
        default = DEFAULT_TARGET_FEATURES if focused else PAIR_TARGET_FEATURES
        return info.get("target_features", default)

    def _instrument_pose(self, info: Mapping[str, Any]) -> np.ndarray | None:
        return None  # ground truth: only the oracle reads it

    def _in_view_task(
        self, focused: np.ndarray, target: Any, other: np.ndarray, info: Mapping[str, Any]
    ) -> SecondaryTask | None:
        """The other instrument's in-view task (:class:`~lapctl.policies.ibvs.in_view.InViewTerm`)."""
        t = as_finite_vector(target, 3, "target_features")
        if not t[2] > 0.0:
            return None  # the controller refuses the target
        tol = as_finite_vector(info.get("tolerance", DEFAULT_TOLERANCE), 3, "info['tolerance']")
        e = (focused[0] - t[0], focused[1] - t[1], math.log(focused[2] / t[2]))
        L = self.pair_interaction.point.matrix(other)
        return self.in_view.task(L, other[:2], e, tol, float(t[2]))

    def _focus(self, info: Mapping[str, Any]) -> int | None:
        """The index of the instrument the env's ``info["focus"]`` serves, ``None`` for the midpoint."""
        focus = info.get("focus", "midpoint")
        if focus == "midpoint":
            return None
        if focus not in INSTRUMENT_NAMES:
            raise ConfigurationError(
                f"info['focus'] must be one of {', '.join(FOCUSES)}, got {focus!r:.40}"
            )
        return INSTRUMENT_NAMES.index(focus)

    def _solve(
        self, observation: Any, info: Any, estimate: Any = None
    ) -> tuple[Mapping[str, Any], IBVSSolution | None]:
        obs = check_observation(observation)
        inf = check_info(info)
        k = self._focus(inf)
        reading = self.feature_source.read(obs, inf) if estimate is None else estimate
        if not isinstance(reading, PairEstimate):
            raise ConfigurationError(
                "the pair's estimate must be a PairEstimate (left, right), got "
                f"{type(reading).__name__}"
            )
        gate = self.consistency_gate
        rejected: tuple[str, ...] = ()
        if estimate is None and gate is not None and gate.applies(inf):
            reading = gate.check(reading, inf["q"])  # a rejected reading reads as lost
            rejected = gate.rejected
        self.last_estimate = reading
        self._serving = False
        pose = self._instrument_pose(inf)
        secondary = None
        if rejected and (k is None or INSTRUMENT_NAMES[k] in rejected):
            # hold, as one instrument's policies do: the camera stays still while the
            # hidden marker's gate widens (its prediction is exact for a still camera)
            self.last_solution = None
            return inf, None
        if k is None and reading.found:  # the midpoint: the pair's features
            f = self.pair_interaction.bind(reading.left.features, reading.right.features)
            target = self._target(inf)
            self._serving = True
        elif k is not None and reading[k].found:  # a focus: that one, the other in view
            f = self.pair_interaction.bind_one(reading[k].features)
            target = self._target(inf, focused=True)
            other = reading[1 - k]
            if other.found:
                secondary = self._in_view_task(f, target, other.features, inf)
            self._serving = True
        elif len(reading.lost) == 1:  # the fallback: re-centre the visible one, zoom out
            visible = reading.right if reading.lost == ("left",) else reading.left
            f = self.pair_interaction.bind_one(visible.features)
            target = (0.0, 0.0, float(visible.features[2]) * self.lost_zoom_out)
        else:
            self.last_solution = None
            return inf, None
        self.last_solution = self.controller.solve(
            inf["q"], f, target, world_T_instrument=pose, secondary=secondary
        )
        return inf, self.last_solution


class PairIBVSPolicy(_PairIBVS, IBVSPolicy):
    """IBVS-QP on the pair's features with the continuous action (``make_policy("ibvs", instruments=2)``).

    The module docstring gives the law, the goal and the fallback when one
    instrument is lost.

    Args:
        feature_source: A :class:`~lapctl.policies.ibvs.feature_source.PairFeatureSource`;
            the pair tracker (two colour models) by default.
        lost_zoom_out: Size ratio the visible marker is servoed to while the
            other is lost, in (0, 1).
        in_view_band: With a focus, the band ``|x|, |y| <= b`` of the image the
            other instrument is kept inside where possible
            (:class:`~lapctl.policies.ibvs.in_view.InViewTerm`), in (0, 1].
        in_view_weight: With a focus, the weight of that soft term (> 0).
        keep_margin: With a focus, the share of the focused instrument's
            tolerance half-widths the term may take it to, in (0, 1].
        **kwargs: As :class:`~lapctl.policies.ibvs.policy.IBVSPolicy`
            (``target_features`` is the goal of what it serves: the pair's
            ``(m_x, m_y, spread)``, or with a focus the focused instrument's
            ``(x, y, size)``).

    Example:
        >>> from lapctl.policies.ibvs.feature_source import PairOracleFeatureSource
        >>> policy = PairIBVSPolicy(feature_source=PairOracleFeatureSource())
        >>> frame = np.zeros((128, 128, 3), np.uint8)
        >>> info = {"q": [0.0, 0.0, 0.0, 0.05],
        ...         "instruments": ({"features": [-0.2, 0.0, 0.15]}, {"features": [0.2, 0.0, 0.15]})}
        >>> a = policy.act(frame, info)        # spread 0.2 < 0.5: move the scope in
        >>> a.dtype, bool(a[2] > 0)
        (dtype('float32'), True)
    """

    def __init__(
        self,
        *,
        feature_source: PairFeatureSource | None = None,
        lost_zoom_out: float = DEFAULT_LOST_ZOOM_OUT,
        in_view_band: float = DEFAULT_IN_VIEW_BAND,
        in_view_weight: float = DEFAULT_IN_VIEW_WEIGHT,
        keep_margin: float = DEFAULT_KEEP_MARGIN,
        **kwargs: Any,
    ) -> None:
        super().__init__(feature_source=feature_source, **kwargs)  # type: ignore[arg-type]
        self._init_pair(lost_zoom_out, InViewTerm(in_view_band, in_view_weight, keep_margin))

    def act_on(self, estimate: Any, observation: Any, info: Any) -> np.ndarray:
        """As :meth:`act`, on ``estimate`` (a :class:`~lapctl.vision.PairEstimate`)."""
        return super().act_on(estimate, observation, info)


class PairDiscreteIBVSPolicy(_PairIBVS, DiscreteIBVSPolicy):
    """The pair's IBVS-QP quantised to the paper's actions (``make_policy("ibvs-discrete", instruments=2)``).

    The rule of :class:`~lapctl.policies.ibvs.policy.DiscreteIBVSPolicy` on the
    pair's features: with the hold action it holds while the midpoint and the
    spread are inside the tolerance box (``info["tolerance"]``: the pair task's
    in an env with ``instruments=2``), never while an instrument is lost; with a
    focus, while the focused instrument's features are inside the paper's box
    (the env's ``info["tolerance"]``), never while it is lost.

    Args:
        n_actions: 6 (recovery) or 7 (tracking, with hold).
        feature_source: As :class:`PairIBVSPolicy`.
        lost_zoom_out: As :class:`PairIBVSPolicy`.
        in_view_band: As :class:`PairIBVSPolicy`.
        in_view_weight: As :class:`PairIBVSPolicy`.
        keep_margin: As :class:`PairIBVSPolicy`.
        **kwargs: As :class:`~lapctl.policies.ibvs.policy.IBVSPolicy`.
    """

    def __init__(
        self,
        *,
        n_actions: int = 6,
        feature_source: PairFeatureSource | None = None,
        lost_zoom_out: float = DEFAULT_LOST_ZOOM_OUT,
        in_view_band: float = DEFAULT_IN_VIEW_BAND,
        in_view_weight: float = DEFAULT_IN_VIEW_WEIGHT,
        keep_margin: float = DEFAULT_KEEP_MARGIN,
        **kwargs: Any,
    ) -> None:
        if kwargs.get("safety_margin") is not None:
            raise ConfigurationError(
                "safety_margin is one instrument's rule (its failure box); the pair keeps its "
                "markers in view with keep_margin and in_view_band"
            )
        super().__init__(n_actions=n_actions, feature_source=feature_source, **kwargs)  # type: ignore[arg-type]
        self._init_pair(lost_zoom_out, InViewTerm(in_view_band, in_view_weight, keep_margin))

    def _inside_tolerance(self, sol: IBVSSolution, info: Mapping[str, Any]) -> bool:
        if not self._serving:
            return False  # the fallback is moving to find the lost instrument
        return super()._inside_tolerance(sol, info)


class _PoseClearance(InstrumentClearanceLimit):
    """The instrument clearance of a second instrument, whose pose is set each step."""

    pose: np.ndarray | None = None

    def compute_qp_inequalities(self, state: ArmState) -> QPInequalities | None:
        if self.pose is None:
            return None
        return super().compute_qp_inequalities(state._replace(world_T_instrument=self.pose))


class PairOracleIBVSPolicy(PairIBVSPolicy, OracleIBVSPolicy):
    """The pair's IBVS-QP on ground truth (``make_policy("ibvs-oracle", instruments=2)``).

    Reads ``info["instruments"][i]["features"]`` (the upper bound of the
    pair's vision) and keeps the scope ``instrument_margin_m`` clear of both
    instruments' shafts (``info["instruments"][i]["world_T_instrument"]``):
    :class:`~lapctl.policies.ibvs.policy.OracleIBVSPolicy` on the pair's law.

    Args:
        instrument_margin_m: Smallest allowed scope-to-instrument distance (m).
        **kwargs: As :class:`PairIBVSPolicy` (a given ``feature_source`` is refused).
    """

    _oracle_source = PairOracleFeatureSource
    _oracle_reads = "the pair oracle reads info['instruments']"
    _second: _PoseClearance | None = None

    def _clearance_limits(self) -> list[InstrumentClearanceLimit]:
        self._second = _PoseClearance(margin_m=self._instrument_margin_m)
        return [*super()._clearance_limits(), self._second]

    def _instrument_pose(self, info: Mapping[str, Any]) -> np.ndarray | None:
        poses = [
            instrument_pose(
                inst.get("world_T_instrument") if isinstance(inst, Mapping) else None,
                f"info['instruments'][{i}]['world_T_instrument']",
            )
            for i, inst in enumerate(info.get("instruments", ()))
        ]
        if self._second is not None:
            self._second.pose = poses[1] if len(poses) > 1 else None
        return poses[0] if poses else None
