"""The cases the photo job gets wrong today (issue 26), drawn on top of an ordinary subject.

Each case of :data:`~diffav.data.synth.config.CASES` is a knob ``<case>_prob`` of
:class:`~diffav.data.synth.config.SynthConfig`. They are drawn from a stream of their own (the
fifth child of the subject's ``SeedSequence([seed, index])``; the body, pose, outfit and scan
streams are the first four, unchanged), one flag per case always drawn, and each case's details
from a sub-stream of its own. So with every probability 0 (the default) a subject is exactly the
one the generator always made, and switching one case on changes nothing of the others.

The garment cases edit the outfit (a copy): what they draw is recorded in ``outfit["cases"]``,
which exists only when a case is on. The photo-only cases (``held_object``, ``crop``) are in
that record too; :mod:`diffav.data.synth.photo` renders them, the texture never shows them.
"""

from __future__ import annotations

import copy

import numpy as np

from diffav.data.synth.config import CASES, CROP_LEVELS, SynthConfig

# Light shirts under open jackets (sRGB): white, ivory, light blue, pale pink, light grey.
LIGHT_SHIRTS = np.array([(0.95, 0.95, 0.94), (0.93, 0.91, 0.84), (0.72, 0.82, 0.93), (0.94, 0.82, 0.84), (0.82, 0.83, 0.85)])
# Jackets that read against a light shirt: black, navy, charcoal, grey, brown, olive, green, denim.
JACKET_COLORS = np.array([(0.06, 0.06, 0.07), (0.10, 0.13, 0.26), (0.20, 0.21, 0.23), (0.42, 0.43, 0.45), (0.33, 0.22, 0.14),
                          (0.33, 0.35, 0.20), (0.16, 0.42, 0.26), (0.24, 0.34, 0.52)])
HELD_OBJECTS = ("cup", "phone", "book", "bottle")


def _rgb(c) -> list[float]:
    return [round(float(x), 4) for x in np.clip(c, 0, 1)]


def _hsv(rng: np.random.Generator, sat=(0.5, 0.95), val=(0.45, 0.95)) -> list[float]:
    import colorsys

    return _rgb(colorsys.hsv_to_rgb(rng.random(), rng.uniform(*sat), rng.uniform(*val)))


def case_streams(seed: int, index: int) -> tuple[np.random.Generator, dict[str, np.random.Generator]]:
    """(flag generator, {case: its details' generator}) of subject ``index`` of ``seed``."""
    child = np.random.SeedSequence([int(seed), int(index)]).spawn(5)[4]
    subs = child.spawn(1 + len(CASES))
    return np.random.default_rng(subs[0]), {c: np.random.default_rng(s) for c, s in zip(CASES, subs[1:])}


def draw_flags(flags: np.random.Generator, cfg: SynthConfig) -> set[str]:
    """The cases that are on. Every flag is drawn whatever the probabilities (a fixed number of
    draws), so one case's knob never moves another's draw."""
    u = flags.random(len(CASES) + 2)
    on = {c for k, c in enumerate(CASES) if u[k] < getattr(cfg, f"{c}_prob")}
    # Conditional knobs: an object needs a hand in front, a tie an open jacket.
    if "hand_front" not in on:
        on.discard("held_object")
    if "open_jacket" in on and u[len(CASES) + 1] < cfg.tie_prob:
        on.add("tie")
    return on


