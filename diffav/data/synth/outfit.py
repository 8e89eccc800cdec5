"""Drawing an outfit: garment types and cuts, colours, patterns, skin tone and hair.

An outfit is a plain dict of JSON types (written to ``params.json`` as is). Colours are sRGB in
[0, 1]; lengths along limbs are fractions (0.5 at the elbow or knee, 1 at the wrist or ankle);
heights on the torso are fractions of the hip-to-shoulder length above the hip joints.
"""

from __future__ import annotations

import colorsys

import numpy as np

from diffav.data.synth.config import (
    HAIR_LENGTHS,
    LOWER_TYPES,
    PATTERNS,
    UPPER_TYPES,
    SynthConfig,
)

# Light to deep skin tones (sRGB), roughly spanning the Fitzpatrick scale.
SKIN_TONES = np.array(
    [
        (0.97, 0.83, 0.73),
        (0.93, 0.76, 0.64),
        (0.87, 0.67, 0.54),
        (0.78, 0.58, 0.44),
        (0.68, 0.48, 0.34),
        (0.56, 0.38, 0.26),
        (0.43, 0.28, 0.19),
        (0.31, 0.20, 0.14),
    ]
)
HAIR_COLORS = {
    "black": (0.05, 0.04, 0.04),
    "dark_brown": (0.16, 0.10, 0.07),
    "brown": (0.32, 0.21, 0.13),
    "light_brown": (0.50, 0.36, 0.23),
    "blonde": (0.80, 0.66, 0.45),
    "auburn": (0.50, 0.22, 0.11),
    "grey": (0.58, 0.57, 0.55),
    "white": (0.86, 0.85, 0.82),
}
# Common garment colours (sRGB); the rest are drawn in HSV.
GARMENT_COLORS = np.array(
    [
        (0.95, 0.95, 0.93),  # white
        (0.08, 0.08, 0.09),  # black
        (0.12, 0.16, 0.30),  # navy
        (0.45, 0.46, 0.48),  # grey
        (0.76, 0.70, 0.58),  # beige
        (0.35, 0.38, 0.22),  # olive
        (0.25, 0.36, 0.55),  # denim
        (0.70, 0.12, 0.14),  # red
        (0.42, 0.10, 0.16),  # burgundy
        (0.13, 0.32, 0.20),  # forest
        (0.85, 0.66, 0.20),  # mustard
        (0.60, 0.75, 0.88),  # light blue
        (0.92, 0.68, 0.74),  # pink
        (0.40, 0.27, 0.17),  # brown
        (0.80, 0.40, 0.15),  # orange
    ]
)
SHOE_COLORS = np.array([(0.06, 0.06, 0.06), (0.92, 0.92, 0.90), (0.35, 0.22, 0.12), (0.55, 0.52, 0.50), (0.12, 0.15, 0.28), (0.62, 0.50, 0.36)])
PRINT_SHAPES = ("circle", "ring", "star", "square", "bars", "triangle")


def _rgb(c) -> list[float]:
    return [round(float(x), 4) for x in np.clip(c, 0, 1)]


def garment_color(rng: np.random.Generator) -> list[float]:
    """A plausible garment colour: a common one (60 %) or a random hue."""
    if rng.random() < 0.6:
        c = GARMENT_COLORS[rng.integers(len(GARMENT_COLORS))] * rng.uniform(0.85, 1.1)
    else:
        c = colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.2, 0.85), rng.uniform(0.25, 0.95))
    return _rgb(c)


def _contrast(rng: np.random.Generator, base) -> list[float]:
    """A second colour that reads against ``base``: a different colour, or base much lighter/darker."""
    for _ in range(8):
        c = garment_color(rng)
        if np.abs(np.subtract(c, base)).sum() > 0.45:
            return c
    lum = float(np.mean(base))
    return _rgb(np.asarray(base) * 0.35 if lum > 0.5 else np.asarray(base) * 0.4 + 0.6)


