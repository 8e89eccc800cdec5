"""Does a completed texture look like the garments the photo showed? A score without ground truth.

For each garment label (skin, hair, upper, lower) with enough seen and unseen texels, the
texture's colours are compared in CIELAB (:func:`diffav.core.colour.srgb_to_lab`, D65) between the texels
the photo saw and those the completion invented:

- ``delta_e``: ΔE76 between the median colour of the unseen texels and that of the seen ones
  (a back painted another colour than the front scores high);
- ``spread``: the 90th percentile of the unseen texels' chroma distance (in a*, b*) to the seen
  median, over the same for the seen texels, each floored at :data:`SPREAD_FLOOR` so that a
  solid garment completed solid scores 1. Above 1 the completion is more colourful than the
  photo (a rainbow back); below, flatter (a blurred print);
- ``spread_seen``, ``spread_unseen``: both percentiles themselves, ΔE76 units in a*, b*, not
  floored, and ``spread_delta_e``, their difference (unseen minus seen): the same comparison in
  ΔE, which reads alike for every garment. A spread ratio of 1.5 is 15 ΔE more colour on a
  print whose seen texels spread 30 ΔE, and 1.2 ΔE, below one just-noticeable difference, on a
  plain garment at the floor.

Medians and a percentile rather than means and a maximum: a few mislabelled texels at a garment's
border (another garment's colour) must not decide the score.

Natural range on generated subjects (:data:`NATURAL_RANGE`, measured by
``eval/consistency_range.py``): the ground-truth textures themselves are not perfectly consistent
between the texels a frontal view sees and the rest (front-only chest prints, colour blocks,
stripes met at other phases, and above all an open jacket, whose front shows the shirt under it:
both are "upper", the back is jacket only, so its spread falls to 0.03). Subjects 0-11 of seed 0
(``diffav.data.synth``, default preset), ground-truth texture and segmentation at 128², seen =
the exact visibility of a yaw-0 384² view (35 % of the layout), min_texels 50:

    label  n   delta_e min / median / max   spread min / median / max
    skin   12  0.01 / 0.21 / 1.21           1.00 / 1.00 / 1.00
    hair   11  0.19 / 0.81 / 2.35           0.65 / 0.98 / 1.23
    upper  12  0.00 / 0.16 / 3.17           0.03 / 0.98 / 1.01
    lower  12  0.00 / 0.05 / 1.01           0.89 / 1.00 / 1.03

(at 256², 24 % seen: delta_e at most 2.95, spread 0.03-1.23). So a ΔE above about 3.5, or a
spread above about 1.5, is more than these ground truths show. On the same inputs the mirror
baseline's hair scored delta_e 15.6 (median; it is label-blind, and the back of the head
mirrors the face) and the per-part mean's upper 7.3.

The spread's floor is one just-noticeable difference (:data:`SPREAD_FLOOR`). With a floor of 1.0
(half of one, until 2026-12-18) a plain garment's spread was a ratio of two noises: on the tuning
seed 30, subject 8's plain navy trousers scored 1.77 (1.43 with guided's spread hold), seen and
unseen texels 1.7 and 2.5 ΔE from their median chroma at the 90th percentile, both about one
JND, and the back view shows them one flat colour. The ground truths' hair, upper and lower
reach the same maxima with either floor; their skin, 0.75-1.47 with the old floor, is below it
throughout.
"""

from __future__ import annotations

import numpy as np
import torch

from diffav.core.colour import delta_e_cie76, srgb_to_lab_np
from diffav.core.labels import GARMENT_LABELS

# The labels the score looks at: the face is mostly seen (frontal photos), shoes are tiny.
SCORED_LABELS: tuple[str, ...] = ("skin", "hair", "upper", "lower")
# Chroma distances below this (ΔE76 units in a*, b*: one just-noticeable difference, Sharma,
# "Digital Color Imaging Handbook", 2003) count as this much: a plain garment's spread is then
# noise the eye does not see, and a ratio of two such noises means nothing (see the docstring).
SPREAD_FLOOR = 2.3
# Percentile of the chroma distances taken as a label's spread.
SPREAD_PERCENTILE = 90.0

# The ground truths' own scores (see the module docstring), per label: (min, median, max).
NATURAL_RANGE: dict[str, dict[str, tuple[float, float, float]]] = {
    "skin": {"delta_e": (0.01, 0.21, 1.21), "spread": (1.00, 1.00, 1.00)},
    "hair": {"delta_e": (0.19, 0.81, 2.35), "spread": (0.65, 0.98, 1.23)},
    "upper": {"delta_e": (0.00, 0.16, 3.17), "spread": (0.03, 0.98, 1.01)},
    "lower": {"delta_e": (0.00, 0.05, 1.01), "spread": (0.89, 1.00, 1.03)},
}

