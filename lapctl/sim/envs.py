"""The Gymnasium environments: ``lapctl/LapRecover-v0`` and ``lapctl/LapTrack-v0``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, SupportsFloat

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lapctl._validation import as_finite_vector, check_keywords, check_seed, choice
from lapctl.camera import DEFAULT_FOV_Y_DEG, CameraIntrinsics
from lapctl.errors import ConfigurationError, SimulationError
from lapctl.kinematics.arm import LaparoscopeArm
from lapctl.kinematics.collision import CollisionModel
from lapctl.sim.action_maps import ContinuousActionMap, DiscreteActionMap
from lapctl.sim.instrument import InstrumentModel
from lapctl.sim.projection import marker_ground_truth, project_marker
from lapctl.sim.reward import FAILURE_REWARD, recover_reward, shaped_reward
from lapctl.sim.scene import RENDERERS, LaparoscopeScene
from lapctl.sim.trajectories import Trajectory, make_trajectory
from lapctl.task import ACTION_MODES, MAX_EPISODE_STEPS, SCENARIOS, TRAJECTORIES, TaskSpec

__all__ = ["LapRecoverEnv", "LapTrackEnv", "CONTROL_PERIOD_S"]

#: Time between two control steps (s): the trajectories advance by this per step.
CONTROL_PERIOD_S = 0.1
#: Number of scenario-B textures an env cycles through (one per reset, seeded).
_N_TEXTURES = 8
#: Smallest clearance (m) of the scope from the tissue; closer motions are refused.
TISSUE_MARGIN_M = 0.005
_MARKER_MIN_HEIGHT_M = 0.010


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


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
    ) -> None:
        choice(scenario, SCENARIOS, "scenario")
        choice(action_mode, ACTION_MODES, "action_mode")
        choice(renderer, RENDERERS, "renderer")
        if not _is_int(max_steps) or max_steps < 1:
            raise ConfigurationError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        if render_mode not in (None, "rgb_array"):
            raise ConfigurationError(
                f"render_mode must be None or 'rgb_array', got {render_mode!r}"
            )
        if render_size is not None and not (_is_int(render_size) and 16 <= render_size <= 4096):
            raise ConfigurationError(
                f"render_size must be None or an integer in [16, 4096], got {render_size!r}"
            )
        if task is not None and not isinstance(task, TaskSpec):
            raise ConfigurationError(f"task must be a TaskSpec, got {type(task).__name__}")
        self.scenario = scenario
        self.action_mode = action_mode
        self.max_steps = int(max_steps)
        self.render_mode = render_mode
        self.task = task if task is not None else TaskSpec()
        self.camera = CameraIntrinsics(image_size, image_size, fov_y_deg)
        self.render_camera = (
            self.camera
            if render_size is None
            else self.camera.scaled(int(render_size), int(render_size))
        )
        self.arm = LaparoscopeArm()
        self.collision = CollisionModel(self.arm)
        self.instrument = InstrumentModel()
        self._action_map: DiscreteActionMap | ContinuousActionMap = (
            DiscreteActionMap(self._with_hold)
            if action_mode == "discrete"
            else ContinuousActionMap()
        )
        self.action_space = self._action_map.space
        self.observation_space = spaces.Box(
            0, 255, shape=(image_size, image_size, 3), dtype=np.uint8
        )
        self._scene = LaparoscopeScene(self.arm, scenario, renderer=renderer, texture_seed=0)
        self._q = self.arm.home()
        self._T_instrument = np.eye(4)  # placed by reset()
        self._rim = self.instrument.marker_rim(self._T_instrument)  # the marker's, as placed
        #: (q as bytes, scope-to-tissue clearance at q) of the last motion checked
        self._tissue_clearance: tuple[bytes, float] = (b"", float("nan"))
        self._obs: np.ndarray | None = None
        self._steps = 0
        self._gt: tuple[np.ndarray, np.ndarray, float, str] | None = None
        self._depth_m = float("nan")
        self._episode_open = False  # reset() has started an episode that step() may advance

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

    def _marker_at_features(self, q: np.ndarray, x: float, y: float, depth_m: float) -> np.ndarray:
        """World point seen at normalised features (x, y) at optical depth ``depth_m``."""
        T = self.arm.camera_pose(q)
        sx, sy = self.camera.feature_to_metric_scale()
        p_cam = np.array([x * sx * depth_m, y * sy * depth_m, depth_m])
        return T[:3, :3] @ p_cam + T[:3, 3]

    def _place_at_features(self, features: np.ndarray) -> np.ndarray:
        """Place the marker so that its reported features approach ``features``; render.

        Starts from the pinhole relation (size·W = f·D/Z) and corrects the
        command a few times with the rendered features (the visible disc is
        not the whole disc, see :mod:`lapctl.sim.projection`).
        """
        x, y, size = (float(v) for v in features)
        if not size > 0:
            raise ConfigurationError(f"features size must be > 0, got {size}")
        cmd = np.array([x, y, size])
        for _ in range(4):
            depth = (self.instrument.marker_diameter_m * self.camera.fx) / (
                cmd[2] * self.camera.width
            )
            marker = self._marker_at_features(self._q, cmd[0], cmd[1], depth)
            marker[2] = max(marker[2], _MARKER_MIN_HEIGHT_M)
            self._place_instrument(marker)
            obs = self._observe()
            got = self._info()["features"]
            if not np.all(np.isfinite(got)):
                break
            cmd[:2] += np.array([x, y]) - got[:2]
            cmd[2] *= size / got[2]
        return obs

    def _place_instrument(self, marker_world: np.ndarray) -> None:
        self._T_instrument = self.instrument.pose_from_marker(marker_world)
        self._rim = self.instrument.marker_rim(self._T_instrument)
        self._scene.set_instrument_pose(self._T_instrument)

    def _observe(self) -> np.ndarray:
        T = self.arm.camera_pose(self._q)
        projected = project_marker(T, self._rim, self.render_camera)
        img, mask = self._scene.render(T, self.render_camera)
        self._gt = marker_ground_truth(projected, mask, self.render_camera, self.camera)
        self._depth_m = projected.depth_m
        if self.render_camera is not self.camera:
            img = cv2.resize(
                img, (self.camera.width, self.camera.height), interpolation=cv2.INTER_AREA
            )
        self._obs = img
        return img

    def _info(self) -> dict[str, Any]:
        if self._gt is None:
            raise SimulationError("call reset() before step()")
        f, centre, major, source = self._gt
        return {
            "features": f.copy(),
            "q": self._q.copy(),
            "rcm_error": self.arm.rcm_error(self._q),
            "in_tolerance": self.task.in_tolerance(f),
            "out_of_bounds": self.task.out_of_bounds(f),
            "target_features": self.task.target.copy(),
            "tolerance": self.task.tolerance.copy(),
            "marker_center_px": centre.copy(),
            "marker_major_px": major,
            "marker_depth_m": self._depth_m,
            "features_source": source,
            "world_T_instrument": self._T_instrument.copy(),
            "clearance_tissue_m": self._clearance_to_tissue(self._q),
            "clearance_instrument_m": self.collision.scope_to_instrument(
                self._q, self._T_instrument
            ),
            "step": self._steps,
        }

    def _begin_episode(self, seed: int | None) -> None:
        """Seed the generator, put the arm home and repaint the tissue (reset's first part)."""
        super().reset(seed=seed)
        self._check_open()
        self._episode_open = False
        self._steps = 0
        self._q = self.arm.home()
        self._scene.set_q(self._q)
        self._new_texture()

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
        if not np.any(delta):
            return False
        q_new = np.clip(self._q + delta, self.arm.lower, self.arm.upper)
        if self._clearance_to_tissue(q_new) < TISSUE_MARGIN_M:
            return True  # refused: the scope would touch the tissue
        self._q = q_new
        self._scene.set_q(self._q)
        return False

    def _clearance_to_tissue(self, q: np.ndarray) -> float:
        """Scope-to-tissue clearance at ``q``; the motion's check and the step's info share it."""
        key = q.tobytes()
        if key != self._tissue_clearance[0]:
            self._tissue_clearance = (key, self.collision.scope_to_tissue(q))
        return self._tissue_clearance[1]

    def _new_texture(self) -> None:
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

    ## Observation space
    ``Box(0, 255, (image_size, image_size, 3), uint8)``: the RGB laparoscope
    frame, rendered by PyBullet from the ``camera_optical`` link (70° vertical
    field of view).

    ## Rewards
    Eq. (1)–(2) of the paper with the signs restored (:mod:`lapctl.sim.reward`):
    +3 on success, −3 on failure, otherwise a shaped penalty in [−1, 0].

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
    marker), ``image_size`` (128), ``action_mode``, ``max_steps``,
    ``render_size`` (render larger and resize, e.g. the paper's 512→128),
    ``renderer`` ("tiny" or "egl"), ``task`` (:class:`TaskSpec`: target,
    tolerance, failure box, reward weights), ``fov_y_deg``, ``render_mode``.

    ``info``: ``features`` (ground truth x, y, size), ``q``, ``rcm_error``,
    ``in_tolerance``, ``out_of_bounds``, ``success`` (at the end),
    ``target_features``, ``tolerance``, ``world_T_instrument``,
    ``clearance_tissue_m``, ``clearance_instrument_m``, ``refused_motion``.

    ``terminate_on_success=False`` keeps the episode going after the marker
    enters the tolerance box (+3 every step spent inside it; failure still
    terminates), to measure how precisely a controller settles;
    ``info["success"]`` is then whether the marker is inside the box at the end.

    ## Version history
    * v0: first version.
    """

    def __init__(self, *, terminate_on_success: bool = True, **kwargs: Any) -> None:
        if "trajectory" in kwargs:
            raise ConfigurationError(
                "the recovery task has no trajectory (the instrument stays put); "
                "use lapctl/LapTrack-v0 for trajectory='random'|'line'|'curve'"
            )
        check_keywords(_LapEnv.__init__, kwargs, "env", extra=("terminate_on_success",))
        if not isinstance(terminate_on_success, (bool, np.bool_)):
            raise ConfigurationError(
                f"terminate_on_success must be true or false, got {terminate_on_success!r}"
            )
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
        wanted = None
        if "features" in opts:
            wanted = as_finite_vector(opts["features"], 3, "options['features'] (x, y, size)")
            if self.task.out_of_bounds(wanted):
                raise ConfigurationError(
                    f"options['features'] {tuple(float(v) for v in wanted)} lie outside the "
                    f"failure box (target {tuple(float(v) for v in self.task.target)}, half-"
                    f"widths {tuple(float(v) for v in self.task.max_error / 2)}): the episode "
                    "would start failed"
                )
        self._begin_episode(seed)
        return self._open_episode(
            self._place_at_features(wanted) if wanted is not None else self._sample_start()
        )

    def _sample_start(self) -> np.ndarray:
        half = self.task.max_error[:2] / 2
        for _ in range(1000):
            x, y = self.np_random.uniform(-half, half)
            depth = float(self.np_random.uniform(0.035, 0.095))
            marker = self._marker_at_features(self._q, x, y, depth)
            if marker[2] < _MARKER_MIN_HEIGHT_M:
                continue
            T_i = self.instrument.pose_from_marker(marker)
            if T_i[2, 3] < 0.003:  # tool tip would be in the tissue
                continue
            pm = project_marker(
                self.arm.camera_pose(self._q), self.instrument.marker_rim(T_i), self.camera
            )
            if (
                not pm.visible
                or self.task.out_of_bounds(pm.features)
                or self.task.in_tolerance(pm.features)
            ):
                continue
            # the rule applies to the reported (visible) features: render and check
            self._place_instrument(marker)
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
        outcome = recover_reward(info["features"], self.task)
        terminated = outcome.failure or (outcome.success and self.terminate_on_success)
        truncated = not terminated and self._steps >= self.max_steps
        info["refused_motion"] = refused
        if terminated or truncated:
            info["success"] = outcome.success
        return obs, outcome.reward, terminated, truncated, info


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
    "curve").

    ## Version history
    * v0: first version.
    """

    _with_hold = True

    def __init__(
        self, trajectory: str = "random", max_steps: int = MAX_EPISODE_STEPS["track"], **kwargs: Any
    ) -> None:
        choice(trajectory, TRAJECTORIES, "trajectory")
        check_keywords(_LapEnv.__init__, kwargs, "env", extra=("trajectory",))
        super().__init__(max_steps=max_steps, **kwargs)
        self.trajectory_name = trajectory
        self._trajectory: Trajectory | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode with a new trajectory drawn from the seed (no options)."""
        seed = check_seed(seed)
        self._check_options(options, ())
        self._begin_episode(seed)
        self._place_at_features(self.task.target)
        start = self.instrument.marker_centre(self._T_instrument)
        self._trajectory = make_trajectory(self.trajectory_name, start, self.np_random)
        self._place_instrument(self._trajectory.position(0.0))
        return self._open_episode(self._observe())

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply one action, advance the instrument by one control period."""
        refused = self._move_arm(action)
        if self._trajectory is None:  # pragma: no cover - an open episode has one
            raise SimulationError("call reset() before step()")
        self._place_instrument(self._trajectory.position(self._steps * CONTROL_PERIOD_S))
        obs = self._observe()
        info = self._info()
        failed = info["out_of_bounds"]
        reward = FAILURE_REWARD if failed else shaped_reward(info["features"], self.task)
        truncated = not failed and self._steps >= self.max_steps
        info["refused_motion"] = refused
        if failed or truncated:
            info["success"] = not failed
        return obs, reward, bool(failed), truncated, info
