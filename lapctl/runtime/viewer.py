"""Rerun recordings (``.rrd``): look at an episode instead of reading it.

:class:`RerunWriter` is a step sink (:class:`lapctl.runtime.recording.StepSink`)
that writes a file with ``rerun.RecordingStream.save`` (no viewer is spawned;
open it with ``rerun episode.rrd``), under a temporary name renamed when it
is closed; :func:`bag_to_rerun` converts a recorded bag. The entities
(:data:`ENTITIES`), the two timelines (``step``, ``control_time``) and the
layout are described in :doc:`/concepts/robot`.
"""

from __future__ import annotations

import contextlib
import math
from pathlib import Path
from typing import Any

import numpy as np

from lapctl._files import WholeOrNothing, atomic_path
from lapctl.camera import CameraIntrinsics
from lapctl.decision import MoveDecision
from lapctl.errors import ConfigurationError, MissingDependencyError
from lapctl.runtime.recording import StepRecord

__all__ = ["RerunWriter", "bag_to_rerun", "ellipse_outline", "import_rerun", "ENTITIES"]

_HOLD_COLOUR = (40, 200, 80)
_MOVE_COLOUR = (255, 140, 0)

#: Legend names and colours of the time series (estimate dark, ground truth light).
_SERIES: dict[str, tuple[str, tuple[int, int, int]]] = {
    "features/estimate/x": ("x (estimate)", (220, 60, 50)),
    "features/estimate/y": ("y (estimate)", (40, 110, 220)),
    "features/estimate/size": ("size (estimate)", (30, 160, 60)),
    "features/ground_truth/x": ("x (truth)", (250, 170, 160)),
    "features/ground_truth/y": ("y (truth)", (150, 195, 250)),
    "features/ground_truth/size": ("size (truth)", (150, 225, 160)),
    "rcm_error_m": ("RCM error (m)", (255, 255, 255)),
}
#: The entity paths a recording of a full lapctl step holds (see the module docstring).
ENTITIES: tuple[str, ...] = (
    "world/arm/joint_transforms", "world/camera", "world/camera/image",
    "world/camera/image/ellipse", "world/trocar", "world/instrument", "decision", *_SERIES,
)  # fmt: skip
#: Colours of the joint series, in the order the joints are first logged.
_JOINT_COLOURS = ((235, 150, 40), (70, 190, 90), (170, 100, 230), (80, 180, 235), (230, 90, 150))


def import_rerun() -> Any:
    """The ``rerun`` module; MissingDependencyError naming the ``viewer`` extra when it is missing."""
    try:
        import rerun as rr
    except ImportError as exc:
        raise MissingDependencyError(exc.name or "rerun", "viewer") from exc
    return rr


def ellipse_outline(
    center: Any, major: float, minor: float, angle: float, n: int = 48
) -> np.ndarray:
    """Closed outline ``(n + 1, 2)`` of an ellipse: full axes ``major``, ``minor``; ``angle`` (rad) from +u.

    Example:
        >>> ellipse_outline([10.0, 5.0], 4.0, 2.0, 0.0, n=4).round(6).tolist()[:2]
        [[12.0, 5.0], [10.0, 6.0]]
    """
    t = np.linspace(0.0, 2.0 * math.pi, n + 1)
    c, s = math.cos(angle), math.sin(angle)
    a, b = major / 2.0, minor / 2.0
    u = a * np.cos(t) * c - b * np.sin(t) * s
    v = a * np.cos(t) * s + b * np.sin(t) * c
    out = np.stack([u, v], axis=1) + np.asarray(center, dtype=np.float64)
    out[-1] = out[0]
    return out


def _decision_text(decision: Any) -> tuple[str, bool]:
    if isinstance(decision, MoveDecision):
        bounds = f" ({', '.join(decision.violated)})" if decision.violated else ""
        return f"{'move' if decision.move else 'hold'}: {decision.reason}{bounds}", decision.move
    p = float(getattr(decision, "move_probability", math.nan))
    return f"{'move' if decision.move else 'hold'}: DQN move head P(move)={p:.2f}", bool(
        decision.move
    )


