"""Losses of the completion stages: WGAN-GP adversarial terms, masked L1 and DSSIM (MS-SSIM).

Images are (B, C, H, W); SSIM-based terms assume values in [0, data_range].
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

MS_SSIM_WEIGHTS = (0.0448, 0.2856, 0.3001, 0.2363, 0.1333)


# --------------------------------------------------------------------------- adversarial (WGAN-GP)

def wgan_critic_loss(real_scores: torch.Tensor, fake_scores: torch.Tensor) -> torch.Tensor:
    """E[D(fake)] - E[D(real)] over batch and patches; the critic minimises it. -> scalar."""
    return fake_scores.mean() - real_scores.mean()


def wgan_generator_loss(fake_scores: torch.Tensor) -> torch.Tensor:
    """-E[D(fake)]; the generator minimises it. -> scalar."""
    return -fake_scores.mean()


def gradient_penalty(
    critic: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    cond: torch.Tensor,
    real: torch.Tensor,
    fake: torch.Tensor,
    weight: float = 10.0,
    *,
    alpha: torch.Tensor | None = None,
    patch_reduction: str = "mean",
) -> torch.Tensor:
    """WGAN-GP: weight * E[(||grad_x D(cond, x_hat)|| - 1)^2], x_hat between real and fake.

    cond (B, Cc, H, W); real, fake (B, C, H, W); alpha (B,) in [0, 1], drawn uniformly when None.
    A sample's score is the mean of its patch scores ("mean", the quantity the WGAN losses
    average) or their sum ("sum", as in the pix2pix code base). Only x_hat is differentiated, not
    cond: the constraint is on the critic as a function of the generator's output. The graph is
    kept (create_graph) so the penalty trains the critic. -> scalar.
    """
    if real.shape != fake.shape:
        raise ValueError(f"gradient_penalty: real {tuple(real.shape)} and fake {tuple(fake.shape)} differ")
    if patch_reduction not in ("mean", "sum"):
        raise ValueError(f"gradient_penalty: patch_reduction must be 'mean' or 'sum', got {patch_reduction!r}")
    b = real.shape[0]
    if alpha is None:
        alpha = torch.rand(b, device=real.device, dtype=real.dtype)
    alpha = alpha.reshape(b, *([1] * (real.ndim - 1)))
    x_hat = (alpha * real.detach() + (1 - alpha) * fake.detach()).requires_grad_(True)
    scores = critic(cond, x_hat).reshape(b, -1)
    per_sample = scores.mean(1) if patch_reduction == "mean" else scores.sum(1)
    (grad,) = torch.autograd.grad(per_sample.sum(), x_hat, create_graph=True)
    norm = grad.reshape(b, -1).norm(2, dim=1)
    return weight * ((norm - 1) ** 2).mean()


# --------------------------------------------------------------------------- reconstruction

def l1_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None, eps: float = 1e-8) -> torch.Tensor:
    """Mean |pred - target| over the texels where mask > 0 (mask may be soft).

    pred, target (B, C, H, W); mask broadcastable to them, e.g. (B, 1, H, W). An all-zero mask
    gives 0 (not NaN), so an empty UV chart never poisons a batch. -> scalar.
    """
    diff = (pred - target).abs()
    if mask is None:
        return diff.mean()
    m = mask.to(diff.dtype).expand_as(diff)
    return (diff * m).sum() / m.sum().clamp_min(eps)


def gaussian_window(size: int, sigma: float, dtype=torch.float32, device=None) -> torch.Tensor:
    """Normalised 1-D Gaussian, (size,)."""
    x = torch.arange(size, dtype=dtype, device=device) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    return g / g.sum()


def _blur(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """Separable 'valid' Gaussian filter per channel: (B, C, H, W) -> (B, C, H - k + 1, W - k + 1)."""
    c, k = x.shape[1], g.numel()
    x = F.conv2d(x, g.reshape(1, 1, 1, k).expand(c, 1, 1, k), groups=c)
    return F.conv2d(x, g.reshape(1, 1, k, 1).expand(c, 1, k, 1), groups=c)


def _ssim_cs(x: torch.Tensor, y: torch.Tensor, g: torch.Tensor, data_range: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel SSIM and contrast-structure term, each (B, C), means over the valid window."""
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    mx, my = _blur(x, g), _blur(y, g)
    sxx = _blur(x * x, g) - mx * mx
    syy = _blur(y * y, g) - my * my
    sxy = _blur(x * y, g) - mx * my
    cs = (2 * sxy + c2) / (sxx + syy + c2)
    ssim = (2 * mx * my + c1) / (mx * mx + my * my + c1) * cs
    return ssim.mean((-2, -1)), cs.mean((-2, -1))


