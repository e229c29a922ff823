"""The Gymnasium environments: ``lapctl/LapRecover-v0`` and ``lapctl/LapTrack-v0``."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any, NamedTuple, SupportsFloat

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike

from lapctl._validation import (
    as_finite_vector,
    check_int,
    check_keywords,
    check_seed,
    choice,
    is_integer,
)
from lapctl.assets.urdf_builder import check_scope_angle
from lapctl.camera import DEFAULT_FOV_Y_DEG, CameraIntrinsics
from lapctl.errors import ConfigurationError, SimulationError
from lapctl.kinematics.arm import LaparoscopeArm, ScopeArm
from lapctl.kinematics.arms import make_arm
from lapctl.kinematics.collision import TISSUE_MARGIN_M, CollisionModel, triangle_mesh
from lapctl.kinematics.horizon import horizon_error_deg, horizon_reference_up
from lapctl.kinematics.rcm_follower import RcmFollower
from lapctl.kinematics.serial_arm import SerialArm
from lapctl.sim.action_maps import ContinuousActionMap, DiscreteActionMap
from lapctl.sim.appearance import Appearance, AppearanceRanges, draw_appearance
from lapctl.sim.breathing import Breathing
from lapctl.sim.cavity import cavity_triangles
from lapctl.sim.instrument import CLUTTER_TROCAR, PAIR_TROCAR, InstrumentModel
from lapctl.sim.optics import EndoscopeOptics, depth_buffer_to_metric, image_motion_px
from lapctl.sim.projection import (
    ProjectedMarker,
    marker_ground_truth,
    marker_visible_fraction,
    project_marker,
)
from lapctl.sim.reward import FAILURE_REWARD, horizon_penalty, recover_reward, shaped_reward
from lapctl.sim.scene import MARKER_RGBA, PAIR_MARKER_RGBA, RENDERERS, LaparoscopeScene
from lapctl.sim.tissue_looks import TISSUE_LOOKS
from lapctl.sim.trajectories import (
    ClutterPass,
    Trajectory,
    make_pair_trajectories,
    make_trajectory,
)
from lapctl.task import (
    ACTION_MODES,
    CONTROL_PERIOD_S,
    ENV_OPTION_DEFAULTS,
    INSTRUMENT_NAMES,
    MAX_EPISODE_STEPS,
    PAIR_TASK,
    PAIR_TRAJECTORIES,
    SCENARIOS,
    TRAJECTORIES,
    TaskSpec,
    check_instruments,
    default_roll,
    markers_in_box,
    pair_features,
)

__all__ = [
    "LapRecoverEnv",
    "LapTrackEnv",
    "CONTROL_PERIOD_S",
    "SCENARIO_D_OPTICS",
    "PAIR_MIN_VISIBLE_FRACTION",
    "PAIR_START_DISTANCE_M",
    "PAIR_START_DEPTH_M",
]

#: Number of scenario-B textures an env cycles through (one per reset, seeded).
_N_TEXTURES = 8
_MARKER_MIN_HEIGHT_M = 0.010
#: The tool tip's least height above the tissue at a recovery start (m).
_TIP_MIN_HEIGHT_M = 0.003
#: Scenario D's endoscope (:class:`~lapctl.sim.optics.EndoscopeOptics`): the defaults with
#: the light's reference distance at 7 cm, where the cavity wall is from the scope at home
#: (bulge tops 6 cm, the floor 10 cm), so that the wall shows about its surface colour at
#: the light's gain 1 (the randomised gains of
#: :class:`~lapctl.sim.appearance.AppearanceRanges` are relative to that), and the normals
#: smoothed over 3 % of the image width, so that the facets of the cavity's 24-cell mesh
#: (:data:`~lapctl.sim.scene.CAVITY_RESOLUTION`) do not show in the light.
SCENARIO_D_OPTICS = EndoscopeOptics(reference_distance_m=0.07, normal_smoothing=0.03)
#: Chance that an episode of scenario D has a pass of the untracked instrument.
_CLUTTER_PROBABILITY = 0.5
#: ``instruments=2``: a marker counts as visible (``info["instruments"][i]["visible"]``)
#: when its centre is in the image, in front of the camera, and (where markers are
#: drawn) at least this share of its disc shows.
PAIR_MIN_VISIBLE_FRACTION = 0.1
#: ``instruments=2`` recovery starts: the markers' distance (m) and the depth of their
#: midpoint along the optical axis (m), drawn uniformly (see :class:`LapRecoverEnv`).
PAIR_START_DISTANCE_M = (0.030, 0.060)
PAIR_START_DEPTH_M = (0.045, 0.095)


def _check_flag(value: Any, name: str, allow_none: bool = False) -> None:
    """ConfigurationError unless ``value`` is a bool (or, with ``allow_none``, None)."""
    if not (isinstance(value, (bool, np.bool_)) or (allow_none and value is None)):
        allowed = "true, false or None" if allow_none else "true or false"
        raise ConfigurationError(f"{name} must be {allowed}, got {value!r}")


class _PairState(NamedTuple):
    """``instruments=2``: what the task's rules read (see :class:`LapRecoverEnv`)."""

    features: np.ndarray  #: the task's features: the pair's, or the focused instrument's
    pair: np.ndarray  #: the pair's features (:func:`lapctl.task.pair_features`)
    visible: tuple[bool, bool]  #: each marker in view
    in_view: bool  #: what success needs in view: both (midpoint) or the focused one
    in_box: bool  #: midpoint: both markers inside the failure box (else true)


