"""The scene's triangle meshes as files: the instrument's cylinders and the tissue patch.

The scene is built only from files so that every renderer draws the same world; the
instrument's visuals are :func:`cylinder_obj` meshes (TinyRenderer draws a URDF
``<cylinder>`` too wide) and the shaft is shipped as :data:`SHAFT_SECTORS` sector files
(:func:`sector_objs`), of which the scene leaves out one facing away from the camera
(``docs/concepts/envs.rst`` gives the measurements). Regenerate the files with
``.venv/bin/python -m lapctl.sim.meshes``.
"""

from __future__ import annotations

import math
from pathlib import Path

from lapctl._files import atomic_write_file
from lapctl.errors import ConfigurationError

__all__ = [
    "cylinder_obj",
    "sector_objs",
    "SHAFT_MESH",
    "SHAFT_SECTORS",
    "SEGMENTS",
    "shaft_sector_name",
    "mesh_texts",
    "plane_obj",
    "INSTRUMENT_MESHES",
    "TISSUE_HALF_EXTENT_M",
    "TISSUE_MESH",
    "write_meshes",
]

#: File name -> (radius m, length m, sections along the axis) of the instrument's cylinders;
#: sections of about 5 mm keep TinyRenderer fast (docs page "The environments").
INSTRUMENT_MESHES: dict[str, tuple[float, float, int]] = {
    "jaw_cylinder.obj": (0.0025, 0.02, 4),
    "shaft_cylinder.obj": (0.0025, 0.36, 64),
}

#: Segments around every cylinder (:func:`cylinder_obj`'s default).
SEGMENTS = 48
#: The shaft's cylinder, shipped as :data:`SHAFT_SECTORS` sector files, not as one file.
SHAFT_MESH = "shaft_cylinder.obj"
#: Sectors of the shaft (3 of the 48 segments each).
SHAFT_SECTORS = 16

#: Half extent of the square tissue patch (m): it spans [-h, h] in x and y at z = 0.
TISSUE_HALF_EXTENT_M = 0.15

_MESH_DIR = Path(__file__).resolve().parents[1] / "assets" / "meshes"
#: The tissue patch's mesh file (:func:`plane_obj` of :data:`TISSUE_HALF_EXTENT_M`).
TISSUE_MESH = _MESH_DIR / "tissue_patch.obj"


def cylinder_obj(
    radius_m: float, length_m: float, segments: int = SEGMENTS, name: str = "", sections: int = 1
) -> str:
    """Wavefront OBJ text of a closed cylinder: axis z, centred at the origin.

    The side has radial vertex normals (smooth shading), the caps flat ones.
    ``sections`` cuts the side into that many equal rings along the axis: the
    same surface, drawn the same, in smaller triangles.

    >>> text = cylinder_obj(0.0025, 0.02, segments=8)
    >>> sum(line.startswith("f ") for line in text.splitlines())  # 2 per side quad + 2 caps
    32
    >>> text = cylinder_obj(0.0025, 0.02, segments=8, sections=4)
    >>> sum(line.startswith("f ") for line in text.splitlines())  # 4 rings of 8 quads + caps
    80
    """
    if not (radius_m > 0 and length_m > 0) or segments < 3 or sections < 1:
        raise ConfigurationError("radius and length must be > 0, segments >= 3 and sections >= 1")
    h = 0.5 * length_m
    lines = [
        f"# lapctl {name or 'cylinder'}: radius {radius_m * 1000:g} mm, length "
        f"{length_m * 1000:g} mm, {segments} segments, {sections} sections, axis z, "
        "centred at the origin",
        "# written by lapctl.sim.meshes (python -m lapctl.sim.meshes); do not edit",
    ]
    angles = [2.0 * math.pi * k / segments for k in range(segments)]
    ring = [(radius_m * math.cos(a), radius_m * math.sin(a)) for a in angles]
    # vertices: 1 top centre, 2 bottom centre, then the rings from top (z = h) to bottom
    lines.append(f"v 0 0 {h:.7f}")
    lines.append(f"v 0 0 {-h:.7f}")
    for i in range(sections + 1):
        z = h - length_m * i / sections
        lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y in ring]
    # normals: 1 up, 2 down, then one radial per segment
    lines += ["vn 0 0 1", "vn 0 0 -1"]
    lines += [f"vn {math.cos(a):.7f} {math.sin(a):.7f} 0" for a in angles]

    def vertex(i: int, k: int) -> int:  # ring i (0 = top), segment k
        return 3 + i * segments + k

    for k in range(segments):
        j = (k + 1) % segments
        lines.append(f"f 1//1 {vertex(0, k)}//1 {vertex(0, j)}//1")
        lines.append(f"f 2//2 {vertex(sections, j)}//2 {vertex(sections, k)}//2")
        nk, nj = 3 + k, 3 + j
        for i in range(sections):
            a, b = vertex(i, k), vertex(i + 1, k)
            c, d = vertex(i + 1, j), vertex(i, j)
            lines.append(f"f {a}//{nk} {b}//{nk} {c}//{nj}")
            lines.append(f"f {a}//{nk} {c}//{nj} {d}//{nj}")
    return "\n".join(lines) + "\n"