def apply_cases(outfit: dict, on: set[str], rngs: dict[str, np.random.Generator], cfg: SynthConfig) -> dict:
    """A copy of ``outfit`` with the garment cases of ``on`` applied and ``outfit["cases"]``
    recording every case that is on (photo-only ones included). ``outfit`` itself when none is."""
    if not on:
        return outfit
    o = copy.deepcopy(outfit)
    rec: dict = {}
    up = o["upper"]
    if "open_jacket" in on:
        r = rngs["open_jacket"]
        shirt = LIGHT_SHIRTS[r.integers(len(LIGHT_SHIRTS))] * r.uniform(0.95, 1.04)
        up.update(type="jacket", garment="longsleeve", sleeve=round(float(r.uniform(0.9, 0.98)), 4), chest_print=None,
                  tucked=bool(r.random() < 0.5), neckline="crew", neck_depth=0.0)
        up["texture"] = {"kind": "solid", "colors": [_rgb(shirt)], "fabric_noise": 0.02, "seed": int(r.integers(2**31))}
        garment = str(r.choice(["blazer", "suit", "zip_hoodie", "denim"]))
        color = JACKET_COLORS[r.integers(len(JACKET_COLORS))] * r.uniform(0.85, 1.15)
        o["jacket"] = {
            "garment": garment,
            "sleeve": round(float(r.uniform(0.95, 1.02)), 4),
            "hem": round(float(r.uniform(-0.12, 0.05)), 4),
            # Wide enough that the shirt (and the tie) show in the front opening.
            "opening": round(float(r.uniform(0.045, 0.08)), 4),
            "lapel": round(float(r.uniform(0.02, 0.06)), 4),
            "thickness": round(float(r.uniform(0.008, 0.02)), 4),
            "looseness": round(float(r.uniform(*cfg.looseness)), 4),
            "wrinkle": round(float(r.uniform(*cfg.wrinkle)), 4),
            "texture": {"kind": str(r.choice(["solid", "noise"], p=[0.8, 0.2])), "colors": [_rgb(color), _rgb(color * 0.8), _rgb(color * 1.15)],
                        "fabric_noise": round(float(r.uniform(0.01, 0.04)), 4), "scale": 0.06, "style": "melange",
                        "seed": int(r.integers(2**31))},
        }
        rec["open_jacket"] = garment
        if "tie" in on:
            tie = {"color": _hsv(r, val=(0.25, 0.8)), "width": round(float(r.uniform(0.035, 0.05)), 4),
                   "length": round(float(r.uniform(0.55, 0.8)), 4)}
            if r.random() < 0.4:
                tie["stripe"] = _hsv(r)
            up["tie"] = tie
            rec["tie"] = True
    if "front_print" in on:
        r = rngs["front_print"]
        # A plain top, so that "the back is plain" is the truth.
        base = up["texture"]["colors"][0]
        up["texture"] = {"kind": "solid", "colors": [base], "fabric_noise": round(float(r.uniform(0.01, 0.04)), 4),
                         "seed": int(r.integers(2**31))}
        up["chest_print"] = None
        if o.get("jacket") and "open_jacket" not in on:
            # An ordinary outfit's jacket would hide most of the print: the top is worn alone.
            o["jacket"] = None
            up["type"] = up["garment"]
        layers = []
        for k in range(1 + int(r.random() < 0.6)):  # a shape, often with a second inside it (a logo)
            c = _hsv(r) if r.random() < 0.7 else _rgb(np.asarray(base) * 0.3 if np.mean(base) > 0.5 else np.asarray(base) * 0.3 + 0.65)
            layers.append({"shape": str(r.choice(["circle", "ring", "star", "square", "bars", "triangle"])),
                           "size": round(float(r.uniform(0.08, 0.14) * (0.55 if k else 1.0)), 4),
                           "height": round(float(r.uniform(0.1, 0.2)), 4), "offset_x": 0.0, "color": c})
        layers[-1]["height"] = layers[0]["height"]  # concentric
        up["front_print"] = layers
        rec["front_print"] = [x["shape"] for x in layers]
    if "round_pattern" in on:
        r = rngs["round_pattern"]
        # On the outermost top; a plain top with a front print stays plain (that case's truth),
        # so then the bands go on the bottoms.
        target = o["jacket"] if o.get("jacket") else None if "front_print" in on else up
        tex = (target or o["lower"])["texture"]
        base = tex["colors"][0]
        second = _hsv(r) if np.abs(np.subtract(base, 0.5)).sum() < 0.6 else _rgb(1 - np.asarray(base) * 0.8)
        if r.random() < 0.65:
            new = {"kind": "stripes", "angle": float(np.pi / 2), "period": float(r.uniform(0.03, 0.09)), "duty": float(r.uniform(0.3, 0.55))}
        else:
            new = {"kind": "checks", "angle": 0.0, "period": float(r.uniform(0.04, 0.1)), "line": float(r.uniform(0.2, 0.45))}
        third = _hsv(r)
        if target is not None:
            target["texture"] = {**new, "colors": [base, second, third], "fabric_noise": tex.get("fabric_noise", 0.03), "seed": tex.get("seed", 0)}
            target["chest_print"] = None
        rec["round_pattern"] = new["kind"]
        if r.random() < 1 / 3 or target is None:
            lo = o["lower"]
            lo["texture"] = {**new, "colors": [lo["texture"]["colors"][0], _hsv(r), _hsv(r)], "fabric_noise": 0.02, "seed": lo["texture"].get("seed", 0)}
            rec["round_pattern_lower"] = True
    if "long_hair" in on:
        r = rngs["long_hair"]
        h = o["hair"]
        h.update(length="long", back=-0.12, down_back=round(float(r.uniform(0.25, 0.5)), 4), width=round(float(r.uniform(0.075, 0.11)), 4),
                 thickness=round(float(r.uniform(0.01, 0.025)), 4))
        rec["long_hair"] = h["down_back"]
    if "hood" in on:
        r = rngs["hood"]
        on_jacket = bool(o.get("jacket"))
        spec = o["jacket"] if on_jacket else up
        lining = spec["texture"]["colors"][0] if r.random() < 0.6 else _hsv(r, sat=(0.0, 0.5))
        o["hood"] = {"on": "jacket" if on_jacket else "shirt", "depth": round(float(r.uniform(0.2, 0.35)), 4),
                     "width": round(float(r.uniform(0.1, 0.14)), 4), "thickness": round(float(r.uniform(0.015, 0.03)), 4),
                     "color": _rgb(np.asarray(spec["texture"]["colors"][0]) * r.uniform(0.85, 1.0)), "edge": _rgb(lining)}
        rec["hood"] = o["hood"]["on"]
    if "hand_front" in on:
        rec["hand_front"] = {}  # a pose: generate_subject draws it and records the sides
    if "held_object" in on:
        r = rngs["held_object"]
        kind = str(r.choice(HELD_OBJECTS))
        rec["held_object"] = {"kind": kind, "color": _hsv(r, sat=(0.0, 0.9), val=(0.15, 0.95)),
                              "size": round(float(r.uniform(0.9, 1.2)), 4), "spin": round(float(r.uniform(-0.5, 0.5)), 4)}
    if "crop" in on:
        r = rngs["crop"]
        p = np.asarray(cfg.crop_level_probs, np.float64)
        rec["crop"] = {"level": CROP_LEVELS[r.choice(len(CROP_LEVELS), p=p / p.sum())], "jitter": round(float(r.uniform(-0.03, 0.03)), 4)}
    o["cases"] = rec
    return o
