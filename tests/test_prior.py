"""structural_prior: the mirror, then the nearest seen texel of the same label, then the label's
median, exactly in that order on hand-made maps; and the garment's own colour on a generated
subject with solid garments."""

import numpy as np
import pytest

from diffav.completion.prior import NO_EVIDENCE_GREY, mirror_sources, structural_prior
from diffav.uv.mirror import MirrorMaps

R = 8
A, B = 4, 5


def toy(mirror_rows=True):
    """Labels A (columns 0-3) and B (4-6), column 7 off the layout; rows 0-3 seen; the
    front/back mirror of (r, c) is (7 - r, c), the other reflections point nowhere."""
    layout = np.ones((R, R), bool)
    layout[:, 7] = False
    seg = np.where(np.arange(R)[None, :] < 4, A, B).repeat(R, 0)
    seg[~layout] = 0
    seen = np.zeros((R, R), bool)
    seen[:4] = True
    tex = np.random.default_rng(0).random((R, R, 3)).astype(np.float32)
    index = np.full((3, R * R), -1, np.int64)
    r, c = np.divmod(np.arange(R * R), R)
    if mirror_rows:
        index[0] = (R - 1 - r) * R + c
    index[:, ~layout.reshape(-1)] = -1
    distance = np.where(index >= 0, 0.0, np.inf).astype(np.float32)
    return tex, seen, seg, layout, MirrorMaps(index, layout, distance)


def test_unseen_texels_copy_their_seen_mirror_and_seen_texels_stay():
    tex, seen, seg, layout, maps = toy()
    out = structural_prior(tex, seen, seg, maps, layout)
    assert out.dtype == np.float32 and out.shape == (R, R, 3)
    np.testing.assert_array_equal(out[seen], tex[seen])
    for r in range(4, R):
        np.testing.assert_array_equal(out[r, :7], tex[R - 1 - r, :7])
    np.testing.assert_array_equal(out[:, 7], tex[:, 7])  # off the layout: as given


def test_a_mirror_of_another_label_or_too_far_is_not_used():
    tex, seen, seg, layout, maps = toy()
    # (7, 0)'s mirror (0, 0) now carries label B: (7, 0) must take its nearest seen A texel in UV,
    # (3, 0) (four rows up; (0, 1) is further).
    seg[0, 0] = B
    src = mirror_sources(seen & layout, seg, maps)
    assert src[7 * R + 0] == -1 and src[7 * R + 1] == 0 * R + 1
    out = structural_prior(tex, seen, seg, maps, layout, max_nearest=1.0)
    np.testing.assert_array_equal(out[7, 0], tex[3, 0])
    # a mirror further than max_mirror_distance is not used either
    far = MirrorMaps(maps.index, maps.layout, np.where(maps.index >= 0, 0.05, np.inf).astype(np.float32))
    assert (mirror_sources(seen & layout, seg, far, max_distance=0.04) == -1).all()


def test_a_seen_texel_left_out_of_the_sources_keeps_its_colour_and_spreads_nowhere():
    tex, seen, seg, layout, maps = toy()
    sources = seen.copy()
    sources[0, 0] = False  # (7, 0)'s mirror: a chest print, say
    out = structural_prior(tex, seen, seg, maps, layout, max_nearest=1.0, sources=sources)
    np.testing.assert_array_equal(out[0, 0], tex[0, 0])  # seen: kept
    np.testing.assert_array_equal(out[7, 0], tex[3, 0])  # not its mirror: the nearest source
    np.testing.assert_array_equal(out[7, 1], tex[0, 1])  # the others as before
    with pytest.raises(ValueError, match="sources"):
        structural_prior(tex, seen, seg, maps, layout, sources=sources[:4])


def test_nearest_seen_texel_of_the_same_label_then_its_median():
    tex, seen, seg, layout, _ = toy()
    no_mirror = toy(mirror_rows=False)[4]
    # rows 4-7 unseen, no mirrors: row 4 copies row 3 (one texel away) of its own column
    out = structural_prior(tex, seen, seg, no_mirror, layout, max_nearest=1.5 / R)
    np.testing.assert_array_equal(out[4, :7], tex[3, :7])
    # rows 5-7 are further than 1.5 texels: each label's median seen colour
    for label, cols in ((A, slice(0, 4)), (B, slice(4, 7))):
        med = np.median(tex[:4, cols].reshape(-1, 3), 0)
        np.testing.assert_allclose(out[5:, cols].reshape(-1, 3), np.broadcast_to(med, (3 * (cols.stop - cols.start), 3)), atol=0)


def test_nearest_along_the_body_with_positions():
    tex, seen, seg, layout, _ = toy()
    no_mirror = toy(mirror_rows=False)[4]
    # texel points on a cylinder that closes the map's rows: row 7 lies next to row 0 in 3D
    r, c = np.mgrid[0:R, 0:R].astype(np.float64)
    ang = 2 * np.pi * r / R
    pos = np.stack([np.cos(ang), np.sin(ang), c], -1) * 0.01 * R / (2 * np.pi)
    out = structural_prior(tex, seen, seg, no_mirror, layout, positions=pos, max_nearest=0.02)
    np.testing.assert_array_equal(out[7, :7], tex[0, :7])
    np.testing.assert_array_equal(out[4, :7], tex[3, :7])


def test_a_label_nobody_saw_is_grey():
    tex, seen, seg, layout, maps = toy()
    seg[4:, :4] = 6  # a label that only unseen texels have
    out = structural_prior(tex, seen, seg, maps, layout)
    np.testing.assert_array_equal(out[4:, :4], NO_EVIDENCE_GREY)


