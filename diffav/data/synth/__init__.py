"""Procedural clothed "scans" with exact ground truth: Anny bodies in varied poses and outfits,
their textures, segmentation and displacement maps in the body's UV space.

See :mod:`diffav.data.synth.writer` for the folder each subject is written to, and
:func:`diffav.data.synth.generate.generate_scans` for the loop (``diffav synth scans``).
"""

from diffav.data.synth.config import PRESETS, SynthConfig, get_preset

__all__ = ["PRESETS", "SynthConfig", "get_preset"]