class RerunWriter(WholeOrNothing):
    """Write control steps as a Rerun recording (see the module docstring for the entities).

    Args:
        path: The ``.rrd`` file to write; its folder must exist.
        arm: The arm (``urdf_path``, ``active_joint_names``,
            ``setup_joint_values``, ``rcm_point``, as
            :class:`~lapctl.kinematics.LaparoscopeArm`): logs its URDF, poses it,
            and marks the trocar. Without one there is no 3-D arm.
        camera: The pinhole camera of the frustum (from the first frame's
            size and the default field of view when ``None``).
        application_id: Rerun's application id.
        recording_id: Rerun's recording id (random when ``None``).
        overwrite: Replace an existing file.

    Raises:
        ConfigurationError: When ``path`` exists (without ``overwrite``) or its folder does not.
        MissingDependencyError: When ``rerun-sdk`` is not installed (extra ``viewer``).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        arm: Any = None,
        camera: CameraIntrinsics | None = None,
        application_id: str = "lapctl",
        recording_id: str | None = None,
        overwrite: bool = False,
    ) -> None:
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise ConfigurationError(
                f"cannot write {self.path}: folder {self.path.parent} is missing"
            )
        if self.path.exists() and not overwrite:
            raise ConfigurationError(
                f"{self.path} exists already; choose another file or overwrite it"
            )
        if camera is not None and not isinstance(camera, CameraIntrinsics):
            raise ConfigurationError(f"camera must be a CameraIntrinsics, got {camera!r}")
        rr = import_rerun()
        self._rr = rr
        self.arm = arm
        self.camera = camera
        # the views of the blueprint (sent on close): those of what was logged
        self._views: set[str] = set() if arm is None else {"3d"}
        self._ellipse_shown = False
        self._series: set[str] = set()
        self._stack = contextlib.ExitStack()
        tmp = self._stack.enter_context(atomic_path(self.path, suffix=".rrd"))
        self._rec = rr.RecordingStream(application_id, recording_id=recording_id)
        self._open = True
        try:
            self._rec.save(str(tmp))
            self._log_static()
        except BaseException:
            self.abort()
            raise

    # -- life cycle -------------------------------------------------------------------------

    def _disconnect(self) -> None:
        self._rec.flush()
        self._rec.disconnect()

    def close(self) -> Path:
        """Finish the recording and move it to :attr:`path`."""
        if not self._open:
            raise ConfigurationError(f"the Rerun writer of {self.path} is closed")
        self._open = False
        try:
            self._rec.send_blueprint(self._blueprint())
            self._disconnect()
        except BaseException:
            self._drop_file()
            raise
        self._stack.close()
        return self.path

    def _drop_file(self) -> None:
        self._stack.__exit__(ConfigurationError, ConfigurationError("aborted"), None)

    def abort(self) -> None:
        """Drop the recording; :attr:`path` is left as it was. Idempotent."""
        if not self._open:
            return
        self._open = False
        with contextlib.suppress(Exception):
            self._disconnect()
        self._drop_file()

    # -- logging ------------------------------------------------------------------------------

    def _log_static(self) -> None:
        rr, rec = self._rr, self._rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._joints: list[Any] = []
        if self.arm is None:
            return
        urdf = Path(self.arm.urdf_path)
        tree = rr.urdf.UrdfTree.from_file_path(urdf, "world/arm")
        # The loader's geometry only: its static joint transforms (``/tf_static``) hold every
        # joint at zero, and a child frame may be defined by one entity only (``re_tf``), so
        # each joint's transform is logged once, below, at its value in lapctl's model.
        rec.send_chunks(tree.stream(include_joint_transforms=False))
        # the URDF's root link is the world frame of lapctl.kinematics
        rec.log(
            "world/arm/root",
            rr.Transform3D(parent_frame="tf#/world", child_frame=tree.root_link().name),
            static=True,
        )
        self._active = tuple(str(n) for n in self.arm.active_joint_names)
        self._joints = [j for j in tree.joints() if j.name in self._active]
        # fixed joints, and the locked set-up joints at their values, for the whole recording
        setup = {str(k): float(v) for k, v in self.arm.setup_joint_values.items()}
        for joint in tree.joints():
            if joint.name not in self._active:
                # a fixed joint ignores the value; a moving one not locked stays at zero
                transform = joint.compute_transform(setup.get(joint.name, 0.0), clamp=False)
                rec.log(f"world/arm/fixed_transforms/{joint.name}", transform, static=True)
        rec.log(
            "world/trocar",
            rr.Points3D([np.asarray(self.arm.rcm_point, dtype=float)], radii=0.003,
                        colors=[(255, 255, 255)], labels=["trocar"]),
            static=True,
        )  # fmt: skip

    def _log_camera(self, record: StepRecord) -> None:
        rr, rec = self._rr, self._rec
        if record.world_T_camera is not None:
            T = record.world_T_camera
            rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            self._views.add("3d")
        if record.image is None:
            return
        self._views.add("camera")
        h, w = record.image.shape[:2]
        cam = self.camera if self.camera is not None else CameraIntrinsics(w, h)
        K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
        rec.log(
            "world/camera",
            rr.Pinhole(image_from_camera=K, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF,
                       image_plane_distance=0.05),
        )  # fmt: skip
        rec.log("world/camera/image", rr.Image(record.image))

    def _log_estimate(self, record: StepRecord) -> None:
        rr, rec = self._rr, self._rec
        text, moving = ("", False)
        if record.decision is not None:
            text, moving = _decision_text(record.decision)
            rec.log("decision", rr.TextLog(text, level="INFO" if not moving else "WARN"))
            self._views.add("decision")
        est = record.estimate
        if est is None:
            # a frame no policy read (the one after the last action): the previous
            # frame's ellipse must not stay drawn over it
            if self._ellipse_shown:
                rec.log("world/camera/image/ellipse", rr.Clear(recursive=False))
                self._ellipse_shown = False
            return
        self._ellipse_shown = est.found
        if est.found:
            outline = ellipse_outline(est.center, est.major, est.minor, est.angle)
            rec.log(
                "world/camera/image/ellipse",
                rr.LineStrips2D([outline], colors=[_MOVE_COLOUR if moving else _HOLD_COLOUR],
                                labels=[text or "estimate"], radii=0.5),
            )  # fmt: skip
            for name, v in zip(("x", "y", "size"), est.features, strict=True):
                self._scalar(f"features/estimate/{name}", float(v))
        else:
            rec.log("world/camera/image/ellipse", rr.Clear(recursive=False))

    def write_step(self, record: StepRecord) -> None:
        """Log every part of ``record`` that is present at its step and stamp."""
        if not isinstance(record, StepRecord):
            raise ConfigurationError(f"record must be a StepRecord, got {type(record).__name__}")
        if not self._open:
            raise ConfigurationError(f"the Rerun writer of {self.path} is closed")
        rr, rec = self._rr, self._rec
        rec.set_time("step", sequence=record.step)
        rec.set_time("control_time", duration=record.stamp_ns * 1e-9)
        self._log_camera(record)
        self._log_estimate(record)
        if record.features is not None:
            for name, v in zip(("x", "y", "size"), record.features, strict=True):
                if math.isfinite(v):
                    self._scalar(f"features/ground_truth/{name}", float(v))
        if record.rcm_error_m is not None and math.isfinite(record.rcm_error_m):
            self._scalar("rcm_error_m", float(record.rcm_error_m))
        if record.world_T_instrument is not None:
            rec.log(
                "world/instrument",
                rr.Points3D([record.world_T_instrument[:3, 3]], radii=0.002,
                            colors=[(200, 200, 200)], labels=["instrument"]),
            )  # fmt: skip
            self._views.add("3d")
        if record.q is not None:
            self._log_joints(record.q)

    def _scalar(self, path: str, value: float) -> None:
        rr, rec = self._rr, self._rec
        if path not in self._series:
            self._series.add(path)
            self._views.add("features" if path.startswith("features/") else "joints")
            if path in _SERIES:
                name, colour = _SERIES[path]
            else:  # a joint
                n = sum(p.startswith("joints/") for p in self._series) - 1
                name, colour = path.rsplit("/", 1)[-1], _JOINT_COLOURS[n % len(_JOINT_COLOURS)]
            rec.log(path, rr.SeriesLines(names=[name], colors=[colour]), static=True)
        rec.log(path, rr.Scalars(value))

    def _blueprint(self) -> Any:
        """The layout of the views of what was logged (Rerun's default puts each in its own)."""
        rrb = self._rr.blueprint
        columns: list[Any] = []
        left = []
        if "camera" in self._views:
            left.append(rrb.Spatial2DView(origin="world/camera", name="camera: ellipse, decision"))
        if "decision" in self._views:
            left.append(rrb.TextLogView(origin="decision", name="decision"))
        if left:
            columns.append(rrb.Vertical(*left, row_shares=[3, 1][: len(left)]))
        if "3d" in self._views:
            eye = None
            if self.arm is not None:  # the trocar, the scope and the frustum, the arm behind
                target = np.asarray(self.arm.rcm_point, dtype=float) + [-0.1, 0.0, -0.03]
                eye = rrb.EyeControls3D(position=target + [0.45, -0.6, 0.3],
                                        look_target=target, eye_up=[0.0, 0.0, 1.0])  # fmt: skip
            columns.append(
                rrb.Spatial3DView(origin="world", name="arm, frustum, trocar", eye_controls=eye)
            )
        plots = []
        if "features" in self._views:
            plots.append(rrb.TimeSeriesView(origin="features", name="features"))
        if "joints" in self._views:
            plots.append(rrb.TimeSeriesView(
                origin="/", contents=["joints/**", "rcm_error_m"],
                name="joints (rad, m), RCM error (m)"))  # fmt: skip
        if plots:
            columns.append(rrb.Vertical(*plots))
        shares = {1: [1.0], 2: [1.0, 1.0], 3: [1.0, 1.3, 1.0]}[max(len(columns), 1)]
        return rrb.Blueprint(
            rrb.Horizontal(*columns, column_shares=shares),
            rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed"),
            rrb.TimePanel(timeline="step", state="collapsed"),
        )

    def _log_joints(self, q: np.ndarray) -> None:
        rec = self._rec
        if self.arm is None:
            for i, v in enumerate(q):
                self._scalar(f"joints/q{i}", float(v))
            return
        if len(q) != len(self._active):
            raise ConfigurationError(
                f"q must have {len(self._active)} entries ({', '.join(self._active)}), got {len(q)}"
            )
        values = dict(zip(self._active, (float(v) for v in q), strict=True))
        for name in self._active:
            self._scalar(f"joints/{name}", values[name])
        for joint in self._joints:
            transform = joint.compute_transform(values[joint.name], clamp=False)
            rec.log("world/arm/joint_transforms", transform)


def bag_to_rerun(
    bag_path: str | Path,
    rrd_path: str | Path,
    *,
    arm: Any = None,
    overwrite: bool = False,
) -> Path:
    """Convert a bag (lapctl's, or any with images) to a Rerun recording.

    Args:
        bag_path: A rosbag2 folder or ``.mcap`` file.
        rrd_path: The ``.rrd`` file to write.
        arm: The arm of the episode (for the URDF and the joint names);
            without one, joints are plotted as ``joints/q0`` ... in the bag's order.
        overwrite: Replace an existing file.

    Returns:
        ``rrd_path``.

    Raises:
        BagError: When the bag cannot be read.
    """
    from lapctl.runtime.bag import BagReader

    with BagReader(bag_path) as reader:
        camera = reader.camera_intrinsics()
        joint_names = None if arm is None else tuple(arm.active_joint_names)
        with RerunWriter(rrd_path, arm=arm, camera=camera, overwrite=overwrite) as writer:
            for record in reader.steps(joint_names):
                writer.write_step(record)
    return Path(rrd_path)
