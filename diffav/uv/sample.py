"""Moving values between a mesh and its UV maps: sample, interpolate, splat, dilate.

Layouts: torch maps are channels-first, (C, H, W) or (B, C, H, W); numpy maps are images,
(H, W, C) or (H, W). Row 0 is v = 1. Functions return numpy when given a numpy map or values,
torch otherwise; the torch paths are differentiable w.r.t. maps and values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from diffav.core.geometry import unique_pairs
from diffav.uv.raster import (
    UVRaster,
    as_resolution,
    check_faces,
    check_raster,
    check_uv,
    nearest_valid,
    to_numpy,
)


def _float_tensor(x, like: torch.Tensor | None = None) -> torch.Tensor:
    """A floating torch tensor (float32 unless already floating, or ``like``'s dtype/device)."""
    t = torch.as_tensor(x) if not isinstance(x, torch.Tensor) else x
    if like is not None:
        return t.to(dtype=like.dtype, device=like.device)
    return t if t.is_floating_point() else t.float()


def _map_to_bchw(uv_map):
    """-> (map (B, C, H, W) float tensor, was_numpy, had_batch, had_channels)."""
    is_np = not isinstance(uv_map, torch.Tensor)
    t = _float_tensor(np.asarray(uv_map) if is_np else uv_map)
    if is_np:
        if t.ndim == 2:
            return t[None, None], True, False, False
        if t.ndim == 3:
            return t.permute(2, 0, 1)[None], True, False, True
        raise ValueError(f"numpy uv_map must be (H, W) or (H, W, C), got {tuple(t.shape)}")
    if t.ndim == 2:
        return t[None, None], False, False, False
    if t.ndim == 3:
        return t[None], False, False, True
    if t.ndim == 4:
        return t, False, True, True
    raise ValueError(
        f"torch uv_map must be (H, W), (C, H, W) or (B, C, H, W), got {tuple(t.shape)}"
    )


def sample_uv_map(uv_map, uv_coords, mode: str = "bilinear"):
    """Look up a map at texture coordinates.

    Args:
        uv_map: torch (C, H, W) / (B, C, H, W) / (H, W), or numpy (H, W, C) / (H, W).
        uv_coords: (N, 2) or (B, N, 2) (u, v) in [0, 1], v up. Outside [0, 1] reads the border.
        mode: "bilinear" (differentiable w.r.t. map and coords) or "nearest".

    Returns:
        (N, C), or (B, N, C) when either input is batched; the C axis is dropped for a 2-D map.
        numpy when ``uv_map`` is numpy.
    """
    if mode not in ("bilinear", "nearest"):
        raise ValueError(f"mode must be 'bilinear' or 'nearest', got {mode!r}")
    m, is_np, map_batched, has_c = _map_to_bchw(uv_map)
    coords = _float_tensor(to_numpy(uv_coords) if is_np else uv_coords, like=m)
    if coords.ndim not in (2, 3) or coords.shape[-1] != 2:
        raise ValueError(f"uv_coords must be (N, 2) or (B, N, 2), got {tuple(coords.shape)}")
    coords_batched = coords.ndim == 3
    if not coords_batched:
        coords = coords[None].expand(m.shape[0], -1, -1)
    if coords.shape[0] != m.shape[0]:
        if m.shape[0] == 1:
            m = m.expand(coords.shape[0], -1, -1, -1)
        elif coords.shape[0] != 1:
            raise ValueError(
                f"batch sizes of uv_map ({m.shape[0]}) and uv_coords ({coords.shape[0]}) differ"
            )
        else:
            coords = coords.expand(m.shape[0], -1, -1)
    # align_corners=False puts grid -1/+1 on the outer texel edges, so texel j's centre is
    # u = (j + 0.5) / W; grid y = -1 is row 0, which is v = 1.
    grid = torch.stack([coords[..., 0] * 2 - 1, 1 - coords[..., 1] * 2], dim=-1)[:, None]
    out = F.grid_sample(m, grid, mode=mode, padding_mode="border", align_corners=False)
    out = out[:, :, 0].transpose(1, 2)  # (B, N, C)
    if not (map_batched or coords_batched):
        out = out[0]
    if not has_c:
        out = out[..., 0]
    return out.detach().cpu().numpy() if is_np else out


def interpolate_vertex_values(raster: UVRaster, faces, values):
    """Interpolate per-vertex values into the texels of a raster with its barycentrics.

    Args:
        raster: from :func:`rasterize_uv` (or :func:`dilate_raster`).
        faces: (F, 3) the indices ``values`` is indexed by: the mesh faces for per-vertex values
            (V, ...), or ``uv_faces`` for per-uv-vertex values (U, ...).
        values: (V,), (V, C) or (..., V, C); numpy or torch.

    Returns:
        (H, W), (H, W, C) or (..., H, W, C), zero outside ``raster.mask``; numpy for numpy values,
        else torch (differentiable w.r.t. values).
    """
    raster = check_raster(raster)
    is_np = not isinstance(values, torch.Tensor)
    vals = _float_tensor(np.asarray(values) if is_np else values)
    squeeze = vals.ndim == 1
    if squeeze:
        vals = vals[:, None]
    faces = check_faces(faces, vals.shape[-2], "faces")
    fi = raster.face_index
    if fi.max(initial=-1) >= faces.shape[0]:
        raise ValueError(
            f"raster refers to face {fi.max()} but faces has only {faces.shape[0]} rows"
        )
    h, w = raster.resolution
    flat = np.flatnonzero(raster.mask)
    corners = torch.as_tensor(faces[fi.ravel()[flat]], device=vals.device)  # (M, 3)
    bary = torch.as_tensor(raster.barycentric.reshape(-1, 3)[flat]).to(vals)  # (M, 3)
    picked = vals[..., corners, :]  # (..., M, 3, C)
    texels = (picked * bary[:, :, None]).sum(-2)
    out = vals.new_zeros(*vals.shape[:-2], h * w, vals.shape[-1])
    out[..., torch.as_tensor(flat, device=vals.device), :] = texels
    out = out.reshape(*vals.shape[:-2], h, w, vals.shape[-1])
    if squeeze:
        out = out[..., 0]
    return out.numpy() if is_np else out


@dataclass
class Splat:
    """Values splatted into a map.

    Attributes:
        map: (H, W, C) (or (H, W)) weighted mean of the values landing on each texel, 0 where none.
        weight: (H, W) summed splat weight per texel (number of points for "nearest").
    """

    map: np.ndarray | torch.Tensor
    weight: np.ndarray | torch.Tensor

    def __iter__(self):
        # Lets callers write ``map, weight = splat_points(...)``.
        return iter((self.map, self.weight))


def splat_uv(points_uv, values, resolution, mode: str = "bilinear") -> Splat:
    """Splat values at texture coordinates into an H x W map.

    Args:
        points_uv: (N, 2) (u, v) in [0, 1]; points outside land on the border texels.
        values: (N,) or (N, C); numpy or torch (differentiable w.r.t. values).
        resolution: int or (H, W).
        mode: "bilinear" (each point spread over its 4 nearest texel centres) or "nearest".
    """
    if mode not in ("bilinear", "nearest"):
        raise ValueError(f"mode must be 'bilinear' or 'nearest', got {mode!r}")
    h, w = as_resolution(resolution)
    is_np = not isinstance(values, torch.Tensor)
    vals = _float_tensor(np.asarray(values) if is_np else values)
    squeeze = vals.ndim == 1
    if squeeze:
        vals = vals[:, None]
    pts = to_numpy(points_uv).astype(np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points_uv must have shape (N, 2), got {pts.shape}")
    if vals.ndim != 2 or vals.shape[0] != pts.shape[0]:
        raise ValueError(
            f"values must be (N,) or (N, C) with N = {pts.shape[0]}, got {tuple(vals.shape)}"
        )
    x = pts[:, 0] * w - 0.5  # texel-centre coordinates
    y = (1.0 - pts[:, 1]) * h - 0.5
    if mode == "nearest":
        idx = (np.clip(np.rint(y), 0, h - 1) * w + np.clip(np.rint(x), 0, w - 1))[:, None]
        wt = np.ones_like(idx)
    else:
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = x - x0, y - y0
        cols = np.clip(np.stack([x0, x0 + 1, x0, x0 + 1], 1), 0, w - 1)
        rows = np.clip(np.stack([y0, y0, y0 + 1, y0 + 1], 1), 0, h - 1)
        idx = rows * w + cols
        wt = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], 1)
    idx_t = torch.as_tensor(idx.astype(np.int64).ravel(), device=vals.device)
    wt_t = torch.as_tensor(wt, device=vals.device).to(vals)  # (N, K)
    acc = vals.new_zeros(h * w, vals.shape[1]).index_add(
        0, idx_t, (vals[:, None, :] * wt_t[:, :, None]).reshape(-1, vals.shape[1])
    )
    weight = vals.new_zeros(h * w).index_add(0, idx_t, wt_t.reshape(-1))
    hit = weight[:, None] > 0
    out = torch.where(hit, acc / weight.clamp_min(1e-12)[:, None], acc.new_zeros(()))
    out = out.reshape(h, w, -1)
    weight = weight.reshape(h, w)
    if squeeze:
        out = out[..., 0]
    if is_np:
        return Splat(out.numpy(), weight.numpy())
    return Splat(out, weight)


