"""Segmentation in UV from labelled views of the scan, stitched by a graph cut.

The scan is rendered from 20 views (two rings, :func:`~diffav.registration.views.seg_cameras`).
Each view carries a label image, from one of four sources:

- ``parser`` (the default): the shipped garment parser (:mod:`diffav.nn.parser`) on each
  view's colour render, so the labels need nothing but the scan itself;
- ``scan_labels``: per-face garment labels given with the scan (``--scan-labels FILE``, such as
  a generated scan's ``scan_face_labels.npy``, which is its ground truth: read only when asked);
- ``user``: label images drawn by a person for the views (``--views-labels DIR``: one PNG of
  label ids per view, ``seg_NNN.png``, the size of the views ``diffav register`` writes to
  ``OUT/views/seg/``);
- ``colour-clusters``: a fallback for a coloured scan when no parser weights are found: k-means
  on the scan's colours, so the "labels" are colour clusters, not garments.

Each texel of the registration's UV layout is projected into every view; where it is visible
(depth test against the scan's depth, facing the camera) it takes a vote for the label under it,
weighted by how squarely the view sees it. The votes make the unary costs of a multi-label
Potts energy on the UV grid, minimised by alpha-expansion (PyMaxflow). Texels no view sees
take their labels from their neighbours through the pairwise term.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from diffav.errors import InputError, require
from diffav.io.images import linear_to_srgb, read_label_map

SOURCES = ("parser", "scan_labels", "user", "colour-clusters")
# Depth agreement for a texel to count as seen (metres), and the Potts weight relative to the
# unary's -log(vote share).
DEPTH_TOLERANCE = 0.015
POTTS_WEIGHT = 2.0
CLUSTERS = 6


@dataclass
class UVSegmentation:
    """A stitched segmentation.

    Attributes:
        labels: (H, W) uint8 label map, 0 outside the layout.
        seen: (H, W) bool layout texels some view saw.
        votes: (H, W, L) float32 the accumulated votes.
        source: one of :data:`SOURCES`.
        label_names: names of labels 0..L-1.
    """

    labels: np.ndarray
    seen: np.ndarray
    votes: np.ndarray
    source: str
    label_names: list[str]


def face_label_images(views, face_labels: np.ndarray) -> list[np.ndarray]:
    """(H, W) int label images from per-face labels and each view's face pass."""
    fl = np.asarray(face_labels, np.int64)
    return [np.where(v.mask, fl[np.maximum(v.face, 0)], 0) for v in views]


def parser_label_images(views, parser) -> list[np.ndarray]:
    """(H, W) int garment label images of the views' colour renders by a
    :class:`~diffav.nn.parser.GarmentParser` (0 off the scan)."""
    # The parser was trained on sRGB renders (the dataset's rgb.png); the views are linear.
    return [parser.parse(linear_to_srgb(v.rgb), v.mask).astype(np.int64) for v in views]


