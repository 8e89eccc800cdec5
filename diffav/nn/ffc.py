"""Fast Fourier Convolution (Chi et al., NeurIPS 2020), as LaMa uses it for inpainting (Suvorov
et al., WACV 2022): a convolution whose channels are split into a local part (3x3 convolutions)
and a global part (a 1x1 convolution in the 2D Fourier domain), with cross paths between the two.
Every output texel of the global part depends on every input texel, so one block gives a UV map's
back (at the island's outer edges in Anny's layout) the whole front to look at.

Shapes: x (B, C, H, W) -> (B, C, H, W) throughout; the first ``C - C_g`` channels are the local
part, the last ``C_g = round(ratio_global * C)`` the global part (kept concatenated, so a block is
a drop-in for :class:`~diffav.nn.generator.ResBlock`).
"""

from __future__ import annotations

import torch
from torch import nn

from diffav.nn.generator import make_norm


class FourierUnit(nn.Module):
    """x (B, C, H, W) -> (B, C, H, W): rfft2 (orthonormal), a 1x1 convolution, norm and ReLU on the
    stacked real and imaginary parts (2C channels), irfft2 back to (H, W). Computed in float32
    (half-precision FFTs need power-of-two sizes on CUDA and lose the small coefficients)."""

    def __init__(self, channels: int, norm: str = "instance"):
        super().__init__()
        self.conv = nn.Conv2d(2 * channels, 2 * channels, 1, bias=norm == "none")
        self.norm = make_norm(norm, 2 * channels)
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        f = torch.fft.rfft2(x.float(), norm="ortho")  # (B, C, H, W // 2 + 1) complex
        z = self.act(self.norm(self.conv(torch.cat([f.real, f.imag], 1))))
        y = torch.fft.irfft2(torch.complex(z[:, :c].float(), z[:, c:].float()), s=(h, w), norm="ortho")
        return y.to(x.dtype)


class SpectralTransform(nn.Module):
    """LaMa's global-to-global path: x (B, Cin, H, W) -> (B, Cout, H, W) = conv1x1(h + FU(h)),
    h = ReLU(norm(conv1x1(x))) with Cout / 2 channels."""

    def __init__(self, cin: int, cout: int, norm: str = "instance"):
        super().__init__()
        mid = max(1, cout // 2)
        self.reduce = nn.Sequential(nn.Conv2d(cin, mid, 1, bias=norm == "none"), make_norm(norm, mid), nn.ReLU(inplace=True))
        self.fu = FourierUnit(mid, norm)
        self.expand = nn.Conv2d(mid, cout, 1, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.reduce(x)
        return self.expand(h + self.fu(h))


def _conv3(cin: int, cout: int) -> nn.Module:
    # Reflection padding, as the generator's own blocks (no dark seams at the UV map's borders).
    return nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(cin, cout, 3, bias=False))


class FFC(nn.Module):
    """One Fast Fourier Convolution with norm and (optionally) ReLU: x (B, C, H, W) ->
    (B, C, H, W). Local out = l2l(x_l) + g2l(x_g) (3x3 convolutions); global out = l2g(x_l)
    (3x3) + g2g(x_g) (:class:`SpectralTransform`)."""

    def __init__(self, channels: int, ratio_global: float = 0.5, norm: str = "instance", act: bool = True):
        super().__init__()
        if not 0.0 < ratio_global < 1.0:
            raise ValueError(f"FFC: ratio_global must be in (0, 1), got {ratio_global}")
        self.cg = min(channels - 1, max(1, round(ratio_global * channels)))
        self.cl = channels - self.cg
        self.l2l, self.g2l, self.l2g = _conv3(self.cl, self.cl), _conv3(self.cg, self.cl), _conv3(self.cl, self.cg)
        self.g2g = SpectralTransform(self.cg, self.cg, norm)
        self.norm_l, self.norm_g = make_norm(norm, self.cl), make_norm(norm, self.cg)
        self.act = nn.ReLU(inplace=True) if act else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        xl, xg = x[:, :self.cl], x[:, self.cl:]
        yl = self.act(self.norm_l(self.l2l(xl) + self.g2l(xg)))
        yg = self.act(self.norm_g(self.l2g(xl) + self.g2g(xg)))
        return torch.cat([yl, yg], 1)


class FFCResBlock(nn.Module):
    """LaMa's residual block: x (B, C, H, W) -> x + FFC(FFC(x)) (the second without ReLU), same
    shape; a drop-in for :class:`~diffav.nn.generator.ResBlock` with a global receptive field."""

    def __init__(self, channels: int, ratio_global: float = 0.5, norm: str = "instance"):
        super().__init__()
        self.body = nn.Sequential(FFC(channels, ratio_global, norm), FFC(channels, ratio_global, norm, act=False))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)