def surface_uv(face_index, barycentric, uv, uv_faces) -> np.ndarray:
    """(N, 2) texture coordinates of surface points given as (face (N,), barycentric (N, 3))."""
    uv = check_uv(uv)
    uv_faces = check_faces(uv_faces, uv.shape[0], "uv_faces")
    fi = to_numpy(face_index).astype(np.int64)
    bary = to_numpy(barycentric).astype(np.float64)
    if fi.ndim != 1 or bary.shape != (fi.shape[0], 3):
        raise ValueError(
            f"face_index must be (N,) and barycentric (N, 3), got {fi.shape} and {bary.shape}"
        )
    if fi.size and fi.max() >= uv_faces.shape[0]:
        raise ValueError(f"face_index {fi.max()} out of range for {uv_faces.shape[0]} faces")
    return (bary[:, :, None] * uv[uv_faces[np.maximum(fi, 0)]]).sum(1)


def splat_points(
    face_index, barycentric, values, uv, uv_faces, resolution, mode: str = "bilinear"
) -> Splat:
    """Splat per-point values at surface points into a UV map, averaging by weight.

    Args:
        face_index: (N,) int face of each point; negative entries (misses) are skipped.
        barycentric: (N, 3) weights of the face's corners.
        values: (N,) or (N, C); numpy or torch (differentiable w.r.t. values).
        uv: (U, 2); uv_faces: (F, 3); resolution: int or (H, W).
        mode: "bilinear" or "nearest", see :func:`splat_uv`.

    Returns:
        :class:`Splat` with ``map`` (H, W, C) and ``weight`` (H, W); unpacks as a pair.
    """
    pts = surface_uv(face_index, barycentric, uv, uv_faces)
    keep = to_numpy(face_index) >= 0
    if not isinstance(values, torch.Tensor):
        values = np.asarray(values)
    if values.shape[0] != pts.shape[0]:
        raise ValueError(f"values has {values.shape[0]} rows for {pts.shape[0]} points")
    if not keep.all():
        values = values[torch.as_tensor(keep) if isinstance(values, torch.Tensor) else keep]
        pts = pts[keep]
    return splat_uv(pts, values, resolution, mode)


