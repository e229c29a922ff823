"""The gated controller: vision → decision → policy (the paper's test procedure).

The docs page "Controllers" describes the pipeline: the gate holds while
:class:`lapctl.decision.MoveDecider` says "no move" (or the marker is lost) and
otherwise lets the inner policy act, on the gate's own estimate when it can.
With an IBVS inner policy the gate's estimates go through the same
:class:`~lapctl.policies.ibvs.feature_source.ConsistencyGate` as the IBVS
policy's own readings: one that the marker's motion cannot explain (another
instrument hides part of the marker) reads as lost, and the gate holds.

Two instruments: the gate's feature source gives a
:class:`~lapctl.vision.PairEstimate` and the decision is taken on the pair's
features with the pair task's thresholds (:func:`gated_ibvs_policy` with
``instruments=2``), after the inner pair policy's
:class:`~lapctl.policies.ibvs.feature_source.PairConsistencyGate` (a fresh
copy) has checked each instrument's estimate on its own. While exactly one instrument is lost the gate lets the
inner policy act (the pair IBVS re-centres the visible one and zooms out to
find the other, :mod:`lapctl.policies.ibvs.pair_policy`); with both lost it holds.
With ``focus="left"`` or ``"right"`` the decision is taken on that instrument's
estimate with the paper's thresholds, and the gate lets the inner policy act
while that one is lost and the other seen.

A pair's rejected reading does not make the camera hold at once: while the
other instrument is seen, the rejected one is servoed on its gate's prediction
(:meth:`~lapctl.policies.ibvs.feature_source.PairConsistencyGate.bridge`: the
last accepted reading moved by the camera's motion and by the marker's own
image motion then) for at most ``predict_frames`` frames, after which it reads
as lost (hidden, not lost: the gate holds). Its copy of the pair gate also
re-acquires a marker after ``reacquire_frames`` rejected readings in a row
that agree with each other
(:class:`~lapctl.policies.ibvs.feature_source.ConsistencyGate`'s
``reacquire_frames``), so that a fragment it accepted cannot lock the whole
marker out. Holding for a whole occlusion let the instruments drift out of
view in scenario D (the two-instruments page gives the benchmark).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from lapctl._validation import check_int, choice
from lapctl.decision import MoveDecider, MoveDecision, Thresholds
from lapctl.errors import ConfigurationError
from lapctl.policies.base import EstimatePolicy, Policy
from lapctl.policies.ibvs.feature_source import (
    ConsistencyGate,
    FeatureSource,
    OracleFeatureSource,
    PairConsistencyGate,
    PairOracleFeatureSource,
    PairTrackerFeatureSource,
    feature_source_or_tracker,
)
from lapctl.policies.ibvs.policy import check_observation
from lapctl.task import FOCUSES, HOLD_ACTION, INSTRUMENT_NAMES
from lapctl.vision.estimate import InstrumentEstimate
from lapctl.vision.pair_estimate import PairEstimate

__all__ = [
    "GatedController",
    "gated_ibvs_policy",
    "DEFAULT_PREDICT_FRAMES",
    "DEFAULT_REACQUIRE_FRAMES",
]

#: Frames a pair's rejected reading is servoed on its gate's prediction before the gate holds.
DEFAULT_PREDICT_FRAMES = 10
#: Rejected readings in a row, agreeing with each other, after which the pair gate's copy
#: re-acquires the marker.
DEFAULT_REACQUIRE_FRAMES = 3


class GatedController:
    """Hold while the decision module says no move; otherwise let ``policy`` act.

    Args:
        policy: The inner controller (IBVS, DQN, ...).
        thresholds: Decision thresholds (defaults of :class:`Thresholds`).
        feature_source: Where the gate's estimates come from; the vision
            tracker by default.
        hold_action: Action returned while holding: :data:`lapctl.task.HOLD_ACTION`
            (6) for the discrete tracking space, or ``"zeros"`` for the
            continuous space.
        consistency_gate: The validation gate of one instrument's estimates
            (it reads ``info["q"]``): ``"auto"`` (default) a fresh copy of the
            inner policy's ``consistency_gate`` when it has one (the IBVS
            policies; it applies where the inner one does) and
            ``feature_source`` is not ground truth (an
            :class:`~lapctl.policies.ibvs.feature_source.OracleFeatureSource`
            or its pair's), else none; ``False`` none; or a
            :class:`~lapctl.policies.ibvs.feature_source.ConsistencyGate`
            (two instruments: the inner pair policy's
            :class:`~lapctl.policies.ibvs.feature_source.PairConsistencyGate`,
            or one given, which checks each instrument on its own).
        focus: Two instruments: what the decision is taken on, ``"midpoint"``
            (the pair's features, with the pair task's thresholds) or
            ``"left"``/``"right"`` (that instrument's estimate, with the
            paper's thresholds); the env's ``info["focus"]`` must be the same.
        predict_frames: Two instruments: the most frames a reading rejected by
            the consistency gate is replaced by the gate's prediction while the
            other instrument is seen
            (:meth:`~lapctl.policies.ibvs.feature_source.PairConsistencyGate.bridge`);
            0 holds at once (an int >= 0).
        reacquire_frames: Two instruments, with ``consistency_gate="auto"``:
            the ``reacquire_frames`` of the gate's copy of the inner pair gate
            (an int >= 0; 0 never re-acquires). A gate given is used as it is.

    Attributes:
        last_estimate: The estimate of the frame :meth:`act` last saw
            (``None`` before the first); a recorder reads it.
        last_decision: The decision taken on it.

    Example:
        >>> import numpy as np
        >>> from lapctl.policies import make_policy
        >>> from lapctl.policies.ibvs.feature_source import OracleFeatureSource
        >>> gate = GatedController(make_policy("random", n_actions=7, seed=0),
        ...                        feature_source=OracleFeatureSource())
        >>> frame = np.zeros((128, 128, 3), np.uint8)
        >>> gate.act(frame, {"q": [0, 0, 0, 0.05], "features": [0.05, 0.0, 0.15]})  # inside: hold
        6
    """

    def __init__(
        self,
        policy: Policy,
        thresholds: Thresholds | None = None,
        feature_source: FeatureSource | None = None,
        hold_action: int | str = HOLD_ACTION,
        consistency_gate: ConsistencyGate | PairConsistencyGate | bool | str = "auto",
        focus: str = "midpoint",
        predict_frames: int = DEFAULT_PREDICT_FRAMES,
        reacquire_frames: int = DEFAULT_REACQUIRE_FRAMES,
    ) -> None:
        if not isinstance(policy, Policy):
            raise ConfigurationError(f"policy must have reset() and act(), got {policy!r}")
        if hold_action != "zeros" and not (
            isinstance(hold_action, int) and not isinstance(hold_action, bool)
        ):
            raise ConfigurationError(f"hold_action must be an int or 'zeros', got {hold_action!r}")
        choice(focus, FOCUSES, "focus")
        self.predict_frames = check_int(predict_frames, "predict_frames", 0)
        check_int(reacquire_frames, "reacquire_frames", 0)
        #: Two instruments: ``"midpoint"`` decides on the pair, ``"left"``/``"right"`` on that one.
        self.focus = focus
        self._k = None if focus == "midpoint" else INSTRUMENT_NAMES.index(focus)
        self.policy = policy
        self.decider = MoveDecider(thresholds)
        self.feature_source: FeatureSource = feature_source_or_tracker(feature_source)
        self.hold_action = hold_action
        self.consistency_gate = _gate_for(
            policy, consistency_gate, self.feature_source, reacquire_frames
        )
        self.last_decision: MoveDecision | None = None
        self.last_estimate: InstrumentEstimate | PairEstimate | None = None

    def reset(self, seed: int | None = None) -> None:
        """Reset the tracker, the hysteresis state and the inner policy."""
        self.feature_source.reset()
        if self.consistency_gate is not None:
            self.consistency_gate.reset()
        self.decider.reset()
        self.policy.reset(seed=seed)
        self.last_estimate = None
        self.last_decision = None

    def _hold(self) -> Any:
        if self.hold_action == "zeros":
            return np.zeros(3, dtype=np.float32)
        return self.hold_action

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> Any:
        """Hold, or the inner policy's action, as the decision module says."""
        check_observation(observation)  # a frame the tracker cannot read is not "lost"
        gate = self.consistency_gate
        q = _joints(info) if gate is not None and gate.applies(info) else None
        estimate: Any = self.feature_source.read(observation, info)
        rejected = False
        if gate is not None and q is not None:
            estimate = gate.check(estimate, q)  # a pair's gate checks each instrument
            if isinstance(gate, PairConsistencyGate) and isinstance(estimate, PairEstimate):
                h, w = np.shape(observation)[:2]
                estimate = gate.bridge(estimate, q, int(w), int(h), self.predict_frames)
                rejected = any(
                    g.rejected and not e.found for g, e in zip(gate.gates, estimate, strict=True)
                )
            else:
                rejected = bool(gate.rejected)
        k = self._k
        if (
            isinstance(estimate, PairEstimate)
            and isinstance(info, Mapping)
            and info.get("focus", self.focus) != self.focus
        ):
            raise ConfigurationError(
                f"this gated controller decides for focus {self.focus!r}; the env's focus is "
                f"{info['focus']!r} (build it with focus={info['focus']!r})"
            )
        # one lost: the inner pair policy's fallback looks for it (with a focus: the focused
        # one); one rejected by the consistency gate is hidden, not lost: hold
        if k is not None and isinstance(estimate, PairEstimate):
            decided = estimate[k]
            searching = not estimate[k].found and estimate[1 - k].found
        else:
            decided = estimate
            searching = _one_lost(estimate)
        decision = self.decider.update(decided)
        self.last_estimate = estimate
        self.last_decision = decision
        if not decision.move and (rejected or not searching):
            return self._hold()
        if isinstance(self.policy, EstimatePolicy):
            return self.policy.act_on(estimate, observation, info)
        return self.policy.act(observation, info)


def _gate_for(
    policy: Policy, consistency_gate: Any, source: Any, reacquire_frames: int = 0
) -> ConsistencyGate | PairConsistencyGate | None:
    """The gate's :class:`ConsistencyGate`, by the rule of :class:`GatedController`."""
    pair = isinstance(source, (PairTrackerFeatureSource, PairOracleFeatureSource))
    if isinstance(consistency_gate, ConsistencyGate):  # a pair's: one per instrument
        return PairConsistencyGate(consistency_gate) if pair else consistency_gate
    if isinstance(consistency_gate, PairConsistencyGate):
        if not pair:
            raise ConfigurationError(
                "a PairConsistencyGate checks two instruments' estimates: this gated controller "
                "reads one instrument (give a ConsistencyGate)"
            )
        return consistency_gate
    if consistency_gate is False:
        return None
    if not (isinstance(consistency_gate, str) and consistency_gate == "auto"):
        raise ConfigurationError(
            f"consistency_gate must be 'auto', False or a ConsistencyGate, got {consistency_gate!r:.60}"
        )
    if isinstance(source, (OracleFeatureSource, PairOracleFeatureSource)):
        return None  # ground truth needs no validation
    inner = getattr(policy, "consistency_gate", None)
    if isinstance(policy, EstimatePolicy) and isinstance(inner, PairConsistencyGate):
        # the inner policy's own gate sees only the frames it acts on; this one re-acquires
        return inner.fresh(reacquire_frames=reacquire_frames)
    if isinstance(policy, EstimatePolicy) and isinstance(inner, ConsistencyGate):
        return inner.fresh()  # the inner policy's own gate sees only the frames it acts on
    return None


def _joints(info: Any) -> Any:
    """``info["q"]``, which the consistency gate predicts the camera's motion from."""
    if not isinstance(info, Mapping) or "q" not in info:
        raise ConfigurationError(
            "the gated controller's consistency gate needs info['q'] (the joint encoders); "
            f"got {info!r:.80}"
        )
    return info["q"]


def _one_lost(estimate: Any) -> bool:
    """Whether ``estimate`` is a pair with exactly one instrument lost."""
    return isinstance(estimate, PairEstimate) and len(estimate.lost) == 1


def _pair_thresholds() -> Thresholds:
    """The pair task's thresholds, ``Thresholds.from_task(PAIR_TASK)``."""
    from lapctl.task import PAIR_TASK

    return Thresholds.from_task(PAIR_TASK)


def gated_ibvs_policy(
    *,
    instruments: int = 1,
    focus: str = "midpoint",
    n_actions: int = 7,
    thresholds: Thresholds | None = None,
    feature_source: FeatureSource | None = None,
    **kwargs: Any,
) -> GatedController:
    """``make_policy("ibvs-gated")``: the gate in front of the discrete IBVS-QP (tracking).

    Args:
        instruments: 1, or 2 for the pair (its discrete IBVS, the pair tracker's
            estimates and, by default, ``Thresholds.from_task(PAIR_TASK)``).
        focus: With two instruments, the env's focus: ``"left"`` or
            ``"right"`` decides on that instrument with the paper's thresholds
            (:class:`~lapctl.decision.Thresholds` by default).
        n_actions: The inner discrete policy's actions; 7 (with hold) for
            tracking, where the gate is meant to run.
        thresholds: Decision thresholds; the task's by default.
        feature_source: The gate's estimates; the tracker (one instrument) or
            the pair tracker (two) by default.
        **kwargs: Keyword arguments of the inner discrete IBVS policy.

    Example:
        >>> gate = gated_ibvs_policy()
        >>> type(gate.policy).__name__, gate.hold_action
        ('DiscreteIBVSPolicy', 6)
    """
    from lapctl.policies.ibvs.factory import ibvs_discrete_policy
    from lapctl.task import check_instruments

    n = check_instruments(instruments, focus)
    if isinstance(n_actions, bool) or n_actions != HOLD_ACTION + 1:
        raise ConfigurationError(
            f"the gate holds with action {HOLD_ACTION}: n_actions must be {HOLD_ACTION + 1} "
            f"(the tracking task's actions), got {n_actions!r}"
        )
    inner = ibvs_discrete_policy(instruments=n, n_actions=n_actions, **kwargs)
    if n == 2:
        from lapctl.policies.ibvs.feature_source import PairTrackerFeatureSource

        if thresholds is None and focus == "midpoint":
            thresholds = _pair_thresholds()
        if feature_source is None:
            feature_source = PairTrackerFeatureSource()  # type: ignore[assignment]
    return GatedController(inner, thresholds=thresholds, feature_source=feature_source, focus=focus)
