"""Image metrics with one convention, used by completion, avatar, registration and eval.

The convention:

- **Values** are floats in ``[0, data_range]`` (default 1: sRGB or linear RGB in [0, 1]). Images
  are numpy arrays or torch tensors (converted, float64), (H, W, C) by default or (C, H, W) with
  ``channel_axis=0``; (H, W) is one channel.
- **Masks** are (H, W), bool or soft (thresholded at 0.5). A masked metric averages over the
  mask's pixels and all their channels. An empty mask gives NaN.
- **PSNR** is ``10 log10(data_range² / MSE)`` in dB. Identical pixels would give +inf, which JSON
  and means cannot carry, so it is capped at :data:`PSNR_CAP_DB`.
- **SSIM** is Wang et al. 2004's: Gaussian window of sigma 1.5 (11 × 11: scikit-image truncates
  at 3.5 sigma), population covariances, K1 = 0.01, K2 = 0.03, computed per channel on the whole
  image and averaged over channels into one map. The masked SSIM is that map's mean over the
  mask. Each pixel's window also sees pixels outside the mask: the caller decides what lies there
  (the avatar check sets them to 0 in both images, the completion keeps both maps' gutters).
"""

from __future__ import annotations

import math

import numpy as np

# A region whose error is exactly zero has infinite PSNR; JSON and means want a number.
PSNR_CAP_DB = 100.0
# Wang et al. 2004's Gaussian window.
SSIM_SIGMA = 1.5


def as_float64(x) -> np.ndarray:
    """numpy or torch -> float64 numpy array (a copy only where needed)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, np.float64)


def as_mask(mask) -> np.ndarray:
    """(H, W) or (1, H, W), bool or soft -> (H, W) bool (soft masks at 0.5)."""
    m = np.asarray(mask.detach().cpu().numpy() if hasattr(mask, "detach") else mask)
    if m.ndim == 3 and m.shape[0] == 1:
        m = m[0]
    return m if m.dtype == bool else m.astype(np.float64) > 0.5


def _hwc(x, channel_axis: int) -> np.ndarray:
    a = as_float64(x)
    return a[..., None] if a.ndim == 2 else np.moveaxis(a, channel_axis, -1)


def psnr_from_mse(mse: float, data_range: float = 1.0) -> float:
    """10 log10(data_range² / mse) in dB, at most :data:`PSNR_CAP_DB`; NaN for a NaN mse."""
    if math.isnan(mse):
        return math.nan
    if mse <= data_range**2 * 10 ** (-PSNR_CAP_DB / 10):
        return PSNR_CAP_DB
    return 10.0 * math.log10(data_range**2 / mse)


def masked_psnr(pred, target, mask=None, data_range: float = 1.0, channel_axis: int = -1) -> float:
    """PSNR in dB over the pixels in ``mask`` (all of them when None), every channel.

    pred, target: (H, W, C) (or (C, H, W) with channel_axis=0, or (H, W)); mask: (H, W).
    """
    d = (_hwc(pred, channel_axis) - _hwc(target, channel_axis)) ** 2
    if mask is not None:
        m = as_mask(mask)
        if not m.any():
            return math.nan
        d = d[m]
    return psnr_from_mse(float(d.mean()), data_range)


def psnr(pred, target, data_range: float = 1.0) -> float:
    """PSNR in dB over every pixel and channel (see :func:`masked_psnr`)."""
    return masked_psnr(pred, target, None, data_range)


def ssim_map(pred, target, data_range: float = 1.0, channel_axis: int = -1) -> np.ndarray:
    """Per-pixel SSIM, averaged over channels: (H, W, C), (H, W, C) (or as channel_axis says) ->
    (H, W)."""
    from skimage.metrics import structural_similarity

    p, t = _hwc(pred, channel_axis), _hwc(target, channel_axis)
    _, full = structural_similarity(p, t, data_range=data_range, channel_axis=-1, gaussian_weights=True,
                                    sigma=SSIM_SIGMA, use_sample_covariance=False, full=True)
    return full.mean(-1)


def masked_ssim(pred, target, mask=None, data_range: float = 1.0, channel_axis: int = -1,
                full: np.ndarray | None = None) -> float:
    """Mean SSIM over the pixels in ``mask`` (all of them when None); 1 for identical images.
    ``full``: a precomputed (H, W) :func:`ssim_map` of the same pair."""
    full = ssim_map(pred, target, data_range, channel_axis) if full is None else full
    if mask is None:
        return float(full.mean())
    m = as_mask(mask)
    if not m.any():
        return math.nan
    return float(full[m].mean())


def ssim(pred, target, data_range: float = 1.0, channel_axis: int = -1) -> float:
    """Mean SSIM over the whole image (see :func:`masked_ssim`)."""
    return masked_ssim(pred, target, None, data_range, channel_axis)
