"""ROS 2 bags: write control steps as a rosbag2 folder (MCAP storage), read images and steps back.

A bag is a rosbag2 folder (``metadata.yaml`` and one ``.mcap`` file, format
version 8) written by `rosbags <https://ternaris.gitlab.io/rosbags/>`_ from its
ROS 2 type store, with every topic's message definition embedded; its topics,
stamps and atomic writing are described in :doc:`/concepts/robot`.
:class:`BagReader` reads a rosbag2 folder or a plain ``.mcap`` file, anyone's.
"""

from __future__ import annotations

import contextlib
import functools
import math
import typing
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from lapctl._files import WholeOrNothing, atomic_directory
from lapctl._validation import check_int, choice, is_integer
from lapctl.camera import CameraIntrinsics, LensDistortion
from lapctl.decision import MoveDecision
from lapctl.errors import (
    BagError,
    BagMessageTypeError,
    BagTopicError,
    ConfigurationError,
    ImageEncodingError,
    MissingDependencyError,
)
from lapctl.runtime.recording import StepRecord, is_decision
from lapctl.vision.estimate import InstrumentEstimate

__all__ = [
    "IMAGE_TOPIC",
    "COMPRESSED_IMAGE_TOPIC",
    "CAMERA_INFO_TOPIC",
    "JOINT_STATES_TOPIC",
    "JOINT_TARGETS_TOPIC",
    "CAMERA_POSE_TOPIC",
    "INSTRUMENT_POSE_TOPIC",
    "ESTIMATE_TOPIC",
    "DECISION_TOPIC",
    "ACTION_TOPIC",
    "GROUND_TRUTH_TOPIC",
    "WORLD_FRAME",
    "CAMERA_FRAME",
    "IMAGE_TYPES",
    "LAPCTL_MESSAGE_DEFINITIONS",
    "ImageFormat",
    "MoveHeadDecision",
    "BagMessage",
    "BagImage",
    "BagWriter",
    "BagReader",
    "read_images",
    "is_bag",
    "typestore",
]

IMAGE_TOPIC = "/camera/image_raw"
COMPRESSED_IMAGE_TOPIC = "/camera/image_raw/compressed"
CAMERA_INFO_TOPIC = "/camera/camera_info"
JOINT_STATES_TOPIC = "/joint_states"
JOINT_TARGETS_TOPIC = "/lapctl/joint_targets"
CAMERA_POSE_TOPIC = "/camera/pose"
INSTRUMENT_POSE_TOPIC = "/lapctl/instrument_pose"
ESTIMATE_TOPIC = "/lapctl/estimate"
DECISION_TOPIC = "/lapctl/decision"
ACTION_TOPIC = "/lapctl/action"
GROUND_TRUTH_TOPIC = "/lapctl/ground_truth"
#: Frame id of poses (the world frame of :mod:`lapctl.kinematics`).
WORLD_FRAME = "world"
#: Frame id of images and camera info: the URDF's optical frame (z forward, x right, y down).
CAMERA_FRAME = "camera_optical"
#: The image message types :class:`BagReader` decodes.
IMAGE_TYPES: tuple[str, ...] = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")

#: How :class:`BagWriter` stores frames: ``"raw"`` Image (rgb8) or ``"png"`` CompressedImage.
ImageFormat = Literal["raw", "png"]

_IMAGE, _COMPRESSED = IMAGE_TYPES
_CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
_JOINT_STATE = "sensor_msgs/msg/JointState"
_POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
_ESTIMATE = "lapctl_msgs/msg/Estimate"
_DECISION = "lapctl_msgs/msg/Decision"
_ACTION = "lapctl_msgs/msg/Action"
_GROUND_TRUTH = "lapctl_msgs/msg/GroundTruth"
#: The type of each topic lapctl writes.
_TOPIC_TYPES = {
    IMAGE_TOPIC: _IMAGE, COMPRESSED_IMAGE_TOPIC: _COMPRESSED, CAMERA_INFO_TOPIC: _CAMERA_INFO,
    JOINT_STATES_TOPIC: _JOINT_STATE, JOINT_TARGETS_TOPIC: _JOINT_STATE,
    CAMERA_POSE_TOPIC: _POSE_STAMPED, INSTRUMENT_POSE_TOPIC: _POSE_STAMPED,
    ESTIMATE_TOPIC: _ESTIMATE, DECISION_TOPIC: _DECISION, ACTION_TOPIC: _ACTION,
    GROUND_TRUTH_TOPIC: _GROUND_TRUTH,
}  # fmt: skip

