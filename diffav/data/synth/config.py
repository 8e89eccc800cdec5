"""How synthetic clothed scans are drawn: one dataclass of ranges and probabilities, with presets.

Ranges are ``(low, high)`` for uniform draws. Lengths are metres, angles radians; phenotypes are
Anny's, in [0, 1]. Anny's age anchors are newborn -1/3, baby 0, child 1/3, young adult 2/3 and
old 1: bodies reach full height at about 0.65 (0.5 is a teenager, about 1.62 m), so adults are
drawn from 0.62 up. Anny's height phenotype spans 1.35-2.4 m for adult men at 0-1, so it is kept
to the realistic middle (men about 1.6-1.95 m, women 1.45-1.8 m).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from diffav.errors import InputError

UPPER_TYPES = ("tshirt", "longsleeve", "sleeveless", "jacket")
LOWER_TYPES = ("shorts", "three_quarter", "trousers")
HAIR_LENGTHS = ("buzz", "short", "medium", "long")
PATTERNS = ("solid", "stripes", "checks", "dots", "noise", "blocks")
# The cases the photo job gets wrong today (issue 26), each a knob ``<case>_prob`` of
# :class:`SynthConfig`; the photo-only ones change the photo of the subject, never its texture.
CASES = ("open_jacket", "front_print", "round_pattern", "long_hair", "hood", "hand_front", "held_object", "crop")
PHOTO_ONLY_CASES = ("held_object", "crop")
CROP_LEVELS = ("knees", "mid_thigh", "waist")


@dataclass
class SynthConfig:
    """Distributions of bodies, poses, outfits and scan meshes.

    Attributes:
        age: Anny age range (adults: >= 0.62, see the module docstring).
        height: Anny height phenotype range.
        muscle, weight, proportions: the other phenotype ranges.
        hard_pose_prob: share of subjects in a harder pose (bent elbows/knees, raised arm, twist).
        arm_down: how far below horizontal the arms hang in ordinary poses (Anny's zero pose has
            about 0.85 rad); kept well short of the torso so garments don't intersect.
        articulation: standard deviation of the small random rotations of the other joints.
        upper_probs: weights of :data:`UPPER_TYPES`; lower_probs: of :data:`LOWER_TYPES`.
        pattern_probs: weights of :data:`PATTERNS` for each garment.
        chest_print_prob: chance of a small print on the front of the shirt.
        thickness: garment thickness along the normal (tight fit), metres.
        looseness: extra offset of loose garments, metres (scaled by a per-garment factor in [0, 1]).
        wrinkle: amplitude of the low-frequency wrinkle noise, metres.
        hair_thickness: hair volume on the crown, metres.
        border_smoothing: Laplacian iterations that soften offsets at garment borders.
        subdivide_fraction: share of the body's surface whose triangles the scan splits in four
            (their neighbours in two or three, so the mesh stays conforming).
        jitter: tangential jitter of scan vertices, as a fraction of the local edge length.
        scan_noise: normal noise of scan vertices (scanner noise), metres.
        hair_length_probs: weights of :data:`HAIR_LENGTHS`.

        The cases of :data:`CASES` (see :mod:`diffav.data.synth.cases`), each drawn with its own
        probability from a stream of its own, so that the default (all 0) draws exactly the
        subjects it always drew:

        open_jacket_prob: an open jacket (blazer, suit, zip hoodie, denim) over a light shirt.
        tie_prob: given an open jacket of that case, a tie on the shirt.
        front_print_prob: a large print or logo on the front of a plain top (the back stays plain).
        round_pattern_prob: bands or checks on the top that run round the body (and, a third of
            the time, on the bottoms too).
        long_hair_prob: long hair falling over the upper back.
        hood_prob: a hood lying on the upper back (of the jacket when there is one).
        hand_front_prob: a hand held in front of the torso (a pose).
        held_object_prob: the share of the hand-in-front subjects with an object in the hand (a cup, a phone, a book, a
            bottle): in the photo only, not in the texture.
        crop_prob: the photo cut off by its bottom edge at one of :data:`CROP_LEVELS` (a framing
            of the photo, not of the subject).
        crop_level_probs: weights of :data:`CROP_LEVELS`.
    """

    age: tuple[float, float] = (0.62, 0.98)
    height: tuple[float, float] = (0.2, 0.56)
    muscle: tuple[float, float] = (0.15, 0.85)
    weight: tuple[float, float] = (0.15, 0.85)
    proportions: tuple[float, float] = (0.2, 0.8)
    hard_pose_prob: float = 0.2
    arm_down: tuple[float, float] = (0.45, 0.95)
    articulation: float = 0.05
    upper_probs: tuple[float, ...] = (0.35, 0.25, 0.15, 0.25)
    lower_probs: tuple[float, ...] = (0.25, 0.2, 0.55)
    pattern_probs: tuple[float, ...] = (0.35, 0.2, 0.12, 0.1, 0.12, 0.11)
    chest_print_prob: float = 0.3
    thickness: tuple[float, float] = (0.003, 0.012)
    looseness: tuple[float, float] = (0.0, 0.015)
    wrinkle: tuple[float, float] = (0.001, 0.005)
    hair_thickness: tuple[float, float] = (0.004, 0.025)
    border_smoothing: int = 3
    subdivide_fraction: float = 0.6
    jitter: float = 0.15
    scan_noise: float = 0.0003
    hair_length_probs: tuple[float, ...] = (0.15, 0.4, 0.3, 0.15)
    open_jacket_prob: float = 0.0
    tie_prob: float = 0.6
    front_print_prob: float = 0.0
    round_pattern_prob: float = 0.0
    long_hair_prob: float = 0.0
    hood_prob: float = 0.0
    hand_front_prob: float = 0.0
    held_object_prob: float = 0.6
    crop_prob: float = 0.0
    crop_level_probs: tuple[float, ...] = (1.0, 1.0, 1.0)

    def __post_init__(self):
        for name in ("upper_probs", "lower_probs", "pattern_probs", "hair_length_probs"):
            probs = getattr(self, name)
            n = {"upper_probs": UPPER_TYPES, "lower_probs": LOWER_TYPES, "pattern_probs": PATTERNS,
                 "hair_length_probs": HAIR_LENGTHS}[name]
            if len(probs) != len(n) or min(probs) < 0 or sum(probs) <= 0:
                raise InputError(f"synth config: {name} needs {len(n)} non-negative weights, got {probs}")
        for name in ("hard_pose_prob", "tie_prob", "held_object_prob", *(f"{c}_prob" for c in CASES)):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                raise InputError(f"synth config: {name} must be in [0, 1], got {value}")
        p = self.crop_level_probs
        if len(p) != len(CROP_LEVELS) or min(p) < 0 or sum(p) <= 0:
            raise InputError(f"synth config: crop_level_probs needs {len(CROP_LEVELS)} non-negative weights, got {p}")


PRESETS: dict[str, SynthConfig] = {
    "default": SynthConfig(),
    # More difficult data: half the subjects in hard poses, looser clothes, busier patterns.
    "hard": SynthConfig(
        hard_pose_prob=0.5,
        articulation=0.08,
        looseness=(0.0, 0.025),
        wrinkle=(0.002, 0.008),
        pattern_probs=(0.2, 0.22, 0.16, 0.14, 0.16, 0.12),
    ),
    # What `diffav avatar` gets from users and gets wrong today (issue 26): the default bodies and
    # outfits with the failing cases mixed in, about one subject in six or seven for each.
    "product": SynthConfig(
        hard_pose_prob=0.25,
        open_jacket_prob=0.15,
        front_print_prob=0.2,
        round_pattern_prob=0.15,
        long_hair_prob=0.15,
        hood_prob=0.1,
        hand_front_prob=0.15,
        crop_prob=0.3,
    ),
}


def with_cases(cfg: SynthConfig, *cases: str, off: bool = False) -> SynthConfig:
    """A copy of ``cfg`` with each case of ``cases`` forced on (probability 1; ``held_object``
    and ``tie`` also force what they need: a hand in front, an open jacket), or off."""
    p = 0.0 if off else 1.0
    changes: dict = {}
    for case in cases:
        if case == "tie":
            changes["tie_prob"] = p
            if not off:
                changes["open_jacket_prob"] = 1.0
            continue
        if case not in CASES:
            raise InputError(f"unknown synth case {case!r}; choose one of {', '.join((*CASES, 'tie'))}")
        changes[f"{case}_prob"] = p
        if case == "held_object" and not off:
            changes["hand_front_prob"] = 1.0
    return dataclasses.replace(cfg, **changes)


def get_preset(name: str) -> SynthConfig:
    """A copy of the preset ``name`` (see :data:`PRESETS`)."""
    if name not in PRESETS:
        raise InputError(f"unknown synth preset {name!r}; choose one of {', '.join(PRESETS)}")
    return dataclasses.replace(PRESETS[name])
