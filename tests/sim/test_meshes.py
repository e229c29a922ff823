import math

import numpy as np
import pytest

from lapctl.sim.meshes import _MESH_DIR, INSTRUMENT_MESHES, cylinder_obj


@pytest.mark.parametrize("name", sorted(INSTRUMENT_MESHES))
def test_shipped_meshes_are_what_the_generator_writes(name):
    radius, length = INSTRUMENT_MESHES[name]
    shipped = (_MESH_DIR / name).read_text()
    assert shipped == cylinder_obj(radius, length, name=name.removesuffix(".obj"))
    vertices = np.array(
        [
            [float(v) for v in line.split()[1:]]
            for line in shipped.splitlines()
            if line.startswith("v ")
        ]
    )
    assert np.isclose(np.abs(vertices[:, 2]).max(), length / 2)
    assert np.isclose(np.hypot(vertices[:, 0], vertices[:, 1]).max(), radius, atol=1e-7)


def test_mesh_cylinder_renders_at_its_size_where_a_urdf_cylinder_does_not():
    """TinyRenderer: the mesh is drawn 5 mm wide; PyBullet's own cylinder is not."""
    import pybullet as p

    client = p.connect(p.DIRECT)
    try:
        n, fov, z_cam = 256, 70.0, 0.08
        f = (n / 2) / math.tan(math.radians(fov / 2))
        view = p.computeViewMatrix([0, 0, z_cam], [0, 0, 0], [0, 1, 0], physicsClientId=client)
        proj = p.computeProjectionMatrixFOV(fov, 1.0, 0.002, 1.0, physicsClientId=client)
        widths = {}
        for kind in ("mesh", "cylinder"):
            p.resetSimulation(physicsClientId=client)
            if kind == "mesh":
                vis = p.createVisualShape(
                    p.GEOM_MESH,
                    fileName=str(_MESH_DIR / "jaw_cylinder.obj"),
                    physicsClientId=client,
                )
            else:
                vis = p.createVisualShape(
                    p.GEOM_CYLINDER, radius=0.0025, length=0.02, physicsClientId=client
                )
            body = p.createMultiBody(
                0,
                -1,
                vis,
                basePosition=[0, 0, 0],
                baseOrientation=p.getQuaternionFromEuler([0, math.pi / 2, 0]),
                physicsClientId=client,
            )
            seg = p.getCameraImage(
                n, n, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=client
            )[4]
            rows = np.nonzero((np.asarray(seg).reshape(n, n) == body).any(axis=1))[0]
            # width across the axis, in mm at the axis' depth (the top surface is 2.5 mm nearer)
            widths[kind] = (rows.max() - rows.min() + 1) / f * (z_cam - 0.0025) * 1000
    finally:
        p.disconnect(client)
    assert abs(widths["mesh"] - 5.0) < 0.4  # one pixel is 0.3 mm here
    assert widths["cylinder"] > 6.0  # why the instrument uses meshes
