"""Ground-truth image features of the marker, with the moment definition vision uses.

:func:`project_marker` gives the moments of the whole marker disc's projected rim,
:func:`visible_marker` those of its visible pixels in the segmentation mask, and
:func:`marker_ground_truth` the envs' choice between the two: the visible features
while the whole disc projects inside the image and at least a quarter of it is
visible (whatever hides it), the projected ones otherwise (``docs/concepts/envs.rst``,
"Ground truth"). :func:`marker_visible_fraction` is ``info["marker_visible_fraction"]``.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from lapctl.camera import CameraIntrinsics, polygon_ellipse

__all__ = [
    "ProjectedMarker",
    "project_marker",
    "polygon_ellipse",
    "visible_marker",
    "marker_ground_truth",
    "marker_visible_fraction",
]


class ProjectedMarker(NamedTuple):
    """The marker as the camera sees it (ground truth)."""

    features: np.ndarray  #: (3,) x, y, size (normalised)
    center_px: np.ndarray  #: (2,) centroid in pixels
    major_px: float  #: full major axis (px)
    minor_px: float  #: full minor axis (px)
    depth_m: float  #: depth of the marker centre along the optical axis
    visible: bool  #: whole rim in front of the camera
    area_px: float = 0.0  #: projected area of the whole disc (px²)
    inside_image: bool = False  #: whole projected rim inside the image


def project_marker(
    world_T_camera: np.ndarray, rim_world: np.ndarray, cam: CameraIntrinsics
) -> ProjectedMarker:
    """Project the marker rim and return its ground-truth features.

    When part of the rim is at or behind the camera the marker is not
    ``visible`` and its features are +inf (beyond any failure box).
    """
    R, t = world_T_camera[:3, :3], world_T_camera[:3, 3]
    pc = (rim_world - t) @ R  # world -> camera: R^T (p - t), row-wise
    depth = float(pc[:, 2].mean())
    if np.any(pc[:, 2] <= cam.near_m):
        inf = np.full(3, np.inf)
        return ProjectedMarker(inf, np.full(2, np.inf), float("inf"), float("inf"), depth, False)
    uv = cam.project(pc)
    centre, major, minor, area = polygon_ellipse(uv)
    xy = cam.pixels_to_features(centre)
    feats = np.array([xy[0], xy[1], major / cam.width])
    inside = bool(np.all(uv >= -0.5) and np.all(uv <= np.array([cam.width, cam.height]) - 0.5))
    return ProjectedMarker(feats, centre, major, minor, depth, True, area, inside)


def visible_marker(
    mask: np.ndarray, mask_cam: CameraIntrinsics, cam: CameraIntrinsics
) -> tuple[np.ndarray, np.ndarray, float, float] | None:
    """Features of the visible marker pixels in ``mask`` (rendered with ``mask_cam``).

    Returns ``(features, center_px, major_px, area_px)`` in the pixels of
    ``cam`` (the observation), or ``None`` when no pixel is visible.
    """
    m = cv2.moments(mask.astype(np.uint8), binaryImage=True)
    if m["m00"] <= 0:
        return None
    scale = cam.width / mask_cam.width
    c_r = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
    centre = (c_r + 0.5) * scale - 0.5
    cov = np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m["m00"]
    major = 4.0 * float(np.sqrt(max(np.linalg.eigvalsh(cov)[1], 0.0))) * scale
    xy = cam.pixels_to_features(centre)
    return np.array([xy[0], xy[1], major / cam.width]), centre, major, float(m["m00"])


def marker_ground_truth(
    projected: ProjectedMarker, mask: np.ndarray, mask_cam: CameraIntrinsics, cam: CameraIntrinsics
) -> tuple[np.ndarray, np.ndarray, float, str]:
    """The ground truth the envs report: ``(features, center_px, major_px, source)``.

    ``projected`` and ``mask`` are both in the pixels of ``mask_cam`` (the camera
    rendered with); the pixel values returned are in those of ``cam`` (the
    observation). ``source`` is ``"visible"`` (segmentation moments) or
    ``"projected"``; see the module docstring for the rule.
    """
    if projected.visible and projected.inside_image:
        vis = visible_marker(mask, mask_cam, cam)
        if vis is not None and vis[3] >= 0.25 * projected.area_px:  # both in mask_cam's pixels
            return vis[0], vis[1], vis[2], "visible"
    scale = cam.width / mask_cam.width
    if scale == 1.0:  # rendered at the observation's size: the values as they are
        return projected.features, projected.center_px, projected.major_px, "projected"
    # the same pixel-centre map as visible_marker
    centre = (projected.center_px + 0.5) * scale - 0.5
    return projected.features, centre, projected.major_px * scale, "projected"


def marker_visible_fraction(projected: ProjectedMarker, mask: np.ndarray) -> float:
    """The visible marker pixels in ``mask`` over the projected disc's area, in [0, 1].

    ``mask`` is rendered with the camera ``projected`` was computed with. 0 when
    the disc is behind the camera or nothing of it is visible; an unhidden disc
    seen obliquely measures below 1 (its own shaft hides a strip), about 0.7 to
    0.9 at the task's target.
    """
    if not projected.visible or projected.area_px <= 0:
        return 0.0
    return float(min(1.0, np.count_nonzero(mask) / projected.area_px))
