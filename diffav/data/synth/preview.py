"""A contact sheet per subject: the scan from the front and the back, its texture and its
segmentation (cheap: 256 px, 16 spp)."""

from __future__ import annotations

import math

import numpy as np

from diffav.core.labels import GARMENT_LABELS
from diffav.core.mesh import RenderMesh, split_uv_seams
from diffav.io.images import linear_to_srgb8, srgb_to_linear
from diffav.render.camera import RigConfig, orbit_camera
from diffav.render.passes import render_rgb
from diffav.render.scene import RenderScene, RenderSettings, load_preset


def render_scan(scan, texture: np.ndarray, res: int = 256, spp: int = 16, yaws=(0.0, math.pi)) -> list[np.ndarray]:
    """(res, res, 3) uint8 sRGB renders of a :class:`ScanMesh` with its sRGB uint8 texture,
    one per camera yaw (0 is the front)."""
    split = split_uv_seams(scan.faces, scan.uv_faces)
    verts = scan.vertices[split.vertex_index]
    mesh = RenderMesh(
        verts,
        split.faces,
        uv=scan.uv[split.uv_index],
        texture=srgb_to_linear(texture.astype(np.float32) / 255.0),
        name="scan",
    )
    lo, hi = verts.min(0), verts.max(0)
    rig = RigConfig(target=tuple(((lo + hi) / 2).tolist()), subject_height=float(max(hi[1] - lo[1], hi[0] - lo[0])), elevation=0.08)
    cams = [orbit_camera(y, res, res, rig, f"view_{k}") for k, y in enumerate(yaws)]
    rs = RenderScene([mesh], cams[0], load_preset("studio"), RenderSettings(spp=spp))
    images = []
    for cam in cams:
        rs.set_camera(cam)
        images.append(linear_to_srgb8(render_rgb(rs).rgb))
    return images


def preview_sheet(subj, res: int = 256, spp: int = 16) -> np.ndarray:
    """(res, 4 res, 3) uint8: front, back, texture, segmentation."""
    import cv2

    from diffav.uv import colorize_labels

    views = render_scan(subj.scan, subj.texture, res, spp)
    tex = cv2.resize(subj.gt_texture, (res, res), interpolation=cv2.INTER_AREA)
    seg = cv2.resize(colorize_labels(subj.segmentation.astype(np.int64), len(GARMENT_LABELS)), (res, res), interpolation=cv2.INTER_NEAREST)
    return np.concatenate([*views, tex, seg], axis=1)
