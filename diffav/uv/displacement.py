"""Displacement maps: per-vertex offsets stored in UV space in each vertex's local frame.

A map holds offsets in (tangent, bitangent, normal) coordinates, metres, so it can be decoded
onto another pose or shape of the same mesh: decoding rotates the stored local offsets with the
frames of the *target* vertices. Torch throughout and differentiable; numpy inputs are accepted
and give numpy back.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from diffav.uv.raster import (
    UVRaster,
    as_resolution,
    check_faces,
    check_raster,
    check_uv,
    rasterize_uv,
)
from diffav.uv.sample import dilate_map, interpolate_vertex_values, sample_at_vertices

# A vertex whose summed face tangents (after projection on its tangent plane) are shorter than
# this fraction of the summed face areas has no usable UV direction (e.g. a lat-long pole).
_DEGENERATE = 1e-3


def _as_vertices(vertices, name: str = "vertices") -> torch.Tensor:
    v = vertices if isinstance(vertices, torch.Tensor) else torch.as_tensor(np.asarray(vertices))
    if v.ndim not in (2, 3) or v.shape[-1] != 3:
        raise ValueError(f"{name} must be (V, 3) or (B, V, 3), got {tuple(v.shape)}")
    return v if v.is_floating_point() else v.double()


def _index(faces: np.ndarray, device) -> torch.Tensor:
    return torch.as_tensor(faces, dtype=torch.int64, device=device)


def _scatter_corners(values: torch.Tensor, faces: torch.Tensor, num_vertices: int) -> torch.Tensor:
    """Sum per-face values (..., F, C) onto the three corner vertices -> (..., V, C)."""
    out = values.new_zeros(*values.shape[:-2], num_vertices, values.shape[-1])
    for k in range(3):
        out = out.index_add(-2, faces[:, k], values)
    return out


def _face_normals(v: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(..., F, 3) unnormalised face normals, length twice the face area."""
    a, b, c = (v[..., faces[:, k], :] for k in range(3))
    return torch.cross(b - a, c - a, dim=-1)


def vertex_normals(vertices, faces):
    """Area-weighted unit vertex normals.

    Args:
        vertices: (V, 3) or (B, V, 3), torch or numpy.
        faces: (F, 3) int, counter-clockwise seen from outside.

    Returns:
        (V, 3) or (B, V, 3); zero for vertices used by no (non-degenerate) face.
    """
    is_np = not isinstance(vertices, torch.Tensor)
    v = _as_vertices(vertices)
    fc = _index(check_faces(faces, v.shape[-2]), v.device)
    n = F.normalize(_scatter_corners(_face_normals(v, fc), fc, v.shape[-2]), dim=-1, eps=1e-20)
    return n.numpy() if is_np else n


def _any_perpendicular(n: torch.Tensor) -> torch.Tensor:
    """A unit vector perpendicular to each unit ``n`` (..., 3), from the least aligned axis."""
    eye = torch.eye(3, dtype=n.dtype, device=n.device)
    axis = eye[n.abs().argmin(dim=-1)]
    return F.normalize(axis - (axis * n).sum(-1, keepdim=True) * n, dim=-1)


