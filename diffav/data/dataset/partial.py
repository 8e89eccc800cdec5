"""Partial UV maps from one view, as DensePose would give them: every foreground pixel is sent to
the texel under its (u, v), carrying its colour and its label.

The lookup goes pixel -> texel. The inverse (texel -> surface point -> pixel) would be denser but
needs the 3-D surface of each texel, i.e. a registered body, which the input photo doesn't have;
so sparse maps are expected: with 256² views (the person covers about 7 % of the pixels) and a
256² map, a frontal view fills about 10 % of the layout's texels (6-13 % over yaw), about one
pixel per covered texel, in a dotted pattern where the surface is seen at a grazing angle.
Pixels on the silhouette, and on occlusion edges inside it, mix two surfaces (or the background)
in their colour; they are dropped before splatting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffav.uv import splat_uv


@dataclass
class PartialMaps:
    """Maps of an R x R UV layout (row 0 is v = 1) filled from one view.

    Attributes:
        texture: (R, R, 3) float32 linear RGB, mean of the pixels landing on each texel; 0 elsewhere.
        segmentation: (R, R) int32 majority label of those pixels; 0 elsewhere.
        visibility: (R, R) bool, texels that received at least one pixel.
        pixels: (R, R) int32 number of pixels per texel.
        pixels_used: foreground pixels splatted (after erosion).
    """

    texture: np.ndarray
    segmentation: np.ndarray
    visibility: np.ndarray
    pixels: np.ndarray
    pixels_used: int


def splat_mask(mask: np.ndarray, depth: np.ndarray | None = None, erode: int = 1, depth_edge: float = 0.05) -> np.ndarray:
    """(H, W) bool: the pixels of ``mask`` whose colour is the surface's own.

    Args:
        mask: (H, W) bool foreground (a surface under the pixel centre).
        depth: (H, W) z-depth, metres, or None. Pixels next to a jump of more than
            ``depth_edge`` metres (an arm in front of the torso) are dropped too.
        erode: pixels removed along the silhouette (square structuring element).
    """
    import cv2

    keep = np.asarray(mask, bool)
    if erode > 0:
        kernel = np.ones((2 * erode + 1, 2 * erode + 1), np.uint8)
        # BORDER_CONSTANT 0: a subject cut by the image border loses its border pixels too.
        keep = cv2.erode(keep.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
    if depth is not None:
        k = np.ones((3, 3), np.uint8)
        lo = cv2.erode(np.where(mask, depth, np.inf).astype(np.float32), k, borderType=cv2.BORDER_REPLICATE)
        hi = cv2.dilate(np.where(mask, depth, -np.inf).astype(np.float32), k, borderType=cv2.BORDER_REPLICATE)
        keep &= (hi - lo) <= depth_edge
    return keep


def texel_index(uv: np.ndarray, res: int) -> np.ndarray:
    """(N,) flat index of the texel containing each (u, v) of ``uv`` (N, 2) in an R x R map,
    the same nearest-texel rule as the segmentation pass's label lookup."""
    col = np.clip((uv[:, 0] * res).astype(np.int64), 0, res - 1)
    row = np.clip(((1.0 - uv[:, 1]) * res).astype(np.int64), 0, res - 1)
    return row * res + col


def partial_maps(
    rgb: np.ndarray,
    uv: np.ndarray,
    keep: np.ndarray,
    labels: np.ndarray,
    res: int,
) -> PartialMaps:
    """Splat a view into R x R UV maps.

    Args:
        rgb: (H, W, 3) linear RGB of the view.
        uv: (H, W, 2) texture coordinates per pixel (v up), e.g. the exact IUV of the surface pass.
        keep: (H, W) bool, the pixels to splat (see :func:`splat_mask`).
        labels: (H, W) int labels per pixel (>= 0).
        res: map side R, texels.
    """
    sel = np.asarray(keep, bool)
    pts = np.asarray(uv, np.float64)[sel]
    cols = np.asarray(rgb, np.float32)[sel]
    lab = np.maximum(np.asarray(labels)[sel].astype(np.int64), 0)
    n = res * res
    if pts.shape[0] == 0:
        z = np.zeros((res, res), np.int32)
        return PartialMaps(np.zeros((res, res, 3), np.float32), z, z > 0, z, 0)
    flat = texel_index(pts, res)
    # splat_uv's nearest rule rounds texel-centre coordinates, which is floor(u * R) except on
    # exact ties; snapping each point to its texel centre makes the two rules identical.
    centres = np.stack([(flat % res + 0.5) / res, 1.0 - (flat // res + 0.5) / res], 1)
    splat = splat_uv(centres, cols, res, mode="nearest")
    count = np.bincount(flat, minlength=n)
    num_labels = int(lab.max()) + 1
    # Majority vote per texel; ties go to the lower label (argmax takes the first).
    votes = np.bincount(flat * num_labels + lab, minlength=n * num_labels).reshape(n, num_labels)
    seg = np.where(count > 0, votes.argmax(1), 0).reshape(res, res).astype(np.int32)
    vis = count.reshape(res, res) > 0
    tex = np.where(vis[..., None], np.asarray(splat.map, np.float32), 0.0).astype(np.float32)
    return PartialMaps(tex, seg, vis, count.reshape(res, res).astype(np.int32), int(sel.sum()))


def coverage(vis: np.ndarray, layout: np.ndarray | None) -> float:
    """Fraction of the layout's texels (all texels when ``layout`` is None) that are visible."""
    if layout is None:
        return float(np.mean(vis))
    total = int(np.count_nonzero(layout))
    return float(np.count_nonzero(vis & layout)) / max(total, 1)