#: ``.msg`` definitions of lapctl's own topics, registered with rosbags' type store.
LAPCTL_MESSAGE_DEFINITIONS: dict[str, str] = {
    _ESTIMATE: """\
# lapctl.vision.InstrumentEstimate: where the instrument (marker) is in the image.
# When found is false every number is 0 and window is empty.
std_msgs/Header header
bool found
# features of lapctl.task: x = (u - cx) / (W / 2), y = (v - cy) / (H / 2), size = major / W
float64 x
float64 y
float64 size
# ellipse centre (px), full axes (px), major-axis direction (rad, from +u towards +v)
float64 center_u
float64 center_v
float64 major_px
float64 minor_px
float64 angle_rad
# mean back-projected probability inside the ellipse, in [0, 1]; back-projected mass
float64 confidence
float64 mass
# tracking window (x, y, w, h) in px after this frame; empty when there is none
int32[] window
""",
    _DECISION: """\
# A move decision: lapctl.decision.MoveDecision (source "thresholds") or the DQN's move head ("dqn").
std_msgs/Header header
string source
bool move
# thresholds: "start", "continue", "settled", "idle" or "lost"; dqn: empty
string reason
# thresholds: bounds violated, of "x", "y", "size_low", "size_high"
string[] violated
# thresholds: features - target (x - x0, y - y0, size - s0); dqn: zeros
float64[3] error
# dqn: P(move) of the move head; thresholds: 1 or 0
float64 move_probability
# dqn: greedy action of the Q head; thresholds: -1
int32 action
""",
    _ACTION: """\
# The action given to the env: a discrete index (values empty) or a continuous vector (index -1).
std_msgs/Header header
int32 index
float64[] values
""",
    _GROUND_TRUTH: """\
# The simulator's ground truth (info of the lapctl envs).
std_msgs/Header header
# features x, y, size of lapctl.task; not finite when the marker is out of view
float64 x
float64 y
float64 size
bool in_tolerance
bool out_of_bounds
# distance of the scope axis from the trocar point (m)
float64 rcm_error_m
""",
}


def _import_error(exc: ImportError) -> MissingDependencyError:
    return MissingDependencyError(exc.name or "rosbags", "ros")


@functools.cache
def typestore() -> Any:
    """The ROS 2 Humble type store of rosbags, with the lapctl message types registered.

    Raises:
        MissingDependencyError: When ``rosbags`` is not installed (extra ``ros``).
    """
    try:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError as exc:
        raise _import_error(exc) from exc
    store = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in LAPCTL_MESSAGE_DEFINITIONS.items():
        store.register(get_types_from_msg(text, name))
    return store


@dataclass(frozen=True)
class MoveHeadDecision:
    """A DQN move-head decision read back from a bag (the fields a bag keeps of a ``DQNDecision``)."""

    move: bool
    move_probability: float
    action: int


@dataclass(frozen=True)
class BagMessage:
    """One deserialised message: its bag time (ns), topic, type and the rosbags message object."""

    stamp_ns: int
    topic: str
    msgtype: str
    message: Any


@dataclass(frozen=True, eq=False)
class BagImage:
    """One decoded frame: bag time (ns), uint8 RGB ``(H, W, 3)`` image, the message's frame id."""

    stamp_ns: int
    image: np.ndarray
    frame_id: str = ""


def _header(stamp_ns: int, frame_id: str) -> Any:
    ts = typestore()
    Time = ts.types["builtin_interfaces/msg/Time"]
    Header = ts.types["std_msgs/msg/Header"]
    return Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame_id)


def _stamp(stamp_ns: Any) -> int:
    return check_int(stamp_ns, "stamp_ns", 0)


def _pose(T: ArrayLike, name: str) -> Any:
    from scipy.spatial.transform import Rotation

    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise ConfigurationError(f"{name} must be a finite 4x4 matrix, got shape {M.shape}")
    types = typestore().types
    x, y, z, w = Rotation.from_matrix(M[:3, :3]).as_quat()
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
        orientation=types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
    )


def _matrix(pose: Any) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    o, p = pose.orientation, pose.position
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix()
    T[:3, 3] = (p.x, p.y, p.z)
    return T


_CHUNK, _DATA_END = 0x06, 0x0F  # MCAP record opcodes


