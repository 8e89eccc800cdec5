"""Procedural textures in the body's UV space, with the garment label map that made them."""

from __future__ import annotations

import colorsys

import numpy as np

from diffav.core.labels import GARMENT_LABELS
from diffav.io.images import srgb_to_linear
from diffav.uv import dilate_map, part_map, rasterize_uv

_UPPER_PARTS = ("torso", "upper_arm_l", "upper_arm_r")
_LOWER_PARTS = ("upper_leg_l", "upper_leg_r", "lower_leg_l", "lower_leg_r")
_SHOE_PARTS = ("foot_l", "foot_r")


def procedural_body_texture(body, resolution: int = 1024, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A simple outfit painted in UV: a striped t-shirt, noisy denim trousers, dark shoes, skin.

    Args:
        body: a :class:`diffav.body.BodyModel` (its uv, uv_faces, faces and part labels are used).
        resolution: texture size, pixels.
        seed: picks the colours and the stripe angle.
    Returns:
        texture (H, W, 3) float32 linear RGB, and labels (H, W) int32 into :data:`GARMENT_LABELS`.
    """
    rng = np.random.default_rng(seed)
    raster = rasterize_uv(body.uv.cpu().numpy(), body.uv_faces.cpu().numpy(), resolution)
    labels = part_map(raster, garment_face_labels(body)).astype(np.int32)
    H, W = labels.shape
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32) / max(H, W)
    skin = np.array([0.87, 0.68, 0.56]) * rng.uniform(0.75, 1.05)
    tex = np.broadcast_to(skin, (H, W, 3)).astype(np.float32).copy()

    hue = rng.random()
    shirt_a = np.array(colorsys.hsv_to_rgb(hue, 0.55, 0.85))
    shirt_b = np.array(colorsys.hsv_to_rgb((hue + 0.5) % 1.0, 0.25, 0.95))
    angle = rng.uniform(0, np.pi)
    stripes = (np.sin((xx * np.cos(angle) + yy * np.sin(angle)) * 2 * np.pi * 48) > 0)[..., None]
    upper = labels == GARMENT_LABELS.index("upper")
    tex[upper] = np.where(stripes, shirt_a, shirt_b)[upper]

    denim = np.array([0.16, 0.24, 0.42]) * rng.uniform(0.8, 1.2)
    noise = rng.normal(0, 0.04, (H, W, 1)) + 0.03 * np.sin(yy * 2 * np.pi * 300)[..., None]
    lower = labels == GARMENT_LABELS.index("lower")
    tex[lower] = np.clip(denim + noise, 0, 1)[lower]
    tex[labels == GARMENT_LABELS.index("shoes")] = (0.08, 0.07, 0.07)

    # Fill the gutters between UV islands so bilinear lookups at seams don't pull in black.
    tex = dilate_map(tex, raster.mask, 8)
    return srgb_to_linear(np.clip(tex, 0, 1)).astype(np.float32), labels


def garment_face_labels(body, waist_above_hips: float = 0.1) -> np.ndarray:
    """(F,) labels into :data:`GARMENT_LABELS` for a t-shirt, trousers and shoes outfit.

    The torso is split at a waist line ``waist_above_hips`` metres above the hip joints of the
    rest body, so the trousers reach the waist instead of the shirt covering the hips.
    """
    import torch

    with torch.no_grad():
        out = body()
    names = body.part_names
    parts = body.part_labels.cpu().numpy()
    height = out.rest_vertices[0, :, 1].cpu().numpy()
    hip_y = float(out.joints[0, 11:13, 1].mean())
    vlab = np.full(len(parts), GARMENT_LABELS.index("skin"), np.int64)
    idx = {n: names.index(n) for n in names}
    vlab[parts == idx["head"]] = GARMENT_LABELS.index("face")
    vlab[np.isin(parts, [idx[n] for n in _UPPER_PARTS])] = GARMENT_LABELS.index("upper")
    lower = np.isin(parts, [idx[n] for n in _LOWER_PARTS]) | ((parts == idx["torso"]) & (height < hip_y + waist_above_hips))
    vlab[lower] = GARMENT_LABELS.index("lower")
    vlab[np.isin(parts, [idx[n] for n in _SHOE_PARTS])] = GARMENT_LABELS.index("shoes")
    f = body.faces.cpu().numpy()
    lab = vlab[f]
    # Majority vote per face; ties keep the first vertex's label.
    return np.where((lab[:, 1] == lab[:, 2]) & (lab[:, 0] != lab[:, 1]), lab[:, 1], lab[:, 0])
