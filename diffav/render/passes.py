"""Render passes: path-traced RGB, and exact per-pixel surface passes by ray casting.

The surface passes (uv, part, mask, depth, normal, segmentation, face, barycentrics) cast one
ray through each pixel centre, so every value is that of a single surface point: exact IUV,
the correspondences that DensePose estimates, and no averaging across silhouette edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffav.errors import InputError
from diffav.render.scene import RenderScene

PASSES = ("rgb", "alpha", "uv", "part", "mask", "depth", "normal", "segmentation")
SURFACE_PASSES = ("uv", "part", "mask", "depth", "normal", "segmentation")


def parse_passes(spec: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Validate a comma-separated pass list such as ``"rgb,uv,mask"``."""
    names = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    if not names:
        raise InputError("no passes requested")
    bad = [n for n in names if n not in PASSES]
    if bad:
        raise InputError(f"unknown pass name(s) {', '.join(bad)}; choose from {', '.join(PASSES)}")
    return tuple(dict.fromkeys(names))


@dataclass
class SurfacePasses:
    """Per-pixel surface data at pixel centres. Shapes for an H x W image.

    Attributes:
        mask: (H, W) bool, a surface was hit.
        uv: (H, W, 2) texture coordinates, v up (OBJ convention); 0 where no hit.
        part: (H, W) int32 part id (0 background); from the mesh's ``face_parts``, else 1.
        segmentation: (H, W) int32 label from the mesh's UV ``label_map`` (nearest texel); 0 elsewhere.
        depth: (H, W) float32 z-depth along the camera's +z axis, metres; 0 where no hit.
        normal: (H, W, 3) float32 shading normal, world frame; 0 where no hit.
        face: (H, W) int32 triangle index within its mesh; -1 where no hit.
        barycentric: (H, W, 3) float32 barycentric coordinates of the hit in its triangle.
        shape: (H, W) int32 index of the mesh in the scene; -1 where no hit.
    """

    mask: np.ndarray
    uv: np.ndarray
    part: np.ndarray
    segmentation: np.ndarray
    depth: np.ndarray
    normal: np.ndarray
    face: np.ndarray
    barycentric: np.ndarray
    shape: np.ndarray


def pixel_center_rays(rs: RenderScene):
    """One Mitsuba ray per pixel centre, in row-major order (H*W rays)."""
    mi = rs.mi
    import drjit as dr

    W, H = rs.width, rs.height
    idx = dr.arange(mi.UInt32, W * H)
    x = mi.Float(idx % W) + 0.5
    y = mi.Float(idx // W) + 0.5
    pos = mi.Point2f(x / W, y / H)
    rays, _ = rs.sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    return rays


def render_surface(rs: RenderScene) -> SurfacePasses:
    """Cast one ray per pixel centre and read the hit surface. See :class:`SurfacePasses`."""
    mi = rs.mi
    import drjit as dr

    H, W = rs.height, rs.width
    rays = pixel_center_rays(rs)
    pi = rs.scene.ray_intersect_preliminary(rays, coherent=True)
    si = pi.compute_surface_interaction(rays)
    valid = si.is_valid()
    shape_idx = dr.full(mi.Int32, -1, W * H)
    for i, shape in enumerate(rs.scene.shapes()):
        sid = shape.id()
        if sid in rs.shape_names:
            shape_idx = dr.select(valid & (pi.shape == mi.ShapePtr(shape)), rs.shape_index(sid), shape_idx)
    cam = rs.camera
    fwd = mi.Vector3f(*cam.R[2].tolist())
    org = mi.Point3f(*cam.center.tolist())
    depth = dr.select(valid, dr.dot(si.p - org, fwd), 0.0)
    n = si.sh_frame.n
    prim_uv = pi.prim_uv
    # Everything above is one fused kernel; evaluate it together.
    dr.eval(valid, si.uv, n, depth, pi.prim_index, prim_uv, shape_idx)
    mask = np.array(valid, dtype=bool).reshape(H, W)
    uvs = np.stack([np.array(si.uv.x), 1.0 - np.array(si.uv.y)], -1).reshape(H, W, 2).astype(np.float32)
    uvs[~mask] = 0.0
    normal = np.stack([np.array(n.x), np.array(n.y), np.array(n.z)], -1).reshape(H, W, 3).astype(np.float32)
    normal[~mask] = 0.0
    face = np.array(pi.prim_index, dtype=np.int64).reshape(H, W)
    face[~mask] = -1
    # Missed rays carry NaN barycentrics; zero them before any arithmetic or cast.
    u = np.where(mask, np.nan_to_num(np.array(prim_uv.x).reshape(H, W)), 0.0)
    v = np.where(mask, np.nan_to_num(np.array(prim_uv.y).reshape(H, W)), 0.0)
    bary = np.stack([1.0 - u - v, u, v], -1).astype(np.float32)
    bary[~mask] = 0.0
    shp = np.array(shape_idx, dtype=np.int32).reshape(H, W)
    part = np.zeros((H, W), np.int32)
    seg = np.zeros((H, W), np.int32)
    for i, mesh in enumerate(rs.meshes):
        sel = shp == i
        if not sel.any():
            continue
        if mesh.face_parts is not None:
            part[sel] = np.asarray(mesh.face_parts)[face[sel]]
        else:
            part[sel] = 1
        if mesh.label_map is not None:
            lm = np.asarray(mesh.label_map)
            lh, lw = lm.shape[:2]
            col = np.clip((uvs[sel, 0] * lw).astype(np.int64), 0, lw - 1)
            row = np.clip(((1.0 - uvs[sel, 1]) * lh).astype(np.int64), 0, lh - 1)
            seg[sel] = lm[row, col]
    return SurfacePasses(
        mask=mask,
        uv=uvs,
        part=part,
        segmentation=seg,
        depth=np.array(depth, dtype=np.float32).reshape(H, W),
        normal=normal,
        face=face.astype(np.int32),
        barycentric=bary,
        shape=shp,
    )


@dataclass
class RGBPass:
    """Path-traced colour.

    Attributes:
        rgb: (H, W, 3) linear RGB composited over the preset's background.
        alpha: (H, W) coverage of the subject, antialiased.
    """

    rgb: np.ndarray
    alpha: np.ndarray


def render_film(rs: RenderScene, spp: int | None = None, seed: int = 0) -> np.ndarray:
    """Path trace the current view: every channel of the film, (H, W, C) float32 (RGB, alpha,
    then the AOVs the integrator writes, e.g. albedo at 4:7). ``spp`` overrides the scene's setting."""
    if spp is not None and spp <= 0:
        raise InputError(f"spp must be positive, got {spp}")
    return np.array(rs.mi.render(rs.scene, spp=int(spp or rs.settings.spp), seed=int(seed)), dtype=np.float32)


def render_rgb(rs: RenderScene, spp: int | None = None, seed: int = 0) -> RGBPass:
    """Path trace the current view. ``spp`` overrides the scene's setting."""
    arr = render_film(rs, spp, seed)
    rgb, alpha = arr[..., :3], np.clip(arr[..., 3], 0.0, 1.0)
    # Emitters are hidden from the camera, so rgb is already premultiplied by coverage.
    out = rgb + (1.0 - alpha)[..., None] * rs.background()
    return RGBPass(rgb=out, alpha=alpha)
