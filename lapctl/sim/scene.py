"""The PyBullet scene: the arm, the instrument, the tissue, and the laparoscope camera.

One PyBullet client per scene (``p.DIRECT``), so several scenes in one process
never share state. The arm and the instrument are kinematic: joint values and
the instrument pose are set directly, and the only simulation work is
rendering (TinyRenderer by default, EGL when asked for and available). The
scene is built only from files, so both renderers draw the same world; how their
shading differs is on the docs page "The environments".

Scenario D builds the abdominal cavity from files as well: the cavity floor
(:mod:`lapctl.sim.cavity`, written as an OBJ when the scene starts) painted
with a seeded tissue look (:mod:`lapctl.sim.tissue_looks`, written as PNGs),
and a second, untracked instrument (the same URDF, its marker painted the
shaft's black). It is rendered with ambient light only, so the frame is the
surface colour and the depth buffer comes with it: the envs then apply the
endoscope's own light and lens (:mod:`lapctl.sim.optics`).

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
from typing import Any, NamedTuple

import cv2
import numpy as np
import pinocchio as pin
import pybullet as p
from numpy.typing import ArrayLike

from lapctl._validation import choice
from lapctl.assets import INSTRUMENT_URDF
from lapctl.camera import CameraIntrinsics
from lapctl.errors import SimulationError
from lapctl.kinematics.arm import LaparoscopeArm, ScopeArm
from lapctl.sim.cavity import CavityShape, write_cavity_obj
from lapctl.sim.meshes import INSTRUMENT_MESHES, SEGMENTS, SHAFT_MESH, SHAFT_SECTORS, TISSUE_MESH
from lapctl.sim.texture import plain_tissue_texture, tissue_texture
from lapctl.sim.tissue_looks import TISSUE_LOOKS, write_tissue_look
from lapctl.task import INSTRUMENT_COUNTS, MARKER_RGBA, PAIR_MARKER_RGBA, SCENARIOS

__all__ = [
    "LaparoscopeScene",
    "SceneRender",
    "SCENARIOS",
    "RENDERERS",
    "CAVITY_RESOLUTION",
    "MARKER_RGBA",
    "PAIR_MARKER_RGBA",
]

RENDERERS: tuple[str, ...] = ("tiny", "egl")
#: How far (m) the camera must be behind a face's plane for its sector to be left out.
_CULL_MARGIN_M = 1e-5
#: Most bytes of frames and masks a scene keeps for :meth:`LaparoscopeScene.render`
#: (about 250 frames at 128 px, 16 at 512 px).
_FRAME_MEMO_BYTES = 16 * 1024 * 1024
#: Grid cells per side of scenario D's cavity mesh: 24 render, at 128 px, in about
#: half the added time of :class:`~lapctl.sim.cavity.CavityShape`'s default 48 (docs page
#: "The environments"); the envs' optics smooth the normals enough that the coarser
#: facets do not show.
CAVITY_RESOLUTION = 24
#: Side (px) of scenario D's tissue-look textures.
_LOOK_TEXTURE_PX = 512
#: The clutter instrument's marker colour: the shaft's black (no tracked colour).
_CLUTTER_MARKER_RGBA = [0.08, 0.08, 0.09, 1.0]
#: Where a withdrawn clutter instrument is put (world, m): far behind every camera.
_CLUTTER_AWAY = np.eye(4)
_CLUTTER_AWAY[2, 3] = 50.0


class SceneRender(NamedTuple):
    """One render of :meth:`LaparoscopeScene.render_layers` (the layers in D, ``None`` else)."""

    rgb: np.ndarray  #: uint8 (H, W, 3) frame
    marker_mask: np.ndarray  #: bool (H, W): where the tracked marker is visible
    depth_buffer: np.ndarray | None  #: float32 (H, W), PyBullet's buffer in [0, 1] (D)
    clutter_mask: np.ndarray | None  #: bool (H, W): the second instrument (scenario D)
    tissue_mask: np.ndarray | None  #: bool (H, W): the tissue's pixels (scenario D)
    #: bool (H, W): where the second tracked instrument's marker is visible (``instruments=2``)
    pair_marker_mask: np.ndarray | None = None


class LaparoscopeScene:
    """PyBullet world with the laparoscope arm, the instrument and the tissue.

    Args:
        arm: The physical arm (:func:`lapctl.kinematics.make_arm`): the scene loads
            its URDF with a fixed base at the origin (a serial arm's base placement
            is in its URDF) and sets its active joints (and ``lapctl-8``'s set-up
            joints).
        scenario: ``"A"`` plain red tissue with marker, ``"B"`` textured tissue
            with marker, ``"C"`` plain red tissue without the marker, ``"D"``
            the abdominal cavity (see the module docstring).
        renderer: ``"tiny"`` (PyBullet's CPU TinyRenderer) or ``"egl"``
            (OpenGL through PyBullet's EGL plug-in: a GPU, or Mesa's llvmpipe
            on the CPU; :class:`SimulationError` where the plug-in does not
            load). Same world, different shading (see the module docstring).
        texture_seed: Seed of the scenario-B texture (scenario D paints a look:
            :meth:`set_tissue_look`).
        instruments: Tracked instruments, 1 or 2. The second is the same URDF
            with its marker in :data:`PAIR_MARKER_RGBA` (not drawn in
            scenario C), placed by :meth:`set_pair_instrument_pose`; its
            marker's pixels are :attr:`SceneRender.pair_marker_mask`.
        draw_arm: Whether the renderer draws the arm. ``None`` (default): the
            ``lapctl-8`` arm is drawn (as it always was) and a serial arm is not:
            the laparoscope's camera, at the scope tip inside the patient, cannot
            see the arm behind it, and TinyRenderer would otherwise transform each
            of its mesh triangles for every frame (the frames are the same either
            way; ``tests/sim/test_arm_envs.py`` checks).
    """

    def __init__(
        self,
        arm: ScopeArm,
        scenario: str = "A",
        renderer: str = "tiny",
        texture_seed: int = 0,
        instruments: int = 1,
        draw_arm: bool | None = None,
    ) -> None:
        choice(scenario, SCENARIOS, "scenario")
        choice(renderer, RENDERERS, "renderer")
        if instruments not in INSTRUMENT_COUNTS or isinstance(instruments, bool):
            raise SimulationError(f"instruments must be 1 or 2, got {instruments!r}")
        self.instruments = int(instruments)
        self.draw_arm = isinstance(arm, LaparoscopeArm) if draw_arm is None else bool(draw_arm)
        #: The second tracked instrument's body (-1 with one instrument).
        self.pair_id = -1
        self._pair_key = b""
        self.arm = arm
        self.scenario = scenario
        #: Scenario C removes the marker: it is neither drawn nor in the mask.
        self._marker_visible = scenario != "C"
        #: Scenario D's cavity floor (``None`` in A to C: the flat patch).
        self.cavity: CavityShape | None = (
            CavityShape(resolution=CAVITY_RESOLUTION) if scenario == "D" else None
        )
        self.clutter_id = -1
        #: The renderer's specular coefficient (scenario D: :meth:`set_specular`).
        self._specular = 0.15
        self._look: tuple[str, int] = (TISSUE_LOOKS[0], 0)
        self._clutter_pose: np.ndarray | None = None
        self._tissue_key = np.zeros(3).tobytes()  # the tissue's translation (scenario D)
        self._tmpdir = Path(tempfile.mkdtemp(prefix="lapctl-scene-"))
        self._client = p.connect(p.DIRECT)
        if self._client < 0:
            raise SimulationError("could not start a PyBullet DIRECT client")
        self._renderer_flag = p.ER_TINY_RENDERER
        self._egl_plugin = -1
        #: (q, world_T_camera, camera) -> render drawn in the current state of the
        #: instrument and tissue (and in D the second instrument and the look); emptied
        #: when one changes.
        self._frames: dict[tuple[bytes, bytes, CameraIntrinsics], SceneRender]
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
        setup = self.arm.setup_joint_values if isinstance(self.arm, LaparoscopeArm) else {}
        for name, value in setup.items():
            p.resetJointState(self.arm_id, joint_index[name], value, physicsClientId=cid)
        self._active = [joint_index[n] for n in self.arm.active_joint_names]
        if not self.draw_arm:  # fully transparent: TinyRenderer skips the shapes whole
            counts: dict[int, int] = {}
            for v in p.getVisualShapeData(self.arm_id, physicsClientId=cid):
                k = counts.get(v[1], 0)
                counts[v[1]] = k + 1
                p.changeVisualShape(
                    self.arm_id,
                    v[1],
                    shapeIndex=k,
                    rgbaColor=[*v[7][:3], 0.0],
                    physicsClientId=cid,
                )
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
                rgbaColor=[*MARKER_RGBA[:3], 0.0],
                physicsClientId=cid,
            )
        self._shaft_sectors = self._find_shaft_sectors(
            links.index("shaft") if "shaft" in links else -1
        )
        self._sector_hidden = np.zeros(SHAFT_SECTORS, dtype=bool)
        if self.scenario == "D":
            self._load_clutter()
        if self.instruments == 2:
            self._load_pair()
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
        mesh = TISSUE_MESH
        if self.cavity is not None:
            mesh = write_cavity_obj(self._tmpdir / "cavity.obj", self.cavity)
        try:
            vis = p.createVisualShape(p.GEOM_MESH, fileName=str(mesh), physicsClientId=self._client)
        except p.error as exc:
            raise SimulationError(f"PyBullet could not load {mesh}: {exc}") from exc
        return int(
            p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=self._client)
        )

    def _load_clutter(self) -> None:
        """Scenario D's second instrument: the same URDF, marker in black, withdrawn."""
        cid = self._client
        try:
            self.clutter_id = p.loadURDF(
                str(INSTRUMENT_URDF), useFixedBase=True, physicsClientId=cid
            )
        except p.error as exc:
            raise SimulationError(f"PyBullet could not load the URDFs: {exc}") from exc
        p.changeVisualShape(
            self.clutter_id, self._marker_link, rgbaColor=_CLUTTER_MARKER_RGBA, physicsClientId=cid
        )
        self._clutter_rgba = [
            (int(v[1]), list(v[7]))
            for v in p.getVisualShapeData(self.clutter_id, physicsClientId=cid)
        ]
        self._clutter_shown = True
        self.set_clutter_pose(None)

    def _load_pair(self) -> None:
        """The second tracked instrument: the same URDF, its marker in :data:`PAIR_MARKER_RGBA`.

        Loaded after every other body, so that the bodies of one instrument
        draw as they do without it.
        """
        cid = self._client
        try:
            self.pair_id = p.loadURDF(str(INSTRUMENT_URDF), useFixedBase=True, physicsClientId=cid)
        except p.error as exc:
            raise SimulationError(f"PyBullet could not load the URDFs: {exc}") from exc
        alpha = 1.0 if self._marker_visible else 0.0  # scenario C: no marker
        p.changeVisualShape(
            self.pair_id,
            self._marker_link,
            rgbaColor=[*PAIR_MARKER_RGBA[:3], alpha],
            physicsClientId=cid,
        )

    def set_pair_instrument_pose(self, world_T_instrument: np.ndarray) -> None:
        """Place the second tracked instrument's tip frame (``instruments=2``)."""
        if self.pair_id < 0:
            raise SimulationError("the scene has one instrument (instruments=1)")
        key = np.asarray(world_T_instrument, dtype=float).tobytes()
        if key != self._pair_key:
            self._pair_key = key
            self._forget_frames()
        self._place(self.pair_id, world_T_instrument)

    def set_pair_marker_rgba(self, rgba: ArrayLike) -> None:
        """Colour the second tracked instrument's marker (scenario D's appearance)."""
        if self.pair_id < 0:
            raise SimulationError("the scene has one instrument (instruments=1)")
        if self.scenario == "C":
            raise SimulationError("scenario C has no marker to colour")
        p.changeVisualShape(
            self.pair_id,
            self._marker_link,
            rgbaColor=[float(c) for c in np.asarray(rgba, dtype=float)],
            physicsClientId=self._client,
        )
        self._forget_frames()

    def set_clutter_pose(self, world_T_instrument: np.ndarray | None) -> None:
        """Place scenario D's untracked instrument's tip frame, or withdraw it (``None``).

        A withdrawn instrument is put far behind the camera and, with
        TinyRenderer, made fully transparent (TinyRenderer then skips it whole).
        """
        if self.clutter_id < 0:
            raise SimulationError("only scenario D has the second instrument")
        show = world_T_instrument is not None
        old = self._clutter_pose
        if (old is None) != (not show) or (
            show and not np.array_equal(old, world_T_instrument)  # type: ignore[arg-type]
        ):
            self._forget_frames()
        self._clutter_pose = None if world_T_instrument is None else world_T_instrument.copy()
        self._place(
            self.clutter_id, _CLUTTER_AWAY if world_T_instrument is None else world_T_instrument
        )
        if show == self._clutter_shown or self._renderer_flag != p.ER_TINY_RENDERER:
            # EGL: only moved away (its transparent pass draws the other bodies in
            # wrong places when several links are transparent)
            return
        self._clutter_shown = show
        counts: dict[int, int] = {}
        for link, rgba in self._clutter_rgba:
            k = counts.get(link, 0)
            counts[link] = k + 1
            p.changeVisualShape(
                self.clutter_id,
                link,
                shapeIndex=k,
                rgbaColor=rgba if show else [*rgba[:3], 0.0],
                physicsClientId=self._client,
            )

    def set_tissue_position(self, offset_m: ArrayLike) -> None:
        """Translate the tissue by ``offset_m`` (world, m): scenario D's breathing."""
        o = np.asarray(offset_m, dtype=float)
        if o.tobytes() == self._tissue_key:
            return
        self._tissue_key = o.tobytes()
        p.resetBasePositionAndOrientation(
            self._tissue_id, o.tolist(), [0.0, 0.0, 0.0, 1.0], physicsClientId=self._client
        )
        self._forget_frames()

    def set_tissue_look(self, look: str, seed: int) -> None:
        """Scenario D: paint the cavity with a tissue look (:mod:`lapctl.sim.tissue_looks`).

        Each look and seed is generated, written and loaded once per scene.
        """
        if self.scenario != "D":
            raise SimulationError("only scenario D paints tissue looks")
        choice(look, TISSUE_LOOKS, "tissue look")
        self._look = (look, int(seed))
        self.set_texture_seed(TISSUE_LOOKS.index(look) + len(TISSUE_LOOKS) * int(seed))

    def set_marker_rgba(self, rgba: ArrayLike) -> None:
        """Colour the tracked marker (scenario D's appearance: a hue shift)."""
        if self.scenario == "C":
            raise SimulationError("scenario C has no marker to colour")
        p.changeVisualShape(
            self.instrument_id,
            self._marker_link,
            rgbaColor=[float(c) for c in np.asarray(rgba, dtype=float)],
            physicsClientId=self._client,
        )
        self._forget_frames()

    def set_specular(self, coeff: float) -> None:
        """The renderer's specular coefficient (scenario D's appearance; TinyRenderer only)."""
        if self.scenario != "D":
            raise SimulationError("only scenario D sets the specular coefficient")
        if float(coeff) != self._specular:
            self._specular = float(coeff)
            self._forget_frames()

    def _texture_file(self, key: int) -> Path:
        """Write the tissue texture ``key`` of this scenario as a PNG; its path."""
        path = self._tmpdir / f"tissue_{self.scenario}_{key}.png"
        if self.scenario == "D":
            look = TISSUE_LOOKS[key % len(TISSUE_LOOKS)]
            return write_tissue_look(path, look, key // len(TISSUE_LOOKS), _LOOK_TEXTURE_PX)
        img = tissue_texture(key, size=512) if self.scenario == "B" else plain_tissue_texture(16)
        if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
            raise SimulationError(f"could not write the tissue texture to {path}")
        return path

    def set_texture_seed(self, seed: int) -> None:
        """Paint the tissue: plain red in A and C, the seeded texture in B, a look in D.

        Scenario D paints the look ``TISSUE_LOOKS[seed % 4]`` with texture seed
        ``seed // 4`` (:meth:`set_tissue_look`). Each texture is generated and loaded once per scene and
        reused (PyBullet never frees a loaded texture).
        """
        key = int(seed) if self.scenario in ("B", "D") else 0
        tex = self._textures.get(key)
        if tex is None:
            path = self._texture_file(key)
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
        self._place(self.instrument_id, world_T_instrument)

    def _place(self, body: int, world_T_instrument: np.ndarray) -> None:
        # Pinocchio's quaternion is (x, y, z, w), PyBullet's order
        quat = pin.Quaternion(world_T_instrument[:3, :3]).coeffs().tolist()
        p.resetBasePositionAndOrientation(
            body,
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
        out = self.render_layers(world_T_camera, cam, reuse=reuse)
        return out.rgb, out.marker_mask

    def marker_mask_without_clutter(
        self, world_T_camera: np.ndarray, cam: CameraIntrinsics
    ) -> np.ndarray:
        """The marker's visible pixels as they would be without scenario D's second instrument.

        Renders once more with that instrument withdrawn (not kept for
        :meth:`render`), then puts it back.
        """
        pose = self._clutter_pose if self.clutter_id >= 0 else None
        if pose is None:
            return self.render_layers(world_T_camera, cam).marker_mask
        self._place(self.clutter_id, _CLUTTER_AWAY)
        try:
            return self._draw(world_T_camera, cam).marker_mask
        finally:
            self._place(self.clutter_id, pose)

    def render_layers(
        self, world_T_camera: np.ndarray, cam: CameraIntrinsics, *, reuse: bool = True
    ) -> SceneRender:
        """:meth:`render`, with (scenario D) the depth buffer and the clutter and tissue masks.

        In scenario D the frame is lit by ambient light only (the surface
        colour, which :class:`~lapctl.sim.optics.EndoscopeOptics` lights); in A
        to C by the scene's light from the camera's direction. Kept frames are
        reused as by :meth:`render`; the arrays returned are copies.
        """
        key = (self._q_key, np.asarray(world_T_camera, dtype=float).tobytes(), cam)
        kept = self._frames.get(key) if reuse else None
        if kept is None:
            kept = self._draw(world_T_camera, cam)
            self._keep_frame(key, kept)
        return SceneRender(
            kept.rgb.copy(),
            kept.marker_mask.copy(),
            *(None if a is None else a.copy() for a in kept[2:]),
        )

    def _keep_frame(self, key: tuple[bytes, bytes, CameraIntrinsics], frame: SceneRender) -> None:
        """Keep a drawn frame for :meth:`render`, dropping the oldest beyond the byte budget."""
        size = _nbytes(frame)
        old = self._frames.pop(key, None)
        if old is not None:
            self._frame_bytes -= _nbytes(old)
        while self._frames and self._frame_bytes + size > _FRAME_MEMO_BYTES:
            dropped = self._frames.pop(next(iter(self._frames)))
            self._frame_bytes -= _nbytes(dropped)
        if size <= _FRAME_MEMO_BYTES:
            self._frames[key] = frame
            self._frame_bytes += size

    def _draw(self, world_T_camera: np.ndarray, cam: CameraIntrinsics) -> SceneRender:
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
        if self.scenario == "D":  # the surface colour: the optics bring the scope's light
            kwargs.update(
                lightAmbientCoeff=1.0, lightDiffuseCoeff=0.0, lightSpecularCoeff=self._specular
            )
        try:
            _, _, rgba, depth, seg = p.getCameraImage(cam.width, cam.height, view, proj, **kwargs)
        except p.error as exc:
            raise SimulationError(f"PyBullet rendering failed: {exc}") from exc
        img = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)
        if self._marker_visible:
            marker_id = self.instrument_id + ((self._marker_link + 1) << 24)
            mask = np.asarray(seg).reshape(cam.height, cam.width) == marker_id
        else:  # EGL's segmentation pass draws the transparent marker; it is not there
            mask = np.zeros((cam.height, cam.width), dtype=bool)
        pair_mask = None
        if self.pair_id >= 0:
            pair_mask = np.zeros((cam.height, cam.width), dtype=bool)
            if self._marker_visible:
                pair_marker = self.pair_id + ((self._marker_link + 1) << 24)
                pair_mask = np.asarray(seg).reshape(cam.height, cam.width) == pair_marker
        depth_buffer = clutter = tissue = None
        if self.scenario == "D":  # the object id is the low 24 bits of PyBullet's ids
            depth_buffer = np.asarray(depth, dtype=np.float32).reshape(cam.height, cam.width)
            ids = np.asarray(seg, dtype=np.int64).reshape(cam.height, cam.width)
            body = np.where(ids >= 0, ids & 0xFFFFFF, -1)
            clutter = body == self.clutter_id
            tissue = body == self._tissue_id
        rgb = np.ascontiguousarray(img[:, :, :3])
        return SceneRender(rgb, mask, depth_buffer, clutter, tissue, pair_mask)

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


def _nbytes(frame: SceneRender) -> int:
    return sum(a.nbytes for a in frame if a is not None)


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
