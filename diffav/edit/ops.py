"""The three edits of the paper's "model editing" as pure functions on an avatar's maps: a new
texture for one garment, a garment swapped between two avatars, new sleeve and trouser lengths.

Each returns an :class:`~diffav.edit.folder.AvatarMaps` (the edited avatar's maps) and the
texels it changed. Texels outside what an edit touches are copied from the input, so they stay
bit-identical in ``texture.png`` and ``avatar.png``; the networks only paint what changes.
R is the UV resolution, T the export texture's size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from diffav.avatar.assemble import upsample_texture
from diffav.completion.model import StageModel, shipped_models_dir
from diffav.completion.prior import structural_prior
from diffav.completion.stages import (
    colors_to_labels,
    decode_output,
    length_input,
    segmentation_input,
    texture_input,
)
from diffav.data.synth.patterns import fabric_coords
from diffav.edit.folder import AvatarMaps, check_same_resolution, garment_label
from diffav.edit.length import (
    LOWER,
    UPPER,
    changed_texels,
    check_length,
    edit_segmentation,
    limb_texels,
)
from diffav.edit.texels import texel_surface
from diffav.errors import InputError

TEXTURE_GARMENTS = ("upper", "lower", "shoes")
SWAP_GARMENTS = ("upper", "lower")
# The fabric frame a sample is laid out in, per garment (diffav.data.synth.patterns.fabric_coords).
_FABRIC_LAYER = {"upper": "shirt", "lower": "lower", "shoes": "lower"}


@dataclass
class EditResult:
    """maps: the edited avatar's maps. changed: (R, R) bool texels whose texture or label the
    edit may have changed (everything else is the input's, bit for bit). info: what was done."""

    maps: AvatarMaps
    changed: np.ndarray
    info: dict


# ------------------------------------------------------------------------------ networks

def _chw(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(np.asarray(x, np.float32).transpose(2, 0, 1)))[None]


def _hwc(x: torch.Tensor) -> np.ndarray:
    return x[0].permute(1, 2, 0).cpu().numpy().astype(np.float32)


@torch.no_grad()
def complete_texture(completer, partial_texture: np.ndarray, visibility: np.ndarray) -> np.ndarray:
    """The texture network on (R, R, 3) partial texture and (R, R) visibility -> (R, R, 3)."""
    ctx = completer.ctx
    x = texture_input(_chw(partial_texture), torch.from_numpy(visibility.astype(np.float32))[None, None], ctx)
    return _hwc(decode_output("texture", completer.models["texture"].run(x), ctx)["texture"])


@torch.no_grad()
def complete_segmentation(completer, partial_segmentation: np.ndarray, visibility: np.ndarray) -> np.ndarray:
    """The segmentation network on (R, R) partial labels and visibility -> (R, R) int64 labels."""
    ctx = completer.ctx
    x = segmentation_input(torch.from_numpy(partial_segmentation.astype(np.int64))[None],
                           torch.from_numpy(visibility.astype(np.float32))[None, None], ctx)
    return decode_output("segmentation", completer.models["segmentation"].run(x), ctx)["segmentation"][0].numpy()


def predict_displacement(completer, texture: np.ndarray, segmentation: np.ndarray) -> np.ndarray:
    """The displacement network on a full segmentation (R, R) -> (R, R, 3) metres."""
    c = completer.with_maps(_chw(texture)[0], torch.from_numpy(segmentation.astype(np.int64)))
    return c.displacement.permute(1, 2, 0).numpy().astype(np.float32)


def load_length_model(path=None):
    """The length network (:class:`~diffav.completion.model.StageModel` of the length stage);
    default: ``length.safetensors`` of the shipped models."""
    from pathlib import Path

    return StageModel.load(Path(path) if path else shipped_models_dir() / "length.safetensors", "length")


# ------------------------------------------------------------------------------ helpers

def _check_resolution(av: AvatarMaps, completer) -> None:
    if av.uv_res != completer.uv_res:
        raise InputError(f"{av.source or 'avatar'}: maps are {av.uv_res}² UV but the models work at {completer.uv_res}²")


def upsampled_mask(mask: np.ndarray, size: int) -> np.ndarray:
    """(R, R) bool -> (T, T) bool, each texel's block (nearest)."""
    import cv2

    return cv2.resize(mask.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST) > 0


def export_texture(before: np.ndarray, texture: np.ndarray, changed: np.ndarray, layout: np.ndarray, inside: np.ndarray | None = None) -> np.ndarray:
    """The edited export texture (T, T, 3): ``before`` outside the changed texels (their T-blocks),
    the upsampled edited texture ``texture`` (R, R, 3) inside, or ``inside`` (T, T, 3) where given."""
    t = before.shape[0]
    big = upsampled_mask(changed, t)
    new = upsample_texture(texture, t, layout) if inside is None else inside
    return np.where(big[..., None], new, before).astype(np.float32)


# ------------------------------------------------------------------------------ texture

def tile_sample(sample: np.ndarray, surface, garment: str, scale: float) -> np.ndarray:
    """The sample (h, w, 3) tiled over the body's surface: one tile per ``scale`` metres around
    and along the garment's fabric (the same frame the generated garments' patterns use, so tiles
    run on across UV seams and keep their size on the surface). -> (R, R, 3) float32, 0 off the
    layout (surface: a :class:`~diffav.edit.texels.TexelSurface`)."""
    sp = surface.points
    around, along, _ = fabric_coords(surface.geom, sp.points, sp.faces, _FABRIC_LAYER[garment])
    h, w = sample.shape[:2]
    # Along runs up the body (and down a sleeve); image rows run down, hence the minus.
    col = np.floor(np.mod(around / scale, 1.0) * w).astype(np.int64) % w
    row = np.floor(np.mod(-along / scale, 1.0) * h).astype(np.int64) % h
    out = np.zeros((*surface.mask.shape, 3), np.float32)
    out[surface.mask] = sample[row, col, :3]
    return out


def shading_of(completed: np.ndarray, given: np.ndarray, sigma: float = 1.5) -> np.ndarray:
    """(R, R) float32 the network's shading: the luminance of its output over that of the
    texture it was given, both smoothed to the detail the network keeps, in [0.5, 1.5]."""
    import cv2

    lum = np.array([0.2126, 0.7152, 0.0722], np.float32)
    out, inp = (cv2.GaussianBlur(np.ascontiguousarray(x @ lum), (0, 0), sigma) for x in (completed, given))
    return np.clip((out + 0.02) / (inp + 0.02), 0.5, 1.5).astype(np.float32)


def texture_edit(av: AvatarMaps, garment: str, sample: np.ndarray, scale: float, completer, body) -> EditResult:
    """A new texture for one garment.

    The garment's texels of the partial texture become the sample, tiled at ``scale`` metres on
    the surface (:func:`tile_sample`), and the texture network completes the texture again. Its
    output keeps only the coarse colours of a fine sample, so the garment's texels become the
    tiling shaded by the network (:func:`shading_of`: the folds and shading it adds), in
    ``texture.png`` at R and in the export texture at T. Every other texel is the input's.

    Args:
        sample: (h, w, 3) float sRGB in [0, 1]. scale: tile size on the body, metres (> 0).
    """
    import cv2

    g = garment_label(garment, TEXTURE_GARMENTS)
    _check_resolution(av, completer)
    if not np.isfinite(scale) or scale <= 0:
        raise InputError(f"--scale {scale} must be a positive size in metres")
    region = av.segmentation == g
    if not region.any():
        raise InputError(f"{av.source or 'avatar'}: the avatar has no {garment} garment to retexture")
    shape = av.shape_vector()
    tiled = tile_sample(sample, texel_surface(body, av.uv_res, shape), garment, scale)
    seen = av.visibility & (av.partial_segmentation == g)
    # The whole garment is the sample now, seen or not.
    ptex = np.where(region[..., None], tiled, av.partial_texture).astype(np.float32)
    net = complete_texture(completer, ptex, av.visibility | region)
    shade = shading_of(net, tiled)
    tex = np.where(region[..., None], np.clip(tiled * shade[..., None], 0, 1), av.texture).astype(np.float32)

    t = av.export_texture.shape[0]
    big_tile = tile_sample(sample, texel_surface(body, t, shape), garment, scale)
    inside = np.clip(big_tile * cv2.resize(shade, (t, t), interpolation=cv2.INTER_LINEAR)[..., None], 0, 1)
    big = export_texture(av.export_texture, tex, region, completer.ctx.layout, inside)
    new_ptex = np.where(seen[..., None], tiled, av.partial_texture).astype(np.float32)
    maps = av.replaced(texture=tex, export_texture=big, partial_texture=new_ptex, source="")
    return EditResult(maps, region, {"edit": "texture", "garment": garment, "scale_m": float(scale),
                                     "seen_texels": int(seen.sum()), "garment_texels": int(region.sum()),
                                     "shading_range": [round(float(shade[region].min()), 3), round(float(shade[region].max()), 3)]})


# ------------------------------------------------------------------------------ swap

def swap_edit(a: AvatarMaps, b: AvatarMaps, garment: str, completer) -> EditResult:
    """A wears B's garment, with B's cut.

    The garment's seen texels and labels of A's partial maps are replaced by B's (where A's
    garment was and B shows something else, B's label is taken too: its skin where its sleeve
    ends, its trousers below a shorter top); the texture and segmentation networks complete the
    maps again and the displacement network predicts the clothing from the new segmentation.
    Where the new garment's texels are unseen, B's own completed garment gives their colour;
    the other changed texels copy known texels of their label (the structural prior).
    Texels that are neither A's garment before nor the garment after keep A's texture and labels.
    """
    g = garment_label(garment, SWAP_GARMENTS)
    check_same_resolution(a, b)
    _check_resolution(a, completer)
    reg_a = a.visibility & (a.partial_segmentation == g)
    reg_b = b.visibility & (b.partial_segmentation == g)
    if not reg_b.any():
        raise InputError(f"{b.source or 'avatar B'}: avatar B shows no {garment} garment to give")
    # Texture: A's seen texels less its garment, plus B's garment.
    vis_t = (a.visibility & ~reg_a) | reg_b
    ptex = np.where(reg_b[..., None], b.partial_texture, a.partial_texture * (vis_t & ~reg_b)[..., None]).astype(np.float32)
    # Labels: A's less its garment, plus B's garment, plus B's labels where A's garment was.
    cut = reg_a & b.visibility & ~reg_b
    vis_s = (a.visibility & ~reg_a) | reg_b | cut
    pseg = np.where(reg_b, g, np.where(cut, b.partial_segmentation, a.partial_segmentation * vis_s)).astype(np.int64)

    seg_net = complete_segmentation(completer, pseg, vis_s)
    # Only the garment's texels before and after change; where the network labels one of B's
    # garment texels otherwise (it smooths edges), A's label stays.
    affected = (a.segmentation == g) | (seg_net == g)
    seg = np.where(affected, seg_net, a.segmentation).astype(np.int64)
    tex_net = complete_texture(completer, ptex, vis_t)
    tex = np.where(affected[..., None], tex_net, a.texture).astype(np.float32)
    # The garment's texels A's photo never showed: B's own completed garment where B's maps have
    # it too (one UV space, so the same texel is the same place on the body). B's completion saw
    # all of B's photo; the texture network, fed only B's seen garment pasted into A, paints its
    # back in smudges (docs/edit_swap.png before this rule). The network keeps the rest: texels of
    # the new cut that B's own maps label otherwise.
    from_b = (seg == g) & (b.segmentation == g) & ~reg_b
    tex = np.where(from_b[..., None], b.texture, tex).astype(np.float32)
    # The rest of what changes: what B's cut uncovers on A (skin below a shorter sleeve, A's
    # trousers below a shorter top) and B's garment where B's own maps show something else (long
    # hair over its back). The network paints those in smudges too; the structural prior copies
    # the same label's known texels instead (A's kept ones, B's garment): mirror, else nearest.
    fill = affected & ~reg_b & ~from_b
    if fill.any():
        ctx = completer.ctx
        copied = structural_prior(tex, ctx.layout & ~fill, seg, ctx.mirror, ctx.layout)
        tex = np.where(fill[..., None], copied, tex).astype(np.float32)
    disp = predict_displacement(completer, tex, seg)
    # In the export texture, B's own full-size colours wherever B's garment is taken.
    t = a.export_texture.shape[0]
    own_b = upsampled_mask((reg_b | from_b) & (seg == g), t)

    inside = np.where(own_b[..., None], b.export_texture if b.export_texture.shape[0] == t else upsample_texture(b.texture, t, completer.ctx.layout),
                      upsample_texture(tex, t, completer.ctx.layout))
    big = export_texture(a.export_texture, tex, affected, completer.ctx.layout, inside)
    maps = a.replaced(texture=tex, segmentation=seg, displacement=disp, partial_texture=ptex, partial_segmentation=pseg * vis_t,
                      visibility=vis_t, export_texture=big, source="")
    return EditResult(maps, affected, {"edit": "swap", "garment": garment, "from": b.source, "texels_from_b": int(reg_b.sum()),
                                       "completed_texels_from_b": int(from_b.sum()),
                                       "changed_texels": int(affected.sum())})


# ------------------------------------------------------------------------------ length

def match_colours(texture: np.ndarray, new: np.ndarray, before: np.ndarray, segmentation: np.ndarray, zones, min_texels: int = 20) -> np.ndarray:
    """Shift the colours of the repainted texels ``new`` (R, R) bool to the median of the kept
    texels of ``before`` (R, R, 3) with the same label, per zone (``zones``: (R, R) bool masks,
    the limbs; texels in none form one more zone): that zone's kept texels, else the label's
    anywhere. Keeps the network's shading and pattern, drops its colour bias. -> (R, R, 3)."""
    out = texture.copy()
    rest = ~np.any(np.stack(zones), 0)
    for zone in (*zones, rest):
        for lab in np.unique(segmentation[new & zone]):
            sel = new & zone & (segmentation == lab)
            kept = ~new & (segmentation == lab)
            ref = kept & zone if (kept & zone).sum() >= min_texels else kept
            if ref.sum() >= min_texels:
                out[sel] += np.median(before[ref], 0) - np.median(texture[sel], 0)
    return np.clip(out, 0, 1).astype(np.float32)


@torch.no_grad()
def length_edit(av: AvatarMaps, sleeve: float | None, legs: float | None, completer, length_model, body,
                colour_match: bool = True) -> EditResult:
    """New sleeve and/or trouser lengths (0: none, 1: wrist or ankle; None: unchanged).

    The segmentation is edited by the garment generator's own rule on the average body
    (:func:`~diffav.edit.length.edit_segmentation`); the length network repaints the texels whose
    label changes (and a band of 2 texels round them), texture and labels, from the rest of the
    texture and the edited labels; the displacement network predicts the clothing again.
    ``colour_match``: shift the repainted colours of each label to its kept texels' median
    (:func:`match_colours`).
    """
    sleeve = None if sleeve is None else check_length(sleeve, "sleeve")
    legs = None if legs is None else check_length(legs, "legs")
    if sleeve is None and legs is None:
        raise InputError("give --sleeve and/or --legs (0: none, 1: to the wrist or ankle)")
    _check_resolution(av, completer)
    if length_model.uv_res != av.uv_res:
        raise InputError(f"the length network works at {length_model.uv_res}² UV but the avatar's maps are {av.uv_res}²")
    ctx = completer.ctx
    limbs = limb_texels(body, av.uv_res)
    edited = edit_segmentation(av.segmentation, limbs, sleeve, legs)
    repaint = changed_texels(av.segmentation, edited, ctx.layout)
    x = length_input(_chw(av.texture), torch.from_numpy((~repaint).astype(np.float32))[None, None],
                     torch.from_numpy(edited)[None], ctx)
    raw = length_model.run(x)
    net_tex = _hwc(raw[:, :3].clamp(0, 1))
    net_seg = colors_to_labels(raw[:, 3:6], ctx.palette, ctx.layout)[0].numpy()
    seg = np.where(repaint, net_seg, edited).astype(np.int64)
    if colour_match:
        net_tex = match_colours(net_tex, repaint, av.texture, seg, (limbs.arm_zone, limbs.leg_zone))
    tex = np.where(repaint[..., None], net_tex, av.texture).astype(np.float32)
    disp = predict_displacement(completer, tex, seg)
    big = export_texture(av.export_texture, tex, repaint, ctx.layout)
    # What the completion saw there no longer holds: those texels count as unseen.
    vis = av.visibility & ~repaint
    maps = av.replaced(texture=tex, segmentation=seg, displacement=disp, visibility=vis,
                       partial_texture=av.partial_texture * vis[..., None], partial_segmentation=av.partial_segmentation * vis,
                       export_texture=big, source="")
    return EditResult(maps, repaint, {"edit": "length", "sleeve": sleeve, "legs": legs, "repainted_texels": int(repaint.sum()),
                                      "rule_label_changes": int((edited != av.segmentation).sum())})


def estimate_lengths(segmentation: np.ndarray, body) -> tuple[float, float]:
    """(sleeve, legs) that best explain a segmentation's arms and legs: the lengths, in steps of
    0.05, whose rule cover matches the upper (lower) labels of the arm (leg) zone best (IoU)."""
    limbs = limb_texels(body, segmentation.shape[0])
    grid = np.round(np.arange(0.0, 1.0001, 0.05), 2)
    best = []
    for zone, label, kw in ((limbs.arm_zone, UPPER, "sleeve"), (limbs.leg_zone, LOWER, "legs")):
        have = (segmentation == label) & zone
        scores = []
        for s in grid:
            c = limbs.cover(**{kw: float(s)}) & zone
            u = (c | have).sum()
            scores.append((c & have).sum() / u if u else 1.0)
        best.append(float(grid[int(np.argmax(scores))]))
    return best[0], best[1]

