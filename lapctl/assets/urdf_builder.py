"""Generated URDFs: the lapctl arm with an oblique scope, and serial arms holding a laparoscope.

Pinocchio and PyBullet must read the same model, so every variant is one URDF
file on disk that both load: :func:`cached_urdf` writes the text once (whole
or not at all, :mod:`lapctl._files`) into a cache folder under a name keyed
by the hash of the content, so the same model always has the same path and a
changed model never reuses an old file.

The scope convention (one home: :data:`SCOPE_ANGLES_DEG`): ``scope_link``
has its origin at the scope tip with ``z`` along the shaft, into the patient;
the shaft extends back along ``-z``. The fixed joint ``camera_optical_joint``
turns ``camera_optical`` (OpenCV optical frame: ``z`` the view direction,
``x`` right, ``y`` down) about the shaft frame's ``x`` axis by the scope
angle, so the view leans from the shaft towards the shaft frame's ``-y``
(up in the image of a 0° scope at the same roll). At 0° the joint is the
identity and the packaged URDF is used unchanged.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

from lapctl._files import atomic_write_text
from lapctl._validation import is_number
from lapctl.assets import ARM_URDF
from lapctl.errors import ConfigurationError, KinematicsError

__all__ = [
    "SCOPE_ANGLES_DEG",
    "check_scope_angle",
    "urdf_cache_dir",
    "cached_urdf",
    "laparoscope_arm_urdf",
    "scope_tool_xml",
    "serial_arm_urdf",
]

#: The scope angles lapctl models (degrees between the shaft and the optical axis).
SCOPE_ANGLES_DEG: tuple[int, ...] = (0, 30, 45)

#: The 10 mm, 330 mm rigid scope (shared with :mod:`lapctl.kinematics.collision`).
SCOPE_RADIUS_M = 0.005
SCOPE_LENGTH_M = 0.33

_CAMERA_JOINT = re.compile(
    r'(<joint name="camera_optical_joint" type="fixed">\s*'
    r'<parent link="scope_link"/><child link="camera_optical"/>\s*)'
    r'<origin xyz="0 0 0" rpy="0 0 0"/>'
)


def check_scope_angle(scope_angle_deg: object) -> int:
    """Return ``scope_angle_deg`` as an int if it is one of :data:`SCOPE_ANGLES_DEG`, else raise.

    Raises:
        ConfigurationError: For any other value (the message lists the allowed ones).

    >>> check_scope_angle(30)
    30
    >>> check_scope_angle(20)
    Traceback (most recent call last):
    ...
    lapctl.errors.ConfigurationError: scope_angle_deg must be one of 0, 30, 45 (degrees), got 20
    """
    allowed = ", ".join(map(str, SCOPE_ANGLES_DEG))
    if not is_number(scope_angle_deg) or scope_angle_deg not in SCOPE_ANGLES_DEG:
        raise ConfigurationError(
            f"scope_angle_deg must be one of {allowed} (degrees), got {scope_angle_deg!r}"
        )
    return int(scope_angle_deg)  # type: ignore[call-overload]


def urdf_cache_dir() -> Path:
    """The folder generated URDFs go to (made if missing).

    ``$LAPCTL_CACHE_DIR/urdf`` when that is set, else ``$XDG_CACHE_HOME/lapctl/urdf``
    (``~/.cache/lapctl/urdf``); where that cannot be made, a folder under the
    system's temporary directory.
    """
    env = os.environ.get("LAPCTL_CACHE_DIR")
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    candidates = [Path(env) / "urdf"] if env else []
    candidates += [Path(xdg) / "lapctl" / "urdf", Path(tempfile.gettempdir()) / "lapctl-urdf"]
    for folder in candidates:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(folder, os.W_OK):
            return folder
    raise ConfigurationError(
        "no writable folder for generated URDFs; set LAPCTL_CACHE_DIR to one "
        f"(tried {', '.join(map(str, candidates))})"
    )


def cached_urdf(text: str, stem: str) -> Path:
    """The path of a file holding ``text``: ``<cache>/<stem>-<sha256[:16]>.urdf``, written once.

    >>> p = cached_urdf("<robot name='x'/>", "doc")
    >>> p.read_text(), p.name.startswith("doc-")
    ("<robot name='x'/>", True)
    """
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]
    path = urdf_cache_dir() / f"{stem}-{digest}.urdf"
    if not (path.is_file() and path.read_text(encoding="utf-8") == text):
        atomic_write_text(path, text)
    return path


def _camera_rpy(scope_angle_deg: int) -> str:
    return f"{math.radians(scope_angle_deg)!r} 0 0"


def laparoscope_arm_urdf(scope_angle_deg: int = 0) -> Path:
    """The eight-joint arm's URDF with a ``scope_angle_deg`` scope.

    0° is the packaged file itself (:data:`lapctl.assets.ARM_URDF`); 30° and
    45° are the same text with ``camera_optical_joint`` turned (module docstring).
    """
    angle = check_scope_angle(scope_angle_deg)
    if angle == 0:
        return ARM_URDF
    text = ARM_URDF.read_text(encoding="utf-8")
    new, n = _CAMERA_JOINT.subn(rf'\1<origin xyz="0 0 0" rpy="{_camera_rpy(angle)}"/>', text)
    if n != 1:  # the packaged template changed: fail loudly rather than load the wrong model
        raise KinematicsError(f"{ARM_URDF} has no identity camera_optical_joint to turn")
    return cached_urdf(new, f"lapctl-8-scope{angle}")


def _inertial(mass: float = 0.01, xyz: str = "0 0 0", inertia: float = 1e-6) -> str:
    return (
        f'<inertial><origin xyz="{xyz}"/><mass value="{mass}"/>'
        f'<inertia ixx="{inertia}" ixy="0" ixz="0" iyy="{inertia}" iyz="0" izz="{inertia}"/>'
        "</inertial>"
    )


def scope_tool_xml(
    parent_link: str, mount_xyz: Sequence[float], scope_angle_deg: int, mount_yaw_rad: float = 0.0
) -> str:
    """URDF elements of a laparoscope fixed to ``parent_link`` (the flange), tip frames included.

    A 50 mm holder on the flange, then the :data:`SCOPE_LENGTH_M` shaft along the
    flange's ``z`` axis; ``scope_link`` at the tip (``mount_xyz`` from the flange)
    and ``camera_optical`` turned by the scope angle (module docstring);
    ``mount_yaw_rad`` turns the tool about the flange's ``z`` axis.
    """
    angle = check_scope_angle(scope_angle_deg)
    x, y, z = (float(v) for v in mount_xyz)
    half = SCOPE_LENGTH_M / 2
    r = SCOPE_RADIUS_M
    return f"""
  <material name="lapctl_steel"><color rgba="0.78 0.8 0.82 1"/></material>
  <material name="lapctl_dark"><color rgba="0.15 0.15 0.17 1"/></material>
  <joint name="scope_mount_joint" type="fixed">
    <parent link="{parent_link}"/><child link="scope_holder_link"/>
    <origin xyz="0 0 0" rpy="0 0 {float(mount_yaw_rad)!r}"/>
  </joint>
  <link name="scope_holder_link">
    {_inertial(0.2, f"0 0 {z - SCOPE_LENGTH_M - 0.025!r}", 1e-4)}
    <visual><origin xyz="{x!r} {y!r} {z - SCOPE_LENGTH_M - 0.025!r}"/>
      <geometry><cylinder radius="0.02" length="0.05"/></geometry>
      <material name="lapctl_dark"/></visual>
  </link>
  <joint name="scope_tip_joint" type="fixed">
    <parent link="scope_holder_link"/><child link="scope_link"/>
    <origin xyz="{x!r} {y!r} {z!r}" rpy="0 0 0"/>
  </joint>
  <link name="scope_link">
    {_inertial(0.3, f"0 0 {-half!r}", 0.00272)}
    <visual><origin xyz="0 0 {-half!r}"/><geometry><cylinder radius="{r}" length="{SCOPE_LENGTH_M}"/></geometry>
      <material name="lapctl_steel"/></visual>
    <collision><origin xyz="0 0 {-half!r}"/><geometry><cylinder radius="{r}" length="{SCOPE_LENGTH_M}"/></geometry></collision>
  </link>
  <joint name="camera_optical_joint" type="fixed">
    <parent link="scope_link"/><child link="camera_optical"/>
    <origin xyz="0 0 0" rpy="{_camera_rpy(angle)}"/>
  </joint>
  <link name="camera_optical">{_inertial(0.001, inertia=1e-8)}</link>