def sample_pattern(rng: np.random.Generator, cfg: SynthConfig, kind: str | None = None) -> dict:
    """A garment texture: {"kind": one of :data:`PATTERNS`, colours, sizes (metres), angles}.

    Stripes, checks and dots are laid out in the garment's own coordinates (around and along
    the torso or limb, see :mod:`diffav.data.synth.patterns`), angles relative to "along".
    """
    if kind is None:
        p = np.asarray(cfg.pattern_probs, np.float64)
        kind = PATTERNS[rng.choice(len(PATTERNS), p=p / p.sum())]
    base = garment_color(rng)
    spec: dict = {"kind": kind, "colors": [base], "fabric_noise": round(float(rng.uniform(0.01, 0.06)), 4)}
    if kind == "stripes":
        spec["colors"].append(_contrast(rng, base))
        # Mostly bands across the garment, some lengthwise, a few diagonal.
        spec["angle"] = float(rng.choice([np.pi / 2, 0.0, rng.uniform(0.2, 1.4) * rng.choice([-1, 1])], p=[0.6, 0.25, 0.15]))
        spec["period"] = float(rng.uniform(0.012, 0.08))
        spec["duty"] = float(rng.uniform(0.2, 0.6))
    elif kind == "checks":
        spec["colors"] += [_contrast(rng, base), _contrast(rng, base)]
        spec["angle"] = float(rng.choice([0.0, np.pi / 4], p=[0.8, 0.2]))
        spec["period"] = float(rng.uniform(0.02, 0.09))
        spec["line"] = float(rng.uniform(0.15, 0.45))
    elif kind == "dots":
        spec["colors"].append(_contrast(rng, base))
        spec["period"] = float(rng.uniform(0.015, 0.05))
        spec["radius"] = float(rng.uniform(0.15, 0.35))
    elif kind == "noise":
        spec["colors"] += [_contrast(rng, base), garment_color(rng)]
        spec["scale"] = float(rng.uniform(0.03, 0.15))
        spec["style"] = str(rng.choice(["camo", "melange", "blotch"]))
    elif kind == "blocks":
        spec["colors"].append(_contrast(rng, base))
        spec["style"] = str(rng.choice(["band", "sleeves", "split"]))
        spec["band"] = [float(rng.uniform(0.25, 0.55)), float(rng.uniform(0.08, 0.25))]
        spec["split_normal"] = _rgb_unit(rng)
    spec["seed"] = int(rng.integers(2**31))
    return spec


def _rgb_unit(rng: np.random.Generator) -> list[float]:
    v = rng.normal(size=3)
    v[2] *= 0.3  # mostly planes cutting across the front
    return [round(float(x), 4) for x in v / np.linalg.norm(v)]


