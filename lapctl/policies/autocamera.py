r"""The da Vinci Research Kit's autocamera rule (Eslamian et al., IJMRCAS 2020) for two instruments.

The rule as its published code (``careslab/autocamera``,
``scripts/autocamera_algorithm.py``) computes it, re-implemented for the lapctl
arm:

* **Pointing**, every cycle: the scope is turned so that its optical axis goes
  through the 3-D midpoint of the two tool tips, the insertion held (the code's
  ``point_towards_midpoint``, method 1: it rotates the scope direction onto the
  keyhole-to-midpoint line, keeps the insertion length and solves the inverse
  kinematics). There is no dead zone on pan and tilt (the code's
  ``pan_tilt_deadzone_radius`` is commented out of use).
* **Zoom by zones** (``zoom_fitness2``): the two tips are projected into the
  image and their 2-D midpoint taken; a tool's distance ``d`` (px) from that
  midpoint, compared with fractions of the image width ``W``, gives the zone:
  *inner* when ``d < r W``, *outer* when ``d > (r + r_d) W``, the *dead zone*
  between (:func:`zoom_zone`). Inner zooms in (insertion +1 mm per cycle),
  outer zooms out (-1 mm), the dead zone does nothing.
* **Dwell** (``zones_times`` and ``track_tool_times``): a zoom happens only when
  the tools have stayed in the same zone *and* both tools have been still for
  the dwell time, 0.3 s. Entering the dead zone resets both zone timers; a tool
  that moved since the last cycle restarts its own stillness timer. "Moved" is
  a displacement of at least 1 mm per cycle, 5 mm when the camera zoomed at
  the last cycle (:class:`ZoomDwell`, :class:`ToolStillness`).

Differences from the published code, and why:

* Time is counted in control steps of the env (0.1 s, so the dwell of 0.3 s
  is 3 steps: a zoom at the third step after the zone was entered, once both
  tools have been still for 3 steps), not by the wall clock, so that an
  episode is reproducible.
* The code measures stillness on each arm's joint vector (threshold 0.001,
  0.005 while zooming, mixed rad and m); lapctl has no instrument arms, so the
  same thresholds are applied to each tip's displacement in metres.
* The code's zone widths are ``zoom_innerzone_radius = 0.1`` and
  ``zoom_deadzone_radius = 0.2`` (set at run time from its GUI or
  ``config/autocamera.conf``); lapctl's defaults, 0.08 and 0.08, are those of
  lapctl's issue 23 for its 128-px image and are arguments.
* The published code positions the camera arm directly (inverse kinematics);
  the env moves at most ±2° per joint and ±10 mm per step, so the step
  towards the pointing solution is clipped to the env's action.
* A tip at or behind the lens plane cannot be projected; it counts as outside
  the image, i.e. the outer zone (zoom out).

The rule reads the tips' world positions ``info["instruments"][i]["tip_world"]``
(ground truth: privileged, as on the dVRK, where they come from the instrument
arms' kinematics, not from the image) and the joint encoders ``info["q"]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

from lapctl._validation import as_finite_vector, check_int, check_seed, choice, finite, positive
from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError
from lapctl.kinematics.actions import (
    ACTION_OF_STEP,
    CONTINUOUS_JOINTS,
    DISCRETE_ACTIONS,
    STEP_LIMITS,
)
from lapctl.kinematics.arm import LaparoscopeArm
from lapctl.task import ACTION_MODES, HOLD_ACTION

__all__ = [
    "AutocameraPolicy",
    "ToolStillness",
    "Zone",
    "ZoomDwell",
    "nearest_discrete_action",
    "zoom_zone",
    "DEFAULT_INNER_ZONE",
    "DEFAULT_DEAD_ZONE",
    "ZOOM_STEP_M",
    "DWELL_S",
]

Zone = Literal["inner", "dead", "outer"]

#: Inner-zone radius, fraction of the image width (issue 23; the published code's default is 0.1).
DEFAULT_INNER_ZONE = 0.08
#: Dead-zone width beyond the inner zone, fraction of the image width (the code's default: 0.2).
DEFAULT_DEAD_ZONE = 0.08
#: Insertion change of one zoom cycle (m): the published code's 0.001.
ZOOM_STEP_M = 0.001
#: How long the tools must stay in a zone and be still before a zoom (s): the code's 0.3.
DWELL_S = 0.3
#: Tip displacement per cycle below which a tool counts as still (m), and while zooming.
STILL_THRESHOLD_M = 0.001
ZOOMING_STILL_THRESHOLD_M = 0.005

_ACTION_JOINTS = np.array(CONTINUOUS_JOINTS)  # joint5, joint6, joint8: the continuous action
_ACTION_SCALE = STEP_LIMITS[_ACTION_JOINTS]
_PAN_TILT = np.array([0, 1])
_ACTION_OF = ACTION_OF_STEP
_RETRACT = _ACTION_OF[(3, False)]


def zoom_zone(
    tool_px: Any,
    other_px: Any,
    width_px: float,
    *,
    inner_zone: float = DEFAULT_INNER_ZONE,
    dead_zone: float = DEFAULT_DEAD_ZONE,
) -> Zone:
    """The zoom zone of two tools' image points (the published ``zoom_fitness2``).

    With ``m`` the 2-D midpoint of the two points and ``d = |tool - m|`` (px):
    ``"inner"`` when ``d < inner_zone * width_px``, ``"outer"`` when
    ``d > (inner_zone + dead_zone) * width_px``, else ``"dead"`` (both borders
    belong to the dead zone). ``d`` is half the tools' distance, the same for
    either tool.

    Args:
        tool_px: ``(u, v)`` of the first tool (px).
        other_px: ``(u, v)`` of the second tool (px).
        width_px: Image width (px).
        inner_zone: Inner-zone radius, fraction of the width.
        dead_zone: Dead-zone width, fraction of the width.

    Example:
        >>> zoom_zone((60, 64), (68, 64), 128)     # d = 4 px < 0.08 * 128 = 10.24
        'inner'
        >>> zoom_zone((50, 64), (78, 64), 128)     # d = 14 px, in [10.24, 20.48]
        'dead'
        >>> zoom_zone((40, 64), (88, 64), 128)     # d = 24 px > 20.48
        'outer'
    """
    a = as_finite_vector(tool_px, 2, "tool_px")
    b = as_finite_vector(other_px, 2, "other_px")
    w = positive(width_px, "width_px")
    r = finite(inner_zone, "inner_zone", 0.0) * w
    dr = finite(dead_zone, "dead_zone", 0.0) * w
    d = 0.5 * float(np.linalg.norm(a - b))  # |a - (a + b) / 2|, the same for either tool
    if d < r:
        return "inner"
    if d > r + dr:
        return "outer"
    return "dead"


class ToolStillness:
    """How many control steps each tool has been still (the code's ``track_tool_times``).

    A tool moved when its tip was displaced by at least the threshold since the
    last step; a moved tool's count restarts at 0, a still one's grows by 1.
    The first reading of an episode counts 0 (the code starts the tool's timer
    there).

    Args:
        n_tools: Number of tools.

    Example:
        >>> s = ToolStillness(2)
        >>> tips = [[0, 0, 0], [0.05, 0, 0]]
        >>> [s.update(tips, 0.001).tolist() for _ in range(3)]
        [[0, 0], [1, 1], [2, 2]]
        >>> s.update([[0, 0, 0.002], [0.05, 0, 0]], 0.001).tolist()   # the first moved 2 mm
        [0, 3]
    """

    def __init__(self, n_tools: int = 2) -> None:
        self.n_tools = check_int(n_tools, "n_tools", 1)
        self.reset()

    def reset(self) -> None:
        """Forget the tools' last positions."""
        self._last: np.ndarray | None = None
        self._still = np.zeros(self.n_tools, dtype=np.int64)

    def update(self, tips: Any, threshold_m: float) -> np.ndarray:
        """Feed this step's tip positions ``(n_tools, 3)``; returns each tool's still steps."""
        p = np.asarray(tips, dtype=float)
        if p.shape != (self.n_tools, 3) or not np.isfinite(p).all():
            raise ConfigurationError(
                f"tips must be {self.n_tools} finite 3-D points, got shape {p.shape}"
            )
        th = finite(threshold_m, "threshold_m", 0.0)
        if self._last is not None:
            moved = np.linalg.norm(p - self._last, axis=1) >= th
            self._still = np.where(moved, 0, self._still + 1)
        self._last = p.copy()
        return self._still.copy()


class ZoomDwell:
    """The zone timers: zoom only after ``dwell_steps`` in one zone with the tools still.

    :meth:`update` returns +1 (zoom in: insert), -1 (zoom out: retract) or 0.
    The step a zone is entered starts its timer and gives 0; each further step
    in it adds one; from ``dwell_steps`` on, every step zooms while the tools
    are still. The dead zone resets the timers (and never zooms); moving from
    one zone straight to the other restarts the timer there.

    Args:
        dwell_steps: Steps in a zone before a zoom (3: 0.3 s at the env's 0.1 s).

    Example:
        >>> d = ZoomDwell(3)
        >>> [d.update("inner", True) for _ in range(5)]
        [0, 0, 0, 1, 1]
        >>> d.update("dead", True), d.update("outer", True), d.update("outer", False)
        (0, 0, 0)
    """

    def __init__(self, dwell_steps: int = 3) -> None:
        self.dwell_steps = check_int(dwell_steps, "dwell_steps", 0)
        self.reset()

    def reset(self) -> None:
        """Clear both zone timers."""
        self._zone: Zone | None = None
        self._steps = 0

    @property
    def steps_in_zone(self) -> int:
        """Steps since the current zone was entered (0 in the dead zone)."""
        return self._steps

    def update(self, zone: Zone, tools_still: bool) -> int:
        """Feed this step's zone and whether both tools are still; returns the zoom."""
        zone = choice(zone, ("inner", "dead", "outer"), "zone")  # type: ignore[assignment]
        if zone == "dead":
            self._zone, self._steps = None, 0
            return 0
        if zone != self._zone:
            self._zone, self._steps = zone, 0
            return 0
        self._steps += 1
        if self._steps >= self.dwell_steps and bool(tools_still):
            return 1 if zone == "inner" else -1
        return 0


def nearest_discrete_action(u: Any, n_actions: int) -> int:
    """The discrete action whose joint step is nearest to ``u`` (Euclidean, step units).

    ``u`` is the step of (joint5, joint6, joint8) divided by the per-step limits
    (2°, 2°, 10 mm), i.e. a continuous action. Each of the six actions is a unit
    step of one joint, so the nearest is the joint with the largest ``|u_i|`` in
    the sign of ``u_i`` (ties: the lower joint). With the hold action
    (``n_actions=7``, the zero step) hold is nearest when every ``|u_i| <= 0.5``.
    Without hold, ``u = 0`` gives the retraction (joint8-).

    Example:
        >>> nearest_discrete_action([0.3, -0.8, 0.1], 6)     # joint6-
        3
        >>> nearest_discrete_action([0.3, -0.4, 0.1], 7)     # hold
        6
        >>> nearest_discrete_action([0.0, 0.0, 0.0], 6)      # joint8-
        5
    """
    v = as_finite_vector(u, 3, "u")
    if n_actions not in (len(DISCRETE_ACTIONS), len(DISCRETE_ACTIONS) + 1):
        raise ConfigurationError(f"n_actions must be 6 or 7, got {n_actions!r}")
    k = int(np.argmax(np.abs(v)))
    if n_actions > len(DISCRETE_ACTIONS) and abs(v[k]) <= 0.5:
        return HOLD_ACTION
    if v[k] == 0.0:
        return _RETRACT
    return _ACTION_OF[(int(_ACTION_JOINTS[k]), bool(v[k] > 0.0))]


def _tips(info: Any) -> np.ndarray:
    """The two tips ``info["instruments"][i]["tip_world"]`` as (2, 3), or a clear error."""
    if not isinstance(info, Mapping):
        raise ConfigurationError(f"info must be a mapping (the env's info dict), got {info!r:.60}")
    for key in ("q", "instruments"):
        if key not in info:
            hint = " (an env made with instruments=2)" if key == "instruments" else ""
            raise ConfigurationError(
                f"the autocamera rule needs info[{key!r}]{hint}; "
                f"info has: {', '.join(map(str, info)) or 'nothing'}"
            )
    instruments = info["instruments"]
    try:
        n = len(instruments)
    except TypeError:
        n = -1
    if n != 2:
        raise ConfigurationError(
            "the autocamera rule needs two instruments in info['instruments'], got "
            f"{instruments!r:.80}"
        )
    tips = np.zeros((2, 3))
    for i, inst in enumerate(instruments):
        if not isinstance(inst, Mapping) or "tip_world" not in inst:
            raise ConfigurationError(
                f"the autocamera rule needs info['instruments'][{i}]['tip_world'] "
                "(the tool tip in world coordinates)"
            )
        tips[i] = as_finite_vector(inst["tip_world"], 3, f"info['instruments'][{i}]['tip_world']")
    return tips


class AutocameraPolicy:
    """The dVRK autocamera rule: point at the tips' midpoint, zoom by zones after a dwell.

    Privileged: it reads the tool tips' world positions
    ``info["instruments"][i]["tip_world"]`` (ground truth), as the dVRK's
    autocamera reads them from the instrument arms' kinematics, and the joint
    encoders ``info["q"]``; the camera pose comes from its arm model. The module
    docstring gives the rule, the published code it follows and where it differs.

    The action: the step towards the pointing solution (joint5, joint6, clipped
    to ±2°) and the zoom (joint8, ±1 mm), divided by the env's per-step limits:
    the continuous action of ``action_mode="continuous"``. With
    ``action_mode="discrete"`` that vector is quantised to the nearest discrete
    action (:func:`nearest_discrete_action`): the joint asking for the most, one
    full step (2° or 10 mm); with the hold action (``n_actions=7``, tracking)
    hold while no joint asks for half a step or more. A 1-mm zoom is a tenth of
    a step, so in the discrete mode the rule zooms only through a pointing-free
    step in recovery (a 10-mm step) and never in tracking.

    Args:
        action_mode: ``"continuous"`` (Box(-1, 1, (3,))) or ``"discrete"``.
        n_actions: Discrete actions: 6 (recovery) or 7 (tracking, with hold).
        arm: The arm model (a new :class:`~lapctl.kinematics.LaparoscopeArm` by default).
        camera: The camera the tips are projected with; ``None``: the pinhole
            ``CameraIntrinsics`` of the observation's size.
        inner_zone: Inner-zone radius, fraction of the image width.
        dead_zone: Dead-zone width beyond it, fraction of the image width.
        dwell_s: Dwell before a zoom (s).
        period_s: Control period (s); ``None``: the env's
            (:data:`lapctl.sim.envs.CONTROL_PERIOD_S`, 0.1 s).
        zoom_step_m: Insertion change of one zoom (m).
        still_threshold_m: Tip displacement per step from which a tool has moved (m).
        zooming_still_threshold_m: The same while the camera zooms (m).
        pointing_iterations: Gauss-Newton iterations of the pointing solution.

    Attributes:
        last_zone: The zone of the last step (``None`` before the first).
        last_zoom: The zoom of the last step: +1, -1 or 0.

    Example:
        >>> import numpy as np
        >>> policy = AutocameraPolicy()
        >>> q = [0.0, 0.0, 0.0, 0.05]     # home: the scope looks straight down
        >>> info = {"q": q, "instruments": ({"tip_world": [-0.02, 0.0, 0.0]},
        ...                                 {"tip_world": [0.04, 0.0, 0.0]})}
        >>> a = policy.act(np.zeros((128, 128, 3), np.uint8), info)  # 55 px apart, 0.1 m away
        >>> a.dtype, a.round(2).tolist(), policy.last_zone    # joint6: a full 2° step
        (dtype('float32'), [0.0, -1.0, 0.0], 'outer')
    """

    def __init__(
        self,
        *,
        action_mode: str = "continuous",
        n_actions: int = 6,
        arm: LaparoscopeArm | None = None,
        camera: CameraIntrinsics | None = None,
        inner_zone: float = DEFAULT_INNER_ZONE,
        dead_zone: float = DEFAULT_DEAD_ZONE,
        dwell_s: float = DWELL_S,
        period_s: float | None = None,
        zoom_step_m: float = ZOOM_STEP_M,
        still_threshold_m: float = STILL_THRESHOLD_M,
        zooming_still_threshold_m: float = ZOOMING_STILL_THRESHOLD_M,
        pointing_iterations: int = 5,
    ) -> None:
        self.action_mode = choice(action_mode, ACTION_MODES, "action_mode")
        if isinstance(n_actions, bool) or n_actions not in (6, 7):
            raise ConfigurationError(
                f"n_actions must be 6 (recovery) or 7 (tracking, with hold), got {n_actions!r}"
            )
        self.n_actions = int(n_actions)
        self.arm = arm if arm is not None else LaparoscopeArm()
        if not isinstance(self.arm, LaparoscopeArm):
            raise ConfigurationError(f"arm must be a LaparoscopeArm, got {arm!r:.60}")
        if camera is not None and not isinstance(camera, CameraIntrinsics):
            raise ConfigurationError(f"camera must be a CameraIntrinsics, got {camera!r:.60}")
        self.camera = camera
        self.inner_zone = finite(inner_zone, "inner_zone", 0.0)
        self.dead_zone = finite(dead_zone, "dead_zone", 0.0)
        if period_s is None:
            from lapctl.task import CONTROL_PERIOD_S

            period_s = CONTROL_PERIOD_S
        self.period_s = positive(period_s, "period_s")
        self.dwell_s = finite(dwell_s, "dwell_s", 0.0)
        self.zoom_step_m = finite(zoom_step_m, "zoom_step_m", 0.0)
        if self.zoom_step_m > STEP_LIMITS[3]:
            raise ConfigurationError(
                f"zoom_step_m must be at most the env's step of {STEP_LIMITS[3]} m, "
                f"got {zoom_step_m!r}"
            )
        self.still_threshold_m = finite(still_threshold_m, "still_threshold_m", 0.0)
        self.zooming_still_threshold_m = finite(
            zooming_still_threshold_m, "zooming_still_threshold_m", 0.0
        )
        self.pointing_iterations = check_int(pointing_iterations, "pointing_iterations", 1)
        #: The dwell in control steps: 0.3 s / 0.1 s = 3 (rounded: 0.3 / 0.1 is 2.999...).
        self.dwell_steps = int(round(self.dwell_s / self.period_s))
        self._dwell = ZoomDwell(self.dwell_steps)
        self._stillness = ToolStillness(2)
        self.last_zone: Zone | None = None
        self.last_zoom = 0

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: clear the timers (nothing is random)."""
        check_seed(seed)  # unused, but checked as every lapctl seed is
        self._dwell.reset()
        self._stillness.reset()
        self.last_zone = None
        self.last_zoom = 0

    def pointing_target(self, q: Any, point_world: Any) -> np.ndarray:
        """Joints (4,) whose optical axis goes through ``point_world``, insertion held.

        Gauss-Newton on joint5 and joint6: the point's normalised image
        coordinates ``(X/Z, Y/Z)`` are driven to 0 with the point interaction
        matrix (known depth) and the camera Jacobian; the result is clipped to
        the joint limits. A point at or behind the lens leaves ``q`` as it is.
        """
        qv = self.arm.check_q(q)
        p_w = as_finite_vector(point_world, 3, "point_world")
        target = qv.copy()
        for _ in range(self.pointing_iterations):
            pose, J = self.arm.camera_pose_and_jacobian(target)
            p = pose[:3, :3].T @ (p_w - pose[:3, 3])
            if not p[2] > 1e-6:
                break  # at or behind the lens: no projection to servo on
            inv_z = 1.0 / p[2]
            x, y = p[0] * inv_z, p[1] * inv_z
            if math.hypot(x, y) < 1e-9:
                break
            L = np.array(
                [
                    [-inv_z, 0.0, x * inv_z, x * y, -(1.0 + x * x), y],
                    [0.0, -inv_z, y * inv_z, 1.0 + y * y, -x * y, -x],
                ]
            )
            A = L @ J[:, _PAN_TILT]
            step, *_ = np.linalg.lstsq(A, -np.array([x, y]), rcond=None)
            target[_PAN_TILT] += step
            target = np.clip(target, self.arm.lower, self.arm.upper)
        return target

    def _zone(self, q: np.ndarray, tips: np.ndarray, observation: Any) -> Zone:
        shape = np.shape(observation)
        if len(shape) != 3 or shape[2] != 3:
            raise ConfigurationError(f"observation must be an image (H, W, 3), got shape {shape}")
        h, w = int(shape[0]), int(shape[1])
        cam = self.camera if self.camera is not None else CameraIntrinsics(w, h)
        if (cam.width, cam.height) != (w, h):
            cam = cam.scaled(w, h)
        pose = self.arm.camera_pose(q)
        p_cam = (tips - pose[:3, 3]) @ pose[:3, :3]
        if not np.all(p_cam[:, 2] > 0.0):
            return "outer"  # a tip at or behind the lens: outside the image
        uv = cam.pinhole.project(p_cam)
        return zoom_zone(uv[0], uv[1], w, inner_zone=self.inner_zone, dead_zone=self.dead_zone)

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> Any:
        """The rule's action for this step (a float32 (3,) array, or an int when discrete)."""
        tips = _tips(info)
        q = self.arm.check_q(info["q"], "info['q']")
        threshold = self.zooming_still_threshold_m if self.last_zoom else self.still_threshold_m
        still = self._stillness.update(tips, threshold)
        zone = self._zone(q, tips, observation)
        zoom = self._dwell.update(zone, bool(np.all(still >= self.dwell_steps)))
        self.last_zone, self.last_zoom = zone, zoom
        target = self.pointing_target(q, tips.mean(axis=0))
        u = np.zeros(3)
        u[:2] = (target - q)[_PAN_TILT] / _ACTION_SCALE[:2]
        u[2] = zoom * self.zoom_step_m / _ACTION_SCALE[2]
        u = np.clip(u, -1.0, 1.0)
        if self.action_mode == "discrete":
            return nearest_discrete_action(u, self.n_actions)
        return u.astype(np.float32)
