"""--completion guided: the networks held to the photo's garments (diffav.completion.guided), on the
default body's UV layout at 64² with hand-made "network outputs" that are wrong in known ways."""

from __future__ import annotations

import numpy as np
import pytest

R = 64


@pytest.fixture(scope="module")
def ctx():
    from diffav.completion.context import body_context

    return body_context(R)


def _part(ctx, name):
    from diffav.body.base import PART_NAMES

    return ctx.layout & (ctx.parts == PART_NAMES.index(name))


def _label(name):
    from diffav.core.labels import GARMENT_LABELS

    return GARMENT_LABELS.index(name)


def _front(ctx):
    """A frontal photo's seen texels: those whose front/back mirror exists and which face +Z."""
    from diffav.completion.prior import body_texel_positions

    pos = body_texel_positions(R)
    return ctx.layout & (pos[..., 2] > 0.02)


def test_a_drifting_network_is_held_to_the_seen_garment_colour(ctx):
    """One solid grey garment everywhere: the network paints its unseen texels pink with rainbow
    noise. Guided, the unseen texels come back to the grey within a few ΔE and no more varied than
    the photo; the seen texels stay the photo's exactly."""
    from diffav.completion.consistency import garment_consistency
    from diffav.completion.guided import guided_texture

    rng = np.random.default_rng(0)
    seen = _front(ctx)
    seg = np.where(ctx.layout, _label("upper"), 0)
    grey = np.array([0.55, 0.55, 0.57], np.float32)
    partial = np.where(seen[..., None], grey + rng.normal(0, 0.01, (R, R, 3)), 0).astype(np.float32)
    net = np.clip(np.array([0.9, 0.6, 0.75]) + rng.uniform(-0.3, 0.3, (R, R, 3)), 0, 1).astype(np.float32)
    details = {}
    out = guided_texture(net, partial, seen, seg, ctx, details=details)
    np.testing.assert_array_equal(out[seen], partial[seen])
    before = garment_consistency(np.where(seen[..., None], partial, net), seg, seen, ctx.layout)["labels"]["upper"]
    after = garment_consistency(out, seg, seen, ctx.layout)["labels"]["upper"]
    assert before["delta_e"] > 15 and before["spread"] > 3  # the input is as bad as the real photos' backs
    assert after["delta_e"] < 3 and after["spread"] < 1.5, after
    assert details["upper"]["w"] == 0.0  # that far off, the prior decides