def _lab(texture: np.ndarray) -> np.ndarray:
    return srgb_to_lab_np(np.clip(texture, 0.0, 1.0))


def _chroma_p90(ab: np.ndarray, centre: np.ndarray, floor: float = SPREAD_FLOOR) -> float:
    """ab (N, 2), centre (2,) -> the percentile of the distances, floored at ``floor``."""
    return max(_chroma_percentile(ab, centre), floor)


def _chroma_percentile(ab: np.ndarray, centre: np.ndarray) -> float:
    """ab (N, 2), centre (2,) -> the :data:`SPREAD_PERCENTILE` of the distances (ΔE76 in a*, b*)."""
    return float(np.percentile(np.linalg.norm(ab - centre, axis=1), SPREAD_PERCENTILE))


def garment_consistency(texture, segmentation, seen, layout, min_texels: int = 50, labels=SCORED_LABELS,
                        spread_floor: float = SPREAD_FLOOR) -> dict:
    """Score how well each garment's unseen texels match its seen ones (see the module docstring).

    Args:
        texture: (H, W, 3) float sRGB in [0, 1] (a completed texture; seen texels are the photo's).
        segmentation: (H, W) int labels into :data:`diffav.core.labels.GARMENT_LABELS`.
        seen: (H, W) bool texels the photo saw.
        layout: (H, W) bool texels of the body's UV layout (the rest are ignored).
        min_texels: a label is scored only with at least this many seen and this many unseen texels.
        labels: label names to score.
        spread_floor: the spread's floor (:data:`SPREAD_FLOOR`; another one to compare with
            scores taken under it, as ``eval/consistency_range.py --floor`` does).

    Returns:
        ``{"labels": {name: {"delta_e", "spread", "spread_seen", "spread_unseen",
        "spread_delta_e", "seen", "unseen"}}}`` for each label scored, ``"skipped": [names]``
        for the rest (too few texels), and ``"worst_delta_e"`` / ``"worst_spread"`` /
        ``"worst_spread_delta_e"``: ``{"label", "value"}`` of the largest ΔE, of the spread
        furthest from 1 on a log scale (0.5 as bad as 2) and of the spread difference furthest
        from 0, or None when no label was scored.
    """
    tex = np.asarray(texture, np.float64)
    seg = np.asarray(segmentation)
    seen = np.asarray(seen, bool)
    layout = np.asarray(layout, bool)
    if tex.ndim != 3 or tex.shape[2] != 3:
        raise ValueError(f"texture must be (H, W, 3), got {tex.shape}")
    for name, a in (("segmentation", seg), ("seen", seen), ("layout", layout)):
        if a.shape != tex.shape[:2]:
            raise ValueError(f"{name} must be {tex.shape[:2]}, got {a.shape}")
    unknown = [n for n in labels if n not in GARMENT_LABELS]
    if unknown:
        raise ValueError(f"unknown labels {unknown}; known: {GARMENT_LABELS}")

    lab = _lab(tex)
    scores: dict[str, dict] = {}
    skipped: list[str] = []
    for name in labels:
        on = layout & (seg == GARMENT_LABELS.index(name))
        s, u = lab[on & seen], lab[on & ~seen]
        if len(s) < min_texels or len(u) < min_texels:
            skipped.append(name)
            continue
        ms, mu = np.median(s, 0), np.median(u, 0)
        ps, pu = _chroma_percentile(s[:, 1:], ms[1:]), _chroma_percentile(u[:, 1:], ms[1:])
        scores[name] = {
            "delta_e": float(delta_e_cie76(torch.from_numpy(mu), torch.from_numpy(ms))),
            "spread": max(pu, spread_floor) / max(ps, spread_floor),
            "spread_seen": ps,
            "spread_unseen": pu,
            "spread_delta_e": pu - ps,
            "seen": len(s),
            "unseen": len(u),
        }
    worst_de = worst_sp = worst_sd = None
    if scores:
        k = max(scores, key=lambda n: scores[n]["delta_e"])
        worst_de = {"label": k, "value": scores[k]["delta_e"]}
        k = max(scores, key=lambda n: abs(np.log(scores[n]["spread"])))
        worst_sp = {"label": k, "value": scores[k]["spread"]}
        k = max(scores, key=lambda n: abs(scores[n]["spread_delta_e"]))
        worst_sd = {"label": k, "value": scores[k]["spread_delta_e"]}
    return {"labels": scores, "skipped": skipped, "worst_delta_e": worst_de, "worst_spread": worst_sp,
            "worst_spread_delta_e": worst_sd}