def ms_ssim(
    pred: torch.Tensor,
    target: torch.Tensor,
    data_range: float = 1.0,
    weights: Sequence[float] = MS_SSIM_WEIGHTS,
    win_size: int = 11,
    sigma: float = 1.5,
) -> torch.Tensor:
    """Multi-scale SSIM (Wang et al. 2003), pred, target (B, C, H, W) -> (B,), mean over channels.

    Scale i > 0 is a 2x average-pooled copy of scale i - 1 (odd sides replicate-padded by one). The window
    is applied without padding, so a scale is usable only while its shorter side is >= win_size.
    Small images: the coarse scales that do not fit are dropped and the remaining weights
    renormalised to sum to 1 (5 scales need >= 161 px, i.e. (win_size - 1) * 16 + 1); an image
    shorter than win_size uses a single scale with the window cut to the largest odd size that
    fits. With weights=(1,) this is plain single-scale SSIM.

    Where every one of 5 scales fits and no side is ever odd (e.g. the 256² UV maps of training),
    this is exactly pytorch-msssim's ``ms_ssim`` (same window, pooling and relu), which computes
    it; that library refuses images under 161 px and pads odd sides on both ends, so the rest
    goes through :func:`ms_ssim_scales`, the same computation written out (tests/test_metrics.py
    checks the two agree).
    """
    if pred.shape != target.shape or pred.ndim != 4:
        raise ValueError(f"ms_ssim: pred {tuple(pred.shape)} and target {tuple(target.shape)} must be equal (B, C, H, W)")
    h, w = pred.shape[-2:]
    if len(weights) == 5 and min(h, w) > (win_size - 1) * 16 and h % 16 == 0 and w % 16 == 0:
        from pytorch_msssim import ms_ssim as library_ms_ssim

        wts = [float(x) / sum(weights) for x in weights]
        return library_ms_ssim(pred, target, data_range=data_range, size_average=False, win_size=win_size,
                               win_sigma=sigma, weights=wts)
    return ms_ssim_scales(pred, target, data_range, weights, win_size, sigma)


def ms_ssim_scales(pred: torch.Tensor, target: torch.Tensor, data_range: float = 1.0,
                   weights: Sequence[float] = MS_SSIM_WEIGHTS, win_size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """:func:`ms_ssim` at any size, written out: (B, C, H, W), (B, C, H, W) -> (B,)."""
    side = min(pred.shape[-2:])
    if side < win_size:
        win_size = side if side % 2 else side - 1
        if win_size < 1:
            raise ValueError(f"ms_ssim: image {tuple(pred.shape[-2:])} is empty")
    n, s = 1, side
    while n < len(weights):
        s = math.ceil(s / 2)
        if s < win_size:
            break
        n += 1
    w = torch.tensor(weights[:n], dtype=pred.dtype, device=pred.device)
    w = w / w.sum()
    g = gaussian_window(win_size, sigma, pred.dtype, pred.device)
    x, y, vals = pred, target, []
    for i in range(n):
        ssim, cs = _ssim_cs(x, y, g, data_range)
        # relu: negative cs/ssim (anti-correlated patches) has no real fractional power.
        vals.append(torch.relu(ssim if i == n - 1 else cs))
        if i < n - 1:
            pad = (0, x.shape[-1] % 2, 0, x.shape[-2] % 2)
            x = F.avg_pool2d(F.pad(x, pad, mode="replicate"), 2)
            y = F.avg_pool2d(F.pad(y, pad, mode="replicate"), 2)
    v = torch.stack(vals, 0)  # (n, B, C)
    return torch.prod(v ** w.reshape(-1, 1, 1), 0).mean(1)


def dssim(pred: torch.Tensor, target: torch.Tensor, data_range: float = 1.0, **kw) -> torch.Tensor:
    """(1 - MS-SSIM) / 2, averaged over the batch: 0 for identical images. -> scalar."""
    return ((1 - ms_ssim(pred, target, data_range, **kw)) / 2).mean()


class DSSIMLoss(nn.Module):
    """Module form of dssim, for loss tables in training configs."""

    def __init__(self, data_range: float = 1.0):
        super().__init__()
        self.data_range = data_range

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return dssim(pred, target, self.data_range)


class MaskedL1Loss(nn.Module):
    """Module form of l1_loss."""

    def forward(self, pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return l1_loss(pred, target, mask)