def test_an_agreeing_network_keeps_its_structure(ctx):
    """A network whose colours agree with the photo (the same hue and chroma, lightness stripes,
    brighter overall as albedo is) keeps its pattern: only its median moves to the photo's."""
    from skimage.color import lab2rgb, rgb2lab

    from diffav.completion.guided import GuideConfig, guided_texture

    seen = _front(ctx)
    seg = np.where(ctx.layout, _label("upper"), 0)
    blue = np.array([0.25, 0.35, 0.6], np.float32)
    partial = np.where(seen[..., None], blue, 0).astype(np.float32)
    stripes = (np.arange(R)[:, None] // 4 % 2 == 0) * np.ones((1, R))
    lab = np.broadcast_to(rgb2lab(blue[None, None].astype(np.float64)), (R, R, 3)).copy()
    lab[..., 0] += 6 + 10 * stripes
    net = np.clip(lab2rgb(lab), 0, 1).astype(np.float32)
    details = {}
    out = guided_texture(net, partial, seen, seg, ctx, GuideConfig(keep_delta_e=8.0, drop_delta_e=20.0), details=details)
    assert details["upper"]["w"] == 1.0
    unseen = ctx.layout & ~seen
    on, off = unseen & (stripes > 0), unseen & (stripes == 0)
    # the stripes survive (the prior alone would have copied the solid front)
    assert out[on].mean() - out[off].mean() > 0.02
    # and the brightness came down towards the photo's
    assert abs(np.median(out[unseen].mean(-1)) - blue.mean()) < abs(np.median(net[unseen].mean(-1)) - blue.mean())


def test_long_sleeves_reaching_the_wrist_stay_long(ctx):
    from diffav.completion.guided import guided_labels

    seen = _front(ctx)
    truth = np.where(ctx.layout, _label("upper"), 0)
    for hand in ("hand_l", "hand_r"):
        truth[_part(ctx, hand)] = _label("skin")
    partial = np.where(seen, truth, 0)
    net = truth.copy()
    forearm = _part(ctx, "lower_arm_l") | _part(ctx, "lower_arm_r")
    net[forearm & ~seen] = _label("skin")  # the network cut the sleeves at the elbow at the back
    lab = guided_labels(net, partial, seen, ctx)
    assert (lab[forearm] == _label("upper")).mean() > 0.99
    # short sleeves: the photo shows bare forearms; the network's skin stays
    short = truth.copy()
    short[forearm] = _label("skin")
    lab = guided_labels(short, np.where(seen, short, 0), seen, ctx)
    assert (lab[forearm] == _label("skin")).all()


def test_the_back_of_the_head_is_hair_not_face(ctx):
    from diffav.completion.guided import guided_labels

    seen = _front(ctx)
    head = _part(ctx, "head")
    truth = np.where(ctx.layout, _label("upper"), 0)
    truth[head] = np.where(seen[head], _label("face"), _label("hair"))
    # the photo sees a face and, at the top of the head, some hair
    from diffav.completion.prior import body_texel_positions

    top = head & (body_texel_positions(R)[..., 1] > np.percentile(body_texel_positions(R)[..., 1][head], 85))
    truth[top] = _label("hair")
    partial = np.where(seen, truth, 0)
    net = truth.copy()
    net[head & ~seen] = _label("face")  # the network paints a face on the back
    lab = guided_labels(net, partial, seen, ctx)
    back = head & ~seen
    assert (lab[back] == _label("hair")).mean() > 0.8
    assert (lab[head & seen] == partial[head & seen]).all()


def test_exposure_gain_undoes_a_dark_photo(ctx):
    """A photo at half the network's linear exposure, with a blue cast: the gain is 2 / 1.6 / 1.25
    per channel, and applying it gives back the network's colours."""
    from diffav.completion.guided import apply_gain, exposure_gain
    from diffav.io.images import linear_to_srgb, srgb_to_linear

    rng = np.random.default_rng(1)
    seen = _front(ctx)
    net = rng.uniform(0.3, 0.9, (R, R, 3)).astype(np.float32)
    photo = linear_to_srgb(srgb_to_linear(net) * np.array([0.5, 0.625, 0.8])).astype(np.float32)
    gain = exposure_gain(net, np.where(seen[..., None], photo, 0), seen, ctx.layout)
    np.testing.assert_allclose(gain, [2.0, 1.6, 1.25], rtol=1e-3)
    np.testing.assert_allclose(apply_gain(photo, gain)[seen], net[seen], atol=2e-3)
    grey = exposure_gain(net, np.where(seen[..., None], photo, 0), seen, ctx.layout, grey=True)
    assert grey[0] == grey[1] == grey[2] and 1.25 < grey[0] < 2.0


def test_guided_is_an_option_of_the_job():
    from diffav.errors import InputError
    from diffav.photo.pipeline import PhotoAvatarConfig

    PhotoAvatarConfig(photo="p.png", completion="guided").validate()
    with pytest.raises(InputError) as e:
        PhotoAvatarConfig(photo="p.png", completion="guide").validate()
    assert "\n" not in str(e.value) and "guided" in str(e.value) and "model" in str(e.value)


def test_label_gains_undo_each_garments_own_darkening(ctx):
    """The network brightens skin more than the top (as it does on the outdoor photos): each label
    gets its own grey gain, and the export texture's gain map follows the labels."""
    from diffav.completion.guided import gain_map, label_gains
    from diffav.io.images import linear_to_srgb, srgb_to_linear

    seen = _front(ctx)
    seg = np.where(ctx.layout, _label("upper"), 0)
    seg[_part(ctx, "head")] = _label("skin")
    net = np.full((R, R, 3), 0.6, np.float32)
    photo = linear_to_srgb(srgb_to_linear(net) * np.where(seg == _label("skin"), 0.4, 0.8)[..., None]).astype(np.float32)
    table = label_gains(net, np.where(seen[..., None], photo, 0), seen, seg, ctx.layout, len(ctx.labels))
    np.testing.assert_allclose(table[_label("skin")], 2.5, rtol=1e-3)
    np.testing.assert_allclose(table[_label("upper")], 1.25, rtol=1e-3)
    big = gain_map(table, seg, 4 * R)
    assert big.shape == (4 * R, 4 * R, 3) and set(np.unique(big[..., 0]).round(3)) <= {2.5, 1.25, round(float(table[0, 0]), 3)}


def test_sleeves_the_parser_called_skin_are_taken_back_by_colour(ctx):
    """The parser labels a red long sleeve skin on the forearms (its commonest error on the
    benchmark photos): the sleeve's colour is the top's, so it becomes upper; a bare forearm in
    the hands' skin colour stays skin."""
    from diffav.completion.guided import relabel_limb_skin

    seen = ctx.layout.copy()
    skin_c, red = np.array([0.8, 0.6, 0.5], np.float32), np.array([0.7, 0.1, 0.1], np.float32)
    seg = np.where(ctx.layout, _label("upper"), 0)
    for p in ("hand_l", "hand_r", "head"):
        seg[_part(ctx, p)] = _label("skin")
    forearm = _part(ctx, "lower_arm_l") | _part(ctx, "lower_arm_r")
    tex = np.where((seg == _label("skin"))[..., None], skin_c, red).astype(np.float32)
    parsed = seg.copy()
    parsed[forearm] = _label("skin")  # the parser's error
    fixed = relabel_limb_skin(parsed, tex, seen, ctx)
    assert (fixed[forearm] == _label("upper")).all()
    assert (fixed[_part(ctx, "hand_l")] == _label("skin")).all()
    bare = np.where(forearm[..., None], skin_c, tex).astype(np.float32)
    assert (relabel_limb_skin(parsed, bare, seen, ctx)[forearm] == _label("skin")).all()


def _torso_front_patch(ctx, half_width=0.06, low=0.15, high=0.35):
    """Seen torso texels of a square patch on the chest (rest pose, metres)."""
    from diffav.completion.prior import body_texel_positions

    pos = body_texel_positions(R)
    x, y = pos[..., 0], pos[..., 1]
    torso = _part(ctx, "torso") & _front(ctx)
    ys = y[torso]
    lo, hi = np.percentile(ys, [100 * low + 40, 100 * high + 40])
    return torso & (np.abs(x) < half_width) & (y > lo) & (y < hi)


def test_a_chest_print_is_not_mirrored_onto_the_back(ctx):
    """A grey shirt with a red print on the chest: the back gets the shirt's grey, not the print
    (the plain prior copies it through the front/back mirror); a red band across the whole shirt,
    front and sleeves, is a pattern and still reaches the back."""
    from diffav.completion.guided import guided_texture
    from diffav.completion.prior import structural_prior

    seen = _front(ctx)
    seg = np.where(ctx.layout, _label("upper"), 0)
    grey, red = np.array([0.5, 0.5, 0.5], np.float32), np.array([0.8, 0.1, 0.1], np.float32)
    patch = _torso_front_patch(ctx)
    assert patch.sum() >= 6
    partial = np.where(seen[..., None], np.where(patch[..., None], red, grey), 0).astype(np.float32)
    net = np.full((R, R, 3), 0.5, np.float32)
    unseen = ctx.layout & ~seen
    plain = structural_prior(partial, seen, seg, ctx.mirror, ctx.layout)
    reddish = lambda t: unseen & (t[..., 0] - t[..., 1] > 0.3)
    assert reddish(plain).sum() >= 3  # the fault: the print reaches the back
    details = {}
    out = guided_texture(net, partial, seen, seg, ctx, details=details)
    assert reddish(out).sum() == 0, details
    np.testing.assert_array_equal(out[seen], partial[seen])
    # a band across the shirt (torso and arms) is not a print: it is copied as before
    from diffav.completion.prior import body_texel_positions

    y = body_texel_positions(R)[..., 1]
    band = ctx.layout & (seg == _label("upper")) & (np.abs(y - np.median(y[_part(ctx, "torso")])) < 0.03)
    band |= (_part(ctx, "upper_arm_l") | _part(ctx, "upper_arm_r")) & (np.arange(R)[:, None] % 6 < 3)
    striped = np.where(seen[..., None], np.where(band[..., None], red, grey), 0).astype(np.float32)
    out = guided_texture(net, striped, seen, seg, ctx)
    assert reddish(out).sum() >= 0.5 * reddish(structural_prior(striped, seen, seg, ctx.mirror, ctx.layout)).sum() > 0


def test_skin_the_parser_put_on_a_hoodie_does_not_colour_the_skin(ctx):
    """The parser labels grey hoodie texels on the torso and the hands skin (ryota.png's collar and
    cuffs): they become upper, and the unseen skin takes the face's skin colour, not grey."""
    from skimage.color import rgb2lab

    from diffav.completion.guided import guided_completion

    seen = _front(ctx)
    truth = np.where(ctx.layout, _label("upper"), 0)
    for p in ("hand_l", "hand_r"):
        truth[_part(ctx, p)] = _label("skin")
    truth[_part(ctx, "head")] = _label("skin")
    skin_c, grey = np.array([0.8, 0.6, 0.5], np.float32), np.array([0.6, 0.6, 0.6], np.float32)
    tex = np.where((truth == _label("skin"))[..., None], skin_c, grey).astype(np.float32)
    parsed = np.where(seen, truth, 0)
    collar = _torso_front_patch(ctx, half_width=0.1, low=0.45, high=0.6)
    parsed[collar] = _label("skin")
    cuffs = (_part(ctx, "hand_l") | _part(ctx, "hand_r")) & seen & (np.arange(R)[None, :] % 2 == 0)
    parsed[cuffs] = _label("skin")
    tex[cuffs] = grey
    partial = np.where(seen[..., None], tex, 0).astype(np.float32)
    t, seg, _ = guided_completion(np.full((R, R, 3), 0.6, np.float32), truth, partial, parsed, seen, ctx)
    assert (seg[collar] == _label("upper")).all()
    unseen_skin = ctx.layout & ~seen & (seg == _label("skin"))
    lab = rgb2lab(t[unseen_skin].astype(np.float64))
    ref = rgb2lab(skin_c[None].astype(np.float64))[0]
    chroma_ok = np.linalg.norm(lab[:, 1:] - ref[1:], axis=1) < 8
    assert chroma_ok.mean() > 0.95, chroma_ok.mean()


def test_a_head_without_seen_hair_takes_the_top_of_the_heads_colour(ctx):
    """Blond hair the parser labelled skin: the photo sees no hair label at all. The back of the
    head is hair, coloured like the top of the head the photo saw, not like the face."""
    from skimage.color import deltaE_cie76, rgb2lab

    from diffav.completion.guided import guided_completion
    from diffav.completion.prior import body_texel_positions

    seen = _front(ctx)
    head = _part(ctx, "head")
    y = body_texel_positions(R)[..., 1]
    top = head & (y > np.percentile(y[head], 80))
    truth = np.where(ctx.layout, _label("upper"), 0)
    truth[head] = _label("face")
    truth[top | (head & ~seen)] = _label("hair")
    blond, face_c = np.array([0.85, 0.7, 0.4], np.float32), np.array([0.7, 0.45, 0.4], np.float32)
    tex = np.where(top[..., None], blond, np.where(head[..., None], face_c, 0.3)).astype(np.float32)
    parsed = np.where(seen, truth, 0)
    parsed[seen & top] = _label("skin")  # the parser's error
    assert (seen & top).sum() >= 3
    net_lab = truth.copy()
    net_lab[head & ~seen] = _label("face")
    t, seg, _ = guided_completion(np.full((R, R, 3), 0.5, np.float32), net_lab, np.where(seen[..., None], tex, 0), parsed, seen, ctx)
    back = head & ~seen & (body_texel_positions(R)[..., 2] < np.median(body_texel_positions(R)[..., 2][head]))
    assert (seg[back] == _label("hair")).mean() > 0.9
    # against the colours the output shows on the top of the head and the face (both carry the gain)
    lab = rgb2lab(t.astype(np.float64))
    de_top = deltaE_cie76(lab[back], np.median(lab[seen & top], 0))
    de_face = deltaE_cie76(lab[back], np.median(lab[seen & head & ~top], 0))
    assert np.median(de_top) < 3 and np.median(de_face) > 10, (np.median(de_top), np.median(de_face))


def test_the_last_guard_holds_each_garments_unseen_median_to_the_seen_one(ctx):
    """_hold_medians: a garment whose invented texels came out 10 ΔE off the seen ones is moved to
    exactly max_delta_e, its own variation kept; one 3 ΔE off, and texels off the layout, stay."""
    from diffav.completion.guided import _hold_medians

    rng = np.random.default_rng(1)
    seen = _front(ctx)
    seg = np.where(ctx.layout, _label("upper"), 0)
    seg[_part(ctx, "head")] = _label("hair")
    lab = np.zeros((R, R, 3)) + rng.normal(0, 2.0, (R, R, 3)) + np.array([50.0, 10.0, 5.0])
    unseen_up = ctx.layout & ~seen & (seg == _label("upper"))
    unseen_hair = ctx.layout & ~seen & (seg == _label("hair"))
    lab[unseen_up] += np.array([6.0, 8.0, 0.0])  # 10 ΔE
    lab[unseen_hair] += np.array([0.0, 0.0, 3.0])  # 3 ΔE
    lab[~ctx.layout] = 99.0
    before = lab.copy()
    _hold_medians(lab, before, seen, seg, ctx.layout, 4.0, 20)
    for mask, want in ((unseen_up, 4.0), (unseen_hair, None)):
        label = seg[mask][0]
        d = np.linalg.norm(np.median(lab[mask], 0) - np.median(before[seen & (seg == label)], 0))
        if want is None:
            np.testing.assert_array_equal(lab[mask], before[mask])
        else:
            assert d == pytest.approx(want, abs=1e-9)
            np.testing.assert_allclose(lab[mask].std(0), before[mask].std(0), rtol=1e-12)
    np.testing.assert_array_equal(lab[seen], before[seen])
    np.testing.assert_array_equal(lab[~ctx.layout], before[~ctx.layout])


def test_the_prior_copies_are_held_to_the_seen_spread_too(ctx):
    """hold_spread: a plain grey garment whose seen rim (one texel next to the unseen, 12 % of the
    seen texels) is colourful. The prior fills the unseen texels largely from that rim, so they
    come out more varied than the photo shows (spread > 1.2) unless held, and at most as varied
    (spread 1) when held; the seen texels stay the photo's either way."""
    from scipy import ndimage

    from diffav.completion.consistency import garment_consistency
    from diffav.completion.guided import GuideConfig, guided_texture

    rng = np.random.default_rng(0)
    seen = _front(ctx)
    seg = np.where(ctx.layout, _label("upper"), 0)
    rim = seen & (ndimage.distance_transform_edt(~(ctx.layout & ~seen)) <= 1.0)
    assert 0.05 < rim.sum() / seen.sum() < 0.15  # under the percentile: not the seen spread
    partial = np.where(seen[..., None], np.array([0.45, 0.45, 0.47]) + rng.normal(0, 0.004, (R, R, 3)), 0)
    partial[rim] += rng.uniform(-0.25, 0.25, (rim.sum(), 3))
    partial = np.clip(partial, 0, 1).astype(np.float32)
    net = np.full((R, R, 3), 0.5, np.float32)
    spread = {}
    for hold in (False, True):
        out = guided_texture(net, partial, seen, seg, ctx, GuideConfig(hold_spread=hold))
        np.testing.assert_array_equal(out[seen], partial[seen])
        spread[hold] = garment_consistency(out, seg, seen, ctx.layout)["labels"]["upper"]["spread"]
    assert spread[False] > 1.2 and spread[True] <= 1.0 + 1e-3, spread


def test_a_stray_patch_takes_its_surroundings_label(ctx):
    """The network puts a small patch of "lower" (and one of "shoes") on the unseen upper back,
    inside the shirt: both become "upper". The trousers themselves, unseen at the back too, are
    far larger and touch the seen trousers: they stay."""
    from diffav.completion.guided import GuideConfig, guided_labels
    from diffav.completion.prior import body_texel_positions

    pos = body_texel_positions(R)
    seen = _front(ctx)
    torso = _part(ctx, "torso")
    truth = np.where(ctx.layout, _label("skin"), 0)
    truth[torso] = np.where(pos[..., 1][torso] > np.percentile(pos[..., 1][torso], 30), _label("upper"), _label("lower"))
    net = truth.copy()
    back = torso & ~seen & (truth == _label("upper"))
    ys, xs = np.nonzero(back)
    centre = np.argsort(np.linalg.norm(np.stack([ys - ys.mean(), xs - xs.mean()], 1), axis=1))
    patch = np.zeros_like(back)
    patch[ys[centre[:6]], xs[centre[:6]]] = True
    net[patch] = _label("lower")
    shoe = np.zeros_like(back)
    shoe[ys[centre[-3:]], xs[centre[-3:]]] = True
    net[shoe & ~patch] = _label("shoes")
    partial = np.where(seen, truth, 0)
    lab = guided_labels(net, partial, seen, ctx)
    assert (lab[patch | shoe] == _label("upper")).all()
    lower = torso & (truth == _label("lower"))
    assert (lab[lower] == _label("lower")).all() and (lower & ~seen).sum() > 30
    off = guided_labels(net, partial, seen, ctx, GuideConfig(stray_share=0))
    assert (off[patch] == _label("lower")).all()  # the rule, not another one, took them back


def test_a_chest_print_on_a_pinstriped_shirt_is_not_mirrored(ctx):
    """A grey shirt with thin red pinstripes (one texel wide, every fourth column) and a red print
    on the chest that touches them. Without print_compact the print and the stripes are one
    patch as wide as the shirt, and the print's red recurs in every stripe: a pattern, mirrored
    onto the back. With it (the default) the opening drops the one-texel stripes, the print
    stands alone and stays off the back (its place there takes the nearest seen texels, grey
    and stripes), and the stripes still reach the back."""
    from diffav.completion.guided import GuideConfig, guided_texture

    seen = _front(ctx)
    seg = np.where(ctx.layout, _label("upper"), 0)
    grey, red = np.array([0.5, 0.5, 0.5], np.float32), np.array([0.8, 0.1, 0.1], np.float32)
    patch = _torso_front_patch(ctx, half_width=0.09, low=0.1, high=0.4)
    stripes = ctx.layout & (seg == _label("upper")) & (np.arange(R)[None, :] % 4 == 0)
    red_mask = patch | stripes
    partial = np.where(seen[..., None], np.where(red_mask[..., None], red, grey), 0).astype(np.float32)
    net = np.full((R, R, 3), 0.5, np.float32)
    unseen = ctx.layout & ~seen
    reddish = lambda t: unseen & (t[..., 0] - t[..., 1] > 0.3)
    # where the print lands on the back: the mirrors of its texels
    from diffav.completion.prior import mirror_sources

    src = mirror_sources(seen & ctx.layout, seg, ctx.mirror, 0.04)
    onto = unseen.reshape(-1) & np.isin(src, np.flatnonzero(patch.reshape(-1) & ~stripes.reshape(-1)))
    onto = onto.reshape(R, R)
    assert onto.sum() >= 10
    old = guided_texture(net, partial, seen, seg, ctx, GuideConfig(print_compact=0))
    new = guided_texture(net, partial, seen, seg, ctx)
    assert GuideConfig().print_compact == 1
    # the fault: mirrored, the print's place on the back all red; held out, it takes the nearest
    # seen texels, some of them stripes
    assert reddish(old)[onto].mean() > 0.9
    assert reddish(new)[onto].mean() < 0.5
    assert reddish(new).sum() >= 0.5 * reddish(old)[~onto].sum() > 0  # the stripes still reach the back