def sector_objs(text: str, segments: int, sectors: int) -> list[str]:
    """Cut a :func:`cylinder_obj` text into ``sectors`` texts of consecutive segments.

    Sector ``s`` holds, in their order, the faces of segments ``s·g`` to
    ``(s + 1)·g − 1`` (``g = segments / sectors``): the two cap triangles and
    the side of each. The sectors drawn one after the other are the cylinder's
    faces in the cylinder's order. Each keeps the vertex and normal lines it
    uses, renumbered (the same text, so the same numbers).

    >>> parts = sector_objs(cylinder_obj(0.0025, 0.02, segments=8, sections=2), 8, 4)
    >>> [sum(line.startswith("f ") for line in p.splitlines()) for p in parts]
    [12, 12, 12, 12]
    """
    if sectors < 1 or segments % sectors:
        raise ConfigurationError(f"{segments} segments do not split into {sectors} equal sectors")
    lines = text.splitlines()
    comments = [line for line in lines if line.startswith("#")]
    vertices = [line for line in lines if line.startswith("v ")]
    normals = [line for line in lines if line.startswith("vn ")]
    faces = [line.split()[1:] for line in lines if line.startswith("f ")]
    per_sector = len(faces) // sectors
    out = []
    for s in range(sectors):
        part = faces[s * per_sector : (s + 1) * per_sector]
        refs = [[int(i) for i in corner.split("//")] for face in part for corner in face]
        v_new = {v: k + 1 for k, v in enumerate(dict.fromkeys(r[0] for r in refs))}
        n_new = {n: k + 1 for k, n in enumerate(dict.fromkeys(r[1] for r in refs))}
        body = [
            f"# sector {s + 1} of {sectors}: segments {s * segments // sectors} to "
            f"{(s + 1) * segments // sectors - 1}"
        ]
        body += [vertices[v - 1] for v in v_new] + [normals[n - 1] for n in n_new]
        body += [
            "f " + " ".join(f"{v_new[v]}//{n_new[n]}" for v, n in refs[i : i + 3])
            for i in range(0, len(refs), 3)
        ]
        out.append("\n".join(comments + body) + "\n")
    return out


def plane_obj(half_extent_m: float, name: str = "") -> str:
    """Wavefront OBJ text of a square in the plane z = 0, facing +z, textured once.

    Corners (-h, -h), (h, -h), (h, h), (-h, h) with texture coordinates (0, 0),
    (1, 0), (1, 1), (0, 1), one normal +z, two counter-clockwise triangles.

    >>> text = plane_obj(0.15)
    >>> [line for line in text.splitlines() if line.startswith("f ")]
    ['f 1/1/1 2/2/1 3/3/1', 'f 1/1/1 3/3/1 4/4/1']
    """
    if not half_extent_m > 0:
        raise ConfigurationError(f"half_extent_m must be > 0, got {half_extent_m!r}")
    h = half_extent_m
    lines = [
        f"# lapctl {name or 'plane'}: square of half extent {h * 1000:g} mm in z = 0, "
        "facing +z, texture coordinates 0..1 across it",
        "# written by lapctl.sim.meshes (python -m lapctl.sim.meshes); do not edit",
    ]
    lines += [f"v {x:.7f} {y:.7f} 0" for x, y in ((-h, -h), (h, -h), (h, h), (-h, h))]
    lines += ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1", "vn 0 0 1"]
    lines += ["f 1/1/1 2/2/1 3/3/1", "f 1/1/1 3/3/1 4/4/1"]
    return "\n".join(lines) + "\n"


def shaft_sector_name(k: int) -> str:
    """File name of the shaft's sector ``k``."""
    return f"{SHAFT_MESH.removesuffix('.obj')}_sector{k:02d}.obj"


def mesh_texts() -> dict[str, str]:
    """File name -> OBJ text of every generated mesh (the instrument's and the tissue's)."""
    texts = {
        file_name: cylinder_obj(
            radius, length, name=file_name.removesuffix(".obj"), sections=sections
        )
        for file_name, (radius, length, sections) in INSTRUMENT_MESHES.items()
    }
    shaft = texts.pop(SHAFT_MESH)
    for k, part in enumerate(sector_objs(shaft, SEGMENTS, SHAFT_SECTORS)):
        texts[shaft_sector_name(k)] = part
    texts[TISSUE_MESH.name] = plane_obj(TISSUE_HALF_EXTENT_M, name=TISSUE_MESH.stem)
    return texts


def write_meshes(directory: Path = _MESH_DIR) -> list[Path]:
    """Write :func:`mesh_texts` into ``directory``; returns the paths."""
    out = []
    for file_name, text in mesh_texts().items():
        path = Path(directory) / file_name
        data = text.encode()
        atomic_write_file(path, lambda fh: fh.write(data))  # noqa: B023 - called at once
        out.append(path)
    return out


if __name__ == "__main__":  # pragma: no cover - the regeneration command
    for written in write_meshes():
        print(written)
