"""The generator's failing cases (issue 26): each appears when forced and its ground truth is
right; the default subjects stay what they were; the same seed gives the same subject."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

from diffav.core.labels import GARMENT_LABELS
from diffav.data.synth.config import CASES, get_preset, with_cases

SEED, INDEX, UV, TEX = 5, 3, 64, 256
GARMENT_CASES = ("open_jacket", "tie", "front_print", "round_pattern", "long_hair", "hood", "hand_front")
UPPER = GARMENT_LABELS.index("upper")


def _digest(s) -> str:
    h = hashlib.sha1()
    for a in (s.texture, s.segmentation, s.displacement, s.offsets, s.vertices, s.pose):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def made(body):
    """{case or "none": (subject, rest geometry, texel raster at TEX, surface points, layers)}."""
    from diffav.data.synth.garments import rest_geometry
    from diffav.data.synth.generate import generate_subject, texel_layers

    out = {}
    for case in ("none", "crop", *GARMENT_CASES):
        cfg = get_preset("default") if case == "none" else with_cases(get_preset("default"), case)
        s = generate_subject(body, SEED, INDEX, cfg, uv_res=UV, texture_res=TEX)
        geom = rest_geometry(body, torch.from_numpy(s.shape)[None].to(body.dtype))
        raster, sp, layers = texel_layers(geom, s.outfit, TEX)
        out[case] = (s, geom, raster, sp, layers)
    return out


def _colours(entry) -> np.ndarray:
    s, _, raster, _, _ = entry
    return s.texture[raster.mask].astype(np.float64) / 255.0


def _back(geom, sp, margin: float = 0.02) -> np.ndarray:
    """Texels behind the body's frontal plane (the rest body's 3D back), with a margin."""
    return sp.points[:, 2] < geom.neck[2] - margin


def test_every_case_is_off_by_default_and_photo_only_cases_leave_the_subject_alone(made):
    from diffav.data.synth.cases import apply_cases, case_streams, draw_flags

    cfg = get_preset("default")
    # held_object is a share of the hand_front subjects, so it may stay above 0.
    assert all(getattr(cfg, f"{c}_prob") == 0 for c in CASES if c != "held_object")
    flags, rngs = case_streams(SEED, INDEX)
    assert draw_flags(flags, cfg) == set()
    outfit = {"upper": {}}
    assert apply_cases(outfit, set(), rngs, cfg) is outfit  # no case: the very outfit, no "cases" key
    none, crop = made["none"][0], made["crop"][0]
    assert "cases" not in none.outfit
    # A crop is a framing of the photo: the subject, its texture and its maps are the same.
    assert crop.outfit["cases"]["crop"]["level"] in ("knees", "mid_thigh", "waist")
    assert _digest(crop) == _digest(none)
    assert {k: v for k, v in crop.outfit.items() if k != "cases"} == none.outfit


def test_each_case_appears_when_forced(made):
    for case in GARMENT_CASES:
        cases = made[case][0].outfit["cases"]
        assert case in cases, (case, cases)
        assert _digest(made[case][0]) != _digest(made["none"][0]), case


def test_same_seed_same_subject_with_cases(body, made):
    from diffav.data.synth.generate import generate_subject

    cfg = get_preset("product")
    a = generate_subject(body, SEED, 11, cfg, uv_res=UV, texture_res=TEX)
    b = generate_subject(body, SEED, 11, cfg, uv_res=UV, texture_res=TEX)
    assert _digest(a) == _digest(b)
    assert json.dumps(a.outfit, sort_keys=True) == json.dumps(b.outfit, sort_keys=True)


def test_open_jacket_covers_the_back_and_shows_a_light_shirt_in_front(made):
    from diffav.data.synth.garments import LAYERS

    s, geom, _raster, sp, layers = made["open_jacket"]
    trunk = np.isin(geom.face_part[sp.faces], [geom.part_names.index("torso")])
    jacket, shirt = layers == LAYERS.index("jacket"), layers == LAYERS.index("shirt")
    back = trunk & _back(geom, sp) & (sp.points[:, 1] > geom.hip_y + 0.2 * geom.torso_length) & (sp.points[:, 1] < geom.shoulder_y - 0.02)
    assert back.sum() > 200
    # Every texel of the upper back not under hair or the hood is the jacket's; the shirt only in front.
    assert (jacket | (layers == LAYERS.index("hair")))[back].all()
    # The shirt shows in the front opening, and at the back only as its collar above the jacket's.
    assert shirt.sum() > 50
    nape = shirt & _back(geom, sp, 0.0)
    assert not nape.any() or np.linalg.norm(sp.points[nape] - geom.neck, axis=1).max() < 0.12 * geom.torso_scale
    col = _colours(made["open_jacket"])
    shirt_rgb = np.asarray(s.outfit["upper"]["texture"]["colors"][0])
    jacket_rgb = np.asarray(s.outfit["jacket"]["texture"]["colors"][0])
    assert shirt_rgb.mean() > 0.7  # a light shirt
    tie = made["open_jacket"][0].outfit["upper"].get("tie")
    plain_shirt = shirt if tie is None else shirt & (np.abs(sp.points[:, 0]) > 0.06 * geom.torso_scale)
    if plain_shirt.sum() > 20:
        assert np.abs(np.median(col[plain_shirt], 0) - shirt_rgb).max() < 0.08
    # The jacket's colour on its back (fabric grain and melange noise are a few per cent).
    assert np.abs(np.median(col[back & jacket], 0) - jacket_rgb).max() < 0.12
    # Both are "upper": the label set has no outer-garment label (see the report).
    seg = s.segmentation
    assert UPPER in np.unique(seg)


def test_a_tie_lies_on_the_front_of_the_shirt(made):
    from diffav.data.synth.garments import LAYERS, tie_mask

    s, geom, _raster, sp, layers = made["tie"]
    tie = s.outfit["upper"]["tie"]
    shirt = layers == LAYERS.index("shirt")
    m = tie_mask(geom, sp, tie) > 0.5
    assert m.any() and not (m & _back(geom, sp, 0.0)).any()
    on = m & shirt
    assert on.sum() > 20
    col = _colours(made["tie"])
    if "stripe" not in tie:
        assert np.abs(np.median(col[on], 0) - np.asarray(tie["color"])).max() < 0.08


def test_front_print_is_on_the_front_only_and_the_back_is_plain(made):
    from diffav.data.synth.garments import LAYERS
    from diffav.data.synth.patterns import chest_print_mask

    s, geom, _raster, sp, layers = made["front_print"]
    up = s.outfit["upper"]
    assert up["texture"]["kind"] == "solid" and up["front_print"]
    top = layers == LAYERS.index("shirt")
    back = _back(geom, sp, 0.0)
    texel = 1.0 / TEX
    cover = np.zeros(len(sp.points))
    for layer in up["front_print"]:
        cover = np.maximum(cover, chest_print_mask(layer, geom, sp, texel))
    # The print's texels: many on the front, not one on the back half (the rest body's 3D back).
    assert (cover[top] > 0.5).sum() > 100
    assert cover[back].max() == 0.0
    # The texture agrees: the back of the top is its plain colour (fabric grain only).
    col = _colours(made["front_print"])
    base = np.asarray(up["texture"]["colors"][0])
    dev = np.abs(col[top & back] - base).max(1)
    assert np.quantile(dev, 0.99) < 0.06 + 1.5 / 255
    # ... and the print's colour shows on the front.
    printed = top & (cover > 0.99)
    for layer in up["front_print"][-1:]:  # the top layer of a logo is never covered
        assert np.abs(np.median(col[printed & (chest_print_mask(layer, geom, sp, texel) > 0.99)], 0) - np.asarray(layer["color"])).max() < 0.1


def test_round_stripes_run_round_the_body(made):
    from diffav.data.synth.garments import LAYERS
    from diffav.data.synth.patterns import fabric_coords

    s, geom, _raster, sp, layers = made["round_pattern"]
    owner = s.outfit.get("jacket") or s.outfit["upper"]
    spec = owner["texture"]
    assert spec["kind"] in ("stripes", "checks")
    layer_name = "jacket" if s.outfit.get("jacket") else "shirt"
    sel = layers == LAYERS.index(layer_name)
    _around, along, piece = fabric_coords(geom, sp.points, sp.faces, layer_name)
    trunk = sel & (piece == 0)
    if spec["kind"] == "stripes":
        # Bands across the body: the colour depends on the height alone, so the front and the
        # back at the same height (away from a band's edge) are the same band.
        w = along[trunk] / spec["period"]
        frac = w - np.floor(w)
        col = _colours(made["round_pattern"])[trunk]
        duty = spec["duty"]
        inner = (np.abs(frac - (1 - duty / 2)) < 0.3 * duty) | (np.abs(frac - (1 - duty) / 2) < 0.3 * (1 - duty))
        front, back = sp.points[trunk, 2] > geom.neck[2] + 0.03, sp.points[trunk, 2] < geom.neck[2] - 0.03
        c0, c1 = np.asarray(spec["colors"][0]), np.asarray(spec["colors"][1])
        band = frac > 1 - duty
        for side in (front, back):
            for b, c in ((band, c1), (~band, c0)):
                m = side & inner & b
                assert m.sum() > 30
                assert np.abs(np.median(col[m], 0) - c).max() < 0.08


def test_long_hair_falls_over_the_back(made):
    s, geom, _raster, sp, layers = made["long_hair"]
    from diffav.data.synth.garments import LAYERS

    assert s.outfit["hair"]["length"] == "long"
    trunk = np.isin(geom.face_part[sp.faces], [geom.part_names.index("torso")])
    hair = layers == LAYERS.index("hair")
    on_back = hair & trunk
    assert on_back.sum() > 100 and not (on_back & ~_back(geom, sp, 0.0)).any()
    # The label map says hair there too (the segmentation is at UV, the layers at TEX: compare counts).
    assert (s.segmentation == GARMENT_LABELS.index("hair")).sum() > (made["none"][0].segmentation == GARMENT_LABELS.index("hair")).sum()


def test_hood_lies_on_the_upper_back_and_adds_bulk(made):
    from diffav.data.synth.garments import LAYERS, SurfacePoints, hood_mask

    s, geom, _raster, sp, layers = made["hood"]
    hood = s.outfit["hood"]
    m = hood_mask(geom, sp, hood)
    assert m.sum() > 100 and not (m & ~_back(geom, sp, 0.0)).any()
    hair = layers == LAYERS.index("hair")
    assert (layers[m & ~hair] == LAYERS.index(hood["on"])).all()
    # Its thickness: the hood's vertices stand further out than without it.
    on = hood_mask(geom, SurfacePoints.of_faces(geom), hood)
    verts = np.unique(geom.faces[on])
    n_with = np.linalg.norm(s.offsets[verts], axis=1)
    n_without = np.linalg.norm(made["none"][0].offsets[verts], axis=1)
    assert np.median(n_with - n_without) > 0.5 * hood["thickness"]


def test_a_hand_in_front_of_the_torso(made, body):
    s = made["hand_front"][0]
    sides = s.outfit["cases"]["hand_front"]["sides"]
    with torch.no_grad():
        out = body(pose=torch.from_numpy(s.pose)[None].to(body.dtype), shape=torch.from_numpy(s.shape)[None].to(body.dtype))
    j = {n: out.joints[0, k].numpy() for k, n in enumerate(body.joint_names)}
    v = out.vertices[0].numpy()
    torso = body.part_labels.cpu().numpy() == body.part_names.index("torso")
    for sd in sides:
        w = j["left_wrist" if sd == "L" else "right_wrist"]
        near = torso & (np.abs(v[:, 1] - w[1]) < 0.05)
        # In front of the torso's front surface at the wrist's height, within its width or so.
        assert near.any()
        assert w[2] > v[near, 2].max(), (sd, w, v[near, 2].max())
        assert np.abs(w[0]) < np.abs(v[near, 0]).max() + 0.06
        assert v[near, 1].min() <= w[1] <= v[near, 1].max()