"""


def serial_arm_urdf(
    source: Path,
    *,
    name: str,
    base_xyz: Sequence[float],
    base_rpy: Sequence[float],
    flange_link: str,
    mount_xyz: Sequence[float],
    scope_angle_deg: int,
    mount_yaw_rad: float = 0.0,
    drop_links: Sequence[str] = (),
    velocity_limits: Mapping[str, float] | None = None,
    mesh_root: Path | None = None,
) -> Path:
    """A serial arm's URDF with the base placed in the world and a scope at its flange.

    Reads ``source``, drops ``drop_links`` (and the joints that reach them: a
    gripper), makes every mesh path absolute (relative paths and
    ``package://`` resolve against ``mesh_root``, the source's folder by
    default, so PyBullet finds the meshes from the cache folder; Pinocchio
    reads only the kinematics), optionally overrides joint velocity limits,
    adds a ``world`` root link with the fixed joint ``world_to_base`` at
    ``base_xyz``/``base_rpy``, and :func:`scope_tool_xml` at ``flange_link``
    (turned by ``mount_yaw_rad`` about the flange axis).

    Raises:
        KinematicsError: When ``source`` cannot be read or parsed, or lacks the
            named links or joints.
    """
    angle = check_scope_angle(scope_angle_deg)
    try:
        root = ET.fromstring(source.read_text(encoding="utf-8"))
    except (OSError, ET.ParseError) as exc:
        raise KinematicsError(f"cannot read the arm URDF {source}: {exc}") from exc
    links = {el.get("name"): el for el in root.findall("link")}
    if flange_link not in links:
        raise KinematicsError(f"{source} has no link named {flange_link!r}")
    drop = set(drop_links)
    for el in list(root):
        if el.tag == "link" and el.get("name") in drop:
            root.remove(el)
        elif el.tag == "joint":
            child = el.find("child")
            if child is not None and child.get("link") in drop:
                root.remove(el)
    children = {el.find("child").get("link") for el in root.findall("joint")}  # type: ignore[union-attr]
    roots = [n for n in links if n not in children and n not in drop]
    if len(roots) != 1:
        raise KinematicsError(f"{source} must have one root link, found {roots}")
    base = mesh_root or source.parent
    for mesh in root.iter("mesh"):
        fn = mesh.get("filename", "")
        rel = fn.removeprefix("package://")
        if not os.path.isabs(rel):
            mesh.set("filename", str((base / rel).resolve()))
    if velocity_limits:
        joints = {el.get("name"): el for el in root.findall("joint")}
        for jname, vmax in velocity_limits.items():
            limit = joints[jname].find("limit") if jname in joints else None
            if limit is None:
                raise KinematicsError(f"{source} has no limited joint named {jname!r}")
            limit.set("velocity", repr(float(vmax)))
    root.set("name", f"lapctl_{name.replace('-', '_')}_scope{angle}")
    bx, by, bz = (float(v) for v in base_xyz)
    br, bp, byaw = (float(v) for v in base_rpy)
    body = ET.tostring(root, encoding="unicode")
    head, _, tail = body.rpartition("</robot>")
    extra = f"""
  <link name="world">{_inertial(0.01)}</link>
  <joint name="world_to_base" type="fixed">
    <parent link="world"/><child link="{roots[0]}"/>
    <origin xyz="{bx!r} {by!r} {bz!r}" rpy="{br!r} {bp!r} {byaw!r}"/>
  </joint>
{scope_tool_xml(flange_link, mount_xyz, angle, mount_yaw_rad)}"""
    text = (
        '<?xml version="1.0"?>\n'
        f"<!-- Generated by lapctl.assets.urdf_builder from {source.name} "
        f"(the arm's own licence applies to it): {name} with a {angle} degree "
        "laparoscope at its flange. Do not edit. -->\n"
        f"{head}{extra}</robot>{tail}\n"
    )
    return cached_urdf(text, f"{name}-scope{angle}")
