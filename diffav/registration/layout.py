"""Maps moved between the UV layouts of two meshes that lie on one surface: the avatar's texture
and segmentation baked into another mesh's layout (an SMPL template a licence holder owns, the
DensePose atlas, a re-UV'd copy of Anny), by closest-surface correspondence.

Each texel of the target layout is a point on the target mesh (its UV triangle and
barycentrics, :func:`~diffav.registration.bake.texel_surface`); its closest point on the source
mesh whose normal agrees (:class:`~diffav.registration.closest.MeshQuery`) gives the source's
texture coordinates there, where the source maps are read (bilinear colour, nearest label).
A target texel whose surface point has no source point within ``max_distance`` is *not covered*:
it stays empty (black, label 0) and is counted, never filled in from elsewhere; only the gutter
around the covered texels is dilated, so that bilinear lookups at island borders read colour.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffav.errors import InputError

# A target texel farther than this from the source surface is not covered (metres): a few
# times the clothing offsets' scale, well under a limb's radius.
MAX_DISTANCE = 0.01
# The target must lie on the source: at a median texel distance above this it does not (metres).
MAX_MEDIAN_DISTANCE = 0.005
GUTTER = 4


@dataclass
class LayoutMaps:
    """Maps in the target's UV layout.

    Attributes:
        texture: (T, T, 3) float32 in [0, 1], the source texture's colour space (sRGB for an
            avatar), empty texels 0.
        labels: (T, T) int32 source labels (nearest), 0 where not covered; None without labels.
        layout: (T, T) bool texels of the target's UV layout.
        covered: (T, T) bool layout texels that found the source surface.
        distance: (T, T) float32 each layout texel's distance to the source surface, metres.
    """

    texture: np.ndarray
    labels: np.ndarray | None
    layout: np.ndarray
    covered: np.ndarray
    distance: np.ndarray

    @property
    def coverage(self) -> float:
        """Fraction of the target's layout texels that the source covers."""
        return float(self.covered[self.layout].mean()) if self.layout.any() else 0.0

    def summary(self) -> dict:
        d = self.distance[self.layout]
        return {"layout_texels": int(self.layout.sum()), "covered_texels": int(self.covered.sum()),
                "uncovered_texels": int((self.layout & ~self.covered).sum()), "coverage": round(self.coverage, 5),
                "distance_m": {"median": float(np.median(d)) if d.size else None, "p99": float(np.percentile(d, 99)) if d.size else None}}


def transfer_maps(src_vertices, src_faces, src_uv, src_uv_faces, texture: np.ndarray, labels: np.ndarray | None,
                  dst_vertices, dst_faces, dst_uv, dst_uv_faces, size: int, max_distance: float = MAX_DISTANCE,
                  what: str = "target mesh") -> LayoutMaps:
    """Bake ``texture`` (and ``labels``) from the source's UV layout into the target's.

    Args:
        src_vertices: (V, 3) the source surface, metres; src_faces (F, 3); src_uv (U, 2) v up;
            src_uv_faces (F, 3).
        texture: (H, W, 3) float in [0, 1] in the source layout (row 0 at v = 1).
        labels: (R, R) int labels in the source layout, or None.
        dst_vertices, dst_faces, dst_uv, dst_uv_faces: the target mesh and its layout, alike.
        size: side T of the target maps, texels.
        what: how errors name the target.

    Raises:
        InputError: a target that does not lie on the source (median texel distance above
            :data:`MAX_MEDIAN_DISTANCE`: the message gives it), or whose layout covers no texel.
    """
    from diffav.registration.bake import texel_surface
    from diffav.registration.closest import MeshQuery
    from diffav.uv import dilate_map, sample_uv_map

    dst_v = np.asarray(dst_vertices, np.float64)
    raster, pts, nrm = texel_surface(dst_v, np.asarray(dst_faces, np.int64), np.asarray(dst_uv, np.float64),
                                     np.asarray(dst_uv_faces, np.int64), size)
    if not len(pts):
        raise InputError(f"{what}: its UV layout covers no texel at {size}x{size}")
    hit = MeshQuery(src_vertices, src_faces).query(pts, nrm, min_dot=0.2)
    median = float(np.median(hit.distance))
    if median > MAX_MEDIAN_DISTANCE:
        raise InputError(f"{what}: does not lie on the avatar's surface (median distance {100 * median:.1f} cm, "
                         f"at most {100 * MAX_MEDIAN_DISTANCE:.1f} cm)")
    ok = hit.distance < max_distance
    tri_uv = np.asarray(src_uv, np.float64)[np.asarray(src_uv_faces, np.int64)[hit.face]]  # (N, 3, 2)
    uv = (tri_uv * hit.barycentric[..., None]).sum(1)
    h, w = raster.resolution
    ii, jj = np.nonzero(raster.mask)
    tex = np.zeros((h, w, 3), np.float32)
    tex[ii[ok], jj[ok]] = np.asarray(sample_uv_map(np.asarray(texture, np.float32), uv[ok]), np.float32)
    covered = np.zeros((h, w), bool)
    covered[ii[ok], jj[ok]] = True
    dist = np.zeros((h, w), np.float32)
    dist[ii, jj] = hit.distance
    lab = None
    if labels is not None:
        # Label 0 (off the source's layout) pushed back by the nearest label first, as the
        # texture's gutter is: a lookup at an island's border would read background otherwise.
        src_lab = np.asarray(labels, np.float32)
        src_lab = np.asarray(dilate_map(src_lab, src_lab > 0, GUTTER), np.float32)
        lab = np.zeros((h, w), np.int32)
        lab[ii[ok], jj[ok]] = np.asarray(sample_uv_map(src_lab, uv[ok], mode="nearest")).round().astype(np.int32)
    if covered.any():
        # The gutter only (texels off the layout): uncovered layout texels stay empty.
        grown = np.asarray(dilate_map(tex, covered, GUTTER), np.float32)
        tex = np.where(raster.mask[..., None], tex, grown).astype(np.float32)
    return LayoutMaps(np.clip(tex, 0.0, 1.0), lab, np.array(raster.mask), covered, dist)


def mesh_with_uv(path, what: str = "--layout mesh"):
    """(vertices (V, 3) float64, faces (F, 3), uv (V, 2), uv_faces (F, 3)) of a mesh file with
    texture coordinates (OBJ, GLB, ...), in its own units and axes (metres, Y up expected).

    Raises:
        InputError: missing or unreadable file, no faces, or no texture coordinates.
    """
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {what} not found")
    try:
        import trimesh

        loaded = trimesh.load(path, process=False, maintain_order=True)
    except Exception as exc:  # noqa: BLE001 -- trimesh raises many kinds for a bad file (as diffav.io.mesh)
        raise InputError(f"{path}: not a readable mesh ({type(exc).__name__}: {exc})") from None
    geoms = list(loaded.geometry.values()) if hasattr(loaded, "geometry") else [loaded]
    geoms = [g for g in geoms if hasattr(g, "faces") and len(g.faces)]
    if len(geoms) != 1:
        raise InputError(f"{path}: {what} must hold one triangle mesh, found {len(geoms)}")
    g = geoms[0]
    uv = getattr(g.visual, "uv", None)
    if uv is None or len(uv) != len(g.vertices):
        raise InputError(f"{path}: {what} has no texture coordinates (a UV layout is what it is for)")
    faces = np.asarray(g.faces, np.int64)
    return np.asarray(g.vertices, np.float64), faces, np.asarray(uv, np.float64), faces