def _write_chunk_crcs(path: Path) -> None:
    """Fill in the CRC-32 of each uncompressed chunk of the MCAP file ``path``, in place.

    rosbags writes 0 ("no CRC"), so a reader cannot tell a flipped byte of a
    message from data; a non-zero CRC is checked by rosbags' reader and by
    ``mcap`` (``validate_crcs``). A Chunk record (MCAP spec) is opcode (u8),
    length (u64), then message start and end time (u64, u64), uncompressed
    size (u64), uncompressed CRC (u32), compression (u32 length and bytes),
    records length (u64) and the records; all little-endian.
    """
    import struct
    import zlib

    with path.open("r+b") as f:
        f.seek(8)  # the magic
        while head := f.read(9):
            opcode, length = struct.unpack("<BQ", head)
            start = f.tell()
            if opcode == _DATA_END:  # its data-section CRC: rosbags writes 0 (unchecked) too
                if struct.unpack("<I", f.read(4))[0] != 0:
                    raise BagError(f"{path}: the data section has a CRC; its chunks' are unset")
                return
            if opcode == _CHUNK:
                content = f.read(length)
                (crc, name_len) = struct.unpack_from("<II", content, 24)
                if crc != 0:  # a writer that fills in CRCs: nothing to do
                    return
                compression = content[32 : 32 + name_len]
                (records_len,) = struct.unpack_from("<Q", content, 32 + name_len)
                records = content[40 + name_len : 40 + name_len + records_len]
                if compression != b"" or len(records) != records_len:
                    raise BagError(
                        f"{path}: a chunk is compressed ({compression!r}) or cut short; "
                        "lapctl writes uncompressed chunks and fills in their CRCs"
                    )
                f.seek(start + 24)
                f.write(struct.pack("<I", zlib.crc32(records)))
            f.seek(start + length)
    raise BagError(f"{path} has no end of its data section")