def vertex_uv_pairs(faces, uv_faces, num_vertices: int | None = None):
    """The distinct (vertex, uv index) corner pairs of a mesh: (vertex (P,), uv (P,)) int64."""
    faces = check_faces(faces, num_vertices, "faces")
    uv_faces = check_faces(uv_faces, None, "uv_faces")
    if faces.shape != uv_faces.shape:
        raise ValueError(f"faces {faces.shape} and uv_faces {uv_faces.shape} differ in shape")
    pairs = unique_pairs(faces.ravel(), uv_faces.ravel())
    return pairs[:, 0], pairs[:, 1]


def sample_at_vertices(uv_map, uv, uv_faces, faces, num_vertices: int, mode: str = "bilinear"):
    """Sample a map at every uv copy of each vertex and average the copies.

    Args:
        uv_map: as for :func:`sample_uv_map` (torch (C, H, W) / (B, C, H, W), numpy (H, W, C)).
        uv: (U, 2); uv_faces: (F, 3); faces: (F, 3) vertex indices; num_vertices: V.
        mode: "bilinear" or "nearest".

    Returns:
        (V, C) (or (B, V, C) for a batched map; (V,) for a 2-D map); zero for vertices used by no
        face. Numpy for a numpy map.
    """
    uv_np = check_uv(uv)
    vert, uvi = vertex_uv_pairs(faces, uv_faces, num_vertices)
    if uvi.size and uvi.max() >= uv_np.shape[0]:
        raise ValueError(f"uv_faces index {uvi.max()} out of range for {uv_np.shape[0]} uv")
    is_np = not isinstance(uv_map, torch.Tensor)
    samples = sample_uv_map(uv_map, uv_np[uvi], mode)  # (..., P, C) or (P,)
    s = torch.as_tensor(samples) if is_np else samples
    squeeze = s.ndim == 1
    if squeeze:
        s = s[:, None]
    vert_t = torch.as_tensor(vert, device=s.device)
    total = s.new_zeros(*s.shape[:-2], num_vertices, s.shape[-1]).index_add(-2, vert_t, s)
    count = torch.bincount(vert_t, minlength=num_vertices).clamp_min(1).to(s)
    out = total / count[:, None]
    if squeeze:
        out = out[..., 0]
    return out.numpy() if is_np else out


