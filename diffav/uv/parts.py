"""Region (body-part) maps in UV space and a fixed palette to show them."""

from __future__ import annotations

import colorsys

import numpy as np
import torch

from diffav.uv.raster import UVRaster, check_raster, to_numpy

# Hand-picked distinct colours for the first labels (after black background); more are drawn
# from a golden-ratio hue walk so any label count gets a stable palette.
_BASE = np.array(
    [
        (0, 0, 0),
        (230, 25, 75),
        (60, 180, 75),
        (255, 225, 25),
        (0, 130, 200),
        (245, 130, 48),
        (145, 30, 180),
        (70, 240, 240),
        (240, 50, 230),
        (210, 245, 60),
        (250, 190, 212),
        (0, 128, 128),
        (220, 190, 255),
        (170, 110, 40),
        (255, 250, 200),
        (128, 0, 0),
        (170, 255, 195),
        (128, 128, 0),
        (255, 215, 180),
        (0, 0, 128),
        (128, 128, 128),
    ],
    dtype=np.uint8,
)


def label_colors(n: int) -> np.ndarray:
    """(n, 3) uint8 RGB palette; entry 0 (background) is black, the rest distinct and fixed."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if n <= len(_BASE):
        return _BASE[:n].copy()
    extra = []
    for k in range(n - len(_BASE)):
        hue = (0.13 + k * 0.618033988749895) % 1.0
        sat = 0.55 + 0.45 * ((k // 3) % 2)
        val = 0.95 - 0.3 * ((k // 2) % 2)
        extra.append([round(255 * c) for c in colorsys.hsv_to_rgb(hue, sat, val)])
    return np.concatenate([_BASE, np.asarray(extra, dtype=np.uint8)])


def part_map(raster: UVRaster, face_labels):
    """(H, W) int64 label of the face under each texel, 0 outside the layout.

    Args:
        raster: from :func:`rasterize_uv`.
        face_labels: (F,) int per-face labels (>= 1 for regions; 0 reads as background), numpy
            or torch. The result has the same array type.
    """
    raster = check_raster(raster)
    labels = to_numpy(face_labels)
    if labels.ndim != 1:
        raise ValueError(f"face_labels must have shape (F,), got {labels.shape}")
    if labels.size and not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"face_labels must be integers, got dtype {labels.dtype}")
    if raster.face_index.max(initial=-1) >= labels.shape[0]:
        raise ValueError(
            f"raster refers to face {raster.face_index.max()} but face_labels has "
            f"{labels.shape[0]} entries"
        )
    out = np.zeros(raster.resolution, dtype=np.int64)
    out[raster.mask] = labels[raster.face_index[raster.mask]]
    if isinstance(face_labels, torch.Tensor):
        return torch.from_numpy(out).to(face_labels.device)
    return out


def colorize_labels(label_map, num_labels: int | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB image of an (H, W) label map with :func:`label_colors`.

    ``num_labels`` fixes the palette size (default: max label + 1); colours don't depend on it.
    """
    lab = to_numpy(label_map)
    if lab.ndim != 2:
        raise ValueError(f"label_map must have shape (H, W), got {lab.shape}")
    if lab.size and not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"label_map must be integers, got dtype {lab.dtype}")
    if lab.size and lab.min() < 0:
        raise ValueError(f"labels must be >= 0, got {lab.min()}")
    top = int(lab.max(initial=0)) + 1
    n = top if num_labels is None else num_labels
    if n < top:
        raise ValueError(f"num_labels={n} but the map has label {top - 1}")
    return label_colors(max(n, 1))[lab]