class BagWriter(WholeOrNothing):
    """Write control steps as a rosbag2 folder with MCAP storage (see the module docstring).

    Args:
        path: The bag folder to create; its parent must exist.
        camera: The pinhole camera; ``/camera/camera_info`` is written with
            every frame when given.
        arm: The arm (``active_joint_names``, ``setup_joint_values``, as
            :class:`~lapctl.kinematics.LaparoscopeArm`): ``/joint_states``
            names its set-up joints (at their locked values), then its active ones.
        joint_names: Names of the entries of ``q`` when there is no ``arm``.
        lens: Radial distortion (:class:`~lapctl.camera.LensDistortion`):
            camera info's ``d`` is ``(k1, k2, 0, 0, 0)``; ``camera.lens``
            when ``None``; zeros without either.
        image_format: ``"raw"`` (``Image``, ``rgb8``) or ``"png"``
            (``CompressedImage`` on ``/camera/image_raw/compressed``; lossless).
        overwrite: Replace an existing bag at ``path`` (when this one is complete).

    Raises:
        BagError: When ``path`` exists (without ``overwrite``) or its folder does not.
        MissingDependencyError: When ``rosbags`` is not installed (extra ``ros``).

    Example:
        >>> import tempfile, pathlib, numpy as np
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> with BagWriter(d / "bag", camera=CameraIntrinsics(16, 16)) as bag:
        ...     bag.write_image(0, np.zeros((16, 16, 3), np.uint8))
        >>> with BagReader(d / "bag") as reader:
        ...     sorted(reader.topics)
        ['/camera/camera_info', '/camera/image_raw']
    """

    def __init__(
        self,
        path: str | Path,
        *,
        camera: CameraIntrinsics | None = None,
        arm: Any = None,
        joint_names: Sequence[str] | None = None,
        lens: LensDistortion | None = None,
        image_format: ImageFormat = "raw",
        overwrite: bool = False,
    ) -> None:
        choice(image_format, typing.get_args(ImageFormat), "image_format")
        if camera is not None and not isinstance(camera, CameraIntrinsics):
            raise ConfigurationError(f"camera must be a CameraIntrinsics, got {camera!r}")
        if lens is not None and not isinstance(lens, LensDistortion):
            raise ConfigurationError(f"lens must be a LensDistortion (k1, k2), got {lens!r}")
        if arm is not None and joint_names is not None:
            raise ConfigurationError("give arm or joint_names, not both")
        self._fixed: dict[str, float] = {}
        self._active: tuple[str, ...] | None = None
        if arm is not None:
            joint_names = arm.active_joint_names
            setup = getattr(arm, "setup_joint_values", {})
            self._fixed = {str(k): float(v) for k, v in setup.items()}
        if joint_names is not None:
            self._active = tuple(str(n) for n in joint_names)
        self.camera = camera
        self.lens = camera.lens if lens is None and camera is not None else lens
        self.image_format: ImageFormat = image_format
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise BagError(
                f"cannot write the bag {self.path}: folder {self.path.parent} is missing"
            )
        try:
            from rosbags.rosbag2 import StoragePlugin, Writer
        except ImportError as exc:
            raise _import_error(exc) from exc
        self._stack = contextlib.ExitStack()
        try:
            tmp = self._stack.enter_context(atomic_directory(self.path, overwrite=overwrite))
        except FileExistsError:
            raise BagError(
                f"{self.path} exists already; choose another folder or overwrite it"
            ) from None
        self._writer: Any = Writer(tmp, version=8, storage_plugin=StoragePlugin.MCAP)
        try:
            self._writer.open()
        except BaseException:
            self._abort_folder()
            raise
        self._connections: dict[str, Any] = {}
        self._open = True

    def _abort_folder(self) -> None:
        self._stack.__exit__(BagError, BagError("writing aborted"), None)  # removes the folder

    def close(self) -> Path:
        """Finish the bag (index, ``metadata.yaml``) and move it to :attr:`path`."""
        self._check_open()
        self._open = False
        try:
            mcap = Path(self._writer.storage.path)  # the storage's file (gone after close)
            self._writer.close()
            _write_chunk_crcs(mcap)
        except BaseException:
            with contextlib.suppress(Exception):
                self._writer.abort()
            self._abort_folder()
            raise
        self._stack.close()
        return self.path

    def abort(self) -> None:
        """Drop everything written so far; :attr:`path` is left as it was. Idempotent."""
        if not self._open:
            return
        self._open = False
        with contextlib.suppress(Exception):
            self._writer.abort()
        self._abort_folder()

    def _check_open(self) -> None:
        if not self._open:
            raise BagError(f"the bag writer of {self.path} is closed")

    def _write(self, topic: str, stamp_ns: int, frame_id: str, **fields: Any) -> None:
        """Write one message of ``topic``'s type: a header (``stamp_ns``, ``frame_id``) and ``fields``."""
        ts, msgtype = typestore(), _TOPIC_TYPES[topic]
        message = ts.types[msgtype](header=_header(stamp_ns, frame_id), **fields)
        self._check_open()
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=ts)
            self._connections[topic] = conn
        self._writer.write(conn, stamp_ns, ts.serialize_cdr(message, msgtype))

    def write_image(self, stamp_ns: int, image: ArrayLike) -> None:
        """Write a uint8 RGB frame (and camera info when the writer has a camera)."""
        t = _stamp(stamp_ns)
        img = np.ascontiguousarray(image)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ConfigurationError(
                f"image must be uint8 RGB (H, W, 3), got {img.dtype} {img.shape}"
            )
        h, w = img.shape[:2]
        if self.camera is not None and (w, h) != (self.camera.width, self.camera.height):
            raise ConfigurationError(
                f"image is {w}x{h} but the camera is {self.camera.width}x{self.camera.height}"
            )
        if self.image_format == "raw":
            self._write(IMAGE_TOPIC, t, CAMERA_FRAME, height=h, width=w, encoding="rgb8",
                        is_bigendian=0, step=3 * w, data=img.reshape(-1).copy())  # fmt: skip
        else:
            import cv2

            ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
            if not ok:  # pragma: no cover - OpenCV encodes every uint8 image
                raise ImageEncodingError("OpenCV could not encode the frame as PNG")
            self._write(COMPRESSED_IMAGE_TOPIC, t, CAMERA_FRAME,
                        format="rgb8; png compressed bgr8", data=buf.reshape(-1))  # fmt: skip
        if self.camera is not None:
            self.write_camera_info(t)

    def write_camera_info(self, stamp_ns: int) -> None:
        """Write the camera's ``CameraInfo``: K, R = I, P = [K | 0], ``plumb_bob`` distortion."""
        if self.camera is None:
            raise ConfigurationError("this bag writer has no camera")
        t, c = _stamp(stamp_ns), self.camera
        d = np.zeros(5)
        if self.lens is not None:
            d[:2] = (float(self.lens.k1), float(self.lens.k2))
        roi = typestore().types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        self._write(
            CAMERA_INFO_TOPIC, t, CAMERA_FRAME, height=c.height, width=c.width,
            distortion_model="plumb_bob", d=d,
            k=np.array([c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0]),
            r=np.eye(3).reshape(-1),
            p=np.array([c.fx, 0.0, c.cx, 0.0, 0.0, c.fy, c.cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
            binning_x=0, binning_y=0, roi=roi,
        )  # fmt: skip

    def _write_joints(self, topic: str, stamp_ns: int, q: ArrayLike, name: str) -> None:
        t = _stamp(stamp_ns)
        if self._active is None:
            raise ConfigurationError(
                "this bag writer knows no joint names: give it an arm or joint_names"
            )
        v = np.asarray(q, dtype=np.float64).reshape(-1)
        if v.shape != (len(self._active),):
            raise ConfigurationError(
                f"{name} must have {len(self._active)} entries ({', '.join(self._active)}), "
                f"got shape {np.shape(q)}"
            )
        fixed = self._fixed if topic == JOINT_STATES_TOPIC else {}
        self._write(topic, t, "", name=[*fixed, *self._active],
                    position=np.array([*fixed.values(), *v], dtype=np.float64),
                    velocity=np.zeros(0), effort=np.zeros(0))  # fmt: skip

    def write_joint_state(self, stamp_ns: int, q: ArrayLike) -> None:
        """Write ``/joint_states``: the set-up joints at their locked values, then ``q``."""
        self._write_joints(JOINT_STATES_TOPIC, stamp_ns, q, "q")

    def write_joint_targets(self, stamp_ns: int, q_target: ArrayLike) -> None:
        """Write ``/lapctl/joint_targets``: the commanded active joint positions."""
        self._write_joints(JOINT_TARGETS_TOPIC, stamp_ns, q_target, "q_target")

    def write_camera_pose(self, stamp_ns: int, world_T_camera: ArrayLike) -> None:
        """Write ``/camera/pose``: the optical frame's pose in ``world``."""
        t = _stamp(stamp_ns)
        self._write(CAMERA_POSE_TOPIC, t, WORLD_FRAME, pose=_pose(world_T_camera, "world_T_camera"))

    def write_instrument_pose(self, stamp_ns: int, world_T_instrument: ArrayLike) -> None:
        """Write ``/lapctl/instrument_pose``: the ground-truth instrument pose in ``world``."""
        t = _stamp(stamp_ns)
        pose = _pose(world_T_instrument, "world_T_instrument")
        self._write(INSTRUMENT_POSE_TOPIC, t, WORLD_FRAME, pose=pose)

    def write_estimate(self, stamp_ns: int, estimate: InstrumentEstimate) -> None:
        """Write ``/lapctl/estimate`` (every field of the estimate, exactly)."""
        t, e = _stamp(stamp_ns), estimate
        if not isinstance(e, InstrumentEstimate):
            raise ConfigurationError(
                f"estimate must be an InstrumentEstimate, got {type(e).__name__}"
            )
        self._write(
            ESTIMATE_TOPIC, t, CAMERA_FRAME, found=e.found, x=float(e.features[0]),
            y=float(e.features[1]), size=float(e.features[2]), center_u=float(e.center[0]),
            center_v=float(e.center[1]), major_px=e.major, minor_px=e.minor, angle_rad=e.angle,
            confidence=e.confidence, mass=e.mass,
            window=np.array([] if e.window is None else list(e.window), dtype=np.int32),
        )  # fmt: skip

    def write_decision(self, stamp_ns: int, decision: Any) -> None:
        """Write ``/lapctl/decision``: a :class:`~lapctl.decision.MoveDecision` or a DQN decision."""
        t, d = _stamp(stamp_ns), decision
        if isinstance(d, MoveDecision):
            self._write(DECISION_TOPIC, t, "", source="thresholds", move=d.move, reason=d.reason,
                        violated=list(d.violated), error=np.asarray(d.error, dtype=np.float64),
                        move_probability=1.0 if d.move else 0.0, action=-1)  # fmt: skip
        elif is_decision(d):
            self._write(DECISION_TOPIC, t, "", source="dqn", move=bool(d.move), reason="",
                        violated=[], error=np.zeros(3),
                        move_probability=float(d.move_probability), action=int(d.action))  # fmt: skip
        else:
            raise ConfigurationError(
                f"decision must be a MoveDecision or a DQN decision, got {type(d).__name__}"
            )

    def write_action(self, stamp_ns: int, action: Any) -> None:
        """Write ``/lapctl/action``: a discrete index or a continuous vector."""
        t = _stamp(stamp_ns)
        if is_integer(action):
            index, values = int(action), np.zeros(0)
        else:
            try:
                values = np.asarray(action, dtype=np.float64).reshape(-1)
            except (TypeError, ValueError) as exc:
                raise ConfigurationError(
                    f"action must be an int or numbers, got {action!r}"
                ) from exc
            index = -1
        self._write(ACTION_TOPIC, t, "", index=index, values=values)

    def write_ground_truth(
        self,
        stamp_ns: int,
        features: ArrayLike,
        *,
        in_tolerance: bool,
        out_of_bounds: bool,
        rcm_error_m: float,
    ) -> None:
        """Write ``/lapctl/ground_truth``: the simulator's features, its boxes and the RCM error."""
        t = _stamp(stamp_ns)
        f = np.asarray(features, dtype=np.float64).reshape(-1)
        if f.shape != (3,):
            raise ConfigurationError(
                f"features must be 3 numbers (x, y, size), got {np.shape(features)}"
            )
        self._write(GROUND_TRUTH_TOPIC, t, "", x=f[0], y=f[1], size=f[2],
                    in_tolerance=bool(in_tolerance), out_of_bounds=bool(out_of_bounds),
                    rcm_error_m=float(rcm_error_m))  # fmt: skip

    def write_step(self, record: StepRecord) -> None:
        """Write every part of ``record`` that is present, stamped ``record.stamp_ns``."""
        if not isinstance(record, StepRecord):
            raise ConfigurationError(f"record must be a StepRecord, got {type(record).__name__}")
        r, t = record, record.stamp_ns
        if r.image is not None:
            self.write_image(t, r.image)
        if r.q is not None and self._active is not None:
            self.write_joint_state(t, r.q)
        if r.world_T_camera is not None:
            self.write_camera_pose(t, r.world_T_camera)
        if r.world_T_instrument is not None:
            self.write_instrument_pose(t, r.world_T_instrument)
        if r.estimate is not None:
            self.write_estimate(t, r.estimate)
        if r.decision is not None:
            self.write_decision(t, r.decision)
        if r.action is not None:
            self.write_action(t, r.action)
        if r.features is not None:
            rcm = math.nan if r.rcm_error_m is None else r.rcm_error_m
            self.write_ground_truth(t, r.features, in_tolerance=bool(r.in_tolerance),
                                    out_of_bounds=bool(r.out_of_bounds), rcm_error_m=rcm)  # fmt: skip
        if r.joint_targets is not None:
            self.write_joint_targets(t, r.joint_targets)


# -- reading ---------------------------------------------------------------------------------


def is_bag(path: str | Path) -> bool:
    """Whether ``path`` looks like a bag: a folder with ``metadata.yaml``, or a ``.mcap`` file."""
    p = Path(path)
    return (p.is_dir() and (p / "metadata.yaml").is_file()) or (
        p.is_file() and p.suffix.lower() == ".mcap"
    )


def _reader_errors() -> tuple[type[BaseException], ...]:
    import struct

    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag2 import ReaderError
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (AnyReaderError, ReaderError, SerdeError, TypesysError, struct.error, EOFError,
            OSError, KeyError, ValueError, IndexError, AssertionError)  # fmt: skip


_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3}


def _decode_image(msgtype: str, msg: Any, topic: str) -> np.ndarray:
    """An Image or CompressedImage message as uint8 RGB ``(H, W, 3)``."""
    import cv2

    data = np.asarray(msg.data, dtype=np.uint8)
    if msgtype == _COMPRESSED:
        fmt = str(msg.format).lower()
        if not any(k in fmt for k in ("png", "jpeg", "jpg")) and fmt.strip() != "":
            raise ImageEncodingError(
                f"{topic}: compressed format {msg.format!r} is not PNG or JPEG"
            )
        img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if img is None:
            raise ImageEncodingError(
                f"{topic}: the compressed image ({msg.format!r}) does not decode"
            )
        return np.ascontiguousarray(img[..., ::-1])
    enc = str(msg.encoding).lower()
    if enc not in _CHANNELS:
        raise ImageEncodingError(
            f"{topic}: image encoding {msg.encoding!r} is not one of rgb8, bgr8, rgba8, bgra8, mono8"
        )
    ch = _CHANNELS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h < 1 or w < 1 or step < w * ch or data.size < h * step:
        raise ImageEncodingError(
            f"{topic}: image of {w}x{h} {msg.encoding} with step {step} has {data.size} bytes"
        )
    img = data[: h * step].reshape(h, step)[:, : w * ch].reshape(h, w, ch)
    if ch == 1:
        return np.repeat(img, 3, axis=2)
    if enc.startswith("bgr"):
        img = img[..., 2::-1]
    return np.ascontiguousarray(img[..., :3])


def _estimate(msg: Any) -> InstrumentEstimate:
    window = tuple(int(v) for v in msg.window)
    return InstrumentEstimate(
        bool(msg.found),
        np.array([msg.center_u, msg.center_v]),
        float(msg.major_px),
        float(msg.minor_px),
        float(msg.angle_rad),
        float(msg.confidence),
        np.array([msg.x, msg.y, msg.size]),
        window if len(window) == 4 else None,  # type: ignore[arg-type]
        float(msg.mass),
    )


def _decision(msg: Any) -> MoveDecision | MoveHeadDecision:
    if msg.source == "dqn":
        return MoveHeadDecision(bool(msg.move), float(msg.move_probability), int(msg.action))
    return MoveDecision(bool(msg.move), tuple(msg.violated), msg.reason, np.asarray(msg.error))


def _ground_truth(msg: Any) -> dict[str, Any]:
    return dict(features=np.array([msg.x, msg.y, msg.size]), in_tolerance=bool(msg.in_tolerance),
                out_of_bounds=bool(msg.out_of_bounds), rcm_error_m=float(msg.rcm_error_m))  # fmt: skip


class BagReader:
    """Read a rosbag2 folder or a plain ``.mcap`` file (use it as a context manager).

    Messages are decoded with the definitions the bag carries; a bag
    without them is read with :func:`typestore`.

    Args:
        path: A rosbag2 folder (with ``metadata.yaml``) or an ``.mcap`` file.

    Raises:
        BagError: When ``path`` is missing, not a bag, or corrupt (on opening
            or while reading).
        MissingDependencyError: When ``rosbags`` is not installed (extra ``ros``).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"no bag at {self.path}")
        if self.path.is_dir() and not (self.path / "metadata.yaml").is_file():
            raise BagError(f"{self.path} is a folder without metadata.yaml: not a rosbag2 bag")
        if self.path.is_file() and self.path.suffix.lower() != ".mcap":
            raise BagError(f"{self.path} is neither a rosbag2 folder nor an .mcap file")
        try:
            from rosbags.highlevel import AnyReader
        except ImportError as exc:
            raise _import_error(exc) from exc
        self._errors = _reader_errors()
        try:
            self._reader = AnyReader([self.path], default_typestore=typestore())
            self._reader.open()
        except self._errors as exc:
            raise BagError(f"cannot read the bag {self.path}: {exc}") from exc
        self._open = True

    def close(self) -> None:
        """Close the bag's files."""
        if self._open:
            self._open = False
            with contextlib.suppress(*self._errors):
                self._reader.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def topics(self) -> dict[str, str]:
        """Topic → message type, in the bag's order."""
        if not self._open:
            raise BagError(f"the reader of {self.path} is closed")
        return {c.topic: c.msgtype for c in self._reader.connections}

    @property
    def image_topics(self) -> tuple[str, ...]:
        """Topics of ``Image`` or ``CompressedImage`` messages, in the bag's order."""
        return tuple(t for t, m in self.topics.items() if m in IMAGE_TYPES)

    def _connections(self, topics: Sequence[str], types: Sequence[str] | None = None) -> list[Any]:
        known = self.topics
        for topic in topics:
            if topic not in known:
                raise BagTopicError(
                    f"{self.path} has no topic {topic!r}; it has: {', '.join(known) or 'none'}"
                )
            if types is not None and known[topic] not in types:
                raise BagMessageTypeError(
                    f"topic {topic!r} of {self.path} carries {known[topic]}, not {' or '.join(types)}"
                )
        return [c for c in self._reader.connections if c.topic in topics]

    def messages(self, topics: str | Sequence[str] | None = None) -> Iterator[BagMessage]:
        """Deserialised messages of ``topics`` (all when ``None``), in time order.

        Raises:
            BagTopicError: For a topic the bag does not have (at once, not when iterating).
            BagError: When the bag turns out to be corrupt while reading.
        """
        names = (
            [topics] if isinstance(topics, str) else list(self.topics if topics is None else topics)
        )
        return self._messages(self._connections(names))

    def _messages(self, connections: list[Any]) -> Iterator[BagMessage]:
        it = self._reader.messages(connections=connections)
        while True:
            try:
                item = next(it, None)
                if item is None:
                    return
                conn, stamp, raw = item
                msg = self._reader.deserialize(raw, conn.msgtype)
            except self._errors as exc:
                raise BagError(f"the bag {self.path} is corrupt: {exc}") from exc
            yield BagMessage(int(stamp), conn.topic, conn.msgtype, msg)

    def images(self, topic: str | None = None) -> Iterator[BagImage]:
        """Decoded frames (uint8 RGB) of ``topic``, by default the bag's first image topic.

        Raises:
            BagTopicError: When the bag has no such topic, or no image topic at all
                (at once, not when iterating).
            BagMessageTypeError: When ``topic`` carries something other than images.
            ImageEncodingError: For an encoding other than rgb8, bgr8, rgba8,
                bgra8, mono8, or a compressed format other than PNG and JPEG.
        """
        if topic is None:
            if not self.image_topics:
                raise BagTopicError(
                    f"{self.path} has no image topic ({' or '.join(IMAGE_TYPES)}); "
                    f"it has: {', '.join(self.topics) or 'none'}"
                )
            topic = self.image_topics[0]
        messages = self._messages(self._connections([topic], IMAGE_TYPES))
        return (
            BagImage(
                m.stamp_ns, _decode_image(m.msgtype, m.message, m.topic), m.message.header.frame_id
            )
            for m in messages
        )

    def _typed(self, topic: str, msgtype: str) -> Iterator[BagMessage]:
        if topic not in self.topics:
            return iter(())
        return self._messages(self._connections([topic], [msgtype]))

    def estimates(self, topic: str = ESTIMATE_TOPIC) -> Iterator[tuple[int, InstrumentEstimate]]:
        """``(stamp_ns, estimate)`` of the recorded estimates (none when the topic is absent)."""
        for m in self._typed(topic, _ESTIMATE):
            yield m.stamp_ns, _estimate(m.message)

    def decisions(
        self, topic: str = DECISION_TOPIC
    ) -> Iterator[tuple[int, MoveDecision | MoveHeadDecision]]:
        """``(stamp_ns, decision)`` of the recorded decisions (none when the topic is absent)."""
        for m in self._typed(topic, _DECISION):
            yield m.stamp_ns, _decision(m.message)

    def camera_intrinsics(self, topic: str = CAMERA_INFO_TOPIC) -> CameraIntrinsics | None:
        """The camera of the first ``CameraInfo`` (``None`` without one).

        Raises:
            BagError: When K is not a centred pinhole with square pixels
                (what :class:`~lapctl.camera.CameraIntrinsics` models).
        """
        for m in self._typed(topic, _CAMERA_INFO):
            c = m.message
            w, h = int(c.width), int(c.height)
            fx, fy, cx, cy = c.k[0], c.k[4], c.k[2], c.k[5]
            if not (
                math.isclose(fx, fy, rel_tol=1e-9)
                and math.isclose(cx, (w - 1) / 2, abs_tol=1e-6)
                and math.isclose(cy, (h - 1) / 2, abs_tol=1e-6)
            ):
                raise BagError(
                    f"{topic}: K = {list(c.k)} is not a centred pinhole with square pixels"
                )
            return CameraIntrinsics(w, h, math.degrees(2 * math.atan((h / 2) / fy)))
        return None

    def steps(self, joint_names: Sequence[str] | None = None) -> Iterator[StepRecord]:
        """The bag's messages grouped by stamp into :class:`StepRecord`, in time order.

        A topic that comes again at the same stamp starts a new step with that stamp.

        Args:
            joint_names: The joints that make ``q`` (e.g. the arm's active
                joints); all joints of ``/joint_states`` when ``None``.
        """

        def joints(msg: Any) -> np.ndarray:
            pos = dict(zip(msg.name, np.asarray(msg.position, dtype=float), strict=False))
            names = list(msg.name) if joint_names is None else list(joint_names)
            missing = [n for n in names if n not in pos]
            if missing:
                raise BagError(f"{self.path}: joint states lack {', '.join(missing)}")
            return np.array([pos[n] for n in names])

        def action(msg: Any) -> Any:
            return int(msg.index) if msg.index >= 0 else np.asarray(msg.values)

        parts_of: dict[str, Callable[[Any], dict[str, Any]]] = {
            JOINT_STATES_TOPIC: lambda m: {"q": joints(m)},
            JOINT_TARGETS_TOPIC: lambda m: {"joint_targets": joints(m)},
            CAMERA_POSE_TOPIC: lambda m: {"world_T_camera": _matrix(m.pose)},
            INSTRUMENT_POSE_TOPIC: lambda m: {"world_T_instrument": _matrix(m.pose)},
            ESTIMATE_TOPIC: lambda m: {"estimate": _estimate(m)},
            DECISION_TOPIC: lambda m: {"decision": _decision(m)},
            ACTION_TOPIC: lambda m: {"action": action(m)},
            GROUND_TRUTH_TOPIC: _ground_truth,
        }
        image_topic = self.image_topics[0] if self.image_topics else None
        topics = [t for t in self.topics if t in parts_of or t == image_topic]
        parts: dict[str, Any] = {}
        seen: set[str] = set()  # the topics of this step
        current: int | None = None
        step = 0
        for m in self.messages(topics):
            # a new stamp, or a topic again at the same stamp (a camera that stamps two
            # frames alike), starts a new step: no message is merged away
            if current is not None and (m.stamp_ns != current or m.topic in seen):
                yield StepRecord(step=step, stamp_ns=current, **parts)
                parts, seen, step = {}, set(), step + 1
            current = m.stamp_ns
            seen.add(m.topic)
            if m.topic == image_topic:
                parts["image"] = _decode_image(m.msgtype, m.message, m.topic)
            else:
                parts.update(parts_of[m.topic](m.message))
        if current is not None:
            yield StepRecord(step=step, stamp_ns=current, **parts)


def read_images(path: str | Path, topic: str | None = None) -> Iterator[BagImage]:
    """The frames of ``topic`` (the first image topic by default) of the bag at ``path``.

    The bag is opened and the topic checked at once; it is closed when the
    iteration ends (or the iterator is dropped). See :class:`BagReader` and
    :meth:`BagReader.images` for the errors.

    Example:
        >>> import tempfile, pathlib, numpy as np
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> with BagWriter(d / "bag", image_format="png") as bag:
        ...     bag.write_image(0, np.full((8, 8, 3), 7, np.uint8))
        >>> [(f.stamp_ns, f.image.shape, int(f.image.max())) for f in read_images(d / "bag")]
        [(0, (8, 8, 3), 7)]
    """
    reader = BagReader(path)
    try:
        frames = reader.images(topic)
    except BaseException:
        reader.close()
        raise
    return _closing(reader, frames)


def _closing(reader: BagReader, frames: Iterator[BagImage]) -> Iterator[BagImage]:
    with reader:
        yield from frames
