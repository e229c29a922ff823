import math

import numpy as np
import pytest

from lapctl.sim.meshes import (
    _MESH_DIR,
    INSTRUMENT_MESHES,
    SEGMENTS,
    SHAFT_MESH,
    SHAFT_SECTORS,
    TISSUE_HALF_EXTENT_M,
    TISSUE_MESH,
    cylinder_obj,
    mesh_texts,
    plane_obj,
    sector_objs,
    shaft_sector_name,
)


@pytest.mark.parametrize("name", sorted(mesh_texts()))
def test_every_shipped_mesh_is_what_the_generator_writes(name):
    assert (_MESH_DIR / name).read_text() == mesh_texts()[name]


def test_the_tissue_patch_is_the_square_the_scene_used_to_build_in_code():
    """The in-code mesh's corners, texture coordinates, normal and triangles."""
    text = TISSUE_MESH.read_text()
    assert text == plane_obj(TISSUE_HALF_EXTENT_M, name="tissue_patch")

    def parse(tag):
        return [line.split()[1:] for line in text.splitlines() if line.startswith(tag + " ")]

    h = TISSUE_HALF_EXTENT_M
    assert np.array_equal(
        np.array(parse("v"), dtype=float), [[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]]
    )
    assert np.array_equal(np.array(parse("vt"), dtype=float), [[0, 0], [1, 0], [1, 1], [0, 1]])
    assert np.array_equal(np.array(parse("vn"), dtype=float), [[0, 0, 1]])
    faces = [[int(c.split("/")[0]) - 1 for c in f] for f in parse("f")]
    assert faces == [[0, 1, 2], [0, 2, 3]]
    assert all(c.split("/")[1:] == [c.split("/")[0], "1"] for f in parse("f") for c in f)
    with pytest.raises(ValueError, match="half_extent_m"):
        plane_obj(0.0)


@pytest.mark.parametrize("name", sorted(INSTRUMENT_MESHES))
def test_shipped_meshes_are_what_the_generator_writes(name):
    radius, length, sections = INSTRUMENT_MESHES[name]
    text = cylinder_obj(radius, length, name=name.removesuffix(".obj"), sections=sections)
    if name == SHAFT_MESH:  # shipped as its sectors
        assert not (_MESH_DIR / name).exists()
        parts = [(_MESH_DIR / shaft_sector_name(k)).read_text() for k in range(SHAFT_SECTORS)]
        assert parts == sector_objs(text, SEGMENTS, SHAFT_SECTORS)
        shipped = "".join(parts)
    else:
        shipped = (_MESH_DIR / name).read_text()
        assert shipped == text
    vertices = np.array(
        [
            [float(v) for v in line.split()[1:]]
            for line in shipped.splitlines()
            if line.startswith("v ")
        ]
    )
    assert np.isclose(np.abs(vertices[:, 2]).max(), length / 2)
    assert np.isclose(np.hypot(vertices[:, 0], vertices[:, 1]).max(), radius, atol=1e-7)


def _render_one(n, eye, fov, near, position, euler, **shape):
    """TinyRenderer's (rgb, mask) of one body of visual ``shape`` seen from ``eye`` down -z."""
    import pybullet as p

    client = p.connect(p.DIRECT)
    try:
        vis = p.createVisualShape(physicsClientId=client, **shape)
        orientation = p.getQuaternionFromEuler(euler)
        body = p.createMultiBody(0, -1, vis, position, orientation, physicsClientId=client)
        view = p.computeViewMatrix(eye, [0, 0, 0], [0, 1, 0], physicsClientId=client)
        proj = p.computeProjectionMatrixFOV(fov, 1.0, near, 1.0, physicsClientId=client)
        _, _, rgba, _, seg = p.getCameraImage(
            n, n, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=client
        )
    finally:
        p.disconnect(client)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(n, n, 4)[..., :3]
    return rgb, np.asarray(seg).reshape(n, n) == body


def test_mesh_cylinder_renders_at_its_size_where_a_urdf_cylinder_does_not():
    """TinyRenderer: the mesh is drawn 5 mm wide; PyBullet's own cylinder is not."""
    import pybullet as p

    n, fov, z_cam = 256, 70.0, 0.08
    f = (n / 2) / math.tan(math.radians(fov / 2))
    widths = {}
    for kind, shape in (
        ("mesh", {"shapeType": p.GEOM_MESH, "fileName": str(_MESH_DIR / "jaw_cylinder.obj")}),
        ("cylinder", {"shapeType": p.GEOM_CYLINDER, "radius": 0.0025, "length": 0.02}),
    ):
        _, mask = _render_one(n, [0, 0, z_cam], fov, 0.002, [0, 0, 0], [0, math.pi / 2, 0], **shape)
        rows = np.nonzero(mask.any(axis=1))[0]
        # width across the axis, in mm at the axis' depth (the top surface is 2.5 mm nearer)
        widths[kind] = (rows.max() - rows.min() + 1) / f * (z_cam - 0.0025) * 1000
    assert abs(widths["mesh"] - 5.0) < 0.4  # one pixel is 0.3 mm here
    assert widths["cylinder"] > 6.0  # why the instrument uses meshes


