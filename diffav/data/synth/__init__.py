"""Procedural clothed "scans" with exact ground truth: Anny bodies in varied poses and outfits,
their textures, segmentation and displacement maps in the body's UV space.

See :mod:`diffav.data.synth.writer` for the folder each subject is written to, and
:func:`diffav.data.synth.generate.generate_scans` for the loop (``diffav synth scans``). The cases
the photo job gets wrong (open jackets, front prints, hoods, a hand in front, crops, ...) are
knobs of :class:`SynthConfig`, off by default (:mod:`diffav.data.synth.cases`); a subject's photo
as a user would take it is :mod:`diffav.data.synth.photo`.
"""

from diffav.data.synth.config import PRESETS, SynthConfig, get_preset

__all__ = ["PRESETS", "SynthConfig", "get_preset"]
