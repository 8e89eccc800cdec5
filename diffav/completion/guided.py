"""``--completion guided``: the completion networks held to the structural prior, at inference time.

On real photos the networks' back and sides drift from the garments the photo shows (pastel
smudges on a grey hoodie, face colours on the back of the head, a long sleeve cut short): they
were trained on generated subjects' exact partial maps, lit by the studio rig, with albedo
targets. Without retraining, this module keeps what the networks get right (where the garments
are, their shading and structure) and takes from the photo what they get wrong (each garment's
colour), so that the worst case is the prior (:mod:`diffav.completion.prior`), not noise.

Segmentation (:func:`guided_labels`), on top of the network's:

0. the parser's sleeves and trouser legs labelled skin are taken back by colour: a seen limb texel
   labelled skin nearer in colour to the seen top (trousers) than to the skin of the hands and
   head (feet and head) becomes top (trousers) (:func:`relabel_limb_skin`);
1. seen texels keep the photo's (so corrected) labels;
2. limbs: an unseen texel of an arm or a leg takes the label of its seen 3D mirror (front/back,
   then left/right, then both; :mod:`diffav.uv.mirror`) on the same segment (forearm, upper arm,
   calf, thigh): the back of a trouser leg is the front's garment;
3. sleeves and trousers reaching the wrist / ankle stay long: when most of the seen, labelled
   texels of a forearm (calf) between the wrist (ankle) and its middle are ``upper`` (``lower``),
   every unseen skin texel of that forearm and upper arm (calf and thigh) becomes ``upper``
   (``lower``);
4. no shoes on the arms: an unseen arm or hand texel labelled shoes takes the part's commonest
   other label;
5. the back of the head is hair: an unseen head texel labelled face behind the middle of the head
   (in the rest pose) becomes hair when the photo saw hair, else skin.

Exposure (:func:`label_gains`): the photo's colours are first multiplied, in linear RGB, by a grey
gain per garment label that takes the label's seen texels to the brightness the network gives its
unseen texels. The photo is lit (an outdoor sun, a camera's exposure); the network, trained on
studio-lit renders with albedo targets, outputs albedo, and undoes the lighting of skin, hair and
clothes to different degrees, most where it invents. Measured on seed-30 subject 0 (tuning only)
under the outdoor light: true albedo L* 66 / 69 (skin / top), the photo's seen texels 39 / 44,
the network's output 55 / 52 on them and 54 / 55 on the unseen texels.

Tuned on seed-30 subjects 0 and 1 (never reported; unseen-view masked PSNR dB | CIEDE2000 of the
garments' mean colours, mean over yaws 90-270°): the networks alone 13.53 | 11.29 and 13.43 | 11.38;
the prior on the photo brought to the network's unseen level (the default) 13.89 | 10.61 and
13.48 | 8.26; brought to the network's seen level instead 13.50 | 12.58 and 13.17 | 11.73; one
grey gain for the whole photo 12.73 | 16.33 and 13.34 | 10.95 (before rules 0 and 4 below); on
subject 0, keeping the network's own texture where it agrees with the photo (w ramp 8 -> 20 ΔE)
13.84 | 12.22. So by default the network gives each garment's level and its labels, the prior the
colours and their layout (w = 0).

Texture (:func:`guided_texture`), for each garment label L of that segmentation, over its unseen
texels U (in CIELAB, against the photo's seen texels S of L):

- lighting and colour: the network's colours on U are shifted so their median is the median of
  S (the seen texels are lit by the photo, the network paints albedo: this matches the garment's
  low-frequency brightness and hue to what the photo shows), and their chroma deviations about
  that median are scaled down so that their 90th percentile is at most that of S (a rainbow
  cannot be more varied than the garment the photo saw);
- trust: the network keeps weight w on U, the structural prior (same-label mirror, nearest seen
  same-label texel, label median) 1 - w, where w falls linearly from 1 to 0 as the network's
  original drift grows: its median's ΔE76 from the seen median from :attr:`GuideConfig.keep_delta_e`
  to :attr:`GuideConfig.drop_delta_e`, or its chroma-spread ratio (as in
  :mod:`diffav.completion.consistency`) from ``keep_spread`` to ``drop_spread`` (the smaller w of the two);
- a label the photo saw fewer than ``min_seen`` texels of keeps the network's colours (nothing to
  match them to).

Seen texels keep the photo's colours exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffav.completion.context import UVContext
from diffav.core.labels import GARMENT_LABELS


@dataclass(frozen=True)
class GuideConfig:
    """Attributes:
    keep_delta_e, drop_delta_e: ΔE76 of the network's unseen median from the seen median at which
        the network keeps all of its weight, and none of it. By default both 0: the network's
        texture gives only each garment's level (``exposure``) and the prior all the rest, which
        scored best on the tuning subjects (seed 30; see the module docstring); (8, 20) keeps a
        network that agrees with the photo.
    keep_spread, drop_spread: the same for its chroma-spread ratio.
    min_seen: seen texels a label needs for its colours to be matched.
    max_mirror_distance: metres, for the label mirrors (as :func:`diffav.completion.prior.mirror_sources`).
    distal_share: the share of the seen texels in the test band of a forearm / calf that must carry
        the garment for the limb to stay long.
    test_band: that band, as percentiles of the part's texels' distance from the hand / foot: the
        wrist and the ankle themselves are left out, where a fit a few pixels off sees the hand or
        the shoe.
    limb_mirror: rule 2 on (off: the network's limb labels).
    exposure: "label-unseen" (a grey gain per garment label that takes the photo's seen texels of
        the label to the network's level on its unseen texels, :func:`label_gains`), "label" (to
        the network's level on the same, seen texels), "grey" (one gain for
        the photo), "rgb" (one per channel: the exposure and the white balance) or "none" (the
        photo's colours as they are); see :func:`exposure_gain`.
    """

    keep_delta_e: float = 0.0
    drop_delta_e: float = 0.0
    keep_spread: float = 1.5
    drop_spread: float = 3.0
    min_seen: int = 20
    max_mirror_distance: float = 0.04
    distal_share: float = 0.5
    test_band: tuple[float, float] = (20.0, 60.0)
    limb_mirror: bool = True
    exposure: str = "label-unseen"


# The exposure gain is held to this range (a photo 3x under- or 2x over-exposed at most).
GAIN_LIMITS = (0.5, 3.0)
# Limb parts that take their seen mirror's label; each forearm / calf with its hand / foot and the
# part above it, for the long-sleeve / long-trouser rule.
LIMB_PARTS = ("upper_arm_l", "upper_arm_r", "lower_arm_l", "lower_arm_r", "upper_leg_l", "upper_leg_r", "lower_leg_l", "lower_leg_r")
LONG_RULES = (("lower_arm_l", "hand_l", "upper_arm_l", "upper"), ("lower_arm_r", "hand_r", "upper_arm_r", "upper"),
              ("lower_leg_l", "foot_l", "upper_leg_l", "lower"), ("lower_leg_r", "foot_r", "upper_leg_r", "lower"))


def _mirror_any(seen_labelled: np.ndarray, mirror, max_distance: float, reflections=None) -> np.ndarray:
    """(R * R,) flat index of each texel's first seen 3D mirror (any label), -1 where none."""
    from diffav.uv.mirror import REFLECTIONS

    seen_f = seen_labelled.reshape(-1)
    src = np.full(seen_f.size, -1, np.int64)
    for k, name in enumerate(REFLECTIONS):
        if reflections is not None and name not in reflections:
            continue
        idx = mirror.index[k]
        m = np.maximum(idx, 0)
        ok = (src < 0) & (idx >= 0) & (mirror.distance[k] <= max_distance) & seen_f[m]
        src[ok] = idx[ok]
    return src


def relabel_limb_skin(partial_labels, partial_texture, seen, ctx: UVContext, min_seen: int = 20) -> np.ndarray:
    """The photo's labels with the parser's commonest error on limbs undone: a seen arm (leg)
    texel labelled skin whose colour (CIELAB) is nearer the seen ``upper`` (``lower``) garment's
    median than the median of the skin the photo shows on the hands and head (feet and head)
    becomes that garment. A sleeve in a colour far from skin stays a sleeve, however the parser
    labelled it; a bare arm keeps its skin. (R, R) labels, (R, R, 3) sRGB, (R, R) seen -> (R, R) int64."""
    from skimage.color import rgb2lab

    from diffav.body.base import PART_NAMES

    lab = np.asarray(partial_labels).astype(np.int64).copy()
    have = np.asarray(seen, bool) & ctx.layout & (lab > 0)
    colours = rgb2lab(np.clip(np.asarray(partial_texture, np.float64), 0, 1))
    skin, face = GARMENT_LABELS.index("skin"), GARMENT_LABELS.index("face")
    pid = {n: PART_NAMES.index(n) for n in PART_NAMES}
    for garment, limbs, ends in (("upper", ("upper_arm", "lower_arm"), ("hand", "head")), ("lower", ("upper_leg", "lower_leg"), ("foot", "head"))):
        g = GARMENT_LABELS.index(garment)
        ref_g = have & (lab == g)
        ends_m = np.isin(ctx.parts, [pid[f"{e}_{s}"] if e != "head" else pid["head"] for e in ends for s in ("l", "r")])
        ref_s = have & np.isin(lab, (skin, face)) & ends_m
        if ref_g.sum() < min_seen or ref_s.sum() < min_seen:
            continue
        mg, ms = np.median(colours[ref_g], 0), np.median(colours[ref_s], 0)
        on = have & (lab == skin) & np.isin(ctx.parts, [pid[f"{n}_{s}"] for n in limbs for s in ("l", "r")])
        nearer = np.linalg.norm(colours - mg, axis=-1) < np.linalg.norm(colours - ms, axis=-1)
        lab[on & nearer] = g
    return lab


def guided_labels(network_labels, partial_labels, seen, ctx: UVContext, cfg: GuideConfig = GuideConfig(),
                  positions=None, partial_texture=None) -> np.ndarray:
    """The network's completed segmentation with the rules of the module docstring.

    Args:
        network_labels: (R, R) int the segmentation network's labels.
        partial_labels: (R, R) int the photo's labels (0 where not seen or unlabelled).
        seen: (R, R) bool texels the photo saw.
        ctx: the body's UV context at R.
        positions: (R, R, 3) rest-pose texel points (None: the default body's,
            :func:`diffav.completion.prior.body_texel_positions`), for the distal thirds.
        partial_texture: (R, R, 3) the photo's colours; given, the photo's limb labels are first
            corrected by colour (:func:`relabel_limb_skin`, rule 0).

    Returns:
        (R, R) int64, background off the layout, never background on it.
    """
    from diffav.body.base import PART_NAMES

    layout = ctx.layout
    lab = np.where(layout, np.asarray(network_labels), 0).astype(np.int64)
    plab = np.asarray(partial_labels).astype(np.int64)
    if partial_texture is not None:
        plab = relabel_limb_skin(plab, partial_texture, seen, ctx, cfg.min_seen)
    have = np.asarray(seen, bool) & layout & (plab > 0)
    lab[have] = plab[have]
    unseen = layout & ~have
    flat, pflat = lab.reshape(-1), plab.reshape(-1)
    parts = ctx.parts
    pid = {n: PART_NAMES.index(n) for n in PART_NAMES}

    # 2. limbs: the seen mirror's label, from the same segment of either limb (a mirror that lands
    # across the elbow or the knee says nothing about where a sleeve ends)
    src = _mirror_any(have, ctx.mirror, cfg.max_mirror_distance) if cfg.limb_mirror else np.full(lab.size, -1)
    kind = np.array([n.rsplit("_", 1)[0] if n in LIMB_PARTS else "" for n in PART_NAMES])
    pf = parts.reshape(-1)
    limb = np.isin(pf, [pid[n] for n in LIMB_PARTS]) & unseen.reshape(-1) & (src >= 0)
    limb &= kind[pf] == kind[pf[np.maximum(src, 0)]]
    flat[limb] = pflat[src[limb]]

    # 3. long sleeves / trousers reaching the wrist / ankle
    if positions is None:
        from diffav.completion.prior import body_texel_positions

        positions = body_texel_positions(ctx.resolution)
    pos = np.asarray(positions, np.float64)
    skin = GARMENT_LABELS.index("skin")
    for part, end, above, garment in LONG_RULES:
        g = GARMENT_LABELS.index(garment)
        on, tip = layout & (parts == pid[part]), layout & (parts == pid[end])
        if not on.any() or not tip.any():
            continue
        d = np.linalg.norm(pos - pos[tip].mean(0), axis=-1)
        lo, hi = np.percentile(d[on], list(cfg.test_band))
        shown = on & (d >= lo) & (d <= hi) & have
        if shown.sum() >= 3 and (plab[shown] == g).mean() >= cfg.distal_share:
            limb_texels = (on | (layout & (parts == pid[above]))) & unseen & (lab == skin)
            lab[limb_texels] = g

    # shoes are worn on the feet: on an arm, the network's "shoes" takes the part's commonest other label
    shoes = GARMENT_LABELS.index("shoes")
    for part in ("upper_arm_l", "upper_arm_r", "lower_arm_l", "lower_arm_r", "hand_l", "hand_r"):
        on = layout & (parts == pid[part])
        wrong = on & unseen & (lab == shoes)
        if wrong.any() and (on & (lab != shoes)).any():
            lab[wrong] = np.bincount(lab[on & (lab != shoes)]).argmax()

    # 4. the back of the head is hair: no face behind the head's middle (the rest pose faces +Z)
    face, hair = GARMENT_LABELS.index("face"), GARMENT_LABELS.index("hair")
    head = layout & (parts == pid["head"])
    if head.any():
        back = head & unseen & (lab == face) & (pos[..., 2] < np.median(pos[head][:, 2]))
        lab[back] = hair if (have & (plab == hair)).sum() >= cfg.min_seen else skin
    lab[layout & (lab == 0)] = skin
    return lab


def _ramp(x: float, keep: float, drop: float) -> float:
    """1 at or below ``keep``, 0 at or above ``drop``, linear between."""
    return float(np.clip((drop - x) / max(drop - keep, 1e-9), 0.0, 1.0))


def guided_texture(network_texture, partial_texture, seen, labels, ctx: UVContext, cfg: GuideConfig = GuideConfig(),
                   details: dict | None = None) -> np.ndarray:
    """The network's texture held to the photo's garment colours and the structural prior (see the
    module docstring).

    Args:
        network_texture: (R, R, 3) float sRGB in [0, 1], the texture network's output.
        partial_texture: (R, R, 3) float sRGB, the photo's colours (read where seen).
        seen: (R, R) bool texels the photo saw.
        labels: (R, R) int completed labels (:func:`guided_labels`).
        ctx: the body's UV context at R.
        details: when a dict, filled per label name with the network's drift ("delta_e",
            "spread") and its weight "w".

    Returns:
        (R, R, 3) float32 in [0, 1]: seen layout texels the photo's, unseen ones guided, off the
        layout the network's.
    """
    from skimage.color import lab2rgb, rgb2lab

    from diffav.completion.consistency import SPREAD_PERCENTILE, _chroma_p90
    from diffav.completion.prior import structural_prior

    net = np.clip(np.asarray(network_texture, np.float32), 0, 1)
    part = np.clip(np.asarray(partial_texture, np.float32), 0, 1)
    seen = np.asarray(seen, bool) & ctx.layout
    seg = np.asarray(labels).astype(np.int64)
    prior = structural_prior(part, seen, seg, ctx.mirror, ctx.layout)
    L_net, L_part, L_prior = (rgb2lab(x.astype(np.float64)) for x in (net, part, prior))
    out = L_prior.copy()
    out[~ctx.layout] = L_net[~ctx.layout]
    unseen = ctx.layout & ~seen
    for label in np.unique(seg[unseen]):
        u, s = unseen & (seg == label), seen & (seg == label)
        if s.sum() < cfg.min_seen:
            out[u] = L_net[u]
            continue
        ms, mn = np.median(L_part[s], 0), np.median(L_net[u], 0)
        cs = _chroma_p90(L_part[s][:, 1:], ms[1:])
        drift = float(np.linalg.norm(ms - mn))
        spread = _chroma_p90(L_net[u][:, 1:], mn[1:]) / cs
        shifted = L_net[u] + (ms - mn)
        dev = shifted[:, 1:] - ms[1:]
        cn = max(float(np.percentile(np.linalg.norm(dev, axis=1), SPREAD_PERCENTILE)), 1e-6)
        shifted[:, 1:] = ms[1:] + dev * min(1.0, cs / cn)
        w = min(_ramp(drift, cfg.keep_delta_e, cfg.drop_delta_e), _ramp(spread, cfg.keep_spread, cfg.drop_spread))
        out[u] = w * shifted + (1.0 - w) * L_prior[u]
        if details is not None:
            name = GARMENT_LABELS[label] if label < len(GARMENT_LABELS) else str(label)
            details[name] = {"delta_e": drift, "spread": spread, "w": w}
    rgb = np.clip(lab2rgb(out), 0, 1).astype(np.float32)
    rgb[seen] = part[seen]
    return rgb


def exposure_gain(network_texture, partial_texture, seen, layout, limits: tuple[float, float] = GAIN_LIMITS,
                  grey: bool = False) -> np.ndarray:
    """(3,) float32 linear-RGB gain that takes the photo's seen colours to the network's on the same
    texels: the per-channel median of their ratios (texels darker than 2 % in the photo left out);
    ``grey``: the median of the ratios of the channel sums, the same for all three channels.

    The photo's colours carry its exposure and the colour of its light; the network was trained to
    output albedo from studio-lit renders and undoes part of that. One gain for the whole photo
    (not per garment) corrects the exposure and white balance and leaves the garments' own colours
    to the photo. network_texture, partial_texture (R, R, 3) sRGB; seen, layout (R, R) bool.
    """
    from diffav.io.images import srgb_to_linear

    on = np.asarray(seen, bool) & np.asarray(layout, bool)
    net = srgb_to_linear(np.clip(np.asarray(network_texture, np.float64), 0, 1))[on]
    pho = srgb_to_linear(np.clip(np.asarray(partial_texture, np.float64), 0, 1))[on]
    ok = pho.min(1) > 0.02
    if ok.sum() < 20:
        return np.ones(3, np.float32)
    if grey:
        return np.full(3, np.clip(np.median(net[ok].sum(1) / pho[ok].sum(1)), *limits), np.float32)
    return np.clip(np.median(net[ok] / pho[ok], 0), *limits).astype(np.float32)


def label_gains(network_texture, partial_texture, seen, labels, layout, num_labels: int, min_seen: int = 20,
                limits: tuple[float, float] = GAIN_LIMITS, target: str = "seen") -> np.ndarray:
    """(L, 3) float32 grey linear-RGB gain per garment label with at least ``min_seen`` seen texels,
    the whole photo's :func:`exposure_gain` (``grey``) for the others. ``target`` "seen": the gain
    that takes the label's seen texels to the network's output on them (:func:`exposure_gain`);
    "unseen": the ratio of the median linear brightness of the network's output on the label's
    unseen texels to that of the photo on its seen ones (where the network invents, it is furthest
    from the photo's light). labels (R, R) int; the rest as :func:`exposure_gain`."""
    from diffav.io.images import srgb_to_linear

    seen = np.asarray(seen, bool) & np.asarray(layout, bool)
    lab = np.asarray(labels)
    table = np.tile(exposure_gain(network_texture, partial_texture, seen, layout, limits, grey=True), (num_labels, 1))
    unseen = np.asarray(layout, bool) & ~seen
    for k in range(1, num_labels):
        if (seen & (lab == k)).sum() < min_seen:
            continue
        if target == "unseen" and (unseen & (lab == k)).sum() >= min_seen:
            # the ratio of the medians of the channel sums: the network's level where it invented
            net = srgb_to_linear(np.clip(np.asarray(network_texture, np.float64), 0, 1))[unseen & (lab == k)].sum(1)
            pho = srgb_to_linear(np.clip(np.asarray(partial_texture, np.float64), 0, 1))[seen & (lab == k)].sum(1)
            table[k] = np.clip(np.median(net) / max(np.median(pho), 1e-3), *limits)
        else:
            table[k] = exposure_gain(network_texture, partial_texture, seen & (lab == k), layout, limits, grey=True)
    return table


def apply_gain(srgb, gain) -> np.ndarray:
    """(..., 3) sRGB in [0, 1] times a linear-RGB gain ((3,) or per texel (..., 3)), back in sRGB, clipped."""
    from diffav.io.images import linear_to_srgb, srgb_to_linear

    return np.clip(linear_to_srgb(srgb_to_linear(np.clip(np.asarray(srgb, np.float32), 0, 1)) * np.asarray(gain, np.float32)), 0, 1).astype(np.float32)


def guided_completion(network_texture, network_labels, partial_texture, partial_labels, seen, ctx: UVContext,
                      cfg: GuideConfig = GuideConfig(), details: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Labels, exposure, then texture: (R, R, 3) / (R, R) network outputs and photo maps ->
    (texture (R, R, 3) float32, labels (R, R) int64, the photo's gain per label (L, 3) linear RGB:
    the seen texels of the texture are the photo's times their label's gain, and so must be the
    photo's colours pasted later, :func:`gain_map`)."""
    seg = guided_labels(network_labels, partial_labels, seen, ctx, cfg, partial_texture=partial_texture)
    if cfg.exposure not in ("label", "label-unseen", "grey", "rgb", "none"):
        raise ValueError(f"exposure must be label, grey, rgb or none, got {cfg.exposure!r}")
    n = ctx.num_labels
    if cfg.exposure in ("label", "label-unseen"):
        table = label_gains(network_texture, partial_texture, seen, seg, ctx.layout, n, cfg.min_seen,
                            target="unseen" if cfg.exposure == "label-unseen" else "seen")
    elif cfg.exposure == "none":
        table = np.ones((n, 3), np.float32)
    else:
        table = np.tile(exposure_gain(network_texture, partial_texture, seen, ctx.layout, grey=cfg.exposure == "grey"), (n, 1))
    part = apply_gain(partial_texture, table[seg])
    return guided_texture(network_texture, part, seen, seg, ctx, cfg, details), seg, table


def gain_map(table, labels, size: int) -> np.ndarray:
    """(T, T, 3) per-texel gain at the export texture's size T from a per-label table (L, 3) and
    the completed labels (R, R) (nearest: a texel takes its label's gain)."""
    import cv2

    lab = cv2.resize(np.asarray(labels).astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST)
    return np.asarray(table, np.float32)[lab]