def test_shapes_are_checked():
    tex, seen, seg, layout, maps = toy()
    with pytest.raises(ValueError, match="seen"):
        structural_prior(tex, seen[:4], seg, maps, layout)
    with pytest.raises(ValueError, match="mirror maps"):
        structural_prior(tex[:4, :4], seen[:4, :4], seg[:4, :4], maps, layout[:4, :4])
    with pytest.raises(ValueError, match="positions"):
        structural_prior(tex, seen, seg, maps, layout, positions=np.zeros((4, 4, 3)))


@pytest.fixture(scope="module")
def solid_subject(body):
    """Generated subject 11 of seed 0 (a solid sleeveless top and solid trousers) at 128², with
    the front half of every body part (rest pose, +z) seen, as a frontal photo would."""
    from diffav.completion.context import body_context
    from diffav.completion.prior import body_texel_positions
    from diffav.data.synth.config import get_preset
    from diffav.data.synth.generate import generate_subject

    subj = generate_subject(body, 0, 11, get_preset("default"), uv_res=128, texture_res=256)
    ctx = body_context(128)
    pos = body_texel_positions(128)
    seen = np.zeros((128, 128), bool)
    for p in np.unique(ctx.parts[ctx.layout]):
        m = ctx.layout & (ctx.parts == p)
        seen[m] = pos[m][:, 2] > pos[m][:, 2].mean()
    return subj, ctx, seen


@pytest.mark.parametrize("garment", ["upper", "lower"])
def test_prior_paints_a_solid_garment_its_colour(solid_subject, garment):
    from diffav.core.labels import GARMENT_LABELS

    subj, ctx, seen = solid_subject
    spec = subj.outfit[garment]["texture"]
    assert spec["kind"] == "solid", "the generator drew another outfit for this subject: pick a solid one"
    tex = subj.gt_texture / 255.0
    seg = subj.segmentation.astype(np.int64)
    out = structural_prior(np.where(seen[..., None], tex, 0), seen, seg, ctx.mirror, ctx.layout)
    np.testing.assert_array_equal(out[seen & ctx.layout], tex[seen & ctx.layout].astype(np.float32))
    unseen = ctx.layout & ~seen & (seg == GARMENT_LABELS.index(garment))
    assert unseen.sum() > 500
    err = np.abs(out[unseen] - np.array(spec["colors"][0])).max(1)
    # measured 0.006-0.010 (median), 0.021-0.033 (95th percentile): fabric noise and the
    # texels at the garment's border, whose resized colour mixes in the skin's
    assert np.median(err) < 0.02
    assert np.percentile(err, 95) < 0.06


def tiny_context():
    """A hand-made 8x8 UVContext: the toy's layout and mirror, two body parts (left, right)."""
    from diffav.completion.context import UVContext
    from diffav.core.labels import GARMENT_LABELS
    from diffav.uv.parts import label_colors

    _, _, _, layout, maps = toy()
    parts = np.where(np.arange(R)[None, :] < 4, 1, 2).repeat(R, 0) * layout
    palette = label_colors(len(GARMENT_LABELS)).astype(np.float32) / 255.0
    return UVContext(R, layout, parts, maps, palette, GARMENT_LABELS)


@pytest.mark.parametrize("name", ["telea", "mirror", "mean_part", "mean-part", "prior"])
def test_every_baseline_completes_texture_and_labels_by_name(name):
    from diffav.completion.baselines import complete_with

    tex, seen, seg, layout, _ = toy()
    ctx = tiny_context()
    partial_tex = np.where(seen[..., None], tex, 0).transpose(2, 0, 1)
    partial_seg = np.where(seen, seg, 0)
    out_tex, out_seg = complete_with(name, partial_tex, seen, partial_seg, ctx)
    assert out_tex.shape == (3, R, R) and out_seg.shape == (R, R) and out_seg.dtype == np.int64
    np.testing.assert_array_equal(out_tex[:, seen & layout], partial_tex[:, seen & layout])
    np.testing.assert_array_equal(out_seg[seen & layout], seg[seen & layout])
    assert (out_seg[layout] > 0).all() and np.isfinite(out_tex).all()
    # a completed segmentation handed in is what comes out
    given = np.where(layout, 1, 0)
    assert (complete_with(name, partial_tex, seen, partial_seg, ctx, segmentation=given)[1] == given).all()


def test_prior_by_name_follows_the_segmentation_it_is_given():
    from diffav.completion.baselines import complete_with

    tex, seen, seg, layout, maps = toy()
    ctx = tiny_context()
    got, _ = complete_with("prior", np.where(seen[..., None], tex, 0).transpose(2, 0, 1), seen, np.where(seen, seg, 0), ctx, segmentation=seg)
    np.testing.assert_array_equal(got.transpose(1, 2, 0), structural_prior(np.where(seen[..., None], tex, 0), seen, seg, maps, layout))


@pytest.mark.parametrize("name", ["model", "inpaint", ""])
def test_unknown_completion_names_raise_one_line(name):
    from diffav.completion.baselines import complete_with
    from diffav.errors import InputError

    tex, seen, seg, _, _ = toy()
    with pytest.raises(InputError) as e:
        complete_with(name, tex.transpose(2, 0, 1), seen, seg, tiny_context())
    assert "\n" not in str(e.value) and (name == "model" or "mean-part" in str(e.value))
