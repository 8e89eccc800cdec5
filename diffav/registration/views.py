"""Views of a scan rendered with Mitsuba: the orbit that the keypoint initialisation sees, and
the rings of views that the segmentation is stitched from.

Every view has the path-traced colour (what a 2D detector or a person labelling sees) and the
exact surface passes (mask, depth, the scan face under each pixel).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from diffav.render.camera import Camera, RigConfig, orbit_camera
from diffav.render.passes import render_rgb, render_surface
from diffav.render.scene import RenderScene, RenderSettings, load_preset

# The 20 segmentation views alternate between these two rings (radians), as in the dataset
# builder: from above sees shoulders, feet and the crown; from below sees under arms and chin.
SEG_ELEVATIONS = (0.35, -0.2)


@dataclass
class ScanView:
    """One rendered view of the scan.

    Attributes:
        camera: the OpenCV camera.
        rgb: (H, W, 3) linear RGB, or None when only surface passes were asked for.
        mask: (H, W) bool, the scan was hit.
        depth: (H, W) float32 z-depth, metres (0 off the scan).
        face: (H, W) int64 scan face (index into :attr:`InputScan.faces`), -1 off the scan.
    """

    camera: Camera
    rgb: np.ndarray | None
    mask: np.ndarray
    depth: np.ndarray
    face: np.ndarray


def framing(vertices: np.ndarray, fov: float = 40.0, margin: float = 0.12) -> RigConfig:
    """A rig aimed at the centre of the points' bounds that holds their height (or width)."""
    lo, hi = vertices.min(0), vertices.max(0)
    centre = (lo + hi) / 2
    height = float(max(hi[1] - lo[1], hi[0] - lo[0], hi[2] - lo[2], 0.3))
    return RigConfig(target=tuple(centre.tolist()), subject_height=height, fov_x_deg=fov, margin=margin)


def orbit_cameras(vertices: np.ndarray, n: int, res: int, elevation: float = 0.0, name: str = "orbit") -> list[Camera]:
    """``n`` cameras evenly around the vertical axis (the first sees +Z), ``res``² pixels."""
    rig = framing(vertices)
    rig.elevation = elevation
    return [orbit_camera(2 * math.pi * i / n, res, res, rig, f"{name}_{i:03d}") for i in range(n)]


def seg_cameras(vertices: np.ndarray, n: int, res: int) -> list[Camera]:
    """``n`` cameras on two rings (:data:`SEG_ELEVATIONS`, alternating), yaws interleaved."""
    base = framing(vertices, margin=0.2)
    cams = []
    for i in range(n):
        rig = RigConfig(base.target, None, base.subject_height, SEG_ELEVATIONS[i % 2], base.fov_x_deg, base.margin)
        cams.append(orbit_camera(2 * math.pi * i / n, res, res, rig, f"seg_{i:03d}"))
    return cams


def render_views(scan, cameras: list[Camera], spp: int = 16, rgb: bool = True, preset: str = "studio") -> list[ScanView]:
    """Render the scan from each camera (all of one size).

    Args:
        scan: an :class:`~diffav.registration.scan.InputScan`.
        spp: samples per pixel of the colour pass.
        rgb: path trace colour too (else surface passes only).
    """
    meshes = scan.render_meshes()
    offsets = np.cumsum([0] + [p.stop - p.start for p in scan.parts])
    rs = RenderScene(meshes, cameras[0], load_preset(preset), RenderSettings(spp=spp))
    views = []
    for i, cam in enumerate(cameras):
        rs.set_camera(cam)
        surf = render_surface(rs)
        face = np.where(surf.mask, surf.face.astype(np.int64) + offsets[np.maximum(surf.shape, 0)], -1)
        img = render_rgb(rs, seed=i).rgb if rgb else None
        views.append(ScanView(cam, img, surf.mask, surf.depth, face))
    return views