def tangent_frames(vertices, faces, uv, uv_faces):
    """Per-vertex orthonormal frames, rows [tangent, bitangent, normal].

    The tangent follows the direction of increasing u (area-weighted over the incident faces),
    Gram-Schmidt-orthogonalised against the area-weighted normal; bitangent = normal x tangent,
    so every frame is a proper rotation (mirrored UV islands are not flagged). Where the UV
    gradient cancels out (poles, opposed islands meeting at a vertex) the tangent falls back to
    an incident edge projected on the tangent plane, which still rotates with the mesh.

    Args:
        vertices: (V, 3) or (B, V, 3); faces: (F, 3); uv: (U, 2); uv_faces: (F, 3).

    Returns:
        (V, 3, 3) or (B, V, 3, 3); ``frames @ world_vector`` gives local (t, b, n) coordinates.
    """
    is_np = not isinstance(vertices, torch.Tensor)
    v = _as_vertices(vertices)
    nv = v.shape[-2]
    faces_np = check_faces(faces, nv)
    uv_np = check_uv(uv)
    uvf = check_faces(uv_faces, uv_np.shape[0], "uv_faces")
    if uvf.shape != faces_np.shape:
        raise ValueError(f"faces {faces_np.shape} and uv_faces {uvf.shape} differ in shape")
    fc = _index(faces_np, v.device)

    fn = _face_normals(v, fc)
    area = fn.norm(dim=-1, keepdim=True)  # twice the area; the factor cancels
    n = _scatter_corners(fn, fc, nv)
    n_len = n.norm(dim=-1, keepdim=True)
    z = torch.tensor([0.0, 0.0, 1.0], dtype=v.dtype, device=v.device).expand_as(n)
    n = torch.where(n_len > 1e-20, n / n_len.clamp_min(1e-20), z)

    # dP/du up to a positive factor: (e1 dv2 - e2 dv1) sign(det) for a face with UV edges duv.
    tri = uv_np[uvf]
    d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    sgn = np.sign(det)
    dv2 = torch.as_tensor(d2[:, 1] * sgn, dtype=v.dtype, device=v.device)[:, None]
    dv1 = torch.as_tensor(d1[:, 1] * sgn, dtype=v.dtype, device=v.device)[:, None]
    a, b, c = (v[..., fc[:, k], :] for k in range(3))
    t_face = F.normalize((b - a) * dv2 - (c - a) * dv1, dim=-1, eps=1e-20) * area
    t = _scatter_corners(t_face, fc, nv)
    t = t - (t * n).sum(-1, keepdim=True) * n
    area_sum = _scatter_corners(area, fc, nv)
    ok = t.norm(dim=-1, keepdim=True) > _DEGENERATE * area_sum

    # Fallback: the edge leaving each vertex in its first incident face corner.
    flat = faces_np.ravel()
    verts_used, first = np.unique(flat, return_index=True)
    nxt = faces_np[first // 3, (first % 3 + 1) % 3]
    src = np.arange(nv)
    dst = np.arange(nv)
    dst[verts_used] = nxt
    edge = v[..., _index(dst, v.device), :] - v[..., _index(src, v.device), :]
    edge = edge - (edge * n).sum(-1, keepdim=True) * n
    edge_ok = edge.norm(dim=-1, keepdim=True) > 1e-12 * (1 + v.abs().amax())
    fallback = torch.where(edge_ok, F.normalize(edge, dim=-1, eps=1e-20), _any_perpendicular(n))
    t = torch.where(ok, F.normalize(t, dim=-1, eps=1e-20), fallback)
    bt = torch.cross(n, t, dim=-1)
    frames = torch.stack([t, bt, n], dim=-2)
    return frames.numpy() if is_np else frames


def _common(offsets, vertices):
    """Offsets and vertices as tensors of one floating dtype on the vertices' device."""
    v = _as_vertices(vertices)
    o = _as_vertices(offsets, "offsets")
    dtype = torch.promote_types(v.dtype, o.dtype)
    return o.to(dtype=dtype, device=v.device), v.to(dtype)


def encode_displacement(offsets, vertices, faces, uv, uv_faces, raster: UVRaster, pad: int = 4):
    """Store per-vertex world offsets as a UV map in local (t, b, n) coordinates.

    Args:
        offsets: (V, 3) or (B, V, 3) world-space offsets, metres.
        vertices: (V, 3) or (B, V, 3) the surface the offsets are relative to, metres.
        faces: (F, 3); uv: (U, 2); uv_faces: (F, 3).
        raster: :func:`rasterize_uv` of (uv, uv_faces) at the map resolution.
        pad: gutter texels filled with the nearest island value, so bilinear decoding at island
            borders reads no empty texels (0 to disable).

    Returns:
        (H, W, 3) or (B, H, W, 3) local offsets, metres; zero in the gutter beyond ``pad``.
        Numpy when ``offsets`` is numpy.
    """
    is_np = not isinstance(offsets, torch.Tensor)
    raster = check_raster(raster)
    o, v = _common(offsets, vertices)
    if o.shape[-2] != v.shape[-2]:
        raise ValueError(f"offsets {tuple(o.shape)} and vertices {tuple(v.shape)} differ in V")
    if raster.face_index.max(initial=-1) >= check_faces(faces, v.shape[-2]).shape[0]:
        raise ValueError("raster refers to faces beyond faces; was it built from this mesh?")
    frames = tangent_frames(v, faces, uv, uv_faces)
    local = torch.einsum("...vij,...vj->...vi", frames, o)
    disp = interpolate_vertex_values(raster, faces, local)  # (..., H, W, 3)
    if pad:
        disp = dilate_map(disp.movedim(-1, -3), raster.mask, pad).movedim(-3, -1)
    return disp.detach().numpy() if is_np else disp


def decode_displacement(disp_map, vertices, faces, uv, uv_faces, mode: str = "bilinear"):
    """Read a displacement map back as world offsets on (possibly other) vertices.

    Samples the map at every uv copy of each vertex, averages the copies, then rotates the local
    offsets to world space with the frames of ``vertices``.

    Args:
        disp_map: (H, W, 3) or (B, H, W, 3) from :func:`encode_displacement`.
        vertices: (V, 3) or (B, V, 3) the target surface, metres.
        faces: (F, 3); uv: (U, 2); uv_faces: (F, 3); mode: "bilinear" or "nearest".

    Returns:
        (V, 3) or (B, V, 3) world offsets, metres; numpy when ``disp_map`` is numpy.
    """
    is_np = not isinstance(disp_map, torch.Tensor)
    m = disp_map if not is_np else torch.as_tensor(np.asarray(disp_map))
    if m.ndim not in (3, 4) or m.shape[-1] != 3:
        raise ValueError(f"disp_map must be (H, W, 3) or (B, H, W, 3), got {tuple(m.shape)}")
    v = _as_vertices(vertices)
    m = m.to(dtype=torch.promote_types(m.dtype, v.dtype), device=v.device)
    v = v.to(m.dtype)
    local = sample_at_vertices(m.movedim(-1, -3), uv, uv_faces, faces, v.shape[-2], mode)
    frames = tangent_frames(v, faces, uv, uv_faces)
    world = torch.einsum("...vji,...vj->...vi", frames, local)
    return world.detach().numpy() if is_np else world


class DisplacementCodec:
    """Encode/decode displacement maps for one mesh topology and UV layout at one resolution.

    Args:
        faces: (F, 3); uv: (U, 2); uv_faces: (F, 3); resolution: int or (H, W);
        pad: gutter fill in texels, see :func:`encode_displacement`.
    """

    def __init__(self, faces, uv, uv_faces, resolution, pad: int = 4):
        self.uv = check_uv(uv)
        self.uv_faces = check_faces(uv_faces, self.uv.shape[0], "uv_faces")
        self.faces = check_faces(faces, None)
        if self.faces.shape != self.uv_faces.shape:
            raise ValueError(f"faces {self.faces.shape} and uv_faces {self.uv_faces.shape} differ")
        self.resolution = as_resolution(resolution)
        self.pad = int(pad)
        self.raster = rasterize_uv(self.uv, self.uv_faces, self.resolution)

    def encode(self, offsets, vertices):
        """(V, 3) / (B, V, 3) world offsets on ``vertices`` -> (H, W, 3) / (B, H, W, 3) map."""
        return encode_displacement(
            offsets, vertices, self.faces, self.uv, self.uv_faces, self.raster, self.pad
        )

    def decode(self, disp_map, vertices, mode: str = "bilinear"):
        """(H, W, 3) / (B, H, W, 3) map -> (V, 3) / (B, V, 3) world offsets on ``vertices``."""
        return decode_displacement(disp_map, vertices, self.faces, self.uv, self.uv_faces, mode)
