"""Baking a registered scan into the body's UV space: its colour, its displacement, and the
scan's own texture coordinates in the body's layout.

- **Texture**: each texel's point on the registration surface (free vertices A, interpolated by
  the UV raster) takes the colour of the nearest scan surface point whose normal agrees; texels
  with no scan point within :data:`MAX_BAKE_DISTANCE` (holes, the mouth) are filled from the
  nearest baked texel of the layout, and a gutter is dilated around the islands.
- **Displacement**: the rest-pose offsets D (``A = M(pose, shape, D)``) in the tangent frame of
  the rest body, through :class:`~diffav.uv.DisplacementCodec`.
- **Scan UVs**: each scan vertex takes the UV of its closest registration point; a scan face
  whose corners land on different UV islands (it straddles a seam) takes UVs extrapolated from
  the one body face under its centre instead, so no face spans the layout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffav.registration.closest import MeshQuery

# Texels whose registration point is farther than this from the scan are not baked (metres).
MAX_BAKE_DISTANCE = 0.03
GUTTER = 16


@dataclass
class BakedTexture:
    """A texture baked from the scan.

    Attributes:
        texture: (H, W, 3) float32 linear RGB (gutter dilated).
        baked: (H, W) bool texels that took a scan colour (the rest were filled).
        layout: (H, W) bool texels of the body's UV layout.
        distance: (H, W) float32 distance of each layout texel to the scan, metres.
    """

    texture: np.ndarray
    baked: np.ndarray
    layout: np.ndarray
    distance: np.ndarray

    @property
    def filled_fraction(self) -> float:
        return float(1.0 - self.baked[self.layout].mean()) if self.layout.any() else 0.0


def texel_surface(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, uv_faces: np.ndarray, resolution: int):
    """Points and normals of the surface under each layout texel.

    Returns:
        raster, points (T, 3), normals (T, 3) for the T covered texels (row-major order).
    """
    from diffav.uv import rasterize_uv, vertex_normals

    raster = rasterize_uv(uv, uv_faces, resolution)
    f = raster.face_index[raster.mask]
    w = raster.barycentric[raster.mask].astype(np.float64)
    tri = faces[f]
    pts = (vertices[tri] * w[..., None]).sum(1)
    vn = vertex_normals(np.asarray(vertices, np.float64), faces)
    nrm = (vn[tri] * w[..., None]).sum(1)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    return raster, pts, nrm


def bake_texture(scan, query: MeshQuery, vertices, faces, uv, uv_faces, resolution: int) -> BakedTexture:
    """Bake the scan's colour into the body's UV layout (see the module docstring).

    Args:
        scan: the :class:`~diffav.registration.scan.InputScan` (with colour).
        query: closest-point queries on the scan.
        vertices: (V, 3) the registration surface A; faces, uv, uv_faces: the body's.
    """
    from diffav.uv import dilate_map

    raster, pts, nrm = texel_surface(vertices, faces, uv, uv_faces, resolution)
    hit = query.query(pts, nrm, min_dot=0.2)
    ok = hit.distance < MAX_BAKE_DISTANCE
    cols = scan.face_colors_at(hit.face, hit.barycentric)
    h, w = raster.resolution
    tex = np.zeros((h, w, 3), np.float32)
    baked = np.zeros((h, w), bool)
    dist = np.zeros((h, w), np.float32)
    ii, jj = np.nonzero(raster.mask)
    tex[ii[ok], jj[ok]] = cols[ok]
    baked[ii[ok], jj[ok]] = True
    dist[ii, jj] = hit.distance
    if baked.any():
        # Holes inside the layout: the nearest baked texel; then the gutter around the islands.
        filled = dilate_map(tex, baked, None)
        tex = np.where(raster.mask[..., None], filled, 0.0).astype(np.float32)
        tex = dilate_map(tex, raster.mask, GUTTER).astype(np.float32)
    return BakedTexture(tex, baked, np.array(raster.mask), dist)


def downsize(texture: np.ndarray, size: int) -> np.ndarray:
    """Area-resize an (H, W, C) map to ``size``² (as the synthetic subjects' gt_texture)."""
    import cv2

    if texture.shape[0] == size and texture.shape[1] == size:
        return texture.copy()
    return cv2.resize(texture, (size, size), interpolation=cv2.INTER_AREA)


def uv_islands(uv_faces: np.ndarray, num_uv: int) -> np.ndarray:
    """(F,) island id of each face: connected components of faces sharing uv vertices."""
    import scipy.sparse as sps
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(uv_faces, np.int64)
    rows = np.repeat(np.arange(len(f)), 3)
    inc = sps.coo_matrix((np.ones(rows.size), (rows, f.ravel())), shape=(len(f), num_uv)).tocsr()
    _, lab = connected_components(inc @ inc.T, directed=False)
    return lab


def scan_uvs(scan_vertices: np.ndarray, scan_faces: np.ndarray, reg_vertices, faces, uv, uv_faces):
    """Texture coordinates of the scan in the body's UV layout (see the module docstring).

    Returns:
        uv (T, 2) and uv_faces (F_scan, 3) for an OBJ (``f v/vt``).
    """
    q = MeshQuery(reg_vertices, faces, k=8)
    sv = np.asarray(scan_vertices, np.float64)
    sf = np.asarray(scan_faces, np.int64)
    hit = q.query(sv)
    uvf_tri = np.asarray(uv, np.float64)[np.asarray(uv_faces)[hit.face]]  # (V, 3, 2)
    vert_uv = (uvf_tri * hit.barycentric[..., None]).sum(1)
    island = uv_islands(uv_faces, len(uv))
    vi = island[hit.face]
    straddle = ~((vi[sf[:, 0]] == vi[sf[:, 1]]) & (vi[sf[:, 1]] == vi[sf[:, 2]]))
    out_uv = [vert_uv]
    out_f = sf.copy()
    idx = np.flatnonzero(straddle)
    if idx.size:
        centre = sv[sf[idx]].mean(1)
        c = q.query(centre)
        tri = np.asarray(reg_vertices, np.float64)[np.asarray(faces)[c.face]]  # (n, 3, 3)
        corners = sv[sf[idx]]  # (n, 3 corners, 3)
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        # Barycentrics of each corner's projection on the face's plane (may be outside [0, 1]).
        g = np.stack([e1, e2], 1)  # (n, 2, 3)
        gram = g @ g.transpose(0, 2, 1)  # (n, 2, 2)
        rhs = (corners - tri[:, None, 0]) @ g.transpose(0, 2, 1)  # (n, 3, 2)
        st = np.linalg.solve(gram[:, None].repeat(3, 1) + 1e-18 * np.eye(2), rhs[..., None])[..., 0]
        w = np.concatenate([1 - st.sum(-1, keepdims=True), st], -1)  # (n, 3, 3)
        fuv = np.asarray(uv, np.float64)[np.asarray(uv_faces)[c.face]]  # (n, 3, 2)
        new = np.einsum("nck,nkd->ncd", w, fuv).reshape(-1, 2)
        out_f[idx] = len(vert_uv) + np.arange(3 * idx.size).reshape(-1, 3)
        out_uv.append(new)
    return np.clip(np.concatenate(out_uv), 0.0, 1.0), out_f


def displacement_map(body, shape, offsets: np.ndarray, resolution: int) -> np.ndarray:
    """(R, R, 3) float32 rest offsets in the local (t, b, n) frame of the rest body without
    offsets (as ``gt_displacement.exr`` of the synthetic subjects)."""
    import torch

    from diffav.uv import DisplacementCodec

    with torch.no_grad():
        rest = body(shape=torch.as_tensor(shape, dtype=body.dtype).reshape(1, -1)).rest_vertices[0].double().cpu().numpy()
    codec = DisplacementCodec(body.faces.cpu().numpy(), body.uv.cpu().numpy(), body.uv_faces.cpu().numpy(), resolution)
    return codec.encode(np.asarray(offsets, np.float64), rest).astype(np.float32)