def dilate_map(uv_map, mask, pixels: int | None = 4):
    """Push the values of valid texels outward into the gutter (nearest valid texel's value).

    Fills empty texels within ``pixels`` of the mask (all of them for None), so bilinear lookups
    near island borders don't blend in empty texels.

    Args:
        uv_map: numpy (H, W) / (H, W, C), or torch (..., H, W) (differentiable: a gather).
        mask: (H, W) bool, the valid texels (e.g. ``raster.mask``).
        pixels: fill distance in texels, or None for everywhere.
    """
    mask = to_numpy(mask).astype(bool)
    if mask.ndim != 2:
        raise ValueError(f"mask must have shape (H, W), got {mask.shape}")
    if pixels is not None and pixels < 0:
        raise ValueError(f"pixels must be >= 0 or None, got {pixels}")
    h, w = mask.shape
    src, fill = nearest_valid(mask, pixels)
    idx = np.where(fill, src, np.arange(h * w).reshape(h, w)).ravel()
    if isinstance(uv_map, torch.Tensor):
        if uv_map.shape[-2:] != (h, w):
            raise ValueError(f"torch uv_map must be (..., {h}, {w}), got {tuple(uv_map.shape)}")
        flat = uv_map.reshape(*uv_map.shape[:-2], h * w)
        return flat[..., torch.as_tensor(idx, device=uv_map.device)].reshape(uv_map.shape)
    arr = np.asarray(uv_map)
    if arr.ndim not in (2, 3) or arr.shape[:2] != (h, w):
        raise ValueError(f"numpy uv_map must be ({h}, {w}) or ({h}, {w}, C), got {arr.shape}")
    return arr.reshape(h * w, *arr.shape[2:])[idx].reshape(arr.shape)
