"""Completion metrics inside a region of the UV layout: masked L1, PSNR and SSIM of textures,
per-label IoU and mIoU of segmentations, RMSE of displacements in millimetres.

Each is reported separately for the texels the input saw and those it did not
(:func:`regions`): on the first a method mostly has to keep what it was given, on the second it
has to invent. Maps are numpy or torch (converted): textures (3, R, R) in [0, 1], labels (R, R)
int, displacements (3, R, R) metres, masks (R, R) bool. An empty region gives NaN.
"""

from __future__ import annotations

import math

import numpy as np

from diffav.core.metrics import PSNR_CAP_DB, as_float64, as_mask  # noqa: F401  (PSNR_CAP_DB: re-export)
from diffav.core.metrics import masked_psnr as _masked_psnr
from diffav.core.metrics import masked_ssim as _masked_ssim
from diffav.core.metrics import ssim_map as _ssim_map


def _np(x, dtype=np.float64) -> np.ndarray:
    return as_float64(x) if dtype == np.float64 else np.asarray(as_float64(x), dtype)


_bool = as_mask


def regions(layout, visibility) -> dict[str, np.ndarray]:
    """layout (R, R), visibility (R, R) or (1, R, R) -> {"visible": layout & visibility,
    "invisible": layout & ~visibility, "all": layout}, each (R, R) bool."""
    lay, vis = _bool(layout), _bool(visibility)
    return {"visible": lay & vis, "invisible": lay & ~vis, "all": lay}


def masked_l1(pred, target, mask) -> float:
    """Mean |pred - target| over the channels of the texels in ``mask``; (C, R, R), (C, R, R), (R, R)."""
    m = _bool(mask)
    if not m.any():
        return math.nan
    return float(np.abs(_np(pred) - _np(target))[:, m].mean())


def masked_psnr(pred, target, mask, data_range: float = 1.0) -> float:
    """PSNR in dB over the texels in ``mask`` (all channels), at most :data:`PSNR_CAP_DB`
    (:mod:`diffav.core.metrics`' convention); (C, R, R), (C, R, R), (R, R)."""
    return _masked_psnr(pred, target, mask, data_range, channel_axis=0)


def ssim_map(pred, target, data_range: float = 1.0) -> np.ndarray:
    """Per-texel SSIM (:mod:`diffav.core.metrics`' convention), averaged over channels:
    (C, R, R), (C, R, R) -> (R, R)."""
    return _ssim_map(pred, target, data_range, channel_axis=0)


def masked_ssim(pred, target, mask, data_range: float = 1.0, full: np.ndarray | None = None) -> float:
    """Mean SSIM of the texels in ``mask``. Each texel's SSIM looks at its 11² neighbourhood, so
    texels just outside the region count a little: give pred and target the same values off
    the layout to keep the gutter out of it. ``full``: a precomputed :func:`ssim_map`."""
    return _masked_ssim(pred, target, mask, data_range, channel_axis=0, full=full)


def label_iou(pred, target, mask, num_labels: int) -> np.ndarray:
    """IoU of every label inside ``mask``: labels (R, R), (R, R) -> (num_labels,) float, NaN for a
    label in neither map there."""
    m = _bool(mask)
    p, t = _np(pred, np.int64)[m], _np(target, np.int64)[m]
    out = np.full(num_labels, np.nan)
    for k in range(num_labels):
        union = np.count_nonzero((p == k) | (t == k))
        if union:
            out[k] = np.count_nonzero((p == k) & (t == k)) / union
    return out


def mean_iou(iou: np.ndarray, ignore: tuple[int, ...] = (0,)) -> float:
    """Mean of the IoUs of the labels present (in the prediction or the ground truth), leaving
    out ``ignore`` (background): (L,) -> float, NaN when none is present."""
    keep = np.ones(len(iou), bool)
    keep[list(ignore)] = False
    vals = iou[keep]
    vals = vals[~np.isnan(vals)]
    return float(vals.mean()) if vals.size else math.nan


def displacement_rmse_mm(pred, target, mask) -> float:
    """sqrt(mean over the texels in ``mask`` of |pred - target|²), the length of each texel's 3D
    displacement error; (3, R, R) metres -> millimetres."""
    m = _bool(mask)
    if not m.any():
        return math.nan
    err2 = ((_np(pred) - _np(target))[:, m] ** 2).sum(0)
    return float(np.sqrt(err2.mean()) * 1000.0)


# ------------------------------------------------------------------------------ per map, per region

def texture_metrics(pred, target, regions_: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """{region: {"l1", "psnr", "ssim"}} of texture (3, R, R) against target (3, R, R)."""
    full = ssim_map(pred, target)
    return {
        name: {"l1": masked_l1(pred, target, m), "psnr": masked_psnr(pred, target, m), "ssim": masked_ssim(pred, target, m, full=full)}
        for name, m in regions_.items()
    }


def segmentation_metrics(pred, target, regions_: dict[str, np.ndarray], labels: tuple[str, ...]) -> dict[str, dict]:
    """{region: {"miou": float, "iou": {label name: float}}} of labels (R, R) against (R, R);
    background (label 0) is left out of both."""
    out = {}
    for name, m in regions_.items():
        iou = label_iou(pred, target, m, len(labels))
        out[name] = {"miou": mean_iou(iou), "iou": {labels[k]: float(iou[k]) for k in range(1, len(labels))}}
    return out


def displacement_metrics(pred, target, regions_: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """{region: {"rmse_mm"}} of displacement (3, R, R) metres against (3, R, R)."""
    return {name: {"rmse_mm": displacement_rmse_mm(pred, target, m)} for name, m in regions_.items()}
