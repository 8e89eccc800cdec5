"""Rasterise a mesh's UV layout: which triangle each texel centre falls in, and where.

Texel (row i, col j) of an H x W map has its centre at u = (j + 0.5) / W, v = 1 - (i + 0.5) / H:
row 0 is v = 1 (OBJ/OpenGL convention). Everything here is numpy; torch inputs are accepted and
converted (rasters carry no gradient).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

# Candidate texels tested per chunk; bounds peak memory (~10 float64 arrays of this length).
_CHUNK = 1 << 20
# Barycentric slack so a texel centre lying exactly on a shared edge is never dropped by both
# triangles through rounding.
_EPS = 1e-7
_CACHE_SIZE = 8
_cache: OrderedDict = OrderedDict()


@dataclass
class UVRaster:
    """Per-texel triangle lookup of a UV layout.

    Attributes:
        face_index: (H, W) int64 face id per texel, -1 where no triangle covers the texel centre.
        barycentric: (H, W, 3) float32 weights of the face's three corners, in [0, 1], summing
            to 1 (zeros outside the mask).
        mask: (H, W) bool, ``face_index >= 0``.
        resolution: (H, W).
    """

    face_index: np.ndarray
    barycentric: np.ndarray
    mask: np.ndarray
    resolution: tuple[int, int]

    @property
    def coverage(self) -> float:
        """Fraction of texels covered by a triangle."""
        return float(self.mask.mean())


# ----------------------------------------------------------------------------- input checks


def to_numpy(x) -> np.ndarray:
    """A numpy view of an array or a (detached, CPU) torch tensor."""
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def as_resolution(resolution) -> tuple[int, int]:
    """``int`` or ``(H, W)`` -> ``(H, W)`` of positive ints."""
    if isinstance(resolution, (int, np.integer)):
        res = (int(resolution), int(resolution))
    else:
        try:
            res = tuple(int(r) for r in resolution)
        except TypeError:
            raise ValueError(f"resolution must be an int or (H, W), got {resolution!r}") from None
        if len(res) != 2:
            raise ValueError(f"resolution must be an int or (H, W), got {resolution!r}")
    if min(res) <= 0:
        raise ValueError(f"resolution must be positive, got {res}")
    return res


def check_faces(faces, num: int | None, name: str = "faces") -> np.ndarray:
    """(F, 3) integer indices, each in [0, num) when num is given -> int64 numpy."""
    arr = to_numpy(faces)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (F, 3), got {tuple(arr.shape)}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name} must be integer indices, got dtype {arr.dtype}")
    arr = arr.astype(np.int64, copy=False)
    if arr.size and (arr.min() < 0 or (num is not None and arr.max() >= num)):
        raise ValueError(
            f"{name} indices must lie in [0, {num}), got range [{arr.min()}, {arr.max()}]"
        )
    return arr


def check_uv(uv) -> np.ndarray:
    """(U, 2) finite texture coordinates -> float64 numpy."""
    arr = to_numpy(uv)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"uv must have shape (U, 2), got {tuple(arr.shape)}")
    arr = arr.astype(np.float64, copy=False)
    if not np.isfinite(arr).all():
        raise ValueError("uv contains NaN or inf")
    return arr


def check_raster(raster) -> UVRaster:
    if not isinstance(raster, UVRaster):
        raise ValueError(f"expected a UVRaster, got {type(raster).__name__}")
    return raster


def texel_centers(resolution) -> np.ndarray:
    """(H, W, 2) float64 (u, v) of every texel centre; row 0 is v = 1 - 0.5 / H."""
    h, w = as_resolution(resolution)
    u = (np.arange(w) + 0.5) / w
    v = 1.0 - (np.arange(h) + 0.5) / h
    return np.stack(np.broadcast_arrays(u[None, :], v[:, None]), axis=-1)


# ------------------------------------------------------------------------------ rasterising


def _pixel_triangles(uv: np.ndarray, uv_faces: np.ndarray, h: int, w: int) -> np.ndarray:
    """(F, 3, 2) triangle corners in continuous pixel coords (x right, y down; centres at +0.5)."""
    tri = uv[uv_faces]
    return np.stack([tri[..., 0] * w, (1.0 - tri[..., 1]) * h], axis=-1)


def _affine_barycentrics(tri: np.ndarray):
    """Per face, the weights (s, t) of corners 1 and 2 as affine functions of (x, y).

    Returns (coef (6, F): s = c0 x + c1 y + c2, t = c3 x + c4 y + c5; ok (F,): False for faces of
    (near) zero UV area).
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = b - a, c - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    # p = a + s e1 + t e2  =>  s = cross(p - a, e2) / det, t = cross(e1, p - a) / det
    sa, sb = e2[:, 1] * inv, -e2[:, 0] * inv
    ta, tb = -e1[:, 1] * inv, e1[:, 0] * inv
    sc = -(sa * a[:, 0] + sb * a[:, 1])
    tc = -(ta * a[:, 0] + tb * a[:, 1])
    return np.stack([sa, sb, sc, ta, tb, tc]), ok


