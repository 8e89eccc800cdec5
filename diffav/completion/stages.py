"""The three completion stages as pure tensor functions: what goes into each generator, what its
target is, and how its output becomes a texture, a label map or a displacement map.

R is the UV resolution, B the batch. Every stage also sees the texel coordinates and the layout
mask (a fully convolutional net cannot otherwise tell where in the layout it is). The texture and
segmentation stages additionally see their partial map mirror-filled through the body's 3D
front/back and left/right reflections (:mod:`diffav.uv.mirror`): in Anny's layout the back lies
far from the front in UV, so the paper's purely local net would have to learn that long-range
mapping from data; giving it the mirrored evidence costs nothing and is what the mirror baseline
uses too. The paper's inputs are a subset of these channels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from diffav.completion.context import UVContext
from diffav.errors import InputError
from diffav.uv.mirror import mirror_fill

STAGES = ("texture", "segmentation", "displacement")

# Displacements are stored in metres and learnt as d / DISP_SCALE through a tanh: generated
# garments stay within 4 cm of the body (hair and loose clothes within 5).
DISP_SCALE = 0.05


@dataclass(frozen=True)
class StageSpec:
    """name; in_channels / out_channels of the generator; out_activation of its last layer;
    inputs: what the input channels are, in order."""

    name: str
    in_channels: int
    out_channels: int
    out_activation: str
    inputs: str


SPECS = {
    "texture": StageSpec("texture", 11, 3, "sigmoid",
                         "partial RGB * vis (3), vis (1), mirror-filled RGB (3), mirror vis (1), u v (2), layout (1)"),
    "segmentation": StageSpec("segmentation", 11, 3, "sigmoid",
                              "partial label colours * vis (3), vis (1), mirror-filled colours (3), mirror vis (1), u v (2), layout (1)"),
    "displacement": StageSpec("displacement", 6, 3, "tanh", "full label colours (3), u v (2), layout (1)"),
    # The texture generator that corrects the structural prior (diffav.completion.prior_generator):
    # the texture stage's inputs plus the prior; its output is prior + residual, unbounded.
    # Optional, not part of the completion chain (``--completion guided`` can use it).
    "texture_prior": StageSpec("texture_prior", 14, 3, "none",
                               "the texture stage's 11 inputs, structural prior RGB (3)"),
    # The learned completion (``--completion learned``, diffav.completion.residual): prior +
    # residual with global context; it also sees the labels and which source the prior copied
    # each texel from, to learn where copying is wrong. See :func:`residual_input`.
    "texture_residual": StageSpec("texture_residual", 21, 3, "none",
                                  "partial RGB * vis (3), vis (1), structural prior RGB (3), completed labels one-hot "
                                  "skin..shoes (6), prior source one-hot seen/mirror/nearest/median/grey (5), u v (2), layout (1)"),
    # The editing network of ``diffav edit length`` (not part of the completion chain, see
    # diffav.edit): repaints the texels a new sleeve or trouser length changes.
    "length": StageSpec("length", 10, 6, "sigmoid",
                        "texture * keep (3), keep (1), edited label colours (3), u v (2), layout (1)"),
}


def check_stage(stage: str) -> StageSpec:
    if stage not in SPECS:
        raise InputError(f"unknown stage {stage!r}; choose one of {', '.join(STAGES)}")
    return SPECS[stage]


# ------------------------------------------------------------------------------ input checks

def _check_map(x: torch.Tensor, channels: int | None, ctx: UVContext, what: str, source: str) -> torch.Tensor:
    """(C, R, R) or (B, C, R, R) (or (R, R) / (B, R, R) when channels is None) -> batched."""
    where = f"{source}: " if source else ""
    want = 2 if channels is None else 3
    if x.ndim == want:
        x = x[None]
    if x.ndim != want + 1:
        shape = "(R, R)" if channels is None else f"({channels}, R, R)"
        raise InputError(f"{where}{what} must be {shape} or batched, got shape {tuple(x.shape)}")
    if channels is not None and x.shape[1] != channels:
        raise InputError(f"{where}{what} has {x.shape[1]} channels, expected {channels}")
    r = ctx.resolution
    if tuple(x.shape[-2:]) != (r, r):
        raise InputError(f"{where}{what} is {x.shape[-2]}x{x.shape[-1]} but the model works at {r}x{r} UV; resize or use a model of that resolution")
    return x


def check_texture(x, ctx: UVContext, source: str = "") -> torch.Tensor:
    """(3, R, R) / (B, 3, R, R) float in [0, 1] -> (B, 3, R, R)."""
    return _check_map(torch.as_tensor(x, dtype=torch.float32), 3, ctx, "texture", source)


def check_visibility(x, ctx: UVContext, source: str = "") -> torch.Tensor:
    """(R, R), (1, R, R) or (B, 1, R, R) 0/1 -> (B, 1, R, R) float."""
    x = torch.as_tensor(x).float()
    if x.ndim == 2 or (x.ndim == 3 and x.shape[0] != 1):
        x = x.unsqueeze(-3)
    return (_check_map(x, 1, ctx, "visibility", source) > 0.5).float()


def check_labels(x, ctx: UVContext, source: str = "") -> torch.Tensor:
    """(R, R) / (B, R, R) integer labels -> (B, R, R) int64, each in [0, num_labels)."""
    x = _check_map(torch.as_tensor(x), None, ctx, "segmentation", source).long()
    if x.numel() and (x.min() < 0 or x.max() >= ctx.num_labels):
        where = f"{source}: " if source else ""
        raise InputError(f"{where}segmentation has label {int(x.max())} but the labels are 0..{ctx.num_labels - 1} ({', '.join(ctx.labels)})")
    return x


# ------------------------------------------------------------------------------ conversions

def labels_to_colors(labels: torch.Tensor, palette: np.ndarray) -> torch.Tensor:
    """(B, R, R) int64 -> (B, 3, R, R) float palette colours in [0, 1]."""
    pal = torch.as_tensor(palette, dtype=torch.float32, device=labels.device)
    return pal[labels].permute(0, 3, 1, 2).contiguous()


def colors_to_labels(colors: torch.Tensor, palette: np.ndarray, layout: np.ndarray | None = None) -> torch.Tensor:
    """Nearest label colour (the paper's discretisation): (B, 3, R, R) -> (B, R, R) int64.

    With a layout, texels on it never take background (label 0) and texels off it always do.
    """
    pal = torch.as_tensor(palette, dtype=colors.dtype, device=colors.device)  # (L, 3)
    d = ((colors.unsqueeze(1) - pal.reshape(1, -1, 3, 1, 1)) ** 2).sum(2)  # (B, L, R, R)
    if layout is None:
        return d.argmin(1)
    lab = d[:, 1:].argmin(1) + 1
    return torch.where(torch.as_tensor(layout, device=colors.device), lab, torch.zeros_like(lab))


def _context_channels(ctx: UVContext, b: int, device) -> torch.Tensor:
    extra = torch.cat([ctx.coords(), ctx.layout_tensor()]).to(device)
    return extra.unsqueeze(0).expand(b, -1, -1, -1)


def _partial_input(values: torch.Tensor, vis: torch.Tensor, ctx: UVContext) -> torch.Tensor:
    values = values * vis
    filled, fvis = mirror_fill(values, vis, ctx.mirror)
    return torch.cat([values, vis, filled * fvis, fvis, _context_channels(ctx, values.shape[0], values.device)], 1)


# ------------------------------------------------------------------------------ stage inputs

def texture_input(partial_texture, visibility, ctx: UVContext) -> torch.Tensor:
    """partial (B, 3, R, R) in [0, 1], visibility (B, 1, R, R) -> generator input (B, 11, R, R)."""
    return _partial_input(check_texture(partial_texture, ctx), check_visibility(visibility, ctx), ctx)


def texture_prior_input(partial_texture, visibility, prior, ctx: UVContext) -> torch.Tensor:
    """partial (B, 3, R, R) in [0, 1], visibility (B, 1, R, R), structural prior (B, 3, R, R) in
    [0, 1] (:func:`diffav.completion.prior_texture.texture_prior_maps`) -> generator input
    (B, 14, R, R): the texture stage's 11 channels, then the prior."""
    return torch.cat([texture_input(partial_texture, visibility, ctx), check_texture(prior, ctx)], 1)


def residual_input(partial_texture, visibility, prior, labels, source, ctx: UVContext) -> torch.Tensor:
    """The ``texture_residual`` stage's input: partial (B, 3, R, R) in [0, 1], visibility
    (B, 1, R, R), structural prior (B, 3, R, R) in [0, 1], completed labels (B, R, R) int in
    [0, L), the prior's source (B, R, R) int, an index into
    :data:`diffav.completion.prior.PRIOR_SOURCES` -> (B, 21, R, R): partial * vis, vis, the prior
    (channels 4..6), the L - 1 = 6 garment labels one-hot (background is no channel), the 5
    sources but "off" one-hot, u v, layout. Sources other than the six of PRIOR_SOURCES count as
    none."""
    tex, vis, prior = check_texture(partial_texture, ctx), check_visibility(visibility, ctx), check_texture(prior, ctx)
    lab = check_labels(labels, ctx)
    src = _check_map(torch.as_tensor(source), None, ctx, "prior source", "").long()
    onehot_lab = (lab.unsqueeze(1) == torch.arange(1, ctx.num_labels, device=lab.device).reshape(1, -1, 1, 1)).float()
    onehot_src = (src.unsqueeze(1) == torch.arange(1, 6, device=src.device).reshape(1, -1, 1, 1)).float()
    return torch.cat([tex * vis, vis, prior, onehot_lab, onehot_src, _context_channels(ctx, tex.shape[0], tex.device)], 1)


def segmentation_input(partial_segmentation, visibility, ctx: UVContext) -> torch.Tensor:
    """labels (B, R, R) int64, visibility (B, 1, R, R) -> generator input (B, 11, R, R).

    A texel counts as seen when it is visible and carries a label other than background."""
    lab = check_labels(partial_segmentation, ctx)
    vis = check_visibility(visibility, ctx) * (lab > 0).unsqueeze(1).float()
    return _partial_input(labels_to_colors(lab, ctx.palette), vis, ctx)


def displacement_input(segmentation, ctx: UVContext) -> torch.Tensor:
    """full labels (B, R, R) int64 -> generator input (B, 6, R, R)."""
    lab = check_labels(segmentation, ctx)
    return torch.cat([labels_to_colors(lab, ctx.palette), _context_channels(ctx, lab.shape[0], lab.device)], 1)


def length_input(texture, keep, edit_segmentation, ctx: UVContext) -> torch.Tensor:
    """texture (B, 3, R, R) in [0, 1], keep (B, 1, R, R) (0 on the texels to repaint), edited
    labels (B, R, R) -> length-network input (B, 10, R, R)."""
    tex, keep = check_texture(texture, ctx), check_visibility(keep, ctx)
    lab = check_labels(edit_segmentation, ctx)
    return torch.cat([tex * keep, keep, labels_to_colors(lab, ctx.palette), _context_channels(ctx, lab.shape[0], lab.device)], 1)


def stage_input(stage: str, batch: dict, ctx: UVContext) -> torch.Tensor:
    """The generator input of ``stage`` from a :class:`~diffav.data.dataset.CompletionDataset` batch.

    The displacement stage reads the ground-truth full segmentation (it is trained separately,
    on the segmentation the previous stage is meant to produce)."""
    if stage == "texture":
        return texture_input(batch["partial_texture"], batch["visibility"], ctx)
    if stage == "texture_prior":
        return texture_prior_input(batch["partial_texture"], batch["visibility"], batch["prior"], ctx)
    if stage == "texture_residual":
        return residual_input(batch["partial_texture"], batch["visibility"], batch["prior"], batch["labels"], batch["prior_source"], ctx)
    if stage == "segmentation":
        return segmentation_input(batch["partial_segmentation"], batch["visibility"], ctx)
    if stage == "displacement":
        return displacement_input(batch["gt_segmentation"], ctx)
    if stage == "length":
        return length_input(batch["texture"], batch["keep"], batch["edit_segmentation"], ctx)
    check_stage(stage)
    raise AssertionError(stage)


def stage_target(stage: str, batch: dict, ctx: UVContext) -> torch.Tensor:
    """What the generator of ``stage`` should output, in its output range: texture (B, 3, R, R) in
    [0, 1], segmentation colours (B, 3, R, R) in [0, 1], displacement / DISP_SCALE (B, 3, R, R)
    in [-1, 1]; length: texture and label colours (B, 6, R, R) in [0, 1]."""
    if stage in ("texture", "texture_prior", "texture_residual"):
        return check_texture(batch["gt_texture"], ctx)
    if stage == "segmentation":
        return labels_to_colors(check_labels(batch["gt_segmentation"], ctx), ctx.palette)
    if stage == "displacement":
        d = _check_map(torch.as_tensor(batch["gt_displacement"], dtype=torch.float32), 3, ctx, "displacement", "")
        return (d / DISP_SCALE).clamp(-1, 1)
    if stage == "length":
        seg = labels_to_colors(check_labels(batch["gt_segmentation"], ctx), ctx.palette)
        return torch.cat([check_texture(batch["gt_texture"], ctx), seg], 1)
    check_stage(stage)
    raise AssertionError(stage)


def to_unit(stage: str, x: torch.Tensor) -> torch.Tensor:
    """Output-space images mapped into [0, 1] for SSIM and image grids."""
    return (x + 1) / 2 if SPECS[stage].out_activation == "tanh" else x


def decode_output(stage: str, raw: torch.Tensor, ctx: UVContext) -> dict[str, torch.Tensor]:
    """Generator output (B, 3, R, R) -> named maps: texture (B, 3, R, R) in [0, 1], the gutter
    off the layout filled from the nearest layout texel;
    segmentation (B, R, R) int64 labels and segmentation_colors (B, 3, R, R); displacement
    (B, 3, R, R) metres (tangent, bitangent, normal), zero off the layout."""
    layout = ctx.layout_tensor().to(raw.device)
    if stage in ("texture", "texture_prior", "texture_residual"):
        b, c, h, w = raw.shape
        idx = torch.as_tensor(ctx.nearest_index(), device=raw.device)
        return {"texture": raw.clamp(0, 1).reshape(b, c, h * w)[..., idx].reshape(b, c, h, w)}
    if stage == "segmentation":
        lab = colors_to_labels(raw, ctx.palette, ctx.layout)
        return {"segmentation": lab, "segmentation_colors": labels_to_colors(lab, ctx.palette)}
    if stage == "displacement":
        return {"displacement": raw * DISP_SCALE * layout}
    check_stage(stage)
    raise AssertionError(stage)