class _LapEnv(gym.Env[np.ndarray, Any]):
    """Shared machinery of both tasks (scene, camera, features, safety)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1 / CONTROL_PERIOD_S)}
    _with_hold = False

    def __init__(
        self,
        scenario: str = "A",
        image_size: int = 128,
        action_mode: str = "discrete",
        max_steps: int = MAX_EPISODE_STEPS["recover"],
        render_size: int | None = None,
        renderer: str = "tiny",
        task: TaskSpec | None = None,
        fov_y_deg: float = DEFAULT_FOV_Y_DEG,
        render_mode: str | None = None,
        breathing_rate_bpm: float | None = None,
        breathing_amplitude_m: Any = None,
        clutter: bool | None = None,
        optics: EndoscopeOptics | None = None,
        randomize: bool = ENV_OPTION_DEFAULTS["randomize"],
        appearance_ranges: AppearanceRanges | None = None,
        appearance_edges: bool = ENV_OPTION_DEFAULTS["appearance_edges"],
        instruments: int = ENV_OPTION_DEFAULTS["instruments"],
        focus: str = ENV_OPTION_DEFAULTS["focus"],
        arm: str = ENV_OPTION_DEFAULTS["arm"],
        scope_angle_deg: int = ENV_OPTION_DEFAULTS["scope_angle_deg"],
        roll: bool | None = None,
    ) -> None:
        choice(scenario, SCENARIOS, "scenario")
        angle = check_scope_angle(scope_angle_deg)
        _check_flag(roll, "roll", allow_none=True)
        robot = make_arm(arm, scope_angle_deg=angle)  # ConfigurationError for an unknown arm
        #: The physical arm (:func:`lapctl.kinematics.make_arm`); ``info["arm_q"]`` its joints.
        self.robot: ScopeArm = robot
        #: The 4-DoF scope model the controllers use (a :class:`LaparoscopeArm` with the
        #: scope angle): ``lapctl-8`` itself, a serial arm's ``scope_reference``.
        self.arm: LaparoscopeArm = (
            robot.scope_reference if isinstance(robot, SerialArm) else robot  # type: ignore[assignment]
        )
        self.arm_name = arm
        self.scope_angle_deg = angle
        #: Whether roll (joint7, the scope coordinate roll) is an action (default: oblique scopes).
        self.roll = default_roll(angle) if roll is None else bool(roll)
        #: A serial arm's software RCM: moves the arm's joints after the scope coordinates.
        self._follower = RcmFollower(robot) if isinstance(robot, SerialArm) else None
        #: The reference up direction of the horizon error (world; the image up at home).
        self._horizon_up = horizon_reference_up(self.arm)
        choice(action_mode, ACTION_MODES, "action_mode")
        choice(renderer, RENDERERS, "renderer")
        check_int(max_steps, "max_steps", 1)
        if render_mode not in (None, "rgb_array"):
            raise ConfigurationError(
                f"render_mode must be None or 'rgb_array', got {render_mode!r}"
            )
        if render_size is not None and not (is_integer(render_size) and 16 <= render_size <= 4096):
            raise ConfigurationError(
                f"render_size must be None or an integer in [16, 4096], got {render_size!r}"
            )
        if task is not None and not isinstance(task, TaskSpec):
            raise ConfigurationError(f"task must be a TaskSpec, got {type(task).__name__}")
        check_instruments(instruments, focus)
        #: Tracked instruments (1 or 2) and, with 2, what the camera serves (:data:`FOCUSES`).
        self.instruments = int(instruments)
        self.focus = focus
        self._check_scenario_d_options(
            scenario, breathing_rate_bpm, breathing_amplitude_m, clutter, optics
        )
        _check_flag(randomize, "randomize")
        if randomize and scenario != "D":
            raise ConfigurationError(
                f"randomize: scenario D's appearance randomisation; scenario {scenario} has none"
            )
        if appearance_ranges is not None and not (
            randomize and isinstance(appearance_ranges, AppearanceRanges)
        ):
            raise ConfigurationError(
                "appearance_ranges must be an AppearanceRanges, given with randomize=True, got "
                f"{type(appearance_ranges).__name__} with randomize={randomize!r}"
            )
        _check_flag(appearance_edges, "appearance_edges")
        if appearance_edges and not randomize:
            raise ConfigurationError(
                "appearance_edges draws the randomisation at its ranges' ends: it needs "
                "randomize=True"
            )
        self.randomize = bool(randomize)
        self.appearance_ranges = appearance_ranges
        #: With ``randomize``: every drawn number at one end of its range.
        self.appearance_edges = bool(appearance_edges)
        self.scenario = scenario
        self.action_mode = action_mode
        self.max_steps = int(max_steps)
        self.render_mode = render_mode
        if task is None:
            task = PAIR_TASK if self.instruments == 2 and focus == "midpoint" else TaskSpec()
        self.task = task
        self._render_size = render_size
        self._set_camera(CameraIntrinsics(image_size, image_size, fov_y_deg))
        self.collision = CollisionModel(self.robot)
        self.instrument = InstrumentModel()
        #: The second tracked instrument (``instruments=2``, "right"), else ``None``.
        self.pair_instrument = InstrumentModel(PAIR_TROCAR) if self.instruments == 2 else None
        self._action_map: DiscreteActionMap | ContinuousActionMap = (
            DiscreteActionMap(self._with_hold, roll=self.roll)
            if action_mode == "discrete"
            else ContinuousActionMap(roll=self.roll)
        )
        self.action_space = self._action_map.space
        self.observation_space = spaces.Box(
            0, 255, shape=(image_size, image_size, 3), dtype=np.uint8
        )
        self._scene = LaparoscopeScene(
            self.robot, scenario, renderer=renderer, texture_seed=0, instruments=self.instruments
        )
        #: Scenario D: breathing, the endoscope's optics, the second instrument's model.
        self.breathing = Breathing(amplitude_m=0.0)
        self.optics: EndoscopeOptics | None = None
        self._optics_base: EndoscopeOptics | None = None
        #: Scenario D: how the episode looks (``info["appearance"]``; drawn at each reset).
        self.appearance: Appearance | None = None
        self.clutter_instrument: InstrumentModel | None = None
        self._tissue_mesh = None
        if scenario == "D":
            given = {"rate_bpm": breathing_rate_bpm, "amplitude_m": breathing_amplitude_m}
            self.breathing = Breathing(**{k: v for k, v in given.items() if v is not None})
            self._optics_base = SCENARIO_D_OPTICS if optics is None else optics
            self._optics_base.distortion.check(self.render_camera)
            if not self.randomize:  # (randomised, the ranges are checked: AppearanceRanges)
                self._optics_base.distortion.check_inverse(self.render_camera)  # at make
            self._apply_appearance(self._fixed_appearance(TISSUE_LOOKS[0], 0))
            if clutter is None or clutter:
                self.clutter_instrument = InstrumentModel(CLUTTER_TROCAR)
            self._tissue_mesh = triangle_mesh(*cavity_triangles(self._scene.cavity))
            if self._follower is not None:  # the software RCM's tissue rows: the cavity at rest
                self._follower.set_tissue(self._scene.cavity)
        self._tissue_offset = np.zeros(3)
        self._clutter: ClutterPass | None = None
        self._T_clutter: np.ndarray | None = None
        self._noise_rng = np.random.default_rng(0)  # reseeded by reset()
        self._blur_from: np.ndarray | None = None  # camera pose before this step's motion
        self._centre_depth_m: float | None = None  # the last frame's depth at its centre
        self._visible_fraction = 0.0
        self._clutter_occlusion = 0.0
        self._q = self.arm.home()  # scope coordinates (lapctl-8: its joints 5-8)
        self._arm_q = self.robot.home()  # the physical arm's joints
        self._T_instrument = np.eye(4)  # placed by reset()
        self._rim = self.instrument.marker_rim(self._T_instrument)  # the marker's, as placed
        self._T_pair = np.eye(4)  # instruments=2: the second one, placed by reset()
        self._pair_rim = self._rim
        self._gt_pair: tuple[np.ndarray, np.ndarray, float, str] | None = None
        self._projected: tuple[ProjectedMarker, ...] = ()
        self._pair_visible_fraction = 0.0
        #: (q as bytes, scope-to-tissue clearance at q) of the last motion checked
        self._tissue_clearance: tuple[bytes, float] = (b"", float("nan"))
        #: (arm q as bytes, capsules-to-tissue and self clearances) of a serial arm's last pose
        self._arm_clearances: tuple[bytes, float, float] = (b"", float("nan"), float("nan"))
        self._obs: np.ndarray | None = None
        self._steps = 0
        self._gt: tuple[np.ndarray, np.ndarray, float, str] | None = None
        self._depth_m = float("nan")
        self._episode_open = False  # reset() has started an episode that step() may advance

    def _set_camera(self, camera: CameraIntrinsics) -> None:
        """The observation's (pinhole) camera and the one rendered with."""
        self.camera = camera
        self.render_camera = (
            camera
            if self._render_size is None
            else camera.scaled(int(self._render_size), int(self._render_size))
        )

    def _fixed_appearance(self, look: str, seed: int) -> Appearance:
        """Scenario D without randomisation: a look, the env's optics and field of view."""
        o = self._optics_base
        assert o is not None  # noqa: S101 - scenario D (for mypy)
        return replace(
            Appearance.default(),
            tissue_look=look,
            tissue_seed=seed,
            light_gain=o.light_gain,
            ambient=o.ambient,
            noise_std=o.noise_std,
            smoke_density_per_m=o.smoke_density_per_m,
            lens_k1=o.distortion.k1,
            lens_k2=o.distortion.k2,
            fov_y_deg=self.camera.fov_y_deg,
        )

    def _apply_appearance(self, app: Appearance) -> None:
        """Scenario D: render, light and distort the episode as ``app`` says."""
        self.appearance = app
        self.optics = app.optics(self._optics_base)
        if app.fov_y_deg != self.camera.fov_y_deg:
            self._set_camera(replace(self.camera, fov_y_deg=app.fov_y_deg))
        self._scene.set_tissue_look(app.tissue_look, app.tissue_seed)
        self._scene.set_marker_rgba(app.marker_rgba(MARKER_RGBA))
        if self.instruments == 2:
            self._scene.set_pair_marker_rgba(app.marker_rgba(PAIR_MARKER_RGBA))
        self._scene.set_specular(app.specular_coeff)

    @staticmethod
    def _check_scenario_d_options(
        scenario: str, rate: Any, amplitude: Any, clutter: Any, optics: Any
    ) -> None:
        """Refuse scenario D's options in A to C (where they would do nothing)."""
        _check_flag(clutter, "clutter", allow_none=True)
        if optics is not None and not isinstance(optics, EndoscopeOptics):
            raise ConfigurationError(
                f"optics must be an EndoscopeOptics or None, got {type(optics).__name__}"
            )
        if scenario == "D":
            return
        given = [
            name
            for name, value in (
                ("breathing_rate_bpm", rate),
                ("breathing_amplitude_m", amplitude),
                ("optics", optics),
            )
            if value is not None
        ]
        if clutter:
            given.append("clutter")
        if given:
            raise ConfigurationError(
                f"{', '.join(given)}: scenario D's option(s); scenario {scenario} has a flat "
                "tissue patch lit evenly, with no breathing, clutter or endoscope optics"
            )

    @staticmethod
    def _check_options(options: Any, allowed: tuple[str, ...]) -> dict[str, Any]:
        """``options`` as a dict whose keys are all in ``allowed`` (ConfigurationError else)."""
        if options is None:
            return {}
        if not isinstance(options, Mapping):
            raise ConfigurationError(
                f"reset options must be a dict or None, got {type(options).__name__}"
            )
        unknown = sorted(str(k) for k in options if k not in allowed)
        if unknown:
            raise ConfigurationError(
                f"unknown reset option(s) {', '.join(unknown)}; "
                + (f"allowed: {', '.join(allowed)}" if allowed else "this env takes none")
            )
        return dict(options)

    def _camera_pose(self) -> np.ndarray:
        """``world_T_camera`` of the physical arm now (what the env renders)."""
        return self.robot.camera_pose(self._arm_q)

    def _marker_at_features(self, x: float, y: float, depth_m: float) -> np.ndarray:
        """World point seen now at normalised features (x, y) at optical depth ``depth_m``."""
        T = self._camera_pose()
        sx, sy = self.camera.feature_to_metric_scale()
        p_cam = np.array([x * sx * depth_m, y * sy * depth_m, depth_m])
        return T[:3, :3] @ p_cam + T[:3, 3]

    def _place_at_features(self, features: ArrayLike) -> np.ndarray:
        """Place the marker(s) so that their reported features approach ``features``; render.

        ``features``: ``(x, y, size)``, with ``instruments=2`` one row per marker
        (2, 3). Starts from the pinhole relation (size·W = f·D/Z) and corrects
        the command a few times with the rendered features (the visible disc is
        not the whole disc, see :mod:`lapctl.sim.projection`).
        """
        want = np.array(features, dtype=float).reshape(self.instruments, 3)
        if not np.all(want[:, 2] > 0):
            raise ConfigurationError(f"features sizes must be > 0, got {want[:, 2].tolist()}")
        cmd = want.copy()
        for _ in range(4):
            depth = (self.instrument.marker_diameter_m * self.camera.fx) / (
                cmd[:, 2] * self.camera.width
            )
            markers = np.stack(
                [self._marker_at_features(c[0], c[1], d) for c, d in zip(cmd, depth, strict=True)]
            )
            for m in markers:
                m[2] = max(m[2], self._lowest_marker_m(m))
            self._place_markers(markers)
            obs = self._observe()
            got = np.stack([gt[0] for gt in self._ground_truth()])
            if not np.all(np.isfinite(got)):
                break
            cmd[:, :2] += want[:, :2] - got[:, :2]
            cmd[:, 2] *= want[:, 2] / got[:, 2]
        return obs

    def _floor_m(self, x_m: float, y_m: float) -> float:
        """The highest the tissue comes under world (x, y) over a breath (m; 0 in A to C)."""
        cavity = self._scene.cavity
        if cavity is None:
            return 0.0
        s = np.linspace(0.0, 1.0, 5)[:, None] * self.breathing.peak_m
        return float(np.max(cavity.height_m(x_m - s[:, 0], y_m - s[:, 1]) + s[:, 2]))

    def _lowest_marker_m(self, marker_world: np.ndarray) -> float:
        """The lowest the marker centre may be (world z, m): 10 mm above the tissue."""
        return self._floor_m(marker_world[0], marker_world[1]) + _MARKER_MIN_HEIGHT_M

    def _place_markers(self, markers_world: np.ndarray) -> None:
        """Place the tracked instrument(s) by their marker centres (n, 3) (world, m)."""
        self._T_instrument = self.instrument.pose_from_marker(markers_world[0])
        self._rim = self.instrument.marker_rim(self._T_instrument)
        self._scene.set_instrument_pose(self._T_instrument)
        if self.pair_instrument is not None:
            self._T_pair = self.pair_instrument.pose_from_marker(markers_world[1])
            self._pair_rim = self.pair_instrument.marker_rim(self._T_pair)
            self._scene.set_pair_instrument_pose(self._T_pair)

    def _placeable(self, markers_world: np.ndarray) -> bool:
        """Every marker (n, 3) >= 10 mm and every tool tip >= 3 mm above the tissue."""
        models = (self.instrument, self.pair_instrument)[: len(markers_world)]
        for model, m in zip(models, markers_world, strict=True):
            assert model is not None  # noqa: S101 - instruments=2 (for mypy)
            if m[2] < self._lowest_marker_m(m):
                return False
            T_i = model.pose_from_marker(m)
            if T_i[2, 3] < self._floor_m(T_i[0, 3], T_i[1, 3]) + _TIP_MIN_HEIGHT_M:
                return False
        return True

    def _ground_truth(self) -> tuple[tuple[np.ndarray, np.ndarray, float, str], ...]:
        """The last frame's ground truth of each tracked marker (features, centre px, major, source)."""
        gts = tuple(gt for gt in (self._gt, self._gt_pair)[: self.instruments] if gt is not None)
        if len(gts) < self.instruments:
            raise SimulationError("call reset() before step()")
        return gts

    def _observe(self) -> np.ndarray:
        T = self._camera_pose()
        projected = project_marker(T, self._rim, self.render_camera)
        pair_mask = None
        if self.optics is None:
            if self.instruments == 1:
                img, mask = self._scene.render(T, self.render_camera)
            else:
                out = self._scene.render_layers(T, self.render_camera)
                img, mask, pair_mask = out.rgb, out.marker_mask, out.pair_marker_mask
            self._visible_fraction = marker_visible_fraction(projected, mask)
        else:
            img, mask, pair_mask = self._observe_d(T, projected)
        self._gt = marker_ground_truth(projected, mask, self.render_camera, self.camera)
        self._depth_m = projected.depth_m
        self._projected = (projected,)
        if pair_mask is not None:  # instruments=2: the second marker, by the same rule
            pair = project_marker(T, self._pair_rim, self.render_camera)
            self._pair_visible_fraction = marker_visible_fraction(pair, pair_mask)
            self._gt_pair = marker_ground_truth(pair, pair_mask, self.render_camera, self.camera)
            self._projected = (projected, pair)
        if self.render_camera is not self.camera:
            img = cv2.resize(
                img, (self.camera.width, self.camera.height), interpolation=cv2.INTER_AREA
            )
        self._obs = img
        return img

    def _observe_d(
        self, T: np.ndarray, projected: ProjectedMarker
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Scenario D's frame (the optics applied) and the marker masks the ground truth uses.

        The masks are the tracked marker's and (``instruments=2``) the second
        tracked marker's; the latter as rendered (the untracked instrument's
        pass hides it as any occluder does, :mod:`lapctl.sim.projection`).

        The ground truth does not see the second instrument: where it hides the
        marker, the mask is that of a render without it (one more render, only
        when it is near the marker in the image), so ``info["features"]`` are
        where the marker is, by the rule of A to C, and
        ``info["marker_visible_fraction"]`` and ``info["clutter_occlusion"]``
        say how much of it the camera sees.
        """
        cam = self.render_camera
        out = self._scene.render_layers(T, cam)
        depth = out.depth_buffer
        if self.optics is None or self.appearance is None or depth is None:
            raise SimulationError("scenario D's observation needs its optics and depth buffer")
        rgb = out.rgb
        if self.appearance.shifts_colour:  # the tissue's colour shifts, on its pixels
            rgb = self.appearance.apply_colour(rgb, mask=out.tissue_mask)
        img = self.optics.apply(
            rgb,
            depth,
            cam,
            rng=self._noise_rng,
            motion_px=self._image_motion_px(T, depth),
        )
        self._visible_fraction = marker_visible_fraction(projected, out.marker_mask)
        self._clutter_occlusion = 0.0
        mask = out.marker_mask
        if out.clutter_mask is not None and projected.visible and out.clutter_mask.any():
            r = 0.5 * projected.major_px + 2.0
            (u0, v0), (u1, v1) = projected.center_px - r, projected.center_px + r
            box = out.clutter_mask[
                max(0, int(v0)) : max(0, int(v1) + 1), max(0, int(u0)) : max(0, int(u1) + 1)
            ]
            if box.any():
                mask = self._scene.marker_mask_without_clutter(T, cam)
                unhidden = np.count_nonzero(mask)
                if unhidden:
                    self._clutter_occlusion = 1.0 - np.count_nonzero(out.marker_mask) / unhidden
        return img, mask, out.pair_marker_mask

    def _image_motion_px(self, T: np.ndarray, depth_buffer: np.ndarray) -> np.ndarray:
        """Pixel motion of the image centre in this step's camera motion (0 when none).

        The point is the one the previous frame saw at its centre, at that frame's
        depth (:func:`~lapctl.sim.optics.image_motion_px`). Where the scope moved
        past it (something a few millimetres from the lens, the second instrument
        say) the step has no blur.
        """
        cam = self.render_camera
        centre = depth_buffer[int(round(cam.cy)), int(round(cam.cx))]
        depth_m = float(depth_buffer_to_metric(centre, cam.near_m, cam.far_m))
        before, self._blur_from = self._blur_from, None
        before_depth, self._centre_depth_m = self._centre_depth_m, depth_m
        if before is None or before_depth is None:
            return np.zeros(2)
        try:
            motion = image_motion_px(cam, before, T, before_depth)
        except ConfigurationError:  # the point is behind the camera now
            return np.zeros(2)
        # A streak longer than the image smears the whole frame: a sudden large motion (a
        # point a few centimetres away swept across the view) is capped there, not refused.
        assert self.optics is not None  # noqa: S101 - scenario D's optics blur
        longest = 0.999 * max(cam.width, cam.height) / max(self.optics.exposure_fraction, 1e-12)
        length = float(np.hypot(*motion))
        return motion if length <= longest else motion * (longest / length)

    def _advance_world(self) -> None:
        """Scenario D: move the tissue (breathing) and the clutter to this step's time."""
        if self._scene.cavity is None:
            return
        t = self._steps * CONTROL_PERIOD_S
        self._tissue_offset = self.breathing.offset_m(t)
        self._scene.set_tissue_position(self._tissue_offset)
        if self.clutter_instrument is not None:
            self._T_clutter = None
            if self._clutter is not None and self._clutter.active(t):
                self._T_clutter = self.clutter_instrument.pose_from_marker(
                    self._clutter.tip_position(t)
                )
            self._scene.set_clutter_pose(self._T_clutter)

    def _draw_clutter(self, window_s: float) -> None:
        """Scenario D: the seeded pass (or none) of the untracked instrument, for this episode."""
        self._clutter = None
        if self.clutter_instrument is None:
            return
        if self.np_random.random() < _CLUTTER_PROBABILITY:
            self._clutter = ClutterPass.draw(
                self.np_random,
                self._camera_pose()[:3, 3],
                self.instrument.marker_centre(self._T_instrument),
                self.clutter_instrument.trocar,
                window_s,
            )

    def _tissue_clearance_m(self, q: np.ndarray, offset_m: np.ndarray | None = None) -> float:
        """Scope-to-tissue clearance at ``q`` (D: to the cavity, moved by ``offset_m``)."""
        if self._tissue_mesh is None:
            return self._clearance_to_tissue(q)
        offset = self._tissue_offset if offset_m is None else offset_m
        return self.collision.scope_to_mesh(q, self._tissue_mesh, offset)

    def _info(self) -> dict[str, Any]:
        if self._gt is None:
            raise SimulationError("call reset() before step()")
        info = self._one_info()
        if self.instruments == 2:
            info.update(self._pair_info())
        if self._follower is not None:  # a serial arm: its links' coal clearances
            key = self._arm_q.tobytes()
            if key != self._arm_clearances[0]:  # about 1 ms (coal, 20 pairs): once per arm pose
                c = self._follower.collision.clearances(self._arm_q)
                self._arm_clearances = (key, c.tissue_m, c.self_m)
            info["clearance_arm_tissue_m"], info["clearance_self_m"] = self._arm_clearances[1:]
        return info

    def _marker_visible(self, i: int) -> bool:
        """``instruments=2``: instrument ``i``'s marker in view (see :data:`PAIR_MIN_VISIBLE_FRACTION`)."""
        gt = self._gt if i == 0 else self._gt_pair
        assert gt is not None  # noqa: S101 - observed
        projected = self._projected[i]
        frac = self._visible_fraction if i == 0 else self._pair_visible_fraction
        return bool(
            projected.visible
            and np.all(np.abs(gt[0][:2]) <= 1.0)
            and (self.scenario == "C" or frac >= PAIR_MIN_VISIBLE_FRACTION)
        )

    def _focus_features(self, rows: Any) -> tuple[np.ndarray, bool]:
        """``instruments=2``: the task's features from the markers' (2, 3), and ``in_box``.

        ``in_box``: with the midpoint focus, both markers inside the failure box
        (:func:`~lapctl.task.markers_in_box`); else true.
        """
        if self.focus == "midpoint":
            return pair_features(*rows), markers_in_box(rows, self.task)
        return np.array(rows[INSTRUMENT_NAMES.index(self.focus)], dtype=float), True

    def _pair_state(self) -> _PairState:
        """``instruments=2``: the features the task reads and what its rules need."""
        f = tuple(gt[0] for gt in self._ground_truth())
        visible = (self._marker_visible(0), self._marker_visible(1))
        features, in_box = self._focus_features(f)
        in_view = (
            all(visible)
            if self.focus == "midpoint"
            else visible[INSTRUMENT_NAMES.index(self.focus)]
        )
        return _PairState(features, pair_features(*f), visible, in_view, in_box)

    def _pair_info(self) -> dict[str, Any]:
        """``instruments=2``: the pair's info (see the class docstrings); replaces the task keys."""
        st = self._pair_state()
        poses = (self._T_instrument, self._T_pair)
        instruments = tuple(
            {
                "name": name,
                "features": gt[0].copy() if vis else np.full(3, np.nan),
                "visible": vis,
                "marker_center_px": gt[1].copy(),
                "tip_world": T[:3, 3].copy(),
                "world_T_instrument": T.copy(),
            }
            for name, gt, T, vis in zip(
                INSTRUMENT_NAMES, self._ground_truth(), poses, st.visible, strict=True
            )
        )
        return {
            "features": st.features,
            "pair_features": st.pair,
            "both_in_view": all(st.visible),
            "focus": self.focus,
            "instruments": instruments,
            "in_tolerance": st.in_view and self.task.in_tolerance(st.features),
            "out_of_bounds": not st.in_box or self.task.out_of_bounds(st.features),
        }

    def _one_info(self) -> dict[str, Any]:
        """The info of one instrument (instrument 0's with two, but the nearer one's clearance)."""
        assert self._gt is not None  # noqa: S101 - checked by _info
        f, centre, major, source = self._gt
        return {
            "features": f.copy(),
            "q": self._q.copy(),
            "arm_q": self._arm_q.copy(),
            "rcm_error": self.robot.rcm_error(self._arm_q),
            "horizon_error_deg": horizon_error_deg(self._camera_pose(), self._horizon_up),
            "in_tolerance": self.task.in_tolerance(f),
            "out_of_bounds": self.task.out_of_bounds(f),
            "target_features": self.task.target.copy(),
            "tolerance": self.task.tolerance.copy(),
            "marker_center_px": centre.copy(),
            "marker_major_px": major,
            "marker_depth_m": self._depth_m,
            "features_source": source,
            "world_T_instrument": self._T_instrument.copy(),
            "clearance_tissue_m": self._tissue_clearance_m(self._arm_q),
            "clearance_instrument_m": min(
                self.collision.scope_to_instrument(self._arm_q, T)
                for T in (self._T_instrument, self._T_pair)[: self.instruments]
            ),
            "step": self._steps,
            "marker_visible_fraction": self._visible_fraction,
            "tissue_offset_m": self._tissue_offset.copy(),
            "clutter_active": self._T_clutter is not None,
            "clutter_occlusion": self._clutter_occlusion,
            **({} if self.appearance is None else {"appearance": self.appearance.to_info()}),
        }

    def _begin_episode(self, seed: int | None) -> None:
        """Seed the generator, put the arm home and repaint the tissue (reset's first part)."""
        super().reset(seed=seed)
        self._check_open()
        self._episode_open = False
        self._steps = 0
        self._q = self.arm.home()
        self._arm_q = self.robot.home()
        self._scene.set_q(self._arm_q)
        self._new_texture()
        if self.scenario == "D":
            self._noise_rng = np.random.default_rng(int(self.np_random.integers(2**63)))
            self._blur_from = None
            self._centre_depth_m = None
            self._clutter = None
            self._advance_world()

    def _open_episode(self, obs: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset's result; from now on step() may advance the episode."""
        info = self._info()
        info["refused_motion"] = False
        self._episode_open = True
        return obs, info

    def _move_arm(self, action: Any) -> bool:
        """Step count and the action's joint step (clipped to limits); refuse tissue collisions.

        Returns whether the motion was refused (the scope would touch the tissue).
        """
        self._check_open()
        if not self._episode_open:
            raise SimulationError("call reset() before step()")
        delta = self._action_map.delta(action)
        self._steps += 1
        self._advance_world()
        if not np.any(delta):
            return False
        q_new = np.clip(self._q + delta, self.arm.lower, self.arm.upper)
        arm_q = q_new
        if self._follower is not None:  # a serial arm: the software RCM moves its joints
            if np.array_equal(q_new, self._q):
                return False  # clipped to no motion at a limit
            out = self._follower.step(self._arm_q, q_new)
            if not out.converged:
                return True  # refused: a joint limit or a clearance stopped the scope short
            arm_q = out.q
        if self._motion_clearance_m(arm_q) < TISSUE_MARGIN_M:
            return True  # refused: the scope would touch the tissue
        if self.optics is not None:
            self._blur_from = self._camera_pose()
        self._q = q_new
        self._arm_q = arm_q
        self._scene.set_q(self._arm_q)
        return False

    def _end_step(
        self,
        obs: np.ndarray,
        info: dict[str, Any],
        reward: float,
        terminated: bool,
        success: bool,
        refused: bool,
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step's result: the roll's horizon penalty, truncation, ``refused_motion``, ``success``."""
        if self.roll:
            reward -= horizon_penalty(info["horizon_error_deg"])
        truncated = not terminated and self._steps >= self.max_steps
        info["refused_motion"] = refused
        if terminated or truncated:
            info["success"] = success
        return obs, reward, terminated, truncated, info

    def _motion_clearance_m(self, q: np.ndarray) -> float:
        """The clearance a motion to the arm's joints ``q`` is checked with.

        In scenario D the least over the breath's two ends, so that the scope
        keeps its margin from the moving wall wherever the breath takes it.
        """
        ends = (np.zeros(3),) if self.breathing.is_off else (np.zeros(3), self.breathing.peak_m)
        return min(self._tissue_clearance_m(q, e) for e in ends)

    def _clearance_to_tissue(self, q: np.ndarray) -> float:
        """Scope-to-tissue clearance at ``q``; the motion's check and the step's info share it."""
        key = q.tobytes()
        if key != self._tissue_clearance[0]:
            self._tissue_clearance = (key, self.collision.scope_to_tissue(q))
        return self._tissue_clearance[1]

    def _new_texture(self) -> None:
        if self.scenario == "D":  # the look (and with randomize the rest) from the seed
            if self.randomize:
                rng = np.random.default_rng(int(self.np_random.integers(2**63)))
                self._apply_appearance(
                    draw_appearance(rng, self.appearance_ranges, self.appearance_edges)
                )
            else:
                k = int(self.np_random.integers(_N_TEXTURES))
                n = len(TISSUE_LOOKS)
                self._apply_appearance(self._fixed_appearance(TISSUE_LOOKS[k % n], k // n))
        if self.scenario == "B":
            self._scene.set_texture_seed(int(self.np_random.integers(_N_TEXTURES)))
            self._scene.set_tissue_offset(
                self.np_random.uniform(-0.03, 0.03, 2), self.np_random.uniform(0, 2 * np.pi)
            )

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """The current laparoscope frame (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        return None if self._obs is None else self._obs.copy()

    def close(self) -> None:
        """Release the PyBullet client."""
        if getattr(self, "_scene", None) is not None:
            self._scene.close()

    def _check_open(self) -> None:
        if self._scene.client < 0:
            raise SimulationError("the environment is closed")


class LapRecoverEnv(_LapEnv):
    """Recover the instrument into the tolerance box (the paper's training task).

    ## Description
    A laparoscope held by an eight-joint arm pivots about its trocar (RCM). At
    the start of an episode the arm is at home and the instrument is placed so
    that its marker is off target (outside the tolerance box, inside the
    failure box). The agent moves joints 5, 6 (±2° per step) and 8 (±10 mm) to
    bring the marker back to the image centre at the target size.

    ## Action space
    ``action_mode="discrete"``: ``Discrete(6)`` — joint5+, joint5−, joint6+,
    joint6−, joint8+, joint8− (see :data:`lapctl.kinematics.DISCRETE_ACTIONS`).
    ``action_mode="continuous"``: ``Box(-1, 1, (3,), float32)`` scaled to the
    same ±2°, ±2°, ±10 mm. Joint limits clip the motion; a motion that would
    bring the scope within 5 mm of the tissue is refused (``info["refused_motion"]``).
    Actions outside the space raise :class:`lapctl.errors.ActionError`.
    With ``roll=True`` (the default for an oblique scope) roll joins them:
    ``Discrete(8)``, actions 6 and 7 roll+ and roll− (joint7 ±5°,
    :data:`lapctl.kinematics.ROLL_ACTIONS`; in :class:`LapTrackEnv` after its
    hold action 6: 7 and 8), and ``Box(-1, 1, (4,))`` with roll (±5°) as the
    fourth component.

    ## Observation space
    ``Box(0, 255, (image_size, image_size, 3), uint8)``: the RGB laparoscope
    frame, rendered by PyBullet from the ``camera_optical`` link (70° vertical
    field of view).

    ## Rewards
    Eq. (1)–(2) of the paper with the signs restored (:mod:`lapctl.sim.reward`):
    +3 on success, −3 on failure, otherwise a shaped penalty in [−1, 0].
    With ``roll=True`` every step's reward also loses
    :func:`~lapctl.sim.reward.horizon_penalty` (0.1 per 10° of horizon error).

    ## Starting state
    Arm at :meth:`LaparoscopeArm.home`; marker features drawn uniformly (x, y in
    the failure box, depth 35–95 mm) and redrawn until they lie outside the
    tolerance box and inside the failure box, with the marker ≥ 10 mm above
    the tissue.

    ## Episode end
    Terminates on success (every feature within tolerance) or failure (any
    beyond the maximum error); truncates after ``max_steps`` steps (default
    60; the paper's hardest starts needed more than 40), as does the
    ``TimeLimit`` of the registered id (see :func:`lapctl.task.make_env`).

    ## Arguments
    ``scenario`` ("A" plain red with marker, "B" textured tissue, "C" no
    marker, "D" the abdominal cavity through an endoscope), ``image_size``
    (128), ``action_mode``, ``max_steps``, ``render_size`` (render larger and
    resize, e.g. the paper's 512→128), ``renderer`` ("tiny" or "egl"),
    ``task`` (:class:`TaskSpec`: target, tolerance, failure box, reward
    weights), ``fov_y_deg``, ``render_mode``.

    The arm and the scope: ``arm`` (``"lapctl-8"``, the default, ``"lbr-iiwa"``
    or ``"panda"``: :func:`lapctl.kinematics.make_arm`), ``scope_angle_deg``
    (0, 30 or 45; default 0) and ``roll`` (``None``: on for an oblique scope,
    off at 0°). ``env.arm`` is the 4-DoF scope model the controllers use (a
    :class:`~lapctl.kinematics.LaparoscopeArm` with the scope angle) and
    ``info["q"]`` its coordinates (pan, tilt, roll, insertion; joints 5–8 of
    ``lapctl-8``); ``env.robot`` is the physical arm and ``info["arm_q"]`` its
    joints. On a serial arm an :class:`~lapctl.kinematics.RcmFollower` moves the
    joints after each step of the scope coordinates, and a step it cannot make
    (a joint limit or a clearance stops it short) is refused like a tissue
    collision (``info["refused_motion"]``); the frame is rendered from
    ``robot.camera_pose(arm_q)`` and ``info["rcm_error"]`` is the physical
    arm's. The docs page "Arms and scopes" describes them.

    Scenario D only (a ConfigurationError elsewhere): ``breathing_rate_bpm``
    (default 12) and ``breathing_amplitude_m`` (default (0.010, 0.004) m,
    craniocaudal and anteroposterior; one number for both; 0 turns breathing
    off; :mod:`lapctl.sim.breathing`), ``clutter`` (the second instrument's
    seeded pass; default on), ``optics`` (an
    :class:`~lapctl.sim.optics.EndoscopeOptics`; default
    :data:`SCENARIO_D_OPTICS`), ``randomize`` (draw an
    :class:`~lapctl.sim.appearance.Appearance` at each reset from its seed;
    default false), ``appearance_ranges`` (its ranges) and ``appearance_edges``
    (every number drawn at one end of its range: the ranges' corners, for
    testing beyond what uniform draws visit; default false). The docs page
    "The environments" describes D.

    ``info``: ``features`` (ground truth x, y, size), ``q``, ``arm_q``,
    ``rcm_error``, ``horizon_error_deg`` (:mod:`lapctl.kinematics.horizon`: the
    image's turn from the patient's up, 0 at home),
    ``in_tolerance``, ``out_of_bounds``, ``success`` (at the end),
    ``target_features``, ``tolerance``, ``world_T_instrument``,
    ``clearance_tissue_m``, ``clearance_instrument_m``, ``refused_motion``,
    ``marker_visible_fraction`` (the share of the marker the camera sees),
    ``tissue_offset_m`` (the breathing's displacement, world frame; zeros in
    A to C), ``clutter_active`` and ``clutter_occlusion`` (the second
    instrument in the scene; the share of the marker it hides), and in D
    ``appearance`` (:meth:`~lapctl.sim.appearance.Appearance.to_info`). In D
    ``features`` are where the marker is whether or not the second
    instrument hides it.

    ``terminate_on_success=False`` keeps the episode going after the marker
    enters the tolerance box (+3 every step spent inside it; failure still
    terminates), to measure how precisely a controller settles;
    ``info["success"]`` is then whether the marker is inside the box at the end.

    ## Two instruments
    ``instruments=2`` (default 1) adds a second tracked instrument, "right",
    through :data:`~lapctl.sim.instrument.PAIR_TROCAR` with its marker in
    :data:`~lapctl.sim.scene.PAIR_MARKER_RGBA` (none in scenario C; in D beside
    the untracked clutter). ``focus="midpoint"`` (default) serves the pair's
    features :func:`~lapctl.task.pair_features` with :data:`~lapctl.task.PAIR_TASK`:
    success when they are in tolerance with both markers in view, failure when
    they leave the failure box or either marker leaves ±0.9
    (:func:`~lapctl.task.markers_in_box`); the reward is Eq. (1)–(2) on the
    pair's features. ``focus="left"|"right"`` serves that instrument with the
    paper's :class:`~lapctl.task.TaskSpec` (success needs only it in view).
    Start: the two markers' midpoint at features ``(mx, my)`` drawn uniformly
    in the failure box (±0.9) at an optical depth of 45–95 mm
    (:data:`PAIR_START_DEPTH_M`), the markers 30–60 mm apart
    (:data:`PAIR_START_DISTANCE_M`) along a horizontal direction within ±30°
    of the image's x axis ("left" on the left), their heights up to 10 mm
    apart; redrawn (at most 1000 times) until both are placeable (as for one
    instrument), both in view, the task's features outside the tolerance box
    and inside the failure box. ``options={"features": [[x, y, size], [x, y,
    size]]}`` places both instead. ``info`` then also holds ``pair_features``,
    ``both_in_view``, ``focus``, ``instruments`` (per instrument: ``name``, ``features``
    (NaN when not visible), ``visible``, ``marker_center_px``, ``tip_world``,
    ``world_T_instrument``); ``features``, ``in_tolerance`` and
    ``out_of_bounds`` follow the focus; the other one-instrument keys are the
    left instrument's, and ``clearance_instrument_m`` the nearer one's.

    ## Version history

    * v0: first version; scenario D, ``instruments=2``, ``arm``,
      ``scope_angle_deg`` and ``roll`` added without changing the
      one-instrument episodes of A, B or C on ``lapctl-8`` with a 0° scope.
    """

    def __init__(self, *, terminate_on_success: bool = True, **kwargs: Any) -> None:
        if "trajectory" in kwargs:
            raise ConfigurationError(
                "the recovery task has no trajectory (the instrument stays put); "
                "use lapctl/LapTrack-v0 for trajectory='random'|'line'|'curve'"
            )
        check_keywords(_LapEnv.__init__, kwargs, "env", extra=("terminate_on_success",))
        _check_flag(terminate_on_success, "terminate_on_success")
        super().__init__(**kwargs)
        self.terminate_on_success = bool(terminate_on_success)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode.

        ``options={"features": (x, y, size)}`` places the marker at those
        features instead of drawing a start (corrected against the rendered
        view; the start-state rule is then not applied).
        """
        seed = check_seed(seed)
        opts = self._check_options(options, ("features",))
        wanted = self._wanted_features(opts["features"]) if "features" in opts else None
        self._begin_episode(seed)
        if wanted is not None:
            obs = self._place_at_features(wanted)
        else:
            obs = self._sample_start() if self.instruments == 1 else self._sample_pair_start()
        self._draw_clutter(0.25 * self.max_steps * CONTROL_PERIOD_S)
        return self._open_episode(obs)

    def _wanted_features(self, given: Any) -> np.ndarray:
        """``options["features"]`` (two rows with ``instruments=2``), checked to start inside the failure box."""
        if self.instruments == 1:
            wanted = as_finite_vector(given, 3, "options['features'] (x, y, size)")
            if self.task.out_of_bounds(wanted):
                raise ConfigurationError(
                    f"options['features'] {tuple(float(v) for v in wanted)} lie outside the "
                    f"failure box (target {tuple(float(v) for v in self.task.target)}, half-"
                    f"widths {tuple(float(v) for v in self.task.max_error / 2)}): the episode "
                    "would start failed"
                )
            return wanted
        wanted = np.asarray(given, dtype=float)
        if wanted.shape != (2, 3) or not np.all(np.isfinite(wanted)):
            raise ConfigurationError(
                "options['features'] with instruments=2 must be two rows of three finite "
                f"numbers (x, y, size) for left and right, got {given!r}"
            )
        features, in_box = self._focus_features(wanted)
        if not in_box or self.task.out_of_bounds(features):
            raise ConfigurationError(
                f"options['features'] {wanted.tolist()} lie outside the failure box "
                f"(focus {self.focus!r}): the episode would start failed"
            )
        return wanted

    def _sample_pair_start(self) -> np.ndarray:
        """A seeded two-instrument start (see the class docstring for the distribution)."""
        half = (self.task if self.focus == "midpoint" else PAIR_TASK).max_error[:2] / 2
        rng = self.np_random
        for _ in range(1000):
            mx, my = rng.uniform(-half, half)
            depth = float(rng.uniform(*PAIR_START_DEPTH_M))
            distance = float(rng.uniform(*PAIR_START_DISTANCE_M))
            yaw = float(rng.uniform(-np.pi / 6, np.pi / 6))
            rise = float(rng.uniform(-0.01, 0.01))
            mid = self._marker_at_features(mx, my, depth)
            half_d = 0.5 * distance * np.array([np.cos(yaw), np.sin(yaw), 0.0])
            half_d[2] = 0.5 * rise
            markers = np.stack([mid - half_d, mid + half_d])  # left on the image's left
            if not self._placeable(markers):
                continue
            self._place_markers(markers)
            T = self._camera_pose()
            if not all(
                project_marker(T, rim, self.camera).visible for rim in (self._rim, self._pair_rim)
            ):
                continue
            obs = self._observe()  # the rule applies to the reported features
            st = self._pair_state()
            if (
                not all(st.visible)
                or not st.in_box
                or self.task.out_of_bounds(st.features)
                or self.task.in_tolerance(st.features)
            ):
                continue
            return obs
        raise SimulationError(
            "could not sample a two-instrument start inside the failure box in 1000 tries"
        )

    def _sample_start(self) -> np.ndarray:
        half = self.task.max_error[:2] / 2
        for _ in range(1000):
            x, y = self.np_random.uniform(-half, half)
            depth = float(self.np_random.uniform(0.035, 0.095))
            marker = self._marker_at_features(x, y, depth)
            if not self._placeable(marker[None]):
                continue  # marker or tool tip too near (or in) the tissue
            T_i = self.instrument.pose_from_marker(marker)
            pm = project_marker(self._camera_pose(), self.instrument.marker_rim(T_i), self.camera)
            if (
                not pm.visible
                or self.task.out_of_bounds(pm.features)
                or self.task.in_tolerance(pm.features)
            ):
                continue
            # the rule applies to the reported (visible) features: render and check
            self._place_markers(marker[None])
            obs = self._observe()
            f = self._info()["features"]
            if self.task.out_of_bounds(f) or self.task.in_tolerance(f):
                continue
            return obs
        raise SimulationError("could not sample a start state inside the failure box in 1000 tries")

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply one action; see the class docstring for rewards and episode end."""
        refused = self._move_arm(action)
        obs = self._observe()
        info = self._info()
        if self.instruments == 1:
            outcome = recover_reward(info["features"], self.task)
        else:
            st = self._pair_state()
            outcome = recover_reward(st.features, self.task, in_view=st.in_view, in_box=st.in_box)
        terminated = outcome.failure or (outcome.success and self.terminate_on_success)
        return self._end_step(obs, info, outcome.reward, terminated, outcome.success, refused)


class LapTrackEnv(_LapEnv):
    """Keep a moving instrument in view (the paper's Table 2).

    ## Description
    The marker starts centred at the target size; the instrument then follows
    a ``random``, ``line`` or ``curve`` trajectory (:mod:`lapctl.sim.trajectories`)
    for ``max_steps`` control steps of 0.1 s (default 150 steps, 15 s). The
    agent keeps the marker inside the tolerance box as much as it can and
    must never let it leave the failure box.

    ## Action space
    As :class:`LapRecoverEnv`, with a seventh discrete action, 6 = hold.

    ## Observation space
    As :class:`LapRecoverEnv`.

    ## Rewards
    0 inside the tolerance box, the shaped penalty of Eq. (2) in [−1, 0]
    outside it, −3 when the marker leaves the failure box.

    ## Starting state
    Arm at home, marker centred at the target size (placed by a few rendered
    corrections), trajectory parameters drawn from the seed.

    ## Episode end
    Terminates on failure (any feature beyond the maximum error); truncates at
    ``max_steps`` (registered as ``max_episode_steps=150``, as for
    :class:`LapRecoverEnv`). ``info["success"]`` is true when the marker
    never left the failure box.

    ## Arguments
    Those of :class:`LapRecoverEnv`, plus ``trajectory`` ("random", "line",
    "curve"; with ``instruments=2`` also "bimanual").

    ## Two instruments
    As :class:`LapRecoverEnv` describes (the focus, the pair's features and
    boxes, ``info``). Start: the two markers at the focus's target, both at
    size 0.15: ``focus="midpoint"`` puts them at ``x = mx ∓ spread`` (−0.5 and
    +0.5); ``"left"``/``"right"`` puts that one at the paper's target and the
    other 0.6 beside it. Each then follows its own seeded draw of the
    trajectory (:func:`~lapctl.sim.trajectories.make_pair_trajectories`), or,
    with ``"bimanual"``, the hands take turns
    (:class:`~lapctl.sim.trajectories.BimanualTrajectory`). Failure: as the
    recovery task's, so with the midpoint focus when either marker leaves ±0.9.

    ## Version history

    * v0: first version; ``instruments=2`` and ``bimanual`` added without
      changing the one-instrument episodes.
    """

    _with_hold = True

    def __init__(
        self, trajectory: str = "random", max_steps: int = MAX_EPISODE_STEPS["track"], **kwargs: Any
    ) -> None:
        n = kwargs.get("instruments", ENV_OPTION_DEFAULTS["instruments"])
        two = is_integer(n) and n == 2
        if trajectory == "bimanual" and not two:
            raise ConfigurationError(
                "trajectory 'bimanual' moves two hands in turn; it needs instruments=2 "
                f"(with one instrument: {', '.join(TRAJECTORIES)})"
            )
        choice(trajectory, PAIR_TRAJECTORIES if two else TRAJECTORIES, "trajectory")
        check_keywords(_LapEnv.__init__, kwargs, "env", extra=("trajectory",))
        super().__init__(max_steps=max_steps, **kwargs)
        self.trajectory_name = trajectory
        self._trajectories: tuple[Trajectory, ...] = ()  # one per tracked instrument

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode with a new trajectory drawn from the seed (no options)."""
        seed = check_seed(seed)
        self._check_options(options, ())
        self._begin_episode(seed)
        two = self.pair_instrument is not None
        self._place_at_features(self._pair_start_features() if two else self.task.target)
        starts = [self.instrument.marker_centre(self._T_instrument)]
        if self.pair_instrument is not None:
            starts.append(self.pair_instrument.marker_centre(self._T_pair))
        floor = self._floor_m if self._scene.cavity is not None else None
        name, rng = self.trajectory_name, self.np_random
        self._trajectories = (
            make_pair_trajectories(name, starts, rng, floor, self.max_steps * CONTROL_PERIOD_S)
            if two
            else (make_trajectory(name, starts[0], rng, floor),)
        )
        self._place_moving()
        self._draw_clutter(0.75 * self.max_steps * CONTROL_PERIOD_S)
        return self._open_episode(self._observe())

    def _pair_start_features(self) -> np.ndarray:
        """The two markers' start features (2, 3): the target of the focus, both at size s0."""
        s0 = float(TaskSpec().target[2])
        if self.focus == "midpoint":
            mx, my, spread = self.task.target
            return np.array([[mx - spread, my, s0], [mx + spread, my, s0]])
        x0, y0, size0 = self.task.target
        side = 0.6 if self.focus == "left" else -0.6  # the other beside it, in view
        row = np.array([[x0, y0, size0], [x0 + side, y0, s0]])
        return row if self.focus == "left" else row[::-1].copy()

    def _place_moving(self) -> None:
        """Put the instrument(s) where the trajectories are at this step."""
        if not self._trajectories:  # pragma: no cover - an open episode has them
            raise SimulationError("call reset() before step()")
        t = self._steps * CONTROL_PERIOD_S
        self._place_markers(np.stack([traj.position(t) for traj in self._trajectories]))

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply one action, advance the instrument by one control period."""
        refused = self._move_arm(action)
        self._place_moving()
        obs = self._observe()
        info = self._info()
        failed = bool(info["out_of_bounds"])
        reward = FAILURE_REWARD if failed else shaped_reward(info["features"], self.task)
        return self._end_step(obs, info, reward, failed, not failed, refused)
