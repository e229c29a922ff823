r"""The task's vocabulary, defined once: features, task spec, actions, env ids, ``make_env``.

Every other module imports these names from here; this module imports only
numpy (and Gymnasium inside :func:`make_env`), never PyBullet, torch or
Pinocchio.

Image features
    A controller servoes on three numbers ``(x, y, size)``. For the marker (or
    tool-tip) centre at pixel ``(u, v)`` in a ``W × H`` image,

    .. math::

        x = \frac{u - c_x}{W / 2}, \qquad y = \frac{v - c_y}{H / 2},
        \qquad \mathrm{size} = \frac{\text{ellipse major axis}}{W},

    with the principal point at the image centre, ``c_x = (W - 1) / 2``,
    ``c_y = (H - 1) / 2`` (OpenCV's pixel centres: pixel ``i`` covers
    ``[i - 0.5, i + 0.5]``), so the image spans ``[-1, 1]`` on both axes.
    :class:`lapctl.camera.CameraIntrinsics` converts between pixels and
    features.

Targets and boxes
    :class:`TaskSpec` holds the target, the tolerance (success) and failure boxes
    as full widths, as in the paper; :mod:`lapctl.decision` derives its
    thresholds from it.

>>> TASKS, SCENARIOS, TRAJECTORIES
(('recover', 'track'), ('A', 'B', 'C', 'D'), ('random', 'line', 'curve'))
>>> BENCH_SCENARIOS
('A', 'B', 'C')
>>> TASK_ENV_ID["track"], HOLD_ACTION
('lapctl/LapTrack-v0', 6)

Two instruments
    With ``instruments=2`` the envs track a pair: instrument 0, ``"left"``,
    and instrument 1, ``"right"`` (:data:`INSTRUMENT_NAMES`). The camera
    servoes on the pair's features (:func:`pair_features`): the midpoint of
    the two markers and their spread, half their distance in normalised
    image coordinates, with the targets and boxes of :data:`PAIR_TASK`.

>>> pair_features([-0.5, 0.0, 0.15], [0.5, 0.0, 0.15]).tolist()
[0.0, 0.0, 0.5]
>>> FOCUSES, PAIR_TRAJECTORIES
(('midpoint', 'left', 'right'), ('random', 'line', 'curve', 'bimanual'))
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import as_finite_vector, choice, is_number
from lapctl.errors import ConfigurationError

if TYPE_CHECKING:  # pragma: no cover
    import gymnasium as gym

__all__ = [
    "TaskSpec",
    "HOLD_ACTION",
    "HORIZON_BOUND_DEG",
    "ACTION_MODES",
    "TASKS",
    "SCENARIOS",
    "BENCH_SCENARIOS",
    "TRAJECTORIES",
    "RECOVER_ENV_ID",
    "TRACK_ENV_ID",
    "ENV_IDS",
    "TASK_ENV_ID",
    "MAX_EPISODE_STEPS",
    "ENV_OPTION_DEFAULTS",
    "CONTROL_PERIOD_S",
    "INSTRUMENT_COUNTS",
    "INSTRUMENT_NAMES",
    "MARKER_RGBA",
    "PAIR_MARKER_RGBA",
    "FOCUSES",
    "PAIR_TRAJECTORIES",
    "PAIR_TASK",
    "pair_features",
    "check_instruments",
    "check_hardware",
    "default_roll",
    "markers_in_box",
    "make_env",
]

#: The bound on ``|horizon error|`` (degrees; :mod:`lapctl.kinematics.horizon`) that the
#: IBVS-QP keeps by default and that scales the reward's horizon penalty: a surgeon
#: notices an image turned by more than about this.
HORIZON_BOUND_DEG: float = 10.0

#: Index of the hold action (no motion) in the tracking task's discrete space,
#: after the paper's six actions 0–5.
HOLD_ACTION = 6

#: Action spaces of the envs: the paper's discrete actions (plus hold in the
#: tracking task), or ``Box(-1, 1, (3,))`` scaled to the same per-step limits.
ACTION_MODES: tuple[str, ...] = ("discrete", "continuous")
#: The two tasks: recover the instrument into tolerance, or track a moving one.
TASKS: tuple[str, ...] = ("recover", "track")
#: Scenes: ``"A"`` plain red background with marker, ``"B"`` textured tissue,
#: ``"C"`` no marker (the instrument tip is tracked), ``"D"`` an abdominal cavity
#: seen through an endoscope (relief, tissue looks, the scope's light and lens,
#: breathing, a second instrument in the way).
SCENARIOS: tuple[str, ...] = ("A", "B", "C", "D")
#: The scenarios ``lapctl bench`` runs unless told otherwise: the paper's three.
BENCH_SCENARIOS: tuple[str, ...] = ("A", "B", "C")
#: Instrument trajectories of the tracking task (:mod:`lapctl.sim.trajectories`).
TRAJECTORIES: tuple[str, ...] = ("random", "line", "curve")

#: How many tracked instruments an env may have (``instruments=``).
INSTRUMENT_COUNTS: tuple[int, ...] = (1, 2)
#: The names of the two instruments of ``instruments=2``, in the order of
#: ``info["instruments"]``: instrument 0 is today's (its trocar and green marker).
INSTRUMENT_NAMES: tuple[str, ...] = ("left", "right")
#: The tracked marker's colour (RGBA, 0-1): the green of the simulator's instrument
#: (and of its URDF), which the vision's colour models are made for.
MARKER_RGBA: tuple[float, float, float, float] = (0.05, 0.85, 0.25, 1.0)
#: The second tracked instrument's marker colour (``instruments=2``): a blue, its hue
#: (about 215°) far from the green marker's (about 140°) and from the tissue's reds.
PAIR_MARKER_RGBA: tuple[float, float, float, float] = (0.10, 0.45, 0.95, 1.0)
#: What the camera serves with two instruments: the pair (``"midpoint"``: the
#: midpoint centred, the spread at its target) or one of them at the paper's
#: target (``"left"``, ``"right"``: that instrument centred at size 0.15).
FOCUSES: tuple[str, ...] = ("midpoint", "left", "right")
#: Trajectories of the tracking task with two instruments: each instrument its own
#: draw of :data:`TRAJECTORIES`, or ``"bimanual"`` (the hands take turns, as in
#: suturing; :class:`lapctl.sim.trajectories.BimanualTrajectory`).
PAIR_TRAJECTORIES: tuple[str, ...] = (*TRAJECTORIES, "bimanual")

#: Gymnasium id of the recovery task (the paper's training task and its tests).
RECOVER_ENV_ID = "lapctl/LapRecover-v0"
#: Gymnasium id of the tracking task (the paper's Table 2).
TRACK_ENV_ID = "lapctl/LapTrack-v0"
#: The Gymnasium ids of the lapctl envs.
ENV_IDS: tuple[str, ...] = (RECOVER_ENV_ID, TRACK_ENV_ID)
#: Task name to Gymnasium id.
TASK_ENV_ID: Mapping[str, str] = MappingProxyType(
    {"recover": RECOVER_ENV_ID, "track": TRACK_ENV_ID}
)
#: Time between two control steps (s): 10 steps a second; the trajectories, breathing and
#: the camera-motion rates advance by this per step.
CONTROL_PERIOD_S = 0.1
#: Default episode length (control steps) of each task: the envs truncate there
#: and Gymnasium's ``TimeLimit`` is registered with it (recovery: the paper's
#: hardest starts needed more than 40 steps; tracking: 15 s at 0.1 s per step).
MAX_EPISODE_STEPS: Mapping[str, int] = MappingProxyType({"recover": 60, "track": 150})
#: The envs' defaults of the keyword arguments a benchmark cell may set beyond its task,
#: scenario and trajectory (:func:`lapctl.evaluation.cells.cell_options`): the envs take their
#: defaults from here, and a cell stores only the options that differ, so a cell at the
#: defaults keeps the key (and the episode seeds) it had before the option existed.
ENV_OPTION_DEFAULTS: Mapping[str, Any] = MappingProxyType(
    {
        "instruments": 1,
        "focus": "midpoint",
        "arm": "lapctl-8",
        "scope_angle_deg": 0,
        "randomize": False,
        "appearance_edges": False,
    }
)


def _vec(values: ArrayLike, name: str) -> np.ndarray:
    arr = as_finite_vector(values, 3, name)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class TaskSpec:
    """Target, tolerance (``t_i``), failure (``m_i``) boxes and reward weights (``λ_i``).

    The paper gives no numbers for its tolerances ``t_i`` and maximum errors
    ``m_i``; the defaults are chosen from the geometry of the simulated scope:

    * One 2° step of joint 5 or 6 moves the marker by about 0.09 in
      normalised image coordinates at the target depth, so the position
      tolerance ``t_x = t_y = 0.2`` (±0.1, i.e. ±6.4 px at 128 px) is wider
      than one step and a controller can always land inside it.
    * One 10 mm step of joint 8 changes the apparent size by +0.024
      (inserting) or −0.018 (retracting) at the target size ``size0 = 0.15``
      (12 mm marker ≈ 57 mm away), hence ``t_size = 0.06`` (±0.03), wider
      than either step. (Measured from the target with
      ``reset(options={"features": (0, 0, 0.15)})`` and one step: joint6+
      moves x by 0.085, joint5+ moves y by 0.089.)
    * The failure box ``m_x = m_y = 1.8`` (±0.9) is the image less a 5 %
      border, where the marker begins to leave the view; ``m_size = 0.2``
      (size in (0.05, 0.25)) keeps the marker between ≈ 6 px and ≈ 32 px at
      128 px.

    Args:
        target: ``(x0, y0, size0)``.
        tolerance: Full widths ``t_i`` of the success box.
        max_error: Full widths ``m_i`` of the failure box (each > ``t_i``).
        weights: ``λ_i`` of the shaped reward; the step reward lies in
            ``[-Σλ_i, 0]``.

    Raises:
        ConfigurationError: For widths that are not positive, a failure box
            not wider than the tolerance box, negative weights, or a failure
            box that reaches size 0.

    Example:
        >>> spec = TaskSpec()
        >>> spec.in_tolerance([0.05, -0.09, 0.16])
        True
        >>> spec.out_of_bounds([0.95, 0.0, 0.15])
        True
    """

    target: np.ndarray = field(default_factory=lambda: _vec((0.0, 0.0, 0.15), "target"))
    tolerance: np.ndarray = field(default_factory=lambda: _vec((0.2, 0.2, 0.06), "tolerance"))
    max_error: np.ndarray = field(default_factory=lambda: _vec((1.8, 1.8, 0.2), "max_error"))
    weights: np.ndarray = field(default_factory=lambda: _vec((1 / 3, 1 / 3, 1 / 3), "weights"))

    def __post_init__(self) -> None:
        for name in ("target", "tolerance", "max_error", "weights"):
            object.__setattr__(self, name, _vec(getattr(self, name), name))
        if np.any(self.tolerance <= 0):
            raise ConfigurationError(f"tolerance widths must be > 0, got {self.tolerance.tolist()}")
        if np.any(self.max_error <= self.tolerance):
            raise ConfigurationError(
                "each max_error width must exceed its tolerance width, got "
                f"max_error={self.max_error.tolist()} tolerance={self.tolerance.tolist()}"
            )
        if np.any(self.weights < 0):
            raise ConfigurationError(f"weights must be >= 0, got {self.weights.tolist()}")
        if not 0 < self.target[2] - self.max_error[2] / 2:
            raise ConfigurationError("the failure box on size must stay above size 0")

    def error(self, features: ArrayLike) -> np.ndarray:
        """``|i - i0|`` for each feature."""
        return np.abs(np.asarray(features, dtype=float) - self.target)

    def in_tolerance(self, features: ArrayLike) -> bool:
        """Every ``|i - i0| <= t_i / 2``."""
        return bool(np.all(self.error(features) <= self.tolerance / 2))

    def out_of_bounds(self, features: ArrayLike) -> bool:
        """Any ``|i - i0| > m_i / 2`` (non-finite features count as out of bounds)."""
        f = np.asarray(features, dtype=float)
        if not np.all(np.isfinite(f)):
            return True
        return bool(np.any(self.error(f) > self.max_error / 2))


#: The pair task (``instruments=2``, ``focus="midpoint"``) on the features
#: ``(mx, my, spread)`` of :func:`pair_features`.
#:
#: * target ``(0, 0, 0.5)``: the midpoint at the image centre and the markers
#:   half a half-image apart (at ``x = ±0.5`` when side by side);
#: * tolerance ``(0.2, 0.2, 0.2)``: the midpoint within ±0.1, as one marker
#:   in :class:`TaskSpec` (wider than one 2° step), and the spread in
#:   [0.4, 0.6]: one 10 mm step of joint 8 scales the spread by the depth ratio,
#:   about +0.11 (inserting) or −0.08 (retracting) at the target, so a controller
#:   can land inside; inside it the two markers lie within ±0.7 of the centre,
#:   clear of the border, and neither is tiny;
#: * failure box ``(1.8, 1.8, 0.9)``: the midpoint within ±0.9, the spread in
#:   (0.05, 0.95); besides, each marker's own ``x, y`` must stay within the
#:   same ±0.9 about the image centre (:func:`markers_in_box`): the pair fails
#:   when either marker leaves the view.
PAIR_TASK = TaskSpec(
    target=np.array([0.0, 0.0, 0.5]),
    tolerance=np.array([0.2, 0.2, 0.2]),
    max_error=np.array([1.8, 1.8, 0.9]),
)


def check_instruments(instruments: Any, focus: Any = "midpoint") -> int:
    """``instruments`` as 1 or 2, with a focus it can have; else a ConfigurationError.

    Example:
        >>> check_instruments(2, "left")
        2
        >>> check_instruments(3)
        Traceback (most recent call last):
        ...
        lapctl.errors.ConfigurationError: instruments must be 1 or 2 (tracked instruments), got 3
    """
    if (
        isinstance(instruments, bool)
        or not isinstance(instruments, (int, np.integer))
        or instruments not in INSTRUMENT_COUNTS
    ):
        raise ConfigurationError(
            f"instruments must be 1 or 2 (tracked instruments), got {instruments!r}"
        )
    choice(focus, FOCUSES, "focus")
    if instruments == 1 and focus != "midpoint":
        raise ConfigurationError(
            f"focus={focus!r} chooses between two instruments; it needs instruments=2 "
            "(with one instrument the camera serves that one)"
        )
    return int(instruments)


def check_hardware(arm: Any, scope_angle_deg: Any) -> tuple[str, int]:
    """``(arm, scope_angle_deg)`` if the arm and scope exist, else a ConfigurationError.

    The kinematics (Pinocchio) is imported only for another arm or scope than the
    default ``("lapctl-8", 0)``.
    """
    if arm == "lapctl-8" and is_number(scope_angle_deg) and scope_angle_deg == 0:
        return "lapctl-8", 0
    from lapctl.assets.urdf_builder import check_scope_angle
    from lapctl.kinematics.arms import ARM_NAMES

    return choice(arm, ARM_NAMES, "arm"), check_scope_angle(scope_angle_deg)


def default_roll(scope_angle_deg: int) -> bool:
    """Whether an env's roll actions are on when not told: for an oblique scope.

    >>> default_roll(0), default_roll(30)
    (False, True)
    """
    return scope_angle_deg != 0


def pair_features(f_left: ArrayLike, f_right: ArrayLike) -> np.ndarray:
    """The pair's features ``(mx, my, spread)`` from the two instruments' ``(x, y, size)``.

    ``mx, my`` are the mean of the two markers' normalised ``x, y`` (the
    convention of this module) and ``spread = ||(x_l, y_l) - (x_r, y_r)|| / 2``,
    half their distance: two markers at ``x = -0.5`` and ``+0.5`` have spread
    0.5. The sizes are not used. Non-finite inputs give non-finite features
    (out of every box).

    Args:
        f_left: Instrument 0's ``(x, y, size)`` (or ``(x, y)``).
        f_right: Instrument 1's.

    Returns:
        ``(mx, my, spread)``, shape ``(3,)``.

    Raises:
        ConfigurationError: When an input is not ``(x, y)`` or ``(x, y, size)``.

    Example:
        >>> pair_features([0.2, -0.4, 0.1], [0.2, 0.4, 0.1]).tolist()
        [0.2, 0.0, 0.4]
    """
    pts = []
    for name, f in (("f_left", f_left), ("f_right", f_right)):
        try:
            a = np.asarray(f, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(f"{name} must be (x, y) or (x, y, size), got {f!r}") from exc
        if a.shape not in ((2,), (3,)):
            raise ConfigurationError(
                f"{name} must be (x, y) or (x, y, size), shape (2,) or (3,); got shape {a.shape}"
            )
        pts.append(a[:2])
    mid = (pts[0] + pts[1]) / 2
    spread = float(np.hypot(*(pts[0] - pts[1]))) / 2
    return np.array([mid[0], mid[1], spread])


def markers_in_box(features: ArrayLike, spec: TaskSpec | None = None) -> bool:
    """Whether every marker's ``x, y`` lies within ``spec``'s failure box about the image centre.

    The rule by which the pair task fails when either marker leaves the view:
    ``|x| <= m_x / 2`` and ``|y| <= m_y / 2`` for each row of ``features``
    (default :data:`PAIR_TASK`: ±0.9). Non-finite features are outside.

    Args:
        features: ``(n, 2)`` or ``(n, 3)`` markers' features.
        spec: The box (its ``max_error`` x, y widths); default :data:`PAIR_TASK`.

    Raises:
        ConfigurationError: When ``features`` is not one row per marker.

    Example:
        >>> markers_in_box([[-0.5, 0.0, 0.15], [0.95, 0.0, 0.15]])
        False
    """
    s = PAIR_TASK if spec is None else spec
    try:
        f = np.atleast_2d(np.asarray(features, dtype=float))
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(
            f"features must be (n, 2) or (n, 3) numbers, got {features!r}"
        ) from exc
    if f.ndim != 2 or f.shape[1] not in (2, 3):
        raise ConfigurationError(
            f"features must be one row (x, y[, size]) per marker, shape (n, 2) or (n, 3); "
            f"got shape {f.shape}"
        )
    f = f[:, :2]
    if not np.all(np.isfinite(f)):
        return False
    return bool(np.all(np.abs(f) <= s.max_error[:2] / 2))


def make_env(
    task: str,
    scenario: str = "A",
    action_mode: str = "discrete",
    image_size: int = 128,
    trajectory: str | None = None,
    *,
    max_steps: int | None = None,
    **env_kwargs: Any,
) -> gym.Env[Any, Any]:
    """Make the Gymnasium env of ``task`` (``gymnasium.make`` of :data:`TASK_ENV_ID`).

    Args:
        task: ``"recover"`` or ``"track"``.
        scenario: One of :data:`SCENARIOS`.
        action_mode: ``"discrete"`` or ``"continuous"``.
        image_size: Observation size in pixels.
        trajectory: The tracking task's trajectory (:data:`TRAJECTORIES`; the
            env's default when ``None``). ``None`` or ``"-"`` for the recovery
            task, which has none.
        max_steps: Episode length; ``None`` keeps the task's
            :data:`MAX_EPISODE_STEPS`. Passed to the env and to Gymnasium's
            ``TimeLimit`` (``max_episode_steps``) alike.
        **env_kwargs: Further keyword arguments of the env (``render_size``,
            ``renderer``, ``task`` as a :class:`TaskSpec`, ...).

    Returns:
        The env, wrapped as ``gymnasium.make`` wraps it.

    Raises:
        ConfigurationError: For an unknown task, a trajectory given to the
            recovery task, bad env arguments, or when Gymnasium refuses.

    Example:
        >>> env = make_env("recover", "A", image_size=32, max_steps=5)
        >>> env.spec.max_episode_steps, env.unwrapped.max_steps
        (5, 5)
        >>> env.close()
    """
    import gymnasium

    import lapctl.sim.registration as registration

    choice(task, TASKS, "task")
    registration.register_envs()  # a fresh worker process may not have imported lapctl
    kwargs: dict[str, Any] = {
        "scenario": scenario,
        "action_mode": action_mode,
        "image_size": image_size,
        **env_kwargs,
    }
    if trajectory not in (None, "-"):
        if task != "track":
            raise ConfigurationError(
                f"the {task!r} task has no trajectory (got {trajectory!r}); "
                f"trajectories belong to 'track': {', '.join(TRAJECTORIES)}"
            )
        kwargs["trajectory"] = trajectory
    limit: dict[str, Any] = {}
    if max_steps is not None:
        kwargs["max_steps"] = max_steps
        if isinstance(max_steps, (int, np.integer)) and not isinstance(max_steps, bool):
            limit["max_episode_steps"] = int(max_steps)
    try:
        return gymnasium.make(TASK_ENV_ID[task], **limit, **kwargs)
    except gymnasium.error.Error as exc:
        raise ConfigurationError(f"cannot create {TASK_ENV_ID[task]}: {exc}") from exc