def _barycentrics_at(coef: np.ndarray, face: np.ndarray, x: np.ndarray, y: np.ndarray):
    """(N, 3) float64 unclamped barycentrics of points (x, y) in faces ``face``."""
    c = coef[:, face]  # (6, N), rows contiguous
    s = c[0] * x + c[1] * y + c[2]
    t = c[3] * x + c[4] * y + c[5]
    return np.stack([1.0 - s - t, s, t], axis=1)


def _clamped(bary: np.ndarray) -> np.ndarray:
    """Clamp to [0, 1] and renormalise to sum 1 (closest-ish point on the triangle)."""
    bary = np.clip(bary, 0.0, None)
    return bary / np.maximum(bary.sum(1, keepdims=True), 1e-12)


def _hash_key(uv: np.ndarray, uv_faces: np.ndarray, res: tuple[int, int]):
    hsh = hashlib.blake2b(digest_size=16)
    for arr in (uv, uv_faces):
        hsh.update(str(arr.shape).encode())
        hsh.update(np.ascontiguousarray(arr).tobytes())
    return hsh.hexdigest(), res


def rasterize_uv(uv, uv_faces, resolution, *, cache: bool = True) -> UVRaster:
    """Find the UV triangle under every texel centre, with its barycentrics.

    Args:
        uv: (U, 2) texture coordinates in [0, 1] (v up); numpy or torch.
        uv_faces: (F, 3) int indices into ``uv``.
        resolution: int or (H, W) of the map.
        cache: reuse the raster of an identical (uv, uv_faces, resolution) call. Cached
            rasters are shared, so their arrays are read-only.

    Texels whose centre lies in several triangles (shared edges, overlapping islands) get one
    of them. Zero-area UV triangles cover nothing.
    """
    h, w = as_resolution(resolution)
    uv = check_uv(uv)
    uv_faces = check_faces(uv_faces, uv.shape[0], "uv_faces")
    key = _hash_key(uv, uv_faces, (h, w)) if cache else None
    if key is not None and key in _cache:
        _cache.move_to_end(key)
        return _cache[key]

    tri = _pixel_triangles(uv, uv_faces, h, w)
    coef, ok = _affine_barycentrics(tri)
    # Candidate texels: centres (j + 0.5, i + 0.5) inside each face's bounding box.
    lo, hi = tri.min(1), tri.max(1)
    j0 = np.clip(np.ceil(lo[:, 0] - 0.5), 0, w).astype(np.int64)
    j1 = np.clip(np.floor(hi[:, 0] - 0.5), -1, w - 1).astype(np.int64)
    i0 = np.clip(np.ceil(lo[:, 1] - 0.5), 0, h).astype(np.int64)
    i1 = np.clip(np.floor(hi[:, 1] - 0.5), -1, h - 1).astype(np.int64)
    bw, bh = j1 - j0 + 1, i1 - i0 + 1
    count = np.where(ok & (bw > 0) & (bh > 0), bw * bh, 0)

    face_index = np.full(h * w, -1, dtype=np.int64)
    hits = []  # (flat texel, face, barycentrics) of every inside candidate
    faces_hit = np.flatnonzero(count)
    starts = np.cumsum(count[faces_hit]) - count[faces_hit]
    # Chunks of whole faces, each starting a new _CHUNK-sized block of candidates.
    chunk_of = starts // _CHUNK
    edges = np.concatenate([[0], np.flatnonzero(np.diff(chunk_of)) + 1, [faces_hit.size]])
    for a, b in zip(edges[:-1], edges[1:]):
        if a == b:
            continue
        fids = faces_hit[a:b]
        n = count[fids]
        fid = np.repeat(fids, n)
        k = np.arange(fid.size) - np.repeat(starts[a:b] - starts[a], n)
        jj = j0[fid] + k % bw[fid]
        ii = i0[fid] + k // bw[fid]
        bary = _barycentrics_at(coef, fid, jj + 0.5, ii + 0.5)
        inside = (bary >= -_EPS).all(1)
        flat, fid, bary = (ii * w + jj)[inside], fid[inside], bary[inside]
        face_index[flat] = fid
        hits.append((flat, fid, bary))

    # Whichever face won a texel (numpy leaves the order of duplicate writes open), take the
    # barycentrics computed for that face.
    bary_out = np.zeros((h * w, 3), dtype=np.float32)
    for flat, fid, bary in hits:
        win = face_index[flat] == fid
        bary_out[flat[win]] = _clamped(bary[win])
    raster = UVRaster(
        face_index=face_index.reshape(h, w),
        barycentric=bary_out.reshape(h, w, 3),
        mask=(face_index >= 0).reshape(h, w),
        resolution=(h, w),
    )
    if key is not None:
        for arr in (raster.face_index, raster.barycentric, raster.mask):
            arr.flags.writeable = False
        _cache[key] = raster
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return raster


