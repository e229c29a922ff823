"""The cavity floor mesh (lapctl.sim.cavity): it loads in PyBullet, has its relief, and renders textured."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError
from lapctl.sim.cavity import Bulge, CavityShape, cavity_obj, write_cavity_obj
from lapctl.sim.optics import depth_buffer_to_metric
from lapctl.sim.tissue_looks import write_tissue_look

p = pytest.importorskip("pybullet")


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def load_cavity(cid, path):
    vis = p.createVisualShape(p.GEOM_MESH, fileName=str(path), physicsClientId=cid)
    col = p.createCollisionShape(
        p.GEOM_MESH, fileName=str(path), flags=p.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=cid
    )
    assert vis >= 0 and col >= 0
    return p.createMultiBody(
        baseMass=0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis, physicsClientId=cid
    )


def ray_heights(cid, xs, ys):
    starts = [[x, y, 0.5] for x, y in zip(xs, ys, strict=True)]
    ends = [[x, y, -0.5] for x, y in zip(xs, ys, strict=True)]
    hits = p.rayTestBatch(starts, ends, physicsClientId=cid)
    assert all(h[0] >= 0 for h in hits), "a ray missed the cavity"
    return np.array([h[3][2] for h in hits])


@pytest.mark.parametrize("shape", [CavityShape(), CavityShape.random(3), CavityShape.random(11)])
def test_the_mesh_loads_in_pybullet_and_its_relief_spans_3_cm_over_the_view(
    client, tmp_path, shape
):
    path = write_cavity_obj(tmp_path / "cavity.obj", shape)
    load_cavity(client, path)
    g = np.linspace(-0.05, 0.05, 21)  # the home view spans about ±7 cm at z = 0
    xs, ys = (a.ravel() for a in np.meshgrid(g, g))
    z = ray_heights(client, xs, ys)
    assert z.max() - z.min() >= 0.03
    # the collision mesh is the height field (6.25 mm cells: under a millimetre off)
    assert np.abs(z - shape.height_m(xs, ys)).max() < 1e-3


def test_the_obj_has_a_vertex_texture_and_normal_per_grid_point():
    shape = CavityShape(resolution=8, uv_repeat=2.0)
    text = cavity_obj(shape)

    def rows(tag):
        return np.array(
            [line.split()[1:] for line in text.splitlines() if line.startswith(tag + " ")],
            dtype=float,
        )

    v, vt, vn = rows("v"), rows("vt"), rows("vn")
    assert len(v) == len(vt) == len(vn) == 81
    assert np.allclose(v[:, 2], shape.height_m(v[:, 0], v[:, 1]), atol=1e-7)
    assert vt.min() == 0 and vt.max() == 2.0
    assert np.allclose(np.linalg.norm(vn, axis=1), 1, atol=1e-5) and (vn[:, 2] > 0).all()
    faces = [line for line in text.splitlines() if line.startswith("f ")]
    assert len(faces) == 2 * 8 * 8
    # counter-clockwise seen from above: every triangle's normal points up
    for face in faces[::7]:
        a, b, c = (v[int(k.split("/")[0]) - 1] for k in face.split()[1:])
        assert np.cross(b - a, c - a)[2] > 0


def test_the_gradient_is_the_height_fields():
    shape = CavityShape.random(5)
    x, y, e = np.array([0.01, -0.03, 0.06]), np.array([0.02, 0.0, -0.05]), 1e-6
    zx, zy = shape.gradient(x, y)
    assert np.allclose(
        zx, (shape.height_m(x + e, y) - shape.height_m(x - e, y)) / (2 * e), atol=1e-6
    )
    assert np.allclose(
        zy, (shape.height_m(x, y + e) - shape.height_m(x, y - e)) / (2 * e), atol=1e-6
    )


def test_tiny_renderer_draws_it_textured(client, tmp_path):
    cam = CameraIntrinsics(64, 64)
    view = p.computeViewMatrix([0, 0, 0.1], [0, 0, 0], [0, 1, 0], physicsClientId=client)
    proj = p.computeProjectionMatrixFOV(
        cam.fov_y_deg, 1.0, cam.near_m, cam.far_m, physicsClientId=client
    )

    def render():
        _, _, rgba, depth, _ = p.getCameraImage(
            64, 64, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=client
        )
        return np.reshape(rgba, (64, 64, 4))[..., :3].astype(int), np.reshape(depth, (64, 64))

    background, _ = render()
    body = load_cavity(client, write_cavity_obj(tmp_path / "cavity.obj"))
    plain, depth = render()
    tex = p.loadTexture(str(write_tissue_look(tmp_path / "fat.png", "fat", seed=2, size=256)),
                        physicsClientId=client)  # fmt: skip
    assert tex >= 0
    p.changeVisualShape(
        body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=client
    )
    textured, _ = render()
    assert (np.abs(textured - background).sum(axis=2) > 0).mean() > 0.99  # the floor fills the view
    assert np.abs(textured - plain).mean() > 10  # the texture is drawn
    assert textured[..., 1].mean() > textured[..., 2].mean() + 30  # fat: yellow, green over blue
    z = depth_buffer_to_metric(depth, cam.near_m, cam.far_m)
    assert z.max() - z.min() >= 0.03  # the scope sees the relief


def test_bad_shapes_are_refused(tmp_path):
    for kwargs, match in (
        ({"resolution": 1}, "resolution"),
        ({"resolution": 2.5}, "resolution"),
        ({"half_extent_m": 0.0}, "half_extent_m"),
        ({"bowl_m": math.nan}, "bowl_m"),
        ({"bulges": [Bulge(0, 0, 0.02, 0.01)]}, "tuple of Bulge"),
        ({"uv_repeat": 0}, "uv_repeat"),
    ):
        with pytest.raises(ConfigurationError, match=match):
            CavityShape(**kwargs)
    with pytest.raises(ConfigurationError, match="radius_m"):
        Bulge(0, 0, 0.0, 0.01)
    with pytest.raises(ConfigurationError, match="height_m"):
        Bulge(0, 0, 0.02, 0.5)
    with pytest.raises(ConfigurationError, match="bulges"):
        CavityShape.random(0, bulges=0)
    with pytest.raises(ConfigurationError, match="seed"):
        CavityShape.random(-1)
    with pytest.raises(ConfigurationError, match=".obj"):
        write_cavity_obj(tmp_path / "cavity.stl")
    assert not list(tmp_path.iterdir())


def test_random_shapes_are_seeded():
    assert CavityShape.random(4) == CavityShape.random(4)
    assert CavityShape.random(4) != CavityShape.random(5)
    assert cavity_obj(CavityShape.random(4)) == cavity_obj(CavityShape.random(4))
