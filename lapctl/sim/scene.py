"""The PyBullet scene: the arm, the instrument, the tissue, and the laparoscope camera.

One PyBullet client per scene (``p.DIRECT``), so several scenes in one process
never share state. The arm and the instrument are kinematic: joint values and
the instrument pose are set directly, and the only simulation work is
rendering (TinyRenderer by default, EGL when asked for and available). The
scene is built only from files, so both renderers draw the same world; how their
shading differs is on the docs page "The environments".

The renderer is not asked to draw what it would cull: the shaft is drawn from
16 sector meshes (:mod:`lapctl.sim.meshes`), and a sector whose every triangle
faces away from the camera (TinyRenderer would transform and then discard each)
is made transparent for that frame, which TinyRenderer skips whole (EGL draws
every sector). The other sectors draw the same triangles in the same order, so the
frame is the same bit for bit.

A scene state it has already drawn is not drawn again: :meth:`LaparoscopeScene.render`
keeps the frames of the arm poses seen since the instrument or the tissue last
changed (a recovery episode's instrument stands still, so an arm pose revisited or
a refused motion gives the frame already drawn, bit for bit: the renderers draw
from the state alone).
"""

from __future__ import annotations

import functools
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pinocchio as pin
import pybullet as p
from numpy.typing import ArrayLike

from lapctl._validation import choice
from lapctl.assets import INSTRUMENT_URDF
from lapctl.camera import CameraIntrinsics
from lapctl.errors import SimulationError
from lapctl.kinematics.arm import LaparoscopeArm
from lapctl.sim.meshes import INSTRUMENT_MESHES, SEGMENTS, SHAFT_MESH, SHAFT_SECTORS, TISSUE_MESH
from lapctl.sim.texture import plain_tissue_texture, tissue_texture
from lapctl.task import SCENARIOS

__all__ = ["LaparoscopeScene", "SCENARIOS", "RENDERERS"]

RENDERERS: tuple[str, ...] = ("tiny", "egl")
#: How far (m) the camera must be behind a face's plane for its sector to be left out.
_CULL_MARGIN_M = 1e-5
#: Most bytes of frames and masks a scene keeps for :meth:`LaparoscopeScene.render`
#: (about 250 frames at 128 px, 16 at 512 px).
_FRAME_MEMO_BYTES = 16 * 1024 * 1024


