"""Endoscope optics for the docs (docs/images/optics.png).

A scenario-A frame as rendered, with the default optics, and with smoke; and
the cavity floor (lapctl.sim.cavity) painted with the bowel look, as rendered
(surface colour only) and with the optics. The depth buffers are those of the
same renders.

Run: .venv/bin/python docs/scripts/make_optics_figures.py
"""

import tempfile
from pathlib import Path
from unittest import mock

import gymnasium as gym
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pybullet as p

import lapctl  # noqa: F401
import lapctl.sim.scene as scene_module
from lapctl.camera import CameraIntrinsics
from lapctl.sim.cavity import write_cavity_obj
from lapctl.sim.optics import EndoscopeOptics
from lapctl.sim.tissue_looks import write_tissue_look

OUT = Path(__file__).resolve().parents[1] / "images" / "optics.png"
SIZE = 256
SMOKE_PER_M = 8.0


def scene_a_frame():
    """Scenario A at a recovery start state: the frame and the same render's depth buffer."""
    env = gym.make("lapctl/LapRecover-v0", scenario="A", image_size=SIZE)
    env.reset(seed=4)
    u = env.unwrapped
    captured = {}
    real = scene_module.p.getCameraImage

    def capture(*args, **kwargs):
        out = real(*args, **kwargs)
        captured["depth"] = out[3]
        return out

    with mock.patch.object(scene_module.p, "getCameraImage", capture):
        frame, _ = u._scene.render(u.arm.camera_pose(u._q), u.render_camera, reuse=False)
    cam = u.render_camera
    env.close()
    return frame, np.reshape(captured["depth"], (cam.height, cam.width)), cam


def cavity_frame(cam):
    """The cavity floor with the bowel look, lit evenly (the surface colour), and its depth."""
    client = p.connect(p.DIRECT)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            mesh = write_cavity_obj(Path(tmp) / "cavity.obj")
            texture = write_tissue_look(Path(tmp) / "bowel.png", "bowel", seed=2)
            vis = p.createVisualShape(p.GEOM_MESH, fileName=str(mesh), physicsClientId=client)
            body = p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=client)
            tex = p.loadTexture(str(texture), physicsClientId=client)
            p.changeVisualShape(body, -1, textureUniqueId=tex, physicsClientId=client)
        view = p.computeViewMatrix([0, 0, 0.1], [0, 0, 0], [0, 1, 0], physicsClientId=client)
        proj = p.computeProjectionMatrixFOV(
            cam.fov_y_deg, 1.0, cam.near_m, cam.far_m, physicsClientId=client
        )
        _, _, rgba, depth, _ = p.getCameraImage(
            cam.width,
            cam.height,
            view,
            proj,
            renderer=p.ER_TINY_RENDERER,
            lightAmbientCoeff=1.0,
            lightDiffuseCoeff=0.0,
            lightSpecularCoeff=0.0,
            shadow=0,
            physicsClientId=client,
        )
    finally:
        p.disconnect(client)
    rgb = np.reshape(rgba, (cam.height, cam.width, 4))[..., :3].astype(np.uint8)
    return rgb, np.reshape(depth, (cam.height, cam.width))


def main() -> None:
    frame, depth, cam = scene_a_frame()
    floor, floor_depth = cavity_frame(CameraIntrinsics(SIZE, SIZE))
    optics = EndoscopeOptics()
    smoky = EndoscopeOptics(smoke_density_per_m=SMOKE_PER_M)
    panels = [
        (frame, "A as rendered"),
        (optics.apply(frame, depth, cam, rng=np.random.default_rng(0)), "A + optics"),
        (
            smoky.apply(frame, depth, cam, rng=np.random.default_rng(0)),
            f"A + optics + smoke ({SMOKE_PER_M:g} /m)",
        ),
        (floor, "cavity floor, bowel look\n(surface colour)"),
        (
            optics.apply(floor, floor_depth, cam, rng=np.random.default_rng(0)),
            "cavity floor + optics",
        ),
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(12, 2.9))
    for ax, (img, title) in zip(axes, panels, strict=True):
        ax.imshow(img)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=90)
    print(f"wrote {OUT} ({OUT.stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main()