def read_label_images(folder: str | Path, views) -> list[np.ndarray]:
    """User label images ``seg_NNN.png`` for each view (integer ids; 0 = unlabelled)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: --views-labels must be a folder of seg_NNN.png label images")
    out = []
    for i, v in enumerate(views):
        p = folder / f"seg_{i:03d}.png"
        if not p.is_file():
            raise InputError(f"{p}: label image missing (one per view, seg_000.png .. seg_{len(views) - 1:03d}.png)")
        lab = read_label_map(p)
        if lab.shape != v.mask.shape:
            raise InputError(f"{p}: label image is {lab.shape[1]}x{lab.shape[0]}, the view is {v.mask.shape[1]}x{v.mask.shape[0]}")
        out.append(np.where(v.mask, lab, 0).astype(np.int64))
    return out


def colour_cluster_labels(scan, k: int = CLUSTERS, seed: int = 0) -> np.ndarray:
    """(F,) per-face colour-cluster ids 1..k (k-means in CIELAB of the face colours,
    :mod:`diffav.core.colour`)."""
    import cv2

    from diffav.core.colour import srgb_to_lab_np

    f = np.arange(len(scan.faces))
    cols = scan.face_colors_at(f, np.full((len(f), 3), 1 / 3))
    lab = srgb_to_lab_np(linear_to_srgb(cols)).astype(np.float32)
    k = max(1, min(k, len(np.unique(np.round(lab, 1), axis=0))))
    cv2.setRNGSeed(seed)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.1)
    _, labels, _ = cv2.kmeans(lab.astype(np.float32), k, None, crit, 3, cv2.KMEANS_PP_CENTERS)
    return labels.ravel().astype(np.int64) + 1


def project_votes(views, label_images, points: np.ndarray, normals: np.ndarray, num_labels: int) -> np.ndarray:
    """(T, L) votes of T texel points (with unit normals) from labelled views."""
    votes = np.zeros((len(points), num_labels), np.float32)
    for v, lab in zip(views, label_images):
        cam = v.camera
        px, z = cam.project(points)
        col = np.round(px[:, 0]).astype(np.int64)
        row = np.round(px[:, 1]).astype(np.int64)
        h, w = v.mask.shape
        inside = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        idx = np.flatnonzero(inside)
        r, c = row[idx], col[idx]
        to_cam = cam.center[None] - points[idx]
        to_cam /= np.maximum(np.linalg.norm(to_cam, axis=1, keepdims=True), 1e-12)
        cos = (normals[idx] * to_cam).sum(1)
        seen = v.mask[r, c] & (np.abs(v.depth[r, c] - z[idx]) < DEPTH_TOLERANCE) & (cos > 0.15)
        lbl = lab[r, c]
        seen &= (lbl > 0) & (lbl < num_labels)
        np.add.at(votes, (idx[seen], lbl[seen]), cos[seen])
    return votes


def graph_cut(votes_map: np.ndarray, layout: np.ndarray, potts: float = POTTS_WEIGHT, max_cycles: int = 4) -> np.ndarray:
    """(H, W) labels minimising sum of -log vote shares + ``potts`` * [neighbours differ] on
    the 4-connected UV grid, label 0 fixed outside ``layout``; by alpha-expansion.

    Args:
        votes_map: (H, W, L) votes (label 0 = background gets none inside the layout).
        layout: (H, W) bool.
    """
    require("maxflow", "register", "the graph-cut segmentation", "PyMaxflow")
    from maxflow.fastmin import aexpansion_grid

    L = votes_map.shape[-1]
    eps = 0.05
    share = (votes_map + eps) / (votes_map.sum(-1, keepdims=True) + eps * L)
    unary = -np.log(share)
    unary[..., 0] = 1e3  # inside the layout nothing is background
    outside = ~layout
    unary[outside] = 1e3
    unary[outside, 0] = 0.0
    binary = potts * (1.0 - np.eye(L))
    labels = aexpansion_grid(unary.astype(np.float64), binary.astype(np.float64), max_cycles=max_cycles)
    return np.asarray(labels, np.int64)


def segment_uv(views, label_images, raster, points, normals, num_labels: int, source: str, label_names) -> UVSegmentation:
    """Vote and stitch (see the module docstring).

    Args:
        raster: the UV raster of the registration at the map resolution; points, normals: (T, 3)
            its texel points (row-major order of ``raster.mask``).
    """
    votes = project_votes(views, label_images, points, normals, num_labels)
    H, W = raster.resolution
    vmap = np.zeros((H, W, num_labels), np.float32)
    vmap[raster.mask] = votes
    labels = graph_cut(vmap, np.asarray(raster.mask))
    seen = np.zeros((H, W), bool)
    seen[raster.mask] = votes.sum(1) > 0
    return UVSegmentation(labels.astype(np.uint8), seen, vmap, source, list(label_names))


def mean_iou(pred: np.ndarray, gt: np.ndarray, ignore_background: bool = True) -> float:
    """Mean intersection over union over the labels present in either map."""
    labels = np.union1d(np.unique(pred), np.unique(gt))
    if ignore_background:
        labels = labels[labels != 0]
    ious = []
    for lbl in labels:
        a, b = pred == lbl, gt == lbl
        union = (a | b).sum()
        if union:
            ious.append((a & b).sum() / union)
    return float(np.mean(ious)) if ious else float("nan")
