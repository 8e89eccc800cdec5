"""Partial UV maps of a photo through the fitted body: every texel of the layout is put on the
fitted surface, projected into the photo, and takes the photo's colour (and label) there when it
is visible.

This is the texel -> pixel direction, which the dataset builder cannot take (it has no body
registered to its views; see :mod:`diffav.data.dataset.partial`): it fills every visible texel
instead of a dotted pattern. A texel is visible when the fitted body's own surface under its
pixel is the texel's (the depths agree), the pixel is inside the person mask eroded by a few
pixels (so background colours never bleed in at the silhouette, whatever the fit's error there),
it is away from the body's occlusion edges (an arm in front of the torso), and the surface faces
the camera. Its confidence is the cosine between the surface normal and the view ray.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Depth agreement between a texel and the surface seen at its pixel, metres.
DEPTH_TOLERANCE = 0.03
# Texels seen at a more grazing angle than this cosine are left to the completion.
MIN_COSINE = 0.2


@dataclass
class PhotoPartial:
    """What the completion sees of the photo (R x R, row 0 at v = 1).

    Attributes:
        texture: (R, R, 3) float32 sRGB in [0, 1], 0 where not visible.
        visibility: (R, R) bool. confidence: (R, R) float32 in [0, 1], 0 where not visible.
        segmentation: (R, R) int64 garment labels, 0 where not visible or unlabelled.
        coverage: visible fraction of the layout's texels.
        erode: pixels the person mask was eroded by.
    """

    texture: np.ndarray
    visibility: np.ndarray
    confidence: np.ndarray
    segmentation: np.ndarray
    coverage: float
    erode: int


def erosion_pixels(mask: np.ndarray) -> int:
    """How far the mask is eroded: about 0.6 % of the person's height, at least 1 pixel."""
    ys = np.nonzero(mask.any(1))[0]
    h = (ys.max() - ys.min() + 1) if len(ys) else 0
    return int(max(1, round(0.006 * h)))


def texel_samples(body, vertices: np.ndarray, res: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface point and unit normal of every texel of the fitted body: ((R, R, 3) points,
    (R, R, 3) normals, (R, R) layout mask)."""
    from diffav.uv import rasterize_uv
    from diffav.uv.displacement import vertex_normals
    from diffav.uv.sample import interpolate_vertex_values

    faces = body.faces.cpu().numpy()
    raster = rasterize_uv(body.uv.cpu().numpy(), body.uv_faces.cpu().numpy(), res)
    v = np.asarray(vertices, np.float32)
    pos = np.asarray(interpolate_vertex_values(raster, faces, v), np.float32)
    n = np.asarray(interpolate_vertex_values(raster, faces, vertex_normals(v, faces)), np.float32)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-8)
    return pos, n, np.asarray(raster.mask)


def _footprint_px(px: np.ndarray, layout: np.ndarray) -> float:
    """Median distance in pixels between the projections of horizontally adjacent texels."""
    both = layout[:, 1:] & layout[:, :-1]
    d = np.linalg.norm(px[:, 1:] - px[:, :-1], axis=-1)[both]
    d = d[d < np.percentile(d, 90)] if d.size > 10 else d  # seams jump across the image
    return float(np.median(d)) if d.size else 1.0


def photo_partial_maps(photo_srgb: np.ndarray, mask: np.ndarray, body, vertices: np.ndarray, camera, res: int,
                       labels: np.ndarray | None = None, erode: int | None = None, surface=None) -> PhotoPartial:
    """The partial texture, visibility, confidence and segmentation of a photo.

    Args:
        photo_srgb: (H, W, 3) float sRGB in [0, 1]. mask: (H, W) bool person mask.
        body: the body model. vertices: (V, 3) the fitted body, world frame. camera: the fit's.
        res: UV resolution R. labels: (H, W) int garment labels per pixel, or None.
        erode: pixels to erode the mask by (None: :func:`erosion_pixels`).
        surface: the fitted body's surface passes from ``camera`` (rendered when None).
    """
    import cv2

    from diffav.data.dataset.partial import splat_mask
    from diffav.photo.fit import body_surface

    H, W = mask.shape
    if surface is None:
        surface = body_surface(vertices, body, camera)
    erode = erosion_pixels(mask) if erode is None else int(erode)
    keep = splat_mask(mask, None, erode=erode) & splat_mask(surface.mask, surface.depth, erode=0, depth_edge=0.05)
    # Occlusion edges of the fitted body are uncertain by the fit's error: widen them.
    edges = surface.mask & ~splat_mask(surface.mask, surface.depth, erode=0, depth_edge=0.05)
    if edges.any():
        keep &= ~(cv2.dilate(edges.astype(np.uint8), np.ones((2 * erode + 1,) * 2, np.uint8)) > 0)

    pos, normal, layout = texel_samples(body, vertices, res)
    px, z = camera.project(pos, min_depth=1e-6)
    xi, yi = np.round(px[..., 0]).astype(np.int64), np.round(px[..., 1]).astype(np.int64)
    inside = layout & (z > 0) & (xi >= 0) & (yi >= 0) & (xi < W) & (yi < H)
    xi, yi = np.clip(xi, 0, W - 1), np.clip(yi, 0, H - 1)
    seen_depth = surface.depth[yi, xi]
    vis = inside & keep[yi, xi] & (np.abs(seen_depth - z) < DEPTH_TOLERANCE)
    view = pos - camera.center
    view /= np.maximum(np.linalg.norm(view, axis=-1, keepdims=True), 1e-8)
    cos = np.clip(-(normal * view).sum(-1), 0.0, 1.0)
    vis &= cos > MIN_COSINE

    # A texel covers about `foot` pixels: average over them (blur) before the bilinear lookup.
    foot = _footprint_px(px, layout)
    img = np.asarray(photo_srgb, np.float32)
    if foot > 1.5:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=0.5 * foot)
    mx, my = px[..., 0].astype(np.float32), px[..., 1].astype(np.float32)
    colour = cv2.remap(img, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    tex = np.where(vis[..., None], np.clip(colour, 0.0, 1.0), 0.0).astype(np.float32)
    seg = np.zeros((res, res), np.int64)
    if labels is not None:
        seg = np.where(vis, np.asarray(labels)[yi, xi], 0).astype(np.int64)
    conf = np.where(vis, cos, 0.0).astype(np.float32)
    coverage = float(vis.sum()) / max(int(layout.sum()), 1)
    return PhotoPartial(tex, vis, conf, seg, coverage, erode)


def composite_visible(texture: np.ndarray, partial: PhotoPartial, feather: float = 1.5) -> np.ndarray:
    """The photo's own colours on the texels it sees, blended into a completed texture.

    Args:
        texture: (T, T, 3) sRGB completed texture (upsampled to T).
        partial: a :class:`PhotoPartial` at the same resolution T.
        feather: texels over which the photo fades into the completion at the edge of what it
            sees, and confidence below 0.5 (grazing views) fades it too.

    Returns:
        (T, T, 3) float32 sRGB.
    """
    import cv2

    vis = partial.visibility.astype(np.float32)
    if feather > 0:
        inner = cv2.erode(vis, np.ones((3, 3), np.uint8))
        vis = np.minimum(vis, cv2.GaussianBlur(inner, (0, 0), sigmaX=feather))
    alpha = (vis * np.clip(partial.confidence / 0.5, 0.0, 1.0))[..., None]
    return (alpha * partial.texture + (1.0 - alpha) * np.asarray(texture, np.float32)).astype(np.float32)
