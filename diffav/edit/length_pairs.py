"""Training pairs for the length network, made in UV space from generated subjects (no rendering).

A subject (``seed``, ``index``) of :mod:`diffav.data.synth` is drawn as ``diffav synth scans``
draws it, then its outfit is painted again at other sleeve and trouser lengths: the same body,
garments, patterns and skin, only the cut moves. A pair (a -> b) of two such variants holds
variant a's texture and segmentation, the segmentation edited by rule to b's lengths
(:func:`~diffav.edit.length.edit_segmentation`), the texels that edit repaints, and variant b's
texture and segmentation as the target.
"""

from __future__ import annotations

import numpy as np
import torch

from diffav.body.anny_body import PHENOTYPES
from diffav.data.synth.config import get_preset
from diffav.data.synth.garments import LAYER_LABEL, rest_geometry
from diffav.data.synth.generate import _GUTTER, subject_rngs, texel_layers
from diffav.data.synth.outfit import sample_outfit
from diffav.data.synth.patterns import paint_texture
from diffav.data.synth.subject import sample_phenotype
from diffav.edit.length import (
    changed_texels,
    edit_segmentation,
    effective_lengths,
    limb_texels,
    with_lengths,
)
from diffav.uv import dilate_map

# Textures are painted at this multiple of the map resolution and area-filtered down, as the
# generator's gt_texture is (it paints at the scan texture's size).
_SUPERSAMPLE = 2


def random_lengths(rng: np.random.Generator) -> tuple[float, float]:
    """(sleeve, legs) covering the edits users ask for: sleeveless to wrist, shorts to ankle."""
    sleeve = 0.0 if rng.random() < 0.15 else float(rng.uniform(0.1, 1.0))
    return round(sleeve, 4), round(float(rng.uniform(0.12, 1.0)), 4)


def subject_variants(body, seed: int, index: int, resolution: int, lengths: list[tuple[float, float]]):
    """Subject ``index`` of ``seed`` at its own lengths and at each of ``lengths``.

    Returns:
        a list of (lengths, texture (R, R, 3) uint8 sRGB, segmentation (R, R) uint8), the
        subject's own first; and the subject's phenotypes (6,) float32.
    """
    import cv2

    cfg = get_preset("default")
    rngs = subject_rngs(seed, index)
    phen = sample_phenotype(rngs["body"], cfg)
    shape = np.array([phen[k] for k in PHENOTYPES], np.float32)
    geom = rest_geometry(body, torch.from_numpy(shape)[None].to(body.dtype))
    outfit = sample_outfit(rngs["outfit"], cfg, phen["age"])
    out = []
    for ln in [effective_lengths(outfit), *lengths]:
        o = with_lengths(outfit, *ln)
        raster, sp, layers = texel_layers(geom, o, resolution * _SUPERSAMPLE)
        tex = dilate_map(paint_texture(geom, o, raster, layers, sp), raster.mask, _GUTTER * _SUPERSAMPLE)
        tex = cv2.resize(np.clip(tex, 0, 1).astype(np.float32), (resolution, resolution), interpolation=cv2.INTER_AREA)
        seg_raster, _, seg_layers = texel_layers(geom, o, resolution)
        seg = np.zeros(seg_raster.resolution, np.uint8)
        seg[seg_raster.mask] = LAYER_LABEL[seg_layers]
        out.append((ln, (tex * 255 + 0.5).astype(np.uint8), seg))
    return out, shape


def length_pairs(body, seed: int, indices, resolution: int = 128, variants: int = 3, pairs: int = 6, progress: bool = True) -> dict[str, torch.Tensor]:
    """Training pairs of the subjects ``indices`` of ``seed``.

    Each subject gets ``variants`` random lengths besides its own, and ``pairs`` ordered pairs of
    distinct variants are kept (drawn from a generator seeded by (seed, index)). The edit rule
    runs on the average body, as in an edit of an avatar whose shape is not known.

    Returns (N pairs, R resolution): texture (N, 3, R, R) float16 in [0, 1], keep (N, 1, R, R)
    float16 (0 where the edit repaints), edit_segmentation (N, R, R) uint8, gt_texture
    (N, 3, R, R) float16, gt_segmentation (N, R, R) uint8.
    """
    from tqdm import tqdm

    avg = limb_texels(body, resolution)
    cols: dict[str, list] = {k: [] for k in ("texture", "keep", "edit_segmentation", "gt_texture", "gt_segmentation")}
    for index in tqdm(list(indices), desc="length pairs", unit="subject", disable=not progress):
        rng = np.random.default_rng([int(seed), int(index), 14])
        vs, _ = subject_variants(body, seed, index, resolution, [random_lengths(rng) for _ in range(variants)])
        combos = [(a, b) for a in range(len(vs)) for b in range(len(vs)) if a != b]
        for k in rng.permutation(len(combos))[:pairs]:
            a, b = combos[k]
            (_, tex_a, seg_a), ((sleeve, legs), tex_b, seg_b) = vs[a], vs[b]
            edited = edit_segmentation(seg_a, avg, sleeve, legs)
            keep = ~changed_texels(seg_a, edited, avg.mask)
            cols["texture"].append(torch.from_numpy(tex_a).permute(2, 0, 1).half() / 255)
            cols["keep"].append(torch.from_numpy(keep)[None].half())
            cols["edit_segmentation"].append(torch.from_numpy(edited))
            cols["gt_texture"].append(torch.from_numpy(tex_b).permute(2, 0, 1).half() / 255)
            cols["gt_segmentation"].append(torch.from_numpy(seg_b))
    return {k: torch.stack(v) for k, v in cols.items()}