class LaparoscopeScene:
    """PyBullet world with the laparoscope arm, the instrument and the tissue.

    Args:
        arm: The kinematic model; the scene loads the same URDF.
        scenario: ``"A"`` plain red tissue with marker, ``"B"`` textured tissue
            with marker, ``"C"`` plain red tissue without the marker.
        renderer: ``"tiny"`` (PyBullet's CPU TinyRenderer) or ``"egl"``
            (OpenGL through PyBullet's EGL plug-in: a GPU, or Mesa's llvmpipe
            on the CPU; :class:`SimulationError` where the plug-in does not
            load). Same world, different shading (see the module docstring).
        texture_seed: Seed of the scenario-B texture.
    """

    def __init__(
        self,
        arm: LaparoscopeArm,
        scenario: str = "A",
        renderer: str = "tiny",
        texture_seed: int = 0,
    ) -> None:
        choice(scenario, SCENARIOS, "scenario")
        choice(renderer, RENDERERS, "renderer")
        self.arm = arm
        self.scenario = scenario
        #: Scenario C removes the marker: it is neither drawn nor in the mask.
        self._marker_visible = scenario != "C"
        self._tmpdir = Path(tempfile.mkdtemp(prefix="lapctl-scene-"))
        self._client = p.connect(p.DIRECT)
        if self._client < 0:
            raise SimulationError("could not start a PyBullet DIRECT client")
        self._renderer_flag = p.ER_TINY_RENDERER
        self._egl_plugin = -1
        #: (q, world_T_camera, camera) -> (frame, mask) drawn in the current state of
        #: the instrument and tissue; emptied when either changes.
        self._frames: dict[tuple[bytes, bytes, CameraIntrinsics], tuple[np.ndarray, np.ndarray]]
        self._frames = {}
        self._frame_bytes = 0
        self._q_key = b""
        self._instrument_key = b""
        try:
            if renderer == "egl":
                self._enable_egl()
            self._load(texture_seed)
        except Exception:
            self.close()
            raise

    def _enable_egl(self) -> None:
        import importlib.util

        spec = importlib.util.find_spec("eglRenderer")
        if spec is None or spec.origin is None:
            raise SimulationError(
                "EGL renderer requested but the eglRenderer plug-in is not available"
            )
        failure = _egl_failure(spec.origin)
        if failure is not None:
            raise SimulationError(f"EGL renderer requested but {failure}")
        plugin = p.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=self._client)
        if plugin < 0:
            raise SimulationError(
                "EGL renderer requested but the plug-in failed to load (no EGL device?)"
            )
        self._egl_plugin = plugin
        self._renderer_flag = p.ER_BULLET_HARDWARE_OPENGL

    def _load(self, texture_seed: int) -> None:
        cid = self._client
        # TinyRenderer draws the bodies in the order they were made, and shades only
        # the fragments nearer than what is drawn: the instrument first, then the
        # tissue (not shaded behind the instrument), then the arm (not shaded
        # behind the tissue, as its base below the tissue mostly is). Surfaces at
        # distinct depths give the same frame in any order.
        try:
            self.instrument_id = p.loadURDF(
                str(INSTRUMENT_URDF), useFixedBase=True, physicsClientId=cid
            )
            self._tissue_id = self._make_tissue()
            self.arm_id = p.loadURDF(
                str(self.arm.urdf_path), useFixedBase=True, physicsClientId=cid
            )
        except p.error as exc:
            raise SimulationError(f"PyBullet could not load the URDFs: {exc}") from exc
        joint_index = {
            p.getJointInfo(self.arm_id, j, physicsClientId=cid)[1].decode(): j
            for j in range(p.getNumJoints(self.arm_id, physicsClientId=cid))
        }
        for name, value in self.arm.setup_joint_values.items():
            p.resetJointState(self.arm_id, joint_index[name], value, physicsClientId=cid)
        self._active = [joint_index[n] for n in self.arm.active_joint_names]
        links = [
            p.getJointInfo(self.instrument_id, j, physicsClientId=cid)[12].decode()
            for j in range(p.getNumJoints(self.instrument_id, physicsClientId=cid))
        ]
        if "marker" not in links:
            raise SimulationError("instrument URDF has no 'marker' link")
        self._marker_link = marker_link = links.index("marker")
        if not self._marker_visible:
            # Scenario C: the marker is removed: fully transparent, so not drawn (and
            # TinyRenderer leaves it out of its mask; EGL does not, see render()).
            p.changeVisualShape(
                self.instrument_id,
                marker_link,
                rgbaColor=[0.05, 0.85, 0.25, 0.0],
                physicsClientId=cid,
            )
        self._shaft_sectors = self._find_shaft_sectors(
            links.index("shaft") if "shaft" in links else -1
        )
        self._sector_hidden = np.zeros(SHAFT_SECTORS, dtype=bool)
        self._textures: dict[int, int] = {}
        self._current_texture = -1
        self.set_texture_seed(texture_seed)

    def _find_shaft_sectors(
        self, link: int
    ) -> tuple[int, list[float], tuple[Any, Any], np.ndarray] | None:
        """(link, colour, visual frame in the link, outward face normals (sectors, g, 2)).

        ``None`` when the shaft is not drawn from :data:`SHAFT_SECTORS` visuals
        (another instrument file): then every visual is always drawn.
        """
        shapes = [
            v
            for v in p.getVisualShapeData(self.instrument_id, physicsClientId=self._client)
            if v[1] == link
        ]
        if link < 0 or len(shapes) != SHAFT_SECTORS:
            return None
        # side face k spans the ring angles 2 pi k / n .. 2 pi (k + 1) / n
        mid = (np.arange(SEGMENTS) + 0.5) * (2 * np.pi / SEGMENTS)
        normals = np.stack([np.cos(mid), np.sin(mid)], axis=1).reshape(SHAFT_SECTORS, -1, 2)
        return link, list(shapes[0][7]), (shapes[0][5], shapes[0][6]), normals

    def _hide_back_facing_sectors(self, world_T_camera: np.ndarray) -> None:
        """Make the shaft sectors that face wholly away from the camera transparent.

        TinyRenderer culls a triangle when the camera is on or behind its plane.
        A sector is left out when the camera lies, by :data:`_CULL_MARGIN_M`,
        behind the planes of all its side faces and between the two end caps
        (whose triangles each sector holds a share of).
        """
        if self._shaft_sectors is None or self._renderer_flag != p.ER_TINY_RENDERER:
            return  # EGL draws every sector (it does not skip transparent shapes)
        link, rgba, (pos, orn), normals = self._shaft_sectors
        state = p.getLinkState(
            self.instrument_id, link, computeForwardKinematics=True, physicsClientId=self._client
        )
        pos_w, orn_w = p.multiplyTransforms(state[4], state[5], pos, orn)
        R = np.array(p.getMatrixFromQuaternion(orn_w)).reshape(3, 3)
        eye = R.T @ (world_T_camera[:3, 3] - np.asarray(pos_w))  # in the mesh's frame
        radius, length, _ = INSTRUMENT_MESHES[SHAFT_MESH]
        m = _CULL_MARGIN_M
        chord = radius * np.cos(np.pi / SEGMENTS)  # distance of a side face from the axis
        between_caps = abs(eye[2]) < length / 2 - m
        hidden = between_caps & np.all(normals @ eye[:2] < chord - m, axis=1)
        for k in np.flatnonzero(hidden != self._sector_hidden).tolist():
            self._sector_hidden[k] = hidden[k]
            p.changeVisualShape(
                self.instrument_id,
                link,
                shapeIndex=k,
                rgbaColor=[*rgba[:3], 0.0] if hidden[k] else rgba,
                physicsClientId=self._client,
            )

    def _make_tissue(self) -> int:
        # From a file, not from vertex arrays: the EGL plug-in draws only the former.
        try:
            vis = p.createVisualShape(
                p.GEOM_MESH, fileName=str(TISSUE_MESH), physicsClientId=self._client
            )
        except p.error as exc:
            raise SimulationError(f"PyBullet could not load {TISSUE_MESH}: {exc}") from exc
        return int(
            p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=self._client)
        )

    def set_texture_seed(self, seed: int) -> None:
        """Paint the tissue: plain red in A and C, the seeded texture in B.

        Each texture is generated and loaded once per scene and reused (PyBullet
        never frees a loaded texture).
        """
        key = int(seed) if self.scenario == "B" else 0
        tex = self._textures.get(key)
        if tex is None:
            img = (
                tissue_texture(key, size=512) if self.scenario == "B" else plain_tissue_texture(16)
            )
            path = self._tmpdir / f"tissue_{self.scenario}_{key}.png"
            if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                raise SimulationError(f"could not write the tissue texture to {path}")
            tex = int(p.loadTexture(str(path), physicsClientId=self._client))
            self._textures[key] = tex
        if tex == self._current_texture:
            return
        self._current_texture = tex
        self._forget_frames()
        p.changeVisualShape(
            self._tissue_id,
            -1,
            textureUniqueId=tex,
            rgbaColor=[1, 1, 1, 1],
            physicsClientId=self._client,
        )

    def set_tissue_offset(self, xy_m: ArrayLike, yaw_rad: float) -> None:
        """Shift and turn the tissue patch (gives texture variety in scenario B)."""
        xy = np.asarray(xy_m, dtype=float)
        quat = p.getQuaternionFromEuler([0.0, 0.0, float(yaw_rad)])
        p.resetBasePositionAndOrientation(
            self._tissue_id, [xy[0], xy[1], 0.0], quat, physicsClientId=self._client
        )
        self._forget_frames()

    def _forget_frames(self) -> None:
        self._frames.clear()
        self._frame_bytes = 0

    @property
    def client(self) -> int:
        """The PyBullet client id."""
        return self._client

    def set_q(self, q: ArrayLike) -> None:
        """Set the active joints (already validated by the caller)."""
        values = np.asarray(q, dtype=float)
        for j, v in zip(self._active, values, strict=True):
            p.resetJointState(self.arm_id, j, float(v), physicsClientId=self._client)
        self._q_key = values.tobytes()

    def set_instrument_pose(self, world_T_instrument: np.ndarray) -> None:
        """Place the instrument's tip frame."""
        key = np.asarray(world_T_instrument, dtype=float).tobytes()
        if key != self._instrument_key:
            self._instrument_key = key
            self._forget_frames()
        # Pinocchio's quaternion is (x, y, z, w), PyBullet's order
        quat = pin.Quaternion(world_T_instrument[:3, :3]).coeffs().tolist()
        p.resetBasePositionAndOrientation(
            self.instrument_id,
            world_T_instrument[:3, 3].tolist(),
            quat,
            physicsClientId=self._client,
        )

    def render(
        self, world_T_camera: np.ndarray, cam: CameraIntrinsics, *, reuse: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """Render the laparoscope view.

        A view already drawn in the same state (arm pose, instrument pose,
        tissue) is returned again without drawing (a copy of it) unless
        ``reuse`` is false, which always draws (as for timing the renderer).

        Returns:
            The uint8 RGB frame (cam.height, cam.width, 3) and a boolean mask of
            the pixels where the marker disc is visible (not occluded).
        """
        key = (self._q_key, np.asarray(world_T_camera, dtype=float).tobytes(), cam)
        kept = self._frames.get(key) if reuse else None
        if kept is None:
            kept = self._draw(world_T_camera, cam)
            self._keep_frame(key, kept)
        return kept[0].copy(), kept[1].copy()

    def _keep_frame(
        self, key: tuple[bytes, bytes, CameraIntrinsics], frame: tuple[np.ndarray, np.ndarray]
    ) -> None:
        """Keep a drawn frame for :meth:`render`, dropping the oldest beyond the byte budget."""
        size = frame[0].nbytes + frame[1].nbytes
        old = self._frames.pop(key, None)
        if old is not None:
            self._frame_bytes -= old[0].nbytes + old[1].nbytes
        while self._frames and self._frame_bytes + size > _FRAME_MEMO_BYTES:
            dropped = self._frames.pop(next(iter(self._frames)))
            self._frame_bytes -= dropped[0].nbytes + dropped[1].nbytes
        if size <= _FRAME_MEMO_BYTES:
            self._frames[key] = frame
            self._frame_bytes += size

    def _draw(
        self, world_T_camera: np.ndarray, cam: CameraIntrinsics
    ) -> tuple[np.ndarray, np.ndarray]:
        self._hide_back_facing_sectors(world_T_camera)
        eye = world_T_camera[:3, 3]
        forward = world_T_camera[:3, 2]
        down = world_T_camera[:3, 1]
        view = p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), (-down).tolist())
        proj = p.computeProjectionMatrixFOV(
            cam.fov_y_deg, cam.width / cam.height, cam.near_m, cam.far_m
        )
        # The scope carries its light: light from the camera's direction. The EGL
        # plug-in uses the direction only (its shader has fixed coefficients).
        kwargs: dict[str, Any] = {
            "renderer": self._renderer_flag,
            "flags": p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            "physicsClientId": self._client,
            "lightDirection": (-forward).tolist(),
            "shadow": 0,
            "lightAmbientCoeff": 0.55,
            "lightDiffuseCoeff": 0.5,
            "lightSpecularCoeff": 0.15,
        }
        try:
            _, _, rgba, _, seg = p.getCameraImage(cam.width, cam.height, view, proj, **kwargs)
        except p.error as exc:
            raise SimulationError(f"PyBullet rendering failed: {exc}") from exc
        img = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)
        if self._marker_visible:
            marker_id = self.instrument_id + ((self._marker_link + 1) << 24)
            mask = np.asarray(seg).reshape(cam.height, cam.width) == marker_id
        else:  # EGL's segmentation pass draws the transparent marker; it is not there
            mask = np.zeros((cam.height, cam.width), dtype=bool)
        return np.ascontiguousarray(img[:, :, :3]), mask

    def close(self) -> None:
        """Disconnect the PyBullet client and remove temporary files (idempotent)."""
        if getattr(self, "_client", -1) >= 0:
            try:
                if self._egl_plugin >= 0:
                    p.unloadPlugin(self._egl_plugin, physicsClientId=self._client)
                p.disconnect(self._client)
            except p.error:
                pass
            self._client = -1
        if getattr(self, "_tmpdir", None) is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None  # type: ignore[assignment]

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass


