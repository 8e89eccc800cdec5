"""The texture generator that corrects the structural prior: output = prior + learned residual,
with an optional global-context block at the bottleneck (issue 11).

The shipped texture network paints its own colours everywhere it did not see, so its worst case is
noise (pastel smudges on a plain back). This one is given the structural prior
(:mod:`diffav.completion.prior`: same-label mirrors and nearest seen texels) as three extra input
channels and adds its output to them; its last layer starts at zero, so an untrained network
returns the prior exactly and training only has to learn the corrections (the studio lighting
the partial texels carry, a print mirrored onto the back, seams).

In Anny's layout the back lies at the island's outer edges, far in UV from the front it should
match; a ResNet bottleneck of 3x3 convolutions sees about a quarter of the map. The global block
gives every bottleneck texel the whole layout: ``attention`` (multi-head self-attention over the
(R / 2**n_down)² bottleneck texels) or ``ffc`` (the spectral transform of LaMa's Fast Fourier
Convolution: a 1x1 convolution on the real and imaginary parts of the feature map's 2D FFT). Both
are residual with a zero-initialised output projection, so inserting one into a trained trunk
changes nothing until it learns.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from diffav.nn.generator import GeneratorConfig, ResnetGenerator

GLOBAL_BLOCKS = ("none", "attention", "ffc")


@dataclass(frozen=True)
class PriorGeneratorConfig(GeneratorConfig):
    """:class:`~diffav.nn.generator.GeneratorConfig` plus:

    prior_channel: the first of the three input channels that hold the prior (sRGB in [0, 1]);
        the output is those channels plus the network's residual.
    global_block: none, attention or ffc (see the module docstring), after the residual blocks.
    heads: attention heads (must divide the bottleneck's channels).
    """

    out_activation: str = "none"
    prior_channel: int = 11
    global_block: str = "attention"
    heads: int = 4

    def __post_init__(self):
        super().__post_init__()
        if self.out_activation != "none":
            raise ValueError(f"PriorGeneratorConfig.out_activation must be 'none' (the output is prior + residual), got {self.out_activation!r}")
        if self.out_channels != 3 or not 0 <= self.prior_channel <= self.in_channels - 3:
            raise ValueError(f"PriorGeneratorConfig: the prior's 3 channels from {self.prior_channel} must lie in the {self.in_channels} inputs, and the output has 3")
        if self.global_block not in GLOBAL_BLOCKS:
            raise ValueError(f"PriorGeneratorConfig.global_block must be one of {GLOBAL_BLOCKS}, got {self.global_block!r}")
        if self.heads < 1:
            raise ValueError(f"PriorGeneratorConfig.heads must be >= 1, got {self.heads}")

    def bottleneck_channels(self) -> int:
        return min(self.width * 2**self.n_down, 8 * self.width)


class BottleneckAttention(nn.Module):
    """x (B, C, H, W) -> x + proj(attention(norm(x))), same shape; every texel attends to all H * W.
    The texels' positions are in the features already (the generator's input has u, v)."""

    def __init__(self, channels: int, heads: int = 4):
        super().__init__()
        if channels % heads:
            raise ValueError(f"BottleneckAttention: {heads} heads do not divide {channels} channels")
        self.heads = heads
        self.norm = nn.GroupNorm(1, channels)
        self.qkv = nn.Conv2d(channels, 3 * channels, 1)
        self.proj = nn.Conv2d(channels, channels, 1)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        q, k, v = self.qkv(self.norm(x)).reshape(b, 3, self.heads, c // self.heads, h * w).transpose(-1, -2).unbind(1)
        y = F.scaled_dot_product_attention(q, k, v)  # (B, heads, H * W, C / heads)
        return x + self.proj(y.transpose(-1, -2).reshape(b, c, h, w))


class ResidualSpectralBlock(nn.Module):
    """LaMa's global branch as a residual block: x (B, C, H, W) -> x + proj(irfft2(f(rfft2(x)))),
    same shape; f is a 1x1 convolution, ReLU, 1x1 convolution on the stacked real and imaginary
    parts, so each output texel depends on every input texel. Unlike
    :class:`diffav.nn.ffc.SpectralTransform` (FFC's path, which changes the channel count), it
    starts as the identity (``proj`` zero-initialised)."""

    def __init__(self, channels: int):
        super().__init__()
        self.norm = nn.GroupNorm(1, channels)
        self.freq = nn.Sequential(nn.Conv2d(2 * channels, 2 * channels, 1), nn.ReLU(inplace=True), nn.Conv2d(2 * channels, 2 * channels, 1))
        self.proj = nn.Conv2d(channels, channels, 1)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        f = torch.fft.rfft2(self.norm(x).float(), norm="ortho")  # (B, C, H, W // 2 + 1) complex
        z = self.freq(torch.cat([f.real, f.imag], 1))
        y = torch.fft.irfft2(torch.complex(z[:, :c], z[:, c:]), s=(h, w), norm="ortho")
        return x + self.proj(y.to(x.dtype))


class PriorResidualGenerator(ResnetGenerator):
    """x (B, in_channels, H, W), the prior at channels ``prior_channel`` .. +3 -> prior + residual
    (B, 3, H, W), unbounded (clamp to [0, 1] when decoding). The trunk's parameters have the names
    and shapes of a :class:`~diffav.nn.generator.ResnetGenerator`'s (apart from the stem's input
    channels), so a trained texture generator can seed it (:func:`init_from_generator`)."""

    def __init__(self, cfg: PriorGeneratorConfig):
        super().__init__(cfg)
        c = cfg.bottleneck_channels()
        self.glob = {"none": lambda: nn.Identity(), "attention": lambda: BottleneckAttention(c, cfg.heads),
                     "ffc": lambda: ResidualSpectralBlock(c)}[cfg.global_block]()
        conv = self.head[-1]
        nn.init.zeros_(conv.weight)  # an untrained network returns the prior exactly
        nn.init.zeros_(conv.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != self.cfg.in_channels:
            raise ValueError(f"PriorResidualGenerator: expected (B, {self.cfg.in_channels}, H, W), got {tuple(x.shape)}")
        self.check_size(x.shape[-2], x.shape[-1])
        p = self.cfg.prior_channel
        h = self.glob(self.res(self.down(self.stem(x))))
        return x[:, p:p + 3] + self.head(self.up(h))


def build_generator(cfg: GeneratorConfig) -> ResnetGenerator:
    """The generator class a config describes."""
    return PriorResidualGenerator(cfg) if isinstance(cfg, PriorGeneratorConfig) else ResnetGenerator(cfg)


@torch.no_grad()
def init_from_generator(gen: nn.Module, state: dict[str, torch.Tensor], skip: tuple[str, ...] = ("head.",)) -> dict[str, int]:
    """Copy a trained generator's weights into ``gen`` where names and shapes allow: tensors of the
    same shape are copied; a convolution with more input channels here (the stem, which also sees
    the prior) gets the old ones and zeros for the new; names starting with ``skip`` are left as
    initialised (the head: the old one outputs a texture, this one a residual that starts at 0).
    Returns counts {"copied", "padded", "kept"}."""
    own = gen.state_dict()
    counts = {"copied": 0, "padded": 0, "kept": 0}
    for name, t in own.items():
        src = state.get(name)
        if src is None or name.startswith(skip):
            counts["kept"] += 1
            continue
        src = src.to(t.dtype)
        if src.shape == t.shape:
            t.copy_(src)
            counts["copied"] += 1
        elif src.ndim == 4 and t.ndim == 4 and src.shape[0] == t.shape[0] and src.shape[2:] == t.shape[2:] and src.shape[1] < t.shape[1]:
            t.zero_()
            t[:, :src.shape[1]] = src
            counts["padded"] += 1
        else:
            counts["kept"] += 1
    return counts
