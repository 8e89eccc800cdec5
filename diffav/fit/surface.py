"""The scan as a fitting target, and the surface energies between it and a mesh.

Both directions are point-to-plane under Geman-McClure: scan points to their nearest mesh
vertex (plane of the mesh's normal), mesh vertices to their nearest scan point (plane of the
scan's normal, where the two normals agree). Metres throughout. The robust loss saturates at 1
(:func:`~diffav.fit.robust.gmof` with ``scale = 1``): a pair beyond the search bound costs that.
"""

from __future__ import annotations

import numpy as np
import torch

from diffav.fit.robust import gmof

# Share of the tangential residual in the surface terms. Scan-to-mesh pairs a scan point with
# its nearest mesh *vertex*, so a tangential pull would drag vertices towards even spacing
# (Anny's are denser on the face and hands) and bias pose and shape.
S2M_TANGENTIAL = 0.0
M2S_TANGENTIAL = 0.1


class SurfaceTarget:
    """The scan as a fitting target: points with normals, a KD-tree, and random samples.

    Args:
        vertices: (V, 3), faces: (F, 3) the scan, metres.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, seed: int = 0):
        from scipy.spatial import cKDTree

        from diffav.uv import vertex_normals

        v = np.asarray(vertices, np.float64)
        f = np.asarray(faces, np.int64)
        fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        area = np.linalg.norm(fn, axis=1) / 2
        centroids = v[f].mean(1)
        n = vertex_normals(v, f)
        fnu = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
        # Outward normals: flip a scan whose winding points inwards.
        c = v.mean(0)
        if np.mean(np.sum(fnu * (centroids - c), 1) * area) < 0:
            n, fnu = -n, -fnu
        # Targets: vertices and face centroids (denser than the vertices alone).
        self.points = np.concatenate([v, centroids]).astype(np.float32)
        self.normals = np.concatenate([n, fnu]).astype(np.float32)
        self.tree = cKDTree(self.points)
        self.area = area
        self.faces = f
        self.vertices = v
        self.rng = np.random.default_rng(seed)
        self.t_points = torch.from_numpy(self.points)
        self.t_normals = torch.from_numpy(self.normals)

    def sample(self, n: int) -> np.ndarray:
        """(n, 3) points uniformly on the surface (by area)."""
        f = self.rng.choice(len(self.faces), n, p=self.area / self.area.sum())
        r1, r2 = self.rng.random(n), self.rng.random(n)
        s = np.sqrt(r1)
        w = np.stack([1 - s, s * (1 - r2), s * r2], 1)
        return (self.vertices[self.faces[f]] * w[..., None]).sum(1).astype(np.float32)


def surface_energy(verts: torch.Tensor, normals: torch.Tensor, target: SurfaceTarget, samples: np.ndarray, sigma: float,
                   vertex_mask: torch.Tensor | None = None, inside_weight: float = 1.0) -> tuple[torch.Tensor, dict]:
    """Both-ways surface energy between a mesh's vertices and the scan.

    Args:
        verts: (V, 3) mesh vertices (with gradients). normals: (V, 3) their unit normals.
        samples: (S, 3) scan points for the scan-to-mesh direction.
        vertex_mask: (V,) bool, vertices that take part in the mesh-to-scan direction.
        inside_weight: weight of residuals that put the mesh inside the scan (clothing over a
            naked body: the body may lie under the scan's surface, not over it); 1 is symmetric.

    Returns:
        energy, and {"scan_to_mesh", "mesh_to_scan"} mean distances in metres (diagnostics).
    """
    from scipy.spatial import cKDTree

    vd = verts.detach().numpy()
    s2 = sigma**2
    # Scan -> mesh: nearest mesh vertex, point-to-plane with a little point-to-point (so
    # points cannot slide freely along the surface).
    # Pairs farther apart than this carry no weight under GM; bounding the search keeps far
    # queries (a poor start) cheap.
    bound = max(8 * sigma, 0.05)
    d1, idx = cKDTree(vd).query(samples, distance_upper_bound=bound)
    near1 = torch.from_numpy(np.isfinite(d1))
    idx = np.minimum(idx, len(vd) - 1)
    idx_t = torch.from_numpy(idx)
    p = torch.from_numpy(samples)
    r = p - verts[idx_t]
    n = normals[idx_t].detach()
    along = (r * n).sum(-1)
    e_s2m = along**2 + S2M_TANGENTIAL * ((r**2).sum(-1) - along**2)
    # Scan point outside the mesh (along > 0): the mesh is inside the scan there.
    w_s2m = torch.where(along > 0, inside_weight, 1.0)
    # A pair beyond the bound costs what GM saturates to (1).
    s2m = torch.where(near1, gmof(e_s2m, s2, 1.0) * w_s2m, torch.ones_like(e_s2m)).mean()
    # Mesh -> scan: nearest scan point; only where the normals agree (no body vertex is pulled
    # onto a surface it does not face: mouth interior, hands against hips).
    d, j = target.tree.query(vd, distance_upper_bound=bound)
    near2 = torch.from_numpy(np.isfinite(d))
    j_t = torch.from_numpy(np.minimum(j, len(target.points) - 1))
    q = target.t_points[j_t]
    m = target.t_normals[j_t]
    r2 = verts - q
    along2 = (r2 * m).sum(-1)
    e_m2s = along2**2 + M2S_TANGENTIAL * ((r2**2).sum(-1) - along2**2)
    agree = ((normals.detach() * m).sum(-1) > 0.3) & near2
    if vertex_mask is not None:
        agree = agree & vertex_mask
    w = agree.float() * torch.where(along2 < 0, inside_weight, 1.0)
    m2s = (gmof(e_m2s, s2, 1.0) * w).sum() / w.sum().clamp_min(1.0)
    with torch.no_grad():
        stats = {"scan_to_mesh": float(e_s2m.clamp_min(0).sqrt()[near1].mean()) if bool(near1.any()) else float("nan"),
                 "mesh_to_scan": float(e_m2s.clamp_min(0).sqrt()[agree].mean()) if bool(agree.any()) else float("nan")}
    return s2m + m2s, stats
