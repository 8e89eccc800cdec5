"""ResNet encoder-decoder generator shared by the three completion stages (texture,
segmentation, displacement in UV space; after Lazova et al. 3DV 2019 / pix2pix).

Input and output are UV maps of the same size: x (B, in_channels, H, W) -> (B, out_channels, H, W).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

NORMS = ("instance", "batch", "none")
OUT_ACTIVATIONS = ("sigmoid", "tanh", "none")


@dataclass(frozen=True)
class GeneratorConfig:
    """in_channels/out_channels: e.g. texture 3+1 (partial RGB + visibility) -> 3.

    width: channels after the stem; each downsampling doubles them (capped at 8 * width).
    n_down: stride-2 stages; H and W must be divisible by 2**n_down.
    n_res: residual blocks at the bottleneck.
    """

    in_channels: int
    out_channels: int
    width: int = 32
    n_down: int = 3
    n_res: int = 6
    norm: str = "instance"
    out_activation: str = "sigmoid"

    def __post_init__(self):
        if self.norm not in NORMS:
            raise ValueError(f"GeneratorConfig.norm must be one of {NORMS}, got {self.norm!r}")
        if self.out_activation not in OUT_ACTIVATIONS:
            raise ValueError(f"GeneratorConfig.out_activation must be one of {OUT_ACTIVATIONS}, got {self.out_activation!r}")
        for name in ("in_channels", "out_channels", "width"):
            if getattr(self, name) < 1:
                raise ValueError(f"GeneratorConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.n_down < 0 or self.n_res < 0:
            raise ValueError(f"GeneratorConfig.n_down and n_res must be >= 0, got {self.n_down}, {self.n_res}")


def make_norm(kind: str, channels: int) -> nn.Module:
    if kind == "instance":
        # affine: a learnt scale/shift per channel, as in pix2pix's instance norm variant.
        return nn.InstanceNorm2d(channels, affine=True)
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    return nn.Identity()


def conv_block(cin: int, cout: int, k: int, stride: int, norm: str, act: bool = True) -> nn.Sequential:
    """Reflection pad + conv + norm + ReLU. Reflection (not zero) padding avoids dark seams at
    the UV map borders."""
    layers: list[nn.Module] = [nn.ReflectionPad2d(k // 2), nn.Conv2d(cin, cout, k, stride, bias=norm != "batch")]
    layers.append(make_norm(norm, cout))
    if act:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class ResBlock(nn.Module):
    """x (B, C, H, W) -> x + f(x), same shape."""

    def __init__(self, channels: int, norm: str):
        super().__init__()
        self.body = nn.Sequential(conv_block(channels, channels, 3, 1, norm), conv_block(channels, channels, 3, 1, norm, act=False))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class ResnetGenerator(nn.Module):
    """x (B, in_channels, H, W) -> (B, out_channels, H, W); H, W divisible by 2**n_down."""

    def __init__(self, cfg: GeneratorConfig):
        super().__init__()
        self.cfg = cfg
        w, cap = cfg.width, 8 * cfg.width
        chans = [min(w * 2**i, cap) for i in range(cfg.n_down + 1)]
        self.stem = conv_block(cfg.in_channels, w, 7, 1, cfg.norm)
        self.down = nn.Sequential(*[conv_block(chans[i], chans[i + 1], 3, 2, cfg.norm) for i in range(cfg.n_down)])
        self.res = nn.Sequential(*[ResBlock(chans[-1], cfg.norm) for _ in range(cfg.n_res)])
        # Nearest upsampling + conv instead of transposed conv: no checkerboard artefacts.
        self.up = nn.Sequential(
            *[nn.Sequential(nn.Upsample(scale_factor=2, mode="nearest"), conv_block(chans[i + 1], chans[i], 3, 1, cfg.norm))
              for i in reversed(range(cfg.n_down))]
        )
        self.head = nn.Sequential(nn.ReflectionPad2d(3), nn.Conv2d(w, cfg.out_channels, 7))
        self.out_act = {"sigmoid": nn.Sigmoid(), "tanh": nn.Tanh(), "none": nn.Identity()}[cfg.out_activation]

    def check_size(self, h: int, w: int) -> None:
        """Raise ValueError unless (h, w) goes through the encoder and back to the same size."""
        f = 2**self.cfg.n_down
        if h % f or w % f:
            raise ValueError(f"ResnetGenerator: input size {h}x{w} must be divisible by 2**n_down = {f}")
        # Reflection padding needs each side longer than the pad: 3 at the stem, 1 at the bottleneck.
        if min(h, w) < 4 or min(h, w) // f < 2:
            raise ValueError(f"ResnetGenerator: input size {h}x{w} is too small; need at least {max(4, 2 * f)} px per side for n_down={self.cfg.n_down}")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != self.cfg.in_channels:
            raise ValueError(f"ResnetGenerator: expected (B, {self.cfg.in_channels}, H, W), got {tuple(x.shape)}")
        self.check_size(x.shape[-2], x.shape[-1])
        return self.out_act(self.head(self.up(self.res(self.down(self.stem(x))))))
