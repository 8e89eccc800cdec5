"""3D reflections of a body surface, expressed as texel-to-texel maps in its UV layout.

A UV-space flip does not map front to back in MakeHuman/Anny's layout (the back is cut along the
spine and lies at the island's outer edges), so symmetry is taken in 3D: each texel's rest-pose
surface point is reflected across the body's frontal plane (front <-> back) or its sagittal plane
(left <-> right), and the texel whose surface point lies nearest the reflection is its mirror.

World frame as everywhere in diffav: Y up, the body faces +Z, X is the body's left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from diffav.uv.raster import check_faces, rasterize_uv, to_numpy
from diffav.uv.sample import interpolate_vertex_values

REFLECTIONS = ("front_back", "left_right", "both")


@dataclass(frozen=True)
class MirrorMaps:
    """Flat texel indices of the mirror of each texel, in :data:`REFLECTIONS` order.

    Attributes:
        index: (3, H * W) int64; row k is the mirror under reflection k, -1 for texels outside
            the layout.
        layout: (H, W) bool texels covered by the layout.
        distance: (3, H * W) float32 metres from the reflected point to its mirror texel's point
            (large where the body is not symmetric, e.g. a reflected arm that lands in the air).
    """

    index: np.ndarray
    layout: np.ndarray
    distance: np.ndarray

    @property
    def resolution(self) -> tuple[int, int]:
        return tuple(self.layout.shape)


def texel_positions(vertices, faces, uv, uv_faces, resolution) -> tuple[np.ndarray, np.ndarray]:
    """Surface point of every texel: ((H, W, 3) float32 metres, zero off the layout; (H, W) bool layout)."""
    v = to_numpy(vertices).astype(np.float32)
    raster = rasterize_uv(to_numpy(uv), to_numpy(uv_faces), resolution)
    pos = interpolate_vertex_values(raster, check_faces(to_numpy(faces), v.shape[0]), v)
    return np.asarray(pos, np.float32), np.asarray(raster.mask)


def reflection_maps(vertices, faces, uv, uv_faces, resolution, face_parts=None) -> MirrorMaps:
    """Mirror texels of a symmetric body in rest pose.

    Args:
        vertices: (V, 3) rest-pose vertices, metres (facing +Z, Y up).
        faces: (F, 3); uv: (U, 2); uv_faces: (F, 3); resolution: int or (H, W).
        face_parts: optional (F,) int body-part label per face. With it, front <-> back reflects
            each part across its own frontal plane and looks for the mirror within that part:
            one plane for the whole body misses arms and legs, whose depth centres differ from
            the torso's (measured on Anny at 128²: median 9 cm from the reflection to the
            nearest surface with one plane).

    The sagittal plane is x = mean vertex x; "both" is the front/back mirror of the left/right one.
    """
    from scipy.spatial import cKDTree

    pos, layout = texel_positions(vertices, faces, uv, uv_faces, resolution)
    v = to_numpy(vertices).astype(np.float64)
    flat = np.flatnonzero(layout)
    pts = pos.reshape(-1, 3)[flat].astype(np.float64)
    n = layout.size
    index = np.full((3, n), -1, np.int64)
    distance = np.full((3, n), np.inf, np.float32)

    q = pts.copy()
    q[:, 0] = 2 * v[:, 0].mean() - q[:, 0]
    d, j = cKDTree(pts).query(q)
    index[1, flat], distance[1, flat] = flat[j], d

    if face_parts is None:
        groups = [np.arange(flat.size)]
    else:
        fp = to_numpy(face_parts).astype(np.int64)
        raster = rasterize_uv(to_numpy(uv), to_numpy(uv_faces), resolution)
        texel_part = fp[raster.face_index.reshape(-1)[flat]]
        groups = [np.flatnonzero(texel_part == p) for p in np.unique(texel_part)]
    for g in groups:
        q = pts[g].copy()
        q[:, 2] = 2 * q[:, 2].mean() - q[:, 2]
        d, j = cKDTree(pts[g]).query(q)
        index[0, flat[g]], distance[0, flat[g]] = flat[g[j]], d

    lr = index[1, flat]
    index[2, flat] = index[0, lr]
    distance[2, flat] = distance[1, flat] + distance[0, lr]
    return MirrorMaps(index=index, layout=layout, distance=distance)


def mirror_fill(values, visible, maps: MirrorMaps, max_distance: float = 0.04):
    """Fill unseen texels from their mirrors: front/back first, then left/right, then both.

    Args:
        values: (..., C, H, W) torch or numpy map.
        visible: (..., 1, H, W) or (..., H, W) 0/1 (bool or float) observed texels.
        maps: from :func:`reflection_maps` at the map's resolution.
        max_distance: a mirror whose surface point is further than this (metres) from the
            reflection is not used (asymmetric spots).

    Returns:
        (filled (..., C, H, W), filled_visible (..., 1, H, W) float 0/1): observed texels keep
        their values; unseen texels whose mirror was observed take the mirror's value; the rest
        stay as they were with filled_visible 0. Same array type as ``values``.
    """
    is_np = not isinstance(values, torch.Tensor)
    x = torch.as_tensor(np.asarray(values)) if is_np else values
    vis = torch.as_tensor(np.asarray(visible)) if not isinstance(visible, torch.Tensor) else visible
    vis = vis.to(device=x.device, dtype=x.dtype if x.is_floating_point() else torch.float32)
    if vis.ndim == x.ndim - 1:
        vis = vis.unsqueeze(-3)
    h, w = x.shape[-2:]
    if (h, w) != maps.resolution:
        raise ValueError(f"mirror_fill: map is {h}x{w} but the mirror maps are {maps.resolution[0]}x{maps.resolution[1]}")
    if vis.shape[-2:] != (h, w) or vis.shape[-3] != 1:
        raise ValueError(f"mirror_fill: visible {tuple(vis.shape)} does not match values {tuple(x.shape)}")
    xf = x.reshape(*x.shape[:-2], h * w)
    vf = (vis.reshape(*vis.shape[:-2], h * w) > 0.5).to(xf.dtype if xf.is_floating_point() else torch.float32)
    out, got = xf.clone(), vf.clone()
    for k in range(len(REFLECTIONS)):
        idx = torch.as_tensor(maps.index[k], device=x.device)
        ok = torch.as_tensor((maps.index[k] >= 0) & (maps.distance[k] <= max_distance), device=x.device)
        src = idx.clamp_min(0)
        take = (got < 0.5) & (vf[..., src] > 0.5) & ok
        out = torch.where(take, xf[..., src], out)
        got = torch.where(take, torch.ones_like(got), got)
    out = out.reshape(x.shape)
    got = got.reshape(*vis.shape[:-3], 1, h, w)
    if is_np:
        return out.numpy(), got.numpy()
    return out, got
