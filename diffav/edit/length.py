"""Sleeve and leg length in UV space: which texels a length edit may relabel, the edited
segmentation, and training pairs for the length network made from generated subjects.

Lengths are the generator's (:mod:`diffav.data.synth.outfit`): a fraction along the limb, 0 at
the shoulder or hip joint, 0.5 at the elbow or knee, 1 at the wrist or ankle. The rule that
decides what a sleeve of length s covers is the generator's own (:func:`garment_layers`), run on
an outfit that holds only that sleeve (or that trouser leg), so an edit cuts exactly where a
generated subject of that length would.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from diffav.core.labels import GARMENT_LABELS
from diffav.data.synth.garments import LAYERS, garment_layers
from diffav.edit.texels import texel_surface
from diffav.errors import InputError

SKIN, UPPER, LOWER = (GARMENT_LABELS.index(n) for n in ("skin", "upper", "lower"))
# Beyond the wrist or the ankle: the most a sleeve or trouser leg can reach (generated jackets
# reach 1.02, trousers 1.01).
LIMB_END = 1.05


def check_length(value: float, what: str) -> float:
    """A length in [0, 1] (0: none, 1: wrist or ankle), else InputError."""
    v = float(value)
    if not np.isfinite(v) or not 0.0 <= v <= 1.0:
        raise InputError(f"--{what} {value} is outside [0, 1] (0: none, 1: to the {'wrist' if what == 'sleeve' else 'ankle'})")
    return v


def _probe_outfit(sleeve: float | None, legs: float | None) -> dict:
    """An outfit holding one sleeve (``sleeve``) or one pair of trouser legs (``legs``) and
    nothing else: a torso-length shirt with a crew neck, or trousers whose waist is above
    everything. Skin elsewhere; no shoes, no hair."""
    upper = {"sleeve": 0.0 if sleeve is None else sleeve, "hem": -100.0 if sleeve is not None else 100.0,
             "tucked": False, "neckline": "crew", "neck_depth": 0.0}
    lower = {"waist": 100.0 if legs is not None else -100.0, "length": 0.0 if legs is None else legs}
    return {"upper": upper, "jacket": None, "lower": lower, "shoes": {"height": -10.0}, "hair": {"length": "none"}}


@dataclass(frozen=True)
class LimbTexels:
    """The texels of a UV map that sleeve and leg edits act on (R = resolution).

    Attributes:
        mask: (R, R) bool layout texels (the raster's coverage).
        arm_zone: (R, R) bool texels a sleeve of some length covers but a sleeveless top does not
            (the arms up to just past the wrist, and the armholes).
        leg_zone: (R, R) bool leg texels a trouser leg of some length covers but one of length 0 does not.
        geom, points: the rest geometry and the covered texels' surface points (mask order).
    """

    mask: np.ndarray
    arm_zone: np.ndarray
    leg_zone: np.ndarray
    geom: object
    points: object

    def cover(self, sleeve: float | None = None, legs: float | None = None) -> np.ndarray:
        """(R, R) bool texels that a sleeve of length ``sleeve`` (or trousers of length ``legs``) cover."""
        layer = garment_layers(self.geom, _probe_outfit(sleeve, legs), self.points)
        want = LAYERS.index("shirt" if sleeve is not None else "lower")
        out = np.zeros(self.mask.shape, bool)
        out[self.mask] = layer == want
        return out


def limb_texels(body, resolution: int, shape=None) -> LimbTexels:
    """:class:`LimbTexels` of ``body`` (of phenotypes ``shape`` (6,), None: the average body) at
    ``resolution``."""
    key = None if shape is None else tuple(float(x) for x in np.asarray(shape, np.float64).ravel())
    return _limb_texels(body, int(resolution), key)


@functools.lru_cache(maxsize=4)
def _limb_texels(body, resolution: int, shape: tuple | None) -> LimbTexels:
    ts = texel_surface(body, resolution, shape)
    lt = LimbTexels(ts.mask, np.zeros(ts.mask.shape, bool), np.zeros(ts.mask.shape, bool), ts.geom, ts.points)
    arm = lt.cover(sleeve=LIMB_END) ^ lt.cover(sleeve=0.0)
    leg = lt.cover(legs=LIMB_END) ^ lt.cover(legs=0.0)
    return LimbTexels(lt.mask, arm, leg, ts.geom, ts.points)


def edit_segmentation(segmentation: np.ndarray, limbs: LimbTexels, sleeve: float | None, legs: float | None) -> np.ndarray:
    """The segmentation with new sleeve and/or leg lengths (None: leave that one).

    segmentation: (R, R) integer labels. Within the arm zone, skin and upper texels become
    upper where a sleeve of length ``sleeve`` covers them and skin elsewhere; within the leg
    zone skin and lower texels likewise. Every other texel (hands, shoes, hair, a long top over
    the thigh) keeps its label. -> (R, R) same dtype.
    """
    seg = np.asarray(segmentation)
    if seg.shape != limbs.mask.shape:
        raise InputError(f"segmentation is {seg.shape[0]}x{seg.shape[1]} but the limb texels are {limbs.mask.shape[0]}x{limbs.mask.shape[1]}")
    out = seg.copy()
    for length, zone, garment in ((sleeve, limbs.arm_zone, UPPER), (legs, limbs.leg_zone, LOWER)):
        if length is None:
            continue
        cover = limbs.cover(sleeve=length) if garment == UPPER else limbs.cover(legs=length)
        sel = zone & np.isin(seg, (SKIN, garment))
        out[sel] = np.where(cover[sel], garment, SKIN)
    return out


def changed_texels(before: np.ndarray, after: np.ndarray, layout: np.ndarray, grow: int = 2) -> np.ndarray:
    """(R, R) bool texels whose label changes, grown by ``grow`` texels (within the layout): what
    the length network repaints (the band around the new hem too, where the old one was)."""
    import cv2

    ch = (np.asarray(before) != np.asarray(after)).astype(np.uint8)
    if grow > 0 and ch.any():
        ch = cv2.dilate(ch, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8))
    return (ch > 0) & np.asarray(layout, bool)


def effective_lengths(outfit: dict) -> tuple[float, float]:
    """(sleeve, legs) a generated outfit shows: an open jacket's sleeve covers the shirt's."""
    sleeve = float(outfit["upper"]["sleeve"])
    if outfit.get("jacket"):
        sleeve = max(sleeve, float(outfit["jacket"]["sleeve"]))
    return sleeve, float(outfit["lower"]["length"])


def with_lengths(outfit: dict, sleeve: float, legs: float) -> dict:
    """A copy of a generated outfit with new sleeve (shirt and jacket) and trouser lengths."""
    import copy

    o = copy.deepcopy(outfit)
    o["upper"]["sleeve"] = float(sleeve)
    if o.get("jacket"):
        o["jacket"]["sleeve"] = float(sleeve)
    o["lower"]["length"] = float(legs)
    return o


def limb_iou(pred: np.ndarray, truth: np.ndarray, limbs: LimbTexels) -> dict[str, float]:
    """IoUs of two segmentations on the arm zone and the leg zone.

    ``arms`` / ``legs``: of the covered texels (any label but skin and background), i.e. where
    the sleeve or trouser leg (or a boot, or a long top over the thigh) ends and the skin
    starts; ``arms_garment`` / ``legs_garment``: of the upper label on the arms and the lower
    label on the legs alone. ``mean``: of arms and legs. A zone where neither map has any counts 1.
    """
    pred, truth = np.asarray(pred), np.asarray(truth)
    out = {}
    for name, zone, garment in (("arms", limbs.arm_zone, UPPER), ("legs", limbs.leg_zone, LOWER)):
        for key, p, t in ((name, ~np.isin(pred, (0, SKIN)), ~np.isin(truth, (0, SKIN))),
                          (f"{name}_garment", pred == garment, truth == garment)):
            p, t = p & zone, t & zone
            union = int((p | t).sum())
            out[key] = float((p & t).sum() / union) if union else 1.0
    out["mean"] = (out["arms"] + out["legs"]) / 2
    return out
