"""Conditional patch critic for WGAN-GP training of the completion generators.

critic(cond (B, Cc, H, W), x (B, Cx, H, W)) -> scores (B, 1, h, w), one unbounded score per patch.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

CRITIC_NORMS = ("none", "instance", "layer")


@dataclass(frozen=True)
class CriticConfig:
    """cond_channels: channels of the generator input; x_channels: channels of its output.

    n_layers: stride-2 stages; each patch score sees a 70 px receptive field at n_layers=3.
    norm: "none", "instance" or "layer". Never batch norm: it couples the samples of a batch and
    so breaks the per-sample gradient penalty of WGAN-GP.
    """

    cond_channels: int
    x_channels: int
    width: int = 64
    n_layers: int = 3
    norm: str = "none"

    def __post_init__(self):
        if self.norm not in CRITIC_NORMS:
            raise ValueError(f"CriticConfig.norm must be one of {CRITIC_NORMS}, got {self.norm!r}")
        if self.cond_channels < 0 or self.x_channels < 1 or self.width < 1 or self.n_layers < 1:
            raise ValueError(f"CriticConfig: bad sizes {self}")


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "instance":
        return nn.InstanceNorm2d(channels, affine=True)
    if kind == "layer":
        # GroupNorm with one group normalises each sample over (C, H, W): layer norm for convs.
        return nn.GroupNorm(1, channels)
    return nn.Identity()


class PatchCritic(nn.Module):
    """(cond (B, Cc, H, W), x (B, Cx, H, W)) -> (B, 1, H / 2**n_layers - 2, W / 2**n_layers - 2)."""

    def __init__(self, cfg: CriticConfig):
        super().__init__()
        self.cfg = cfg
        c = cfg.cond_channels + cfg.x_channels
        layers: list[nn.Module] = []
        for i in range(cfg.n_layers):
            cout = cfg.width * min(2**i, 8)
            layers += [nn.Conv2d(c, cout, 4, 2, 1)]
            if i > 0:  # no norm on the first layer, as in pix2pix
                layers.append(_norm(cfg.norm, cout))
            layers.append(nn.LeakyReLU(0.2, inplace=True))
            c = cout
        cout = cfg.width * min(2**cfg.n_layers, 8)
        layers += [nn.Conv2d(c, cout, 4, 1, 1), _norm(cfg.norm, cout), nn.LeakyReLU(0.2, inplace=True)]
        layers.append(nn.Conv2d(cout, 1, 4, 1, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, cond: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        if cond.shape[0] != x.shape[0] or cond.shape[-2:] != x.shape[-2:]:
            raise ValueError(f"PatchCritic: cond {tuple(cond.shape)} and x {tuple(x.shape)} must share B, H, W")
        if cond.shape[1] != self.cfg.cond_channels or x.shape[1] != self.cfg.x_channels:
            raise ValueError(f"PatchCritic: expected {self.cfg.cond_channels} + {self.cfg.x_channels} channels, got {cond.shape[1]} + {x.shape[1]}")
        f = 2**self.cfg.n_layers
        if min(x.shape[-2:]) // f < 3:
            raise ValueError(f"PatchCritic: input size {x.shape[-2]}x{x.shape[-1]} too small; need at least {3 * f} px per side for n_layers={self.cfg.n_layers}")
        return self.net(torch.cat([cond, x], 1))