#: Loads the EGL plug-in in a fresh PyBullet client and renders one small frame.
_EGL_PROBE = """
import sys
import pybullet as p
client = p.connect(p.DIRECT)
if p.loadPlugin(sys.argv[1], "_eglRendererPlugin", physicsClientId=client) < 0:
    sys.exit(3)
p.getCameraImage(8, 8, renderer=p.ER_BULLET_HARDWARE_OPENGL, physicsClientId=client)
"""


@functools.cache
def _egl_failure(plugin_path: str) -> str | None:
    """Why PyBullet's EGL plug-in cannot render in this environment, or ``None``.

    The plug-in ends the whole process (``exit``) when EGL does not initialise
    (no device, no driver), so it is first tried in a child process, once per
    process and plug-in path.
    """
    try:
        run = subprocess.run(
            [sys.executable, "-c", _EGL_PROBE, plugin_path],
            capture_output=True,
            text=True,
            timeout=120,
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"the EGL plug-in could not be tried in a child process: {exc}"
    if run.returncode == 0:
        return None
    if run.returncode == 3:
        return f"the EGL plug-in {plugin_path} failed to load"
    lines = [
        line.strip()
        for line in (run.stdout + "\n" + run.stderr).splitlines()
        if line.strip() and not line.startswith("pybullet build time")
    ]
    last = lines[-1] if lines else "no output"
    return (
        f"EGL did not initialise (no EGL device or driver?): the plug-in ended its "
        f"process with status {run.returncode} ({last})"
    )