def sample_outfit(rng: np.random.Generator, cfg: SynthConfig, age: float = 0.7) -> dict:
    """A complete outfit, skin and hair: a JSON-serialisable dict (see the module docstring).

    Args:
        rng: the subject's generator.
        cfg: the distributions.
        age: Anny age of the subject (older people have grey hair more often).
    """
    p = np.asarray(cfg.upper_probs, np.float64)
    utype = UPPER_TYPES[rng.choice(len(UPPER_TYPES), p=p / p.sum())]
    p = np.asarray(cfg.lower_probs, np.float64)
    ltype = LOWER_TYPES[rng.choice(len(LOWER_TYPES), p=p / p.sum())]

    def fit():
        return {
            "thickness": round(float(rng.uniform(*cfg.thickness)), 4),
            "looseness": round(float(rng.uniform(*cfg.looseness)), 4),
            "wrinkle": round(float(rng.uniform(*cfg.wrinkle)), 4),
        }

    shirt_type = utype if utype != "jacket" else str(rng.choice(["tshirt", "longsleeve"]))
    sleeve = {"tshirt": rng.uniform(0.14, 0.4), "longsleeve": rng.uniform(0.9, 0.98), "sleeveless": 0.0}[shirt_type]
    neckline = str(rng.choice(["crew", "v", "scoop"], p=[0.55, 0.25, 0.2]))
    upper = {
        "type": utype,
        "garment": shirt_type,
        "sleeve": round(float(sleeve), 4),
        "hem": round(float(rng.uniform(-0.1, 0.14)), 4),
        "tucked": bool(rng.random() < 0.15),
        "neckline": neckline,
        "neck_depth": round(float(0.0 if neckline == "crew" else rng.uniform(0.05, 0.14)), 4),
        "neck_width": round(float(rng.uniform(0.05, 0.09)), 4),
        "strap": round(float(rng.uniform(0.025, 0.06)), 4),
        "armhole": round(float(rng.uniform(0.07, 0.13)), 4),
        **fit(),
        "texture": sample_pattern(rng, cfg),
    }
    print_spec = None
    if rng.random() < cfg.chest_print_prob and utype != "jacket":
        print_spec = {
            "shape": str(rng.choice(PRINT_SHAPES)),
            "size": round(float(rng.uniform(0.03, 0.07)), 4),
            "height": round(float(rng.uniform(0.05, 0.12)), 4),
            "offset_x": round(float(rng.choice([0.0, 0.0, rng.uniform(-0.07, 0.07)])), 4),
            "color": _contrast(rng, upper["texture"]["colors"][0]),
        }
    upper["chest_print"] = print_spec

    jacket = None
    if utype == "jacket":
        jacket = {
            "garment": str(rng.choice(["blazer", "denim", "bomber", "parka"])),
            "sleeve": round(float(rng.uniform(0.93, 1.02)), 4),
            "hem": round(float(rng.uniform(-0.12, 0.08)), 4),
            "opening": round(float(rng.uniform(0.015, 0.06)), 4),
            "lapel": round(float(rng.uniform(0.02, 0.06)), 4),
            **fit(),
            "texture": sample_pattern(rng, cfg, kind=str(rng.choice(["solid", "noise", "checks"], p=[0.7, 0.2, 0.1]))),
        }
        jacket["thickness"] = round(jacket["thickness"] + float(rng.uniform(0.004, 0.01)), 4)

    length = {"shorts": rng.uniform(0.2, 0.42), "three_quarter": rng.uniform(0.64, 0.82), "trousers": rng.uniform(0.94, 1.01)}[ltype]
    lower_kind = "noise" if rng.random() < 0.35 else None  # denim-like noise is common
    lower = {
        "type": ltype,
        "length": round(float(length), 4),
        "waist": round(float(rng.uniform(0.08, 0.24)), 4),
        **fit(),
        "texture": sample_pattern(rng, cfg, kind=lower_kind),
    }
    if lower_kind == "noise" and rng.random() < 0.6:
        lower["texture"].update(style="melange", colors=[_rgb(np.array([0.17, 0.25, 0.42]) * rng.uniform(0.6, 1.3))] * 2 + [_rgb([0.3, 0.4, 0.6])])

    shoes = {
        "style": str(rng.choice(["sneakers", "shoes", "boots"], p=[0.5, 0.3, 0.2])),
        "color": _rgb(SHOE_COLORS[rng.integers(len(SHOE_COLORS))] * rng.uniform(0.85, 1.1)),
        "sole_color": _rgb(SHOE_COLORS[rng.integers(2)]),
        "thickness": round(float(rng.uniform(0.004, 0.01)), 4),
    }
    shoes["height"] = round(float({"sneakers": rng.uniform(0.0, 0.04), "shoes": 0.0, "boots": rng.uniform(0.12, 0.3)}[shoes["style"]]), 4)
    shoes["sole"] = round(float(rng.uniform(0.012, 0.03)), 4)

    p = np.asarray(cfg.hair_length_probs, np.float64)
    hlen = HAIR_LENGTHS[rng.choice(len(HAIR_LENGTHS), p=p / p.sum())]
    old = float(np.clip((age - 0.8) / 0.2, 0, 1))
    names = list(HAIR_COLORS)
    w = np.array([0.22, 0.22, 0.18, 0.12, 0.12, 0.06, 0.05 + 0.5 * old, 0.03 + 0.4 * old])
    hcolor = names[rng.choice(len(names), p=w / w.sum())]
    hair = {
        "length": hlen,
        "color_name": hcolor,
        "color": _rgb(np.asarray(HAIR_COLORS[hcolor]) * rng.uniform(0.85, 1.15)),
        # Hairline heights above the ears (average-head metres): forehead and nape.
        "front": round(float(rng.uniform(0.075, 0.095)), 4),
        "back": round(float({"buzz": rng.uniform(-0.035, -0.015), "short": rng.uniform(-0.045, -0.02), "medium": rng.uniform(-0.09, -0.05), "long": -0.12}[hlen]), 4),
        "thickness": round(float({"buzz": 0.002, "short": rng.uniform(0.006, 0.015), "medium": rng.uniform(*cfg.hair_thickness), "long": rng.uniform(*cfg.hair_thickness)}[hlen]), 4),
        "down_back": round(float(rng.uniform(0.05, 0.35)), 4),
        "width": round(float(rng.uniform(0.06, 0.1)), 4),
        "ear_clear": round(float(rng.uniform(0.025, 0.035)), 4),
    }
    tone_t = rng.random()
    k = tone_t * (len(SKIN_TONES) - 1)
    i = min(int(k), len(SKIN_TONES) - 2)
    skin = SKIN_TONES[i] + (SKIN_TONES[i + 1] - SKIN_TONES[i]) * (k - i)
    skin = skin * rng.uniform(0.96, 1.04, 3)
    face = {
        "lips": _rgb(skin * np.array([0.82, 0.6, 0.6])),
        "brows": _rgb(np.minimum(np.asarray(hair["color"]) * 0.7, skin * 0.45) if hcolor not in ("grey", "white") else np.asarray(hair["color"]) * 0.8),
        "eyes": _rgb(np.array(rng.choice([(0.25, 0.15, 0.08), (0.12, 0.08, 0.05), (0.25, 0.4, 0.55), (0.3, 0.4, 0.25)]))),
    }
    return {
        "upper": upper,
        "jacket": jacket,
        "lower": lower,
        "shoes": shoes,
        "hair": hair,
        "skin": {"tone": _rgb(skin), "tone_index": round(float(tone_t), 4)},
        "face": face,
        "noise_seed": int(rng.integers(2**31)),
    }
