"""Closest points on a triangle mesh (numpy): candidate triangles from a KD-tree over face
centroids, then the exact closest point on each candidate (Ericson, *Real-Time Collision
Detection*, 5.1.5). Used for texture baking, re-parameterising the scan and the metrics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_CHUNK = 1 << 16


@dataclass
class ClosestPoints:
    """Closest surface points of N query points.

    Attributes:
        face: (N,) int64 face of the closest point.
        barycentric: (N, 3) float64 its barycentrics in that face.
        point: (N, 3) the closest points, metres.
        distance: (N,) distances, metres.
    """

    face: np.ndarray
    barycentric: np.ndarray
    point: np.ndarray
    distance: np.ndarray


def closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(N, 3) barycentrics of the closest point on triangle (a, b, c) to p; all (N, 3)."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = (ab * ap).sum(1)
    d2 = (ac * ap).sum(1)
    bp = p - b
    d3 = (ab * bp).sum(1)
    d4 = (ac * bp).sum(1)
    cp = p - c
    d5 = (ab * cp).sum(1)
    d6 = (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    n = len(p)
    out = np.zeros((n, 3))
    done = np.zeros(n, bool)

    def put(mask, w):
        nonlocal done
        m = mask & ~done
        out[m] = w[m]
        done |= m

    one = np.ones(n)
    zero = np.zeros(n)
    put((d1 <= 0) & (d2 <= 0), np.stack([one, zero, zero], 1))  # vertex a
    put((d3 >= 0) & (d4 <= d3), np.stack([zero, one, zero], 1))  # vertex b
    put((d6 >= 0) & (d5 <= d6), np.stack([zero, zero, one], 1))  # vertex c
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - v, v, zero], 1))  # edge ab
        w = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - w, zero, w], 1))  # edge ac
        den = (d4 - d3) + (d5 - d6)
        w = np.where(den != 0, (d4 - d3) / den, 0.0)
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), np.stack([zero, 1 - w, w], 1))  # edge bc
        denom = va + vb + vc
        denom = np.where(np.abs(denom) > 1e-30, denom, 1.0)
        v = vb / denom
        w = vc / denom
    put(np.ones(n, bool), np.stack([1 - v - w, v, w], 1))  # inside
    return out


class MeshQuery:
    """Closest-point queries against one triangle mesh.

    Args:
        vertices: (V, 3); faces: (F, 3).
        k: candidate faces per query (nearest centroids).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, k: int = 8):
        from scipy.spatial import cKDTree

        self.vertices = np.asarray(vertices, np.float64)
        self.faces = np.asarray(faces, np.int64)
        tri = self.vertices[self.faces]
        self.centroids = tri.mean(1)
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.face_normals = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
        self.tree = cKDTree(self.centroids)
        self.k = min(int(k), len(self.faces))

    def query(self, points: np.ndarray, normals: np.ndarray | None = None, min_dot: float = 0.0) -> ClosestPoints:
        """Closest points of (N, 3) ``points``; with ``normals`` (N, 3), faces whose normal
        disagrees (dot < ``min_dot``) are passed over unless no candidate agrees."""
        points = np.asarray(points, np.float64)
        n = len(points)
        face = np.zeros(n, np.int64)
        bary = np.zeros((n, 3))
        point = np.zeros((n, 3))
        dist = np.zeros(n)
        for s in range(0, n, _CHUNK):
            p = points[s : s + _CHUNK]
            m = len(p)
            _, cand = self.tree.query(p, k=self.k)
            cand = cand.reshape(m, self.k)
            fl = cand.ravel()
            tri = self.vertices[self.faces[fl]]
            pp = np.repeat(p, self.k, axis=0)
            w = closest_on_triangles(pp, tri[:, 0], tri[:, 1], tri[:, 2])
            q = (tri * w[..., None]).sum(1)
            d = np.linalg.norm(q - pp, axis=1).reshape(m, self.k)
            if normals is not None:
                nn = np.repeat(np.asarray(normals[s : s + _CHUNK], np.float64), self.k, axis=0)
                bad = ((self.face_normals[fl] * nn).sum(1) < min_dot).reshape(m, self.k)
                # Disagreeing faces count as far, unless all of a point's candidates disagree.
                d_rank = np.where(bad & ~bad.all(1, keepdims=True), d + 1e3, d)
            else:
                d_rank = d
            best = d_rank.argmin(1)
            rows = np.arange(m)
            sel = rows * self.k + best
            face[s : s + m] = fl[sel]
            bary[s : s + m] = w[sel]
            point[s : s + m] = q[sel]
            dist[s : s + m] = d[rows, best]
        return ClosestPoints(face, bary, point, dist)
