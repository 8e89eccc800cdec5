"""How good a registration is: scan-to-registration distances, silhouette agreement, and, for
generated scans with their ground truth, vertex-to-vertex error (texture PSNR:
:mod:`diffav.core.metrics`; segmentation mIoU: :mod:`diffav.registration.segment`). Distances are reported in millimetres."""

from __future__ import annotations

import numpy as np

from diffav.registration.closest import MeshQuery


def surface_samples(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points uniform by area on a triangle mesh (deterministic in ``seed``)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(f), n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    return (v[f[pick]] * w[..., None]).sum(1)


def scan_to_registration(scan_vertices, scan_faces, reg_vertices, reg_faces, n: int = 50000, seed: int = 0) -> dict:
    """Distances from points on the scan to the registration surface, and back, in mm.

    Returns:
        {"mean_mm", "p95_mm", "max_mm", "reg_to_scan_mean_mm", "reg_to_scan_p95_mm", "per_vertex"
        ((V_scan,) metres, not JSON)}.
    """
    q = MeshQuery(reg_vertices, reg_faces, k=8)
    d = q.query(surface_samples(scan_vertices, scan_faces, n, seed)).distance * 1000
    back = MeshQuery(scan_vertices, scan_faces, k=8).query(surface_samples(reg_vertices, reg_faces, n, seed + 1)).distance * 1000
    per_vertex = q.query(np.asarray(scan_vertices, np.float64)).distance
    return {
        "mean_mm": round(float(d.mean()), 3),
        "p95_mm": round(float(np.percentile(d, 95)), 3),
        "max_mm": round(float(d.max()), 3),
        "reg_to_scan_mean_mm": round(float(back.mean()), 3),
        "reg_to_scan_p95_mm": round(float(np.percentile(back, 95)), 3),
        "per_vertex": per_vertex,
    }


def vertex_to_vertex(a: np.ndarray, b: np.ndarray) -> dict:
    """Mean, median and p95 of |a_i - b_i| over corresponding vertices, mm."""
    e = np.linalg.norm(np.asarray(a, np.float64) - np.asarray(b, np.float64), axis=1) * 1000
    return {"mean_mm": round(float(e.mean()), 3), "median_mm": round(float(np.median(e)), 3), "p95_mm": round(float(np.percentile(e, 95)), 3)}


def silhouette_iou(pred: np.ndarray, target: np.ndarray) -> float:
    """IoU of two soft masks in [0, 1] (thresholded at 0.5)."""
    a, b = np.asarray(pred) > 0.5, np.asarray(target) > 0.5
    u = (a | b).sum()
    return float((a & b).sum() / u) if u else 1.0
