"""A perceptual colour term for the completion's training: the mean CIEDE2000 difference between
a predicted and a target texture, through the one colour module (:mod:`diffav.core.colour`), so
the loss measures what the benchmarks' and the consistency score's ΔE00 measure."""

from __future__ import annotations

import torch

from diffav.core.colour import delta_e_ciede2000, srgb_to_lab


def delta_e_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None, eps: float = 1e-8) -> torch.Tensor:
    """Mean ΔE00 over the texels where mask > 0 (mask may be soft).

    pred, target (B, 3, H, W) sRGB-encoded in [0, 1] (pred is clamped to [0, 1] first: outside
    it the colour has no sRGB meaning, and L1 already pulls it back); mask broadcastable to
    (B, 1, H, W). In ΔE00 units (1 is about a just-noticeable difference). An all-zero mask gives
    0. -> scalar, differentiable in pred (finite gradients at greys and equal colours).
    """
    if pred.shape != target.shape or pred.ndim != 4 or pred.shape[1] != 3:
        raise ValueError(f"delta_e_loss: expected two (B, 3, H, W) tensors, got {tuple(pred.shape)} and {tuple(target.shape)}")
    de = delta_e_ciede2000(srgb_to_lab(pred.clamp(0, 1).movedim(1, -1)), srgb_to_lab(target.movedim(1, -1)))  # (B, H, W)
    if mask is None:
        return de.mean()
    m = mask.to(de.dtype).expand(pred.shape[0], 1, *pred.shape[2:])[:, 0]
    return (de * m).sum() / m.sum().clamp_min(eps)