def _with_barycentrics(face_index: np.ndarray, coef: np.ndarray, res) -> UVRaster:
    """Build a raster from per-texel face ids, computing clamped barycentrics of texel centres."""
    h, w = res
    mask = face_index >= 0
    ii, jj = np.nonzero(mask)
    bary = np.zeros((h, w, 3), dtype=np.float32)
    if ii.size:
        b = _barycentrics_at(coef, face_index[ii, jj], jj + 0.5, ii + 0.5)
        bary[ii, jj] = _clamped(b)
    return UVRaster(face_index=face_index, barycentric=bary, mask=mask, resolution=(h, w))


def clear_raster_cache() -> None:
    """Forget every cached raster."""
    _cache.clear()


# -------------------------------------------------------------------------------- dilation


def nearest_valid(mask: np.ndarray, pixels: int | None):
    """For each texel, the flat index of the nearest texel with ``mask`` set.

    Returns (source (H, W) int64 flat indices, fill (H, W) bool): ``fill`` marks texels outside
    the mask within ``pixels`` (Euclidean, texels) of it; None fills every texel.
    """
    import cv2

    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"mask must have shape (H, W), got {mask.shape}")
    h, w = mask.shape
    if not mask.any():
        return np.arange(h * w).reshape(h, w), np.zeros((h, w), dtype=bool)
    # OpenCV's labelled distance transform is about 20x faster than scipy's exact EDT at 1024²;
    # its 5x5 approximation of Euclidean distance is more than good enough for gutter filling.
    # Each mask texel is a zero pixel with its own label, numbered in scan order from 1.
    dist, labels = cv2.distanceTransformWithLabels(
        (~mask).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    sources = np.flatnonzero(mask)
    source = sources[labels.astype(np.int64) - 1].reshape(h, w)
    source[mask] = np.flatnonzero(mask)
    fill = ~mask if pixels is None else (~mask & (dist <= pixels + 1e-3))
    return source.astype(np.int64), fill


def dilate_raster(raster: UVRaster, uv, uv_faces, pixels: int = 4) -> UVRaster:
    """Extend a raster into the gutter around its UV islands.

    Each empty texel within ``pixels`` of the layout takes the face of its nearest covered texel
    and the (clamped) barycentrics of its own centre in that face, so interpolated attributes
    continue past island borders and bilinear lookups at a border don't read empty texels.
    In the result ``mask`` marks every texel that has a face, gutter included.

    Args:
        raster: from :func:`rasterize_uv` with the same ``uv``/``uv_faces``.
        uv: (U, 2); uv_faces: (F, 3).
        pixels: gutter width in texels (>= 0).
    """
    raster = check_raster(raster)
    if pixels < 0:
        raise ValueError(f"pixels must be >= 0, got {pixels}")
    uv = check_uv(uv)
    uv_faces = check_faces(uv_faces, uv.shape[0], "uv_faces")
    if raster.face_index.max(initial=-1) >= uv_faces.shape[0]:
        raise ValueError("raster refers to faces beyond uv_faces; was it built from this mesh?")
    h, w = raster.resolution
    src, fill = nearest_valid(raster.mask, pixels)
    face_index = np.array(raster.face_index)
    face_index[fill] = raster.face_index.ravel()[src[fill]]
    coef, _ = _affine_barycentrics(_pixel_triangles(uv, uv_faces, h, w))
    return _with_barycentrics(face_index, coef, (h, w))
