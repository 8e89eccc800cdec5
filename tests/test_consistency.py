"""garment_consistency: a texture whose unseen texels continue the seen garments passes, one with a
shifted or rainbow back fails, with the figures the definitions give."""

import numpy as np
import pytest

from diffav.completion.consistency import SPREAD_FLOOR, garment_consistency
from diffav.core.labels import GARMENT_LABELS

R = 64
UPPER, LOWER, SKIN, HAIR = (GARMENT_LABELS.index(n) for n in ("upper", "lower", "skin", "hair"))
RED, BLUE = (0.7, 0.12, 0.14), (0.12, 0.16, 0.30)


def scene():
    """Top half upper (red), bottom half lower (navy), a skin stripe, no hair; the left half of
    the map is seen, the right half unseen; a gutter column off the layout."""
    seg = np.full((R, R), UPPER, np.int64)
    seg[R // 2:] = LOWER
    seg[:, :4] = SKIN
    layout = np.ones((R, R), bool)
    layout[:, -2:] = False
    seen = np.zeros((R, R), bool)
    seen[:, : R // 2] = True
    tex = np.zeros((R, R, 3))
    tex[seg == UPPER], tex[seg == LOWER], tex[seg == SKIN] = RED, BLUE, (0.8, 0.6, 0.5)
    return tex, seg, seen, layout


def test_consistent_texture_passes():
    tex, seg, seen, layout = scene()
    rng = np.random.default_rng(0)
    noisy = np.clip(tex + rng.normal(0, 0.01, tex.shape), 0, 1)
    # the gutter's colour must not count: paint it green
    noisy[~layout] = (0, 1, 0)
    out = garment_consistency(noisy, seg, seen, layout)
    assert set(out["labels"]) == {"upper", "lower"}
    # skin is all seen (columns 0-3), hair is absent
    assert out["skipped"] == ["skin", "hair"]
    for name in ("upper", "lower"):
        s = out["labels"][name]
        assert s["delta_e"] < 1.0
        assert 0.7 < s["spread"] < 1.4
    assert out["labels"]["upper"]["seen"] == (R // 2) * (R // 2 - 4)
    assert out["labels"]["upper"]["unseen"] == (R // 2) * (R // 2 - 2)


def test_solid_garments_score_exactly_zero_and_one():
    tex, seg, seen, layout = scene()
    out = garment_consistency(tex, seg, seen, layout)
    for s in out["labels"].values():
        assert s["delta_e"] == pytest.approx(0.0, abs=1e-9)
        assert s["spread"] == 1.0  # both spreads at the floor


def test_shifted_back_fails_by_its_colour_difference():
    from skimage.color import deltaE_cie76, rgb2lab

    tex, seg, seen, layout = scene()
    shifted = (0.2, 0.5, 0.2)
    tex[(seg == LOWER) & ~seen] = shifted
    out = garment_consistency(tex, seg, seen, layout)
    expected = float(deltaE_cie76(rgb2lab(np.array(shifted)), rgb2lab(np.array(BLUE))))
    assert out["labels"]["lower"]["delta_e"] == pytest.approx(expected, rel=1e-6)
    assert expected > 30
    assert out["worst_delta_e"] == {"label": "lower", "value": out["labels"]["lower"]["delta_e"]}
    assert out["labels"]["upper"]["delta_e"] == pytest.approx(0.0, abs=1e-9)
    # every unseen texel sits at the same chroma distance: spread = that distance / the floor
    lab_s, lab_b = rgb2lab(np.array(shifted)), rgb2lab(np.array(BLUE))
    assert out["labels"]["lower"]["spread"] == pytest.approx(np.linalg.norm(lab_s[1:] - lab_b[1:]) / SPREAD_FLOOR, rel=1e-6)


def test_rainbow_back_fails_by_its_spread_not_only_its_median():
    tex, seg, seen, layout = scene()
    rng = np.random.default_rng(1)
    # seen front: red with visible fabric noise (a spread above the floor)
    front = (seg == UPPER) & seen
    tex[front] = np.clip(np.array(RED) + rng.normal(0, 0.03, (front.sum(), 3)), 0, 1)
    back = (seg == UPPER) & ~seen
    tex[back] = rng.random((back.sum(), 3))  # every hue
    out = garment_consistency(tex, seg, seen, layout)
    up = out["labels"]["upper"]
    assert up["spread"] > 5
    assert out["worst_spread"]["label"] == "upper"
    assert out["worst_spread"]["value"] == up["spread"]
    assert out["labels"]["lower"]["spread"] == 1.0


def test_flat_completion_of_a_print_scores_below_one():
    tex, seg, seen, layout = scene()
    # a sparse print on the seen front of the upper garment, a flat red back
    front = (seg == UPPER) & seen
    stripes = (np.arange(R)[None, :] % 4 == 0) & front  # a quarter: the median stays red
    tex[stripes] = (0.95, 0.9, 0.2)
    out = garment_consistency(tex, seg, seen, layout)
    assert out["labels"]["upper"]["spread"] < 0.1
    assert out["worst_spread"]["label"] == "upper"


def test_min_texels_and_empty():
    tex, seg, seen, layout = scene()
    upper = (seg == UPPER) & layout
    n = min(int((upper & seen).sum()), int((upper & ~seen).sum()))  # the seen side, 896
    out = garment_consistency(tex, seg, seen, layout, min_texels=n)
    assert "upper" in out["labels"]
    out = garment_consistency(tex, seg, seen, layout, min_texels=n + 1)
    assert "upper" not in out["labels"] and "upper" in out["skipped"]
    out = garment_consistency(tex, seg, np.ones((R, R), bool), layout)
    assert out["labels"] == {} and out["worst_delta_e"] is None and out["worst_spread"] is None


def test_bad_shapes_raise():
    tex, seg, seen, layout = scene()
    with pytest.raises(ValueError, match="seen"):
        garment_consistency(tex, seg, seen[:-1], layout)
    with pytest.raises(ValueError, match="texture"):
        garment_consistency(tex[..., 0], seg, seen, layout)
    with pytest.raises(ValueError, match="unknown labels"):
        garment_consistency(tex, seg, seen, layout, labels=("sock",))


def test_variation_below_one_jnd_is_no_spread():
    """A plain garment whose invented texels wobble in chroma by less than one just-noticeable
    difference (about 2 ΔE at the 90th percentile) while the photo's are flatter still scores 1;
    with the old floor of half a JND (1.0) it scored about 2, the ratio of two noises. At 3 JND
    the same wobble counts."""
    from skimage.color import lab2rgb, rgb2lab

    tex, seg, seen, layout = scene()
    assert SPREAD_FLOOR == pytest.approx(2.3)
    back = (seg == LOWER) & ~seen
    base = rgb2lab(np.array(BLUE))
    ang = np.linspace(0, 2 * np.pi, back.sum(), endpoint=False)
    for radius, want in ((2.0, 1.0), (6.9, 3.0)):
        lab = np.tile(base, (back.sum(), 1))
        lab[:, 1] += radius * np.cos(ang)
        lab[:, 2] += radius * np.sin(ang)
        tex[back] = lab2rgb(lab)
        spread = garment_consistency(tex, seg, seen, layout)["labels"]["lower"]["spread"]
        assert spread == pytest.approx(want, abs=0.02), (radius, spread)
    # the old floor, asked for: the 2-ΔE wobble over a flat front's floor of 1
    tex[back] = lab2rgb(np.tile(base, (back.sum(), 1)) + np.stack([0 * ang, 2.0 * np.cos(ang), 2.0 * np.sin(ang)], 1))
    old = garment_consistency(tex, seg, seen, layout, spread_floor=1.0)["labels"]["lower"]["spread"]
    assert old == pytest.approx(2.0, abs=0.05)


def test_both_percentiles_and_their_difference_in_delta_e():
    """The spread's two percentiles are kept unfloored, and their difference (unseen minus seen,
    ΔE in a*, b*) reads alike for a plain and a busy garment where the ratio does not."""
    from diffav.core.colour import srgb_to_lab_np

    tex, seg, seen, layout = scene()
    shifted = (0.2, 0.5, 0.2)
    tex[(seg == LOWER) & ~seen] = shifted
    out = garment_consistency(tex, seg, seen, layout)
    low, up = out["labels"]["lower"], out["labels"]["upper"]
    # solid seen side: no spread; every unseen texel at one chroma distance from the seen median
    distance = float(np.linalg.norm(srgb_to_lab_np(np.array(shifted))[1:] - srgb_to_lab_np(np.array(BLUE))[1:]))
    assert low["spread_seen"] == pytest.approx(0.0, abs=1e-9)
    assert low["spread_unseen"] == pytest.approx(distance, rel=1e-9)
    assert low["spread_delta_e"] == pytest.approx(distance, rel=1e-9)
    assert low["spread"] == pytest.approx(distance / SPREAD_FLOOR, rel=1e-9)  # the ratio still floors
    assert up["spread_delta_e"] == pytest.approx(0.0, abs=1e-9)
    assert out["worst_spread_delta_e"] == {"label": "lower", "value": low["spread_delta_e"]}
    # a flatter back gives a negative difference
    rng = np.random.default_rng(2)
    front = (seg == UPPER) & seen
    tex[front] = np.clip(np.array(RED) + rng.normal(0, 0.05, (front.sum(), 3)), 0, 1)
    up = garment_consistency(tex, seg, seen, layout)["labels"]["upper"]
    assert up["spread_seen"] > 5 * SPREAD_FLOOR and up["spread_unseen"] < 2  # solid red, near the noisy median
    assert up["spread_delta_e"] == up["spread_unseen"] - up["spread_seen"] < -10
