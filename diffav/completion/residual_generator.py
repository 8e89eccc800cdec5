"""The learned completion's network (issue 26): structural prior + a learned residual, with Fast
Fourier Convolution residual blocks (LaMa) at the bottleneck so that every texel sees the whole
layout: the back, at the island's outer edges in Anny's UV layout, sees the front it should match
or not match.

It builds on :class:`~diffav.completion.prior_generator.PriorResidualGenerator` (issue 11: the
same stem, encoder, decoder and zero-initialised head, so an untrained network returns the prior
exactly) and replaces its 3x3 residual blocks by :class:`~diffav.nn.ffc.FFCResBlock`\\ s; the
optional ``global_block`` (attention or a spectral transform after the blocks) stays available.
Its inputs are the ``texture_residual`` stage's (:func:`diffav.completion.stages.residual_input`):
they tell it which source the prior copied each texel from, so it can learn where a copy is wrong
(a front print mirrored to the back, a shirt seen through an open jacket).
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import nn

from diffav.completion.prior_generator import (
    PriorGeneratorConfig,
    PriorResidualGenerator,
)
from diffav.completion.prior_generator import build_generator as _build_prior_generator
from diffav.nn.ffc import FFCResBlock
from diffav.nn.generator import GeneratorConfig, ResBlock, ResnetGenerator

RES_BLOCKS = ("ffc", "conv")


@dataclass(frozen=True)
class ResidualGeneratorConfig(PriorGeneratorConfig):
    """:class:`~diffav.completion.prior_generator.PriorGeneratorConfig` plus:

    res_blocks: ``ffc`` (every bottleneck block a Fast Fourier Convolution block) or ``conv``
        (the plain 3x3 blocks, for comparison).
    ratio_global: the share of each FFC block's channels in its global (Fourier) part.

    Defaults: no extra ``global_block`` (the FFC blocks are global already), the prior at input
    channels 4..6 (:data:`diffav.completion.stages.SPECS` ``texture_residual``).
    """

    prior_channel: int = 4
    global_block: str = "none"
    res_blocks: str = "ffc"
    ratio_global: float = 0.5

    def __post_init__(self):
        super().__post_init__()
        if self.res_blocks not in RES_BLOCKS:
            raise ValueError(f"ResidualGeneratorConfig.res_blocks must be one of {RES_BLOCKS}, got {self.res_blocks!r}")
        if not 0.0 < self.ratio_global < 1.0:
            raise ValueError(f"ResidualGeneratorConfig.ratio_global must be in (0, 1), got {self.ratio_global}")


class ResidualGenerator(PriorResidualGenerator):
    """x (B, in_channels, H, W), the prior at channels ``prior_channel`` .. +3 -> prior + residual
    (B, 3, H, W), unbounded (clamp to [0, 1] when decoding); H, W divisible by 2**n_down. With
    the zero-initialised head the output is exactly the prior until training moves it."""

    def __init__(self, cfg: ResidualGeneratorConfig):
        super().__init__(cfg)
        c = cfg.bottleneck_channels()
        if cfg.res_blocks == "ffc":
            self.res = nn.Sequential(*[FFCResBlock(c, cfg.ratio_global, cfg.norm) for _ in range(cfg.n_res)])
        else:
            self.res = nn.Sequential(*[ResBlock(c, cfg.norm) for _ in range(cfg.n_res)])


def build_generator(cfg: GeneratorConfig) -> ResnetGenerator:
    """The generator class a config describes (this module's, the prior generator's or the
    plain :class:`~diffav.nn.generator.ResnetGenerator`)."""
    return ResidualGenerator(cfg) if isinstance(cfg, ResidualGeneratorConfig) else _build_prior_generator(cfg)
