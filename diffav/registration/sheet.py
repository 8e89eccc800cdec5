"""The contact sheet of a registration: the scan with the registration over it (front, side,
back), the baked texture, the stitched segmentation, and the scan coloured by its distance to
the registration (0 to :data:`ERROR_RANGE`, viridis)."""

from __future__ import annotations

import math

import numpy as np

from diffav.io.images import linear_to_srgb8, srgb_to_linear
from diffav.registration.scan import ColorPart
from diffav.registration.views import framing, render_views
from diffav.render.camera import orbit_camera
from diffav.render.outputs import contact_sheet as grid

ERROR_RANGE = 0.02  # metres at the top of the colour map
TILE = 256


def error_colors(distance: np.ndarray, top: float = ERROR_RANGE) -> np.ndarray:
    """(N, 3) linear RGB viridis colours of distances (metres), saturating at ``top``."""
    import cv2

    x = (np.clip(np.asarray(distance) / top, 0, 1) * 255).astype(np.uint8)
    bgr = cv2.applyColorMap(x[:, None], cv2.COLORMAP_VIRIDIS)[:, 0]
    return srgb_to_linear(bgr[:, ::-1].astype(np.float32) / 255.0)


def contact_sheet(scan, reg_vertices, faces, uv, uv_faces, texture, seg, scan_distance) -> np.ndarray:
    """(H, W, 3) uint8 sheet (see the module docstring).

    Args:
        scan: the normalised scan; reg_vertices: (V, 3) the registration.
        texture: :class:`~diffav.registration.bake.BakedTexture` or None.
        seg: :class:`~diffav.registration.segment.UVSegmentation` or None.
        scan_distance: (V_scan,) metres from each scan vertex to the registration.
    """
    from dataclasses import replace

    from diffav.uv import colorize_labels

    rig = framing(scan.vertices, margin=0.1)
    rig.elevation = 0.08
    cams = [orbit_camera(y, TILE, TILE, rig, f"sheet_{k}") for k, y in enumerate((0.0, math.pi / 2, math.pi))]
    scan_views = render_views(scan, cams, spp=16)
    reg = replace(scan, vertices=np.asarray(reg_vertices, np.float64), faces=np.asarray(faces, np.int64),
                  parts=[ColorPart(0, len(faces), albedo=np.array([0.7, 0.35, 0.3], np.float32))])
    reg_views = render_views(reg, cams, spp=16)
    tiles, labels = [], []
    for k, (s, r) in enumerate(zip(scan_views, reg_views)):
        # Scan in full where the registration misses it; a half-and-half blend where both are.
        img = np.where(r.mask[..., None], 0.5 * s.rgb + 0.5 * r.rgb, s.rgb)
        tiles.append(linear_to_srgb8(img))
        labels.append(("front", "side", "back")[k] + ": scan + registration")
    err = replace(scan, parts=[ColorPart(0, len(scan.faces), vertex_colors=error_colors(scan_distance))])
    for k, v in enumerate(render_views(err, [cams[0], cams[2]], spp=4)):
        tiles.append(linear_to_srgb8(v.rgb))
        labels.append(f"{('front', 'back')[k]}: scan-to-reg 0-{ERROR_RANGE * 1000:.0f} mm")
    if texture is not None:
        tiles.append(linear_to_srgb8(texture.texture))
        labels.append("baked texture")
    if seg is not None:
        tiles.append(colorize_labels(seg.labels.astype(np.int64), max(len(seg.label_names), 1)))
        labels.append(f"segmentation ({seg.source})")
    return grid(tiles, columns=4, labels=labels, tile=TILE)
