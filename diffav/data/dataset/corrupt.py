"""DensePose-like corruption of an exact IUV, so a model trained on the partial maps copes with
real estimates: a smooth misalignment of the IUV against the image, a smooth jitter of the uv
values, parts (and garment labels) bleeding a couple of pixels across their boundaries, and
blob-shaped dropouts. Amplitudes are in pixels of a 256² view and scale with the resolution.
Deterministic in the seed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from diffav.render.lighting import smooth_noise
from diffav.uv.raster import nearest_valid


@dataclass
class IUV:
    """Per-pixel surface data of one view, (H, W) each.

    Attributes:
        mask: bool foreground. uv: (H, W, 2) float32, v up. part: int32 body part (I).
        labels: int32 garment labels. depth: float32 z-depth, metres (0 off the surface).
    """

    mask: np.ndarray
    uv: np.ndarray
    part: np.ndarray
    labels: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True)
class CorruptionConfig:
    """Ranges each view draws its corruption from (pixels at 256², uv units for the jitter).

    Attributes:
        warp_px: amplitude of the smooth image-space misalignment.
        uv_jitter: amplitude of the smooth jitter of the uv values (1/256 is one texel of 256²).
        bleed_px: how far a part grows across a boundary into its neighbour.
        dropout: fraction of foreground pixels lost in blobs.
    """

    warp_px: tuple[float, float] = (0.5, 2.0)
    uv_jitter: tuple[float, float] = (0.5 / 256, 1.5 / 256)
    bleed_px: tuple[int, int] = (1, 3)
    dropout: tuple[float, float] = (0.0, 0.08)


def corrupt_iuv(iuv: IUV, seed: int, cfg: CorruptionConfig = CorruptionConfig()) -> tuple[IUV, dict]:
    """A corrupted copy of ``iuv`` and a JSON-able record of what was drawn."""
    rng = np.random.default_rng(seed)
    h, w = iuv.mask.shape
    scale = min(h, w) / 256.0
    warp = float(rng.uniform(*cfg.warp_px)) * scale
    jitter = float(rng.uniform(*cfg.uv_jitter))
    bleed = max(1, int(round(int(rng.integers(cfg.bleed_px[0], cfg.bleed_px[1])) * scale)))
    drop = float(rng.uniform(*cfg.dropout))

    out = warp_fields(iuv, smooth_noise(h, w, 4, rng) * warp, smooth_noise(h, w, 4, rng) * warp)
    m = out.mask
    du, dv = smooth_noise(h, w, 6, rng) * jitter, smooth_noise(h, w, 6, rng) * jitter
    uv = out.uv.copy()
    uv[..., 0] = np.where(m, np.clip(uv[..., 0] + du, 0.0, 1.0), 0.0)
    uv[..., 1] = np.where(m, np.clip(uv[..., 1] + dv, 0.0, 1.0), 0.0)
    out = replace(out, uv=uv)
    # Parts bleed with their uv (colours of one part land in the other's texels); labels also
    # bleed on their own, as a separate segmentation network's boundaries would.
    out = bleed_regions(out, out.part, bleed, rng, carry_all=True)
    out = bleed_regions(out, out.labels, bleed, rng, carry_all=False)
    if drop > 0 and m.any():
        noise = smooth_noise(h, w, 6, rng)
        cut = np.quantile(noise[out.mask], 1.0 - drop)
        out = replace(out, mask=out.mask & (noise <= cut))
    info = {"warp_px": round(warp, 4), "uv_jitter": round(jitter, 6), "bleed_px": bleed, "dropout": round(drop, 4)}
    return _cleared(out), info


def warp_fields(iuv: IUV, dx: np.ndarray, dy: np.ndarray) -> IUV:
    """Resample every field at (x + dx, y + dy), nearest pixel: values are never blended, so a
    warped uv is always one the surface really has."""
    h, w = iuv.mask.shape
    yy, xx = np.mgrid[0:h, 0:w]
    sx = np.clip(np.rint(xx + dx), 0, w - 1).astype(np.int64)
    sy = np.clip(np.rint(yy + dy), 0, h - 1).astype(np.int64)
    return IUV(iuv.mask[sy, sx], iuv.uv[sy, sx], iuv.part[sy, sx], iuv.labels[sy, sx], iuv.depth[sy, sx])


def bleed_regions(iuv: IUV, regions: np.ndarray, pixels: int, rng: np.random.Generator, carry_all: bool) -> IUV:
    """Grow regions across their shared boundaries by up to ``pixels``, in patches.

    Regions are ranked at random; where a higher-ranked region lies within ``pixels`` of a pixel
    of a lower-ranked one (and a smooth random field says so, so the growth comes in patches),
    the pixel takes the values of the nearest pixel of that region: every field when
    ``carry_all`` (uv, part, labels, depth), else the label only.
    """
    import cv2

    m = iuv.mask
    ids = np.unique(regions[m])
    if not 2 <= ids.size <= 254:  # ranks are uint8 for OpenCV's dilation
        return iuv
    rank = np.zeros(regions.shape, np.uint8)
    order = rng.permutation(ids.size)
    for r, i in zip(order, ids):
        rank[m & (regions == i)] = r + 1  # 0 is background, never grows
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pixels + 1, 2 * pixels + 1))
    grown = cv2.dilate(rank, kernel)
    fill = m & (grown > rank) & (smooth_noise(*m.shape, 8, rng) > -0.3)
    if not fill.any():
        return iuv
    out = IUV(iuv.mask, iuv.uv.copy(), iuv.part.copy(), iuv.labels.copy(), iuv.depth.copy())
    for r in np.unique(grown[fill]):
        target = fill & (grown == r)
        src, _ = nearest_valid(rank == r, None)
        s = src[target]
        flat = lambda a: a.reshape(-1, *a.shape[2:])
        if carry_all:
            out.uv[target] = flat(iuv.uv)[s]
            out.part[target] = flat(iuv.part)[s]
            out.depth[target] = flat(iuv.depth)[s]
        out.labels[target] = flat(iuv.labels if carry_all else regions)[s]
    return out


def _cleared(iuv: IUV) -> IUV:
    """Zero every field off the mask, as the surface pass does."""
    m = iuv.mask
    return IUV(m, np.where(m[..., None], iuv.uv, 0.0).astype(np.float32), np.where(m, iuv.part, 0).astype(np.int32),
               np.where(m, iuv.labels, 0).astype(np.int32), np.where(m, iuv.depth, 0.0).astype(np.float32))