def test_cylinder_sections_keep_the_surface():
    one = cylinder_obj(0.0025, 0.36, segments=12)
    cut = cylinder_obj(0.0025, 0.36, segments=12, sections=8)

    def parse(text, tag):
        return [line.split()[1:] for line in text.splitlines() if line.startswith(tag + " ")]

    v1 = np.array(parse(one, "v"), dtype=float)
    v8 = np.array(parse(cut, "v"), dtype=float)
    assert len(parse(cut, "f")) == 2 * 12 + 2 * 12 * 8
    # the same radius, the same ends; the new rings sit at equal steps between them
    assert np.allclose(np.hypot(v8[2:, 0], v8[2:, 1]), 0.0025, atol=1e-7)
    assert np.allclose(sorted(set(np.round(v8[2:, 2], 7))), np.linspace(-0.18, 0.18, 9))
    assert np.allclose(v1[:, 2].min(), v8[:, 2].min()) and np.allclose(v1[:, 2].max(), 0.18)
    # every face index points at a vertex
    for face in parse(cut, "f"):
        for corner in face:
            vi, _, ni = corner.split("/")
            assert 1 <= int(vi) <= len(v8) and 1 <= int(ni) <= 2 + 12
    with pytest.raises(ValueError, match="sections"):
        cylinder_obj(0.0025, 0.36, sections=0)


@pytest.mark.parametrize("sections", [1, 4, 64])
def test_cylinder_faces_point_outwards_and_close_the_surface(sections):
    text = cylinder_obj(0.0025, 0.02, segments=16, sections=sections)
    lines = text.splitlines()
    v = np.array([line.split()[1:] for line in lines if line.startswith("v ")], dtype=float)
    vn = np.array([line.split()[1:] for line in lines if line.startswith("vn ")], dtype=float)
    edges = set()
    for line in (x for x in lines if x.startswith("f ")):
        corners = [c.split("/") for c in line.split()[1:]]
        idx = [int(c[0]) - 1 for c in corners]
        normals = vn[[int(c[2]) - 1 for c in corners]]
        p0, p1, p2 = v[idx]
        face_normal = np.cross(p1 - p0, p2 - p0)
        centre = (p0 + p1 + p2) / 3
        # counter-clockwise seen from outside: the face normal points away from the axis
        # (side) or along +-z (caps), and agrees with each corner's vertex normal
        outward = centre.copy()
        if np.allclose(normals, normals[0]) and abs(normals[0][2]) == 1:
            outward = np.array([0.0, 0.0, normals[0][2]])
        else:
            outward[2] = 0.0
        assert face_normal @ outward > 0
        assert np.all(normals @ face_normal > 0)
        for a, b in zip(idx, idx[1:] + idx[:1], strict=True):
            assert (a, b) not in edges  # each directed edge once
            edges.add((a, b))
    # closed: every edge is met once in each direction
    assert all((b, a) in edges for a, b in edges)


def test_a_cut_shaft_draws_the_same_picture(tmp_path):
    """The shaft is cut into sections for speed; the frame it gives must not change."""
    import pybullet as p

    frames = {}
    for sections in (1, 64):
        path = tmp_path / f"shaft_{sections}.obj"  # one name each: PyBullet caches by path
        path.write_text(cylinder_obj(0.0025, 0.36, sections=sections))
        # the shaft runs from near the camera out across the frame, as in the scene
        frames[sections] = _render_one(
            128, [0, 0, 0.3], 70.0, 0.01, [0.02, 0.0, 0.17], [0.0, 1.2, 0.3],
            shapeType=p.GEOM_MESH, fileName=str(path), rgbaColor=[0.1, 0.1, 0.1, 1],
        )  # fmt: skip
    (rgb1, mask1), (rgb64, mask64) = frames[1], frames[64]
    assert mask1.sum() > 300  # the shaft crosses the frame
    # at most a few edge pixels change hands between neighbouring triangles
    assert (mask1 != mask64).sum() <= 5
    assert (np.abs(rgb1.astype(int) - rgb64.astype(int)).max(axis=-1) > 2).sum() <= 5


def _faces_as_coordinates(text):
    lines = text.splitlines()
    v = [line for line in lines if line.startswith("v ")]
    vn = [line for line in lines if line.startswith("vn ")]
    return [
        tuple((v[int(c.split("//")[0]) - 1], vn[int(c.split("//")[1]) - 1]) for c in face)
        for face in (line.split()[1:] for line in lines if line.startswith("f "))
    ]


@pytest.mark.parametrize("sectors", [1, 4, 16])
def test_the_sectors_are_the_cylinders_faces_in_its_order(sectors):
    text = cylinder_obj(0.0025, 0.36, sections=8)
    parts = sector_objs(text, SEGMENTS, sectors)
    assert len(parts) == sectors
    joined = [face for part in parts for face in _faces_as_coordinates(part)]
    assert joined == _faces_as_coordinates(text)  # same corners, same text, same order
    # each sector holds whole segments: 3 * 16 segments' sides and caps, no vertex unused
    for part in parts:
        lines = part.splitlines()
        used = {
            int(c.split("//")[0])
            for line in lines
            if line.startswith("f ")
            for c in line.split()[1:]
        }
        assert used == set(range(1, sum(line.startswith("v ") for line in lines) + 1))
    with pytest.raises(ValueError, match="equal sectors"):
        sector_objs(text, SEGMENTS, 5)


def test_the_instrument_urdf_draws_the_shaft_from_its_sectors_in_order():
    import re

    from lapctl.assets import INSTRUMENT_URDF

    urdf = INSTRUMENT_URDF.read_text()
    shaft = urdf[urdf.index('<link name="shaft">') :]
    shaft = shaft[: shaft.index("</link>")]
    files = re.findall(r'<mesh filename="../meshes/([^"]+)"/>', shaft)
    assert files == [shaft_sector_name(k) for k in range(SHAFT_SECTORS)]
    assert len(re.findall(r'<visual><origin xyz="0 0 0.18"/><geometry>', shaft)) == SHAFT_SECTORS
