"""``--completion guided``: the completion networks held to the structural prior, at inference time.

On real photos the networks' back and sides drift from the garments the photo shows (pastel
smudges on a grey hoodie, face colours on the back of the head, a long sleeve cut short): they
were trained on generated subjects' exact partial maps, lit by the studio rig, with albedo
targets. Without retraining, this module keeps what the networks get right (where the garments
are, their shading and structure) and takes from the photo what they get wrong (each garment's
colour), so that the worst case is the prior (:mod:`diffav.completion.prior`), not noise.

Segmentation (:func:`guided_labels`), on top of the network's:

0. the parser's skin on garments is taken back by colour: a seen texel labelled skin on a part
   a garment covers (torso, arms, hands for the top; torso, legs, feet for the trousers) nearer in
   colour to that garment's seen median than to the skin the photo shows on the head becomes the
   garment (:func:`relabel_limb_skin`: a sleeve, a hood's collar, a cuff over the hand);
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
   (in the rest pose) becomes hair (coloured from the top of the head when the photo saw no hair,
   :func:`hair_from_top_of_head`);
6. no stray patches: a small unseen patch of one label enclosed by others (a few texels of
   "lower" on a shoulder blade, which the prior then paints in the trousers' colour) takes the
   label around it (:attr:`GuideConfig.stray_share`).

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
  to :attr:`GuideConfig.drop_delta_e`, or its chroma-spread ratio (:func:`_chroma_spread`, with
  guided's own constants) from ``keep_spread`` to ``drop_spread`` (the smaller w of the two);
- a label the photo saw fewer than ``min_seen`` texels of keeps the network's colours (nothing to
  match them to).

What the prior may copy (:func:`copy_sources`): not a front-only chest print (or the shirt an
open jacket shows: both were mirrored onto the back), not skin or face texels far in colour from
their label's median (a cuff, a hood's collar, hair on the forehead); and when the photo labelled
no hair, the top of the head colours it (:func:`hair_from_top_of_head`). Tuned on seed 30 only
(12 subjects) with ryota.png looked at as the one real photo; the held-out seed 31 in
BENCHMARKS.md.

Seen texels keep the photo's colours exactly.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from diffav.body.base import PART_NAMES
from diffav.completion.context import UVContext
from diffav.completion.prior import body_texel_positions, structural_prior
from diffav.completion.prior_texture import load_prior_model, prior_network_texture
from diffav.core.colour import lab_to_srgb_np, srgb_to_lab_np
from diffav.core.labels import GARMENT_LABELS
from diffav.io.images import linear_to_srgb, srgb_to_linear
from diffav.uv.mirror import REFLECTIONS

# guided's own measure of a garment's chroma spread (the percentile of its texels' a*, b* distance
# to a centre, floored): the same numbers as the consistency score's today, but its own, so that
# the score (diffav.completion.consistency) can change without changing what guided does, and
# guided is never tuned by editing the score. ΔE76 units; the floor is one just-noticeable difference.
GUIDE_SPREAD_PERCENTILE = 90.0
GUIDE_SPREAD_FLOOR = 2.3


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
    print_delta_e, print_width, print_repeat, print_max_share: what counts as a chest print, see
        :func:`copy_sources`; print_max_share < 0 turns the test off.
    print_compact: openings (3 x 3) of the far-coloured texels before the print test, so that
        lines one or two texels wide (pinstripes, a check's lines) neither join a print into one
        shirt-wide patch nor count as its colour recurring; 0: none. On seed 30 it found subject
        1's print on a checked top (its back 15.58 -> 15.76 dB, the green blob gone) and left the
        other subjects within 0.02 dB (mean 12.69 dB either way).
    outlier_delta_e, outlier_labels: texels of these labels this far from their label's median
        are not copied. Hair is not among them by default: on the tuning seed 30 it took the
        back of the head further from the seen hair (subject 6, white hair: 10.2 -> 15.2 ΔE;
        subject 0: 3.9 -> 8.6).
    edge_texels: seen texels this close (texels) to the unseen are not copied; 0 (the default)
        copies them. 2 took ryota.png's hoodie back from 7.6 to 2.8 ΔE, but on seed 30
        (subjects 0-3, 6-8) raised the mean ΔE00 against the truth from 8.88 to 9.64 and
        subject 6's hair to 21.4 ΔE.
    pooled_gains: label pairs that share one exposure gain, e.g. (("skin", "face"),): on
        ryota.png the face's own gain falls to the limit 0.5 while the skin's is 0.9; on seed 30
        pooling lost 0.1-1.3 ΔE00 (subjects 0-1), so by default each label has its own.
    top_of_head: percent of the head's height whose seen texels colour the hair when the photo
        saw none (:func:`hair_from_top_of_head`).
    exposure: "label-unseen" (a grey gain per garment label that takes the photo's seen texels of
        the label to the network's level on its unseen texels, :func:`label_gains`), "label" (to
        the network's level on the same, seen texels), "grey" (one gain for
        the photo), "rgb" (one per channel: the exposure and the white balance) or "none" (the
        photo's colours as they are); see :func:`exposure_gain`.
    max_delta_e: a last guard, ΔE76: where a garment's unseen texels still come out with a
        median further than this from its seen texels' median (the score of
        :mod:`diffav.completion.consistency`), all of them are shifted in CIELAB by the excess,
        so the garment's invented part has the photo's colour on average and keeps its own
        variation. 0 turns it off. Tuned on seed 30 (subjects 0-11, fits cached): subject 6's
        white hair, mostly copied from its sky-lit top, 9.1 -> 4.7 ΔE, and its back's hair
        ΔE00 against the truth 7.8 -> 4.8; the mean garment ΔE00 10.19 -> 10.14, PSNR the same.
    stray_share: rule 6's largest patch, as a share of the layout's texels (31 texels at 128²);
        0 turns it off. On seed 30 (subjects 0-11, fits cached) it took subjects 4 and 8's
        trouser-coloured patches off their upper backs (13 and 11 texels) and the unseen views'
        PSNR from 12.64 to 12.69 dB, the garments' ΔE00 the same within 0.1 (upper 7.1).
    hold_spread: after the median guard, each garment's unseen chroma is held to its seen
        texels' spread (:func:`_hold_spreads`): the network's colours already are, but neither
        the prior's copies nor ``prior_network``'s generator were. On seed 30 (subjects 0-11,
        fits cached) subject 8's plain trousers' spread went 1.77 -> 1.43, PSNR 12.65 -> 12.64 dB,
        the garments' ΔE00 the same to 0.1.
    prior_network: the texture from the prior-correcting generator (``texture_prior.safetensors``
        in the model folder, :func:`prior_network_completion`) instead of the structural prior's
        colours, when that file is there. Off unless the environment sets
        ``DIFFAV_GUIDED_PRIOR_NETWORK=1`` (not measured enough to be the default).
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
    print_delta_e: float = 15.0
    print_width: float = 0.85
    print_repeat: float = 0.2
    print_max_share: float = 0.35
    outlier_delta_e: float = 15.0
    outlier_labels: tuple = ("skin", "face")
    top_of_head: float = 20.0
    edge_texels: float = 0.0
    pooled_gains: tuple = ()
    max_delta_e: float = 4.0
    stray_share: float = 0.003
    print_compact: int = 1
    hold_spread: bool = True
    prior_network: bool = field(default_factory=lambda: os.environ.get("DIFFAV_GUIDED_PRIOR_NETWORK", "0") == "1")


# The exposure gain is held to this range (a photo 3x under- or 2x over-exposed at most).
GAIN_LIMITS = (0.5, 3.0)
# Limb parts that take their seen mirror's label; each forearm / calf with its hand / foot and the
# part above it, for the long-sleeve / long-trouser rule.
LIMB_PARTS = ("upper_arm_l", "upper_arm_r", "lower_arm_l", "lower_arm_r", "upper_leg_l", "upper_leg_r", "lower_leg_l", "lower_leg_r")
LONG_RULES = (("lower_arm_l", "hand_l", "upper_arm_l", "upper"), ("lower_arm_r", "hand_r", "upper_arm_r", "upper"),
              ("lower_leg_l", "foot_l", "upper_leg_l", "lower"), ("lower_leg_r", "foot_r", "upper_leg_r", "lower"))


def _mirror_any(seen_labelled: np.ndarray, mirror, max_distance: float, reflections=None) -> np.ndarray:
    """(R * R,) flat index of each texel's first seen 3D mirror (any label), -1 where none."""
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


# Where the parser's "skin" may really be a garment: the parts each garment covers.
GARMENT_PARTS = {"upper": ("torso", "upper_arm", "lower_arm", "hand"), "lower": ("torso", "upper_leg", "lower_leg", "foot")}


def relabel_limb_skin(partial_labels, partial_texture, seen, ctx: UVContext, min_seen: int = 20) -> np.ndarray:
    """The photo's labels with the parser's commonest errors undone: a seen texel labelled skin on
    a part a garment covers (:data:`GARMENT_PARTS`: the torso, arms and hands for ``upper``; the
    torso, legs and feet for ``lower``) whose colour (CIELAB) is nearer that garment's seen median
    than the median of the skin the photo shows on the head (the face: the parser's surest skin;
    with too little of it, on the head, hands and feet) becomes that garment. A sleeve (a hood's
    collar, a cuff over the hand) in a colour far from skin stays the garment however the parser
    labelled it; bare skin keeps its label. (R, R) labels, (R, R, 3) sRGB, (R, R) seen -> (R, R) int64.

    On ryota.png the parser calls 132 grey hoodie texels of the torso (the hood's collar) and 60 of
    the hands (cuffs) skin: left so, they made the seen skin's median grey and every score of the
    skin meaningless."""
    lab = np.asarray(partial_labels).astype(np.int64).copy()
    have = np.asarray(seen, bool) & ctx.layout & (lab > 0)
    colours = srgb_to_lab_np(np.clip(np.asarray(partial_texture, np.float64), 0, 1))
    skin, face = GARMENT_LABELS.index("skin"), GARMENT_LABELS.index("face")

    def parts_of(kinds):
        return np.isin(ctx.parts, [PART_NAMES.index(n) for k in kinds for n in ((k,) if k in PART_NAMES else (f"{k}_l", f"{k}_r"))])

    skinlike = have & np.isin(lab, (skin, face))
    ref_s = skinlike & parts_of(("head",))
    if ref_s.sum() < min_seen:
        ref_s = skinlike & parts_of(("head", "hand", "foot"))
    if ref_s.sum() < min_seen:
        return lab
    d_skin = np.linalg.norm(colours - np.median(colours[ref_s], 0), axis=-1)
    best, target = d_skin.copy(), np.zeros_like(lab)
    for garment, kinds in GARMENT_PARTS.items():
        g = GARMENT_LABELS.index(garment)
        ref_g = have & (lab == g)
        if ref_g.sum() < min_seen:
            continue
        d = np.where(parts_of(kinds), np.linalg.norm(colours - np.median(colours[ref_g], 0), axis=-1), np.inf)
        nearer = d < best
        best[nearer], target[nearer] = d[nearer], g
    on = have & (lab == skin) & (target > 0)
    lab[on] = target[on]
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

    # 4. shoes are worn on the feet: on an arm, the network's "shoes" takes the part's commonest other label
    shoes = GARMENT_LABELS.index("shoes")
    for part in ("upper_arm_l", "upper_arm_r", "lower_arm_l", "lower_arm_r", "hand_l", "hand_r"):
        on = layout & (parts == pid[part])
        wrong = on & unseen & (lab == shoes)
        if wrong.any() and (on & (lab != shoes)).any():
            lab[wrong] = np.bincount(lab[on & (lab != shoes)]).argmax()

    # 5. the back of the head is hair: no face behind the head's middle (the rest pose faces +Z)
    face, hair = GARMENT_LABELS.index("face"), GARMENT_LABELS.index("hair")
    head = layout & (parts == pid["head"])
    if head.any():
        back = head & unseen & (lab == face) & (pos[..., 2] < np.median(pos[head][:, 2]))
        lab[back] = hair  # its colour, when the photo saw no hair, from the top of the head (hair_from_top_of_head)
    lab[layout & (lab == 0)] = skin

    # 6. stray islands: a small unseen patch of one label inside another (trousers' colour on a
    # shoulder blade, a shoe on the back) takes its surroundings' label
    if cfg.stray_share > 0:
        _absorb_strays(lab, unseen, layout, cfg.stray_share * layout.sum())
    return lab


def _absorb_strays(lab, unseen, layout, max_texels: float) -> None:
    """In place on ``lab`` (R, R): each connected patch (8-neighbours) of unseen texels of one
    label, smaller than ``max_texels`` and touching no other texel of its label, takes the
    commonest label of the layout texels around it."""
    from scipy import ndimage

    ring_shape = np.ones((3, 3), bool)
    for label in np.unique(lab[unseen]):
        mine = lab == label
        comp, n = ndimage.label(unseen & mine, structure=ring_shape)
        if n == 0:
            continue
        sizes = np.bincount(comp.ravel())
        for k in np.flatnonzero((sizes < max_texels) & (np.arange(len(sizes)) > 0)):
            m = comp == k
            ring = ndimage.binary_dilation(m, structure=ring_shape) & ~m & layout
            if not ring.any() or (ring & mine).any():
                continue
            lab[m] = np.bincount(lab[ring]).argmax()


def copy_sources(partial_lab, seen, labels, ctx: UVContext, cfg: GuideConfig, positions=None,
                 details: dict | None = None) -> np.ndarray:
    """(R, R) bool: the seen texels the structural prior may copy to unseen ones (the rest keep
    their colours but spread nowhere).

    - **Prints** (``upper``): a front-only chest print mirrored onto the back is the commonest
      fault of copying (generated subjects carry one 30 % of the time, real T-shirts often). A
      print is a connected UV patch of seen ``upper`` texels more than
      :attr:`GuideConfig.print_delta_e` from the garment's median (lightness at half weight), at
      least 90 % on the torso, narrower than :attr:`GuideConfig.print_width` of the seen torso's
      width (a band across the garment is wider), whose colour the rest of the garment (beyond
      two texels of it) shows on at most :attr:`GuideConfig.print_repeat` times its size (a
      stripe's colour recurs in the other stripes, a check's in the other checks; a print's, or
      the shirt an open jacket shows, nowhere else). With :attr:`GuideConfig.print_compact`,
      both the patches and the recurring colour are taken after an opening of the far texels:
      thin lines do not count. All prints together may cover at most
      :attr:`GuideConfig.print_max_share` of the garment's seen texels; they are left out, grown by
      one texel (the print's soft edge).
    - **The seen region's edge** (off by default): texels within :attr:`GuideConfig.edge_texels`
      of an unseen layout texel, for each label that keeps ``min_seen`` texels without them.
    - **Skin and face** (:attr:`GuideConfig.outlier_labels`): seen texels more than
      :attr:`GuideConfig.outlier_delta_e` from their label's median (lightness at half weight: a
      shadow keeps the skin's hue), so that the back of the neck and the hands take the skin's
      colour.

    partial_lab (R, R, 3) CIELAB of the photo's colours; seen (R, R) bool; labels (R, R) int;
    positions (R, R, 3) rest-pose texel points (None: the default body's)."""
    from scipy import ndimage

    seen = np.asarray(seen, bool) & ctx.layout
    seg = np.asarray(labels)
    keep = seen.copy()
    # CIELAB distances with lightness at half weight: the photo's light and shade change it
    # across a plain garment and over skin
    w = np.array([0.5, 1.0, 1.0])
    if cfg.edge_texels > 0:
        rim = seen & (ndimage.distance_transform_edt(~(ctx.layout & ~seen)) <= cfg.edge_texels)
        for label in np.unique(seg[rim]):
            mine = seen & (seg == label)
            if (mine & ~rim).sum() >= cfg.min_seen:
                keep &= ~(rim & mine)
    up = seen & (seg == GARMENT_LABELS.index("upper"))
    torso = up & (ctx.parts == PART_NAMES.index("torso"))
    if up.sum() >= cfg.min_seen and torso.sum() >= cfg.min_seen:
        if positions is None:
            positions = body_texel_positions(ctx.resolution)
        x = positions[..., 0]
        width = float(np.subtract(*np.percentile(x[torso], [98, 2])))
        far = up & (np.linalg.norm((partial_lab - np.median(partial_lab[up], 0)) * w, axis=-1) > cfg.print_delta_e)
        pool = up
        if cfg.print_compact > 0:
            far = ndimage.binary_opening(far, structure=np.ones((3, 3)), iterations=cfg.print_compact)
            pool = far
        comp, n = ndimage.label(far, structure=np.ones((3, 3)))
        prints, checked = [], 0
        for k in range(1, n + 1):
            m = comp == k
            if m.sum() < 3:
                continue  # single texels: noise, the fabric's grain
            checked += 1
            if (ctx.parts[m] == PART_NAMES.index("torso")).mean() < 0.9 or np.ptp(x[m]) > cfg.print_width * width:
                continue  # a band across the garment, a sleeve's colour
            # its colour anywhere else on the garment (another stripe, a check) makes it a pattern
            elsewhere = pool & ~ndimage.binary_dilation(m, structure=np.ones((3, 3)), iterations=2)
            like = np.linalg.norm((partial_lab[elsewhere] - np.median(partial_lab[m], 0)) * w, axis=-1) < cfg.print_delta_e / 2
            if like.sum() <= cfg.print_repeat * m.sum():
                prints.append(m)
        share = sum(int(m.sum()) for m in prints) / up.sum()
        if prints and share <= cfg.print_max_share:
            keep &= ~(ndimage.binary_dilation(np.any(prints, axis=0), structure=np.ones((3, 3))) & up)
        if details is not None:
            details["print"] = {"parts": checked, "prints": len(prints), "share": share, "left_out": int((up & ~keep).sum())}
    for name in cfg.outlier_labels:
        sk = seen & (seg == GARMENT_LABELS.index(name))
        if sk.sum() < cfg.min_seen:
            continue
        # lightness at half weight again: a shadow darkens skin and keeps its hue; a grey cuff,
        # dark hair on the forehead or the backdrop at the silhouette's edge have another
        off = sk & (np.linalg.norm((partial_lab - np.median(partial_lab[sk], 0)) * w, axis=-1) > cfg.outlier_delta_e)
        if (sk & keep & ~off).sum() >= cfg.min_seen:  # never leave a label without sources
            keep &= ~off
        if details is not None:
            details[f"{name}_outliers"] = int(off.sum())
    return keep


def hair_from_top_of_head(labels, seen, ctx: UVContext, cfg: GuideConfig, positions=None) -> np.ndarray:
    """(R, R) labels for the structural prior: when the photo labelled fewer than ``min_seen``
    texels hair (a blond or grey head the parser called skin or face, a buzz cut, a bald head) while
    the completion has hair to fill, the seen texels of the top of the head (the highest
    :attr:`GuideConfig.top_of_head` percent of the head, rest pose) count as hair, whatever their
    label: the back of the head then takes the colour the photo shows on top of it (skin on a
    bald head), never the face's. Otherwise the labels as given."""
    hair = GARMENT_LABELS.index("hair")
    seg = np.asarray(labels)
    seen = np.asarray(seen, bool) & ctx.layout
    if (seen & (seg == hair)).sum() >= cfg.min_seen or not (ctx.layout & ~seen & (seg == hair)).any():
        return seg
    if positions is None:
        positions = body_texel_positions(ctx.resolution)
    head = ctx.layout & (ctx.parts == PART_NAMES.index("head"))
    y = positions[..., 1]
    top = seen & head & (y >= np.percentile(y[head], 100.0 - cfg.top_of_head))
    if top.sum() < 3:
        return seg
    out = seg.copy()
    out[top] = hair
    return out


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
    net = np.clip(np.asarray(network_texture, np.float32), 0, 1)
    part = np.clip(np.asarray(partial_texture, np.float32), 0, 1)
    seen = np.asarray(seen, bool) & ctx.layout
    seg = np.asarray(labels).astype(np.int64)
    L_part = srgb_to_lab_np(part)
    sources = copy_sources(L_part, seen, seg, ctx, cfg, details=details)
    prior_seg = hair_from_top_of_head(seg, seen, ctx, cfg)
    sources = sources | (prior_seg != seg)
    prior = structural_prior(part, seen, prior_seg, ctx.mirror, ctx.layout, sources=sources)
    L_net, L_prior = (srgb_to_lab_np(x) for x in (net, prior))
    out = L_prior.copy()
    out[~ctx.layout] = L_net[~ctx.layout]
    unseen = ctx.layout & ~seen
    for label in np.unique(seg[unseen]):
        u, s = unseen & (seg == label), seen & (prior_seg == label)
        if s.sum() < cfg.min_seen:
            out[u] = L_net[u]
            continue
        ms, mn = np.median(L_part[s], 0), np.median(L_net[u], 0)
        cs = _chroma_spread(L_part[s][:, 1:], ms[1:])
        drift = float(np.linalg.norm(ms - mn))
        spread = _chroma_spread(L_net[u][:, 1:], mn[1:]) / cs
        shifted = _limit_chroma(L_net[u] + (ms - mn), ms, cs)
        w = min(_ramp(drift, cfg.keep_delta_e, cfg.drop_delta_e), _ramp(spread, cfg.keep_spread, cfg.drop_spread))
        out[u] = w * shifted + (1.0 - w) * L_prior[u]
        if details is not None:
            name = GARMENT_LABELS[label] if label < len(GARMENT_LABELS) else str(label)
            details[name] = {"delta_e": drift, "spread": spread, "w": w}
    _hold_lab(out, L_part, seen, seg, ctx.layout, cfg)
    rgb = np.clip(lab_to_srgb_np(out), 0, 1).astype(np.float32)
    rgb[seen] = part[seen]
    return rgb


def _hold_medians(lab, lab_seen, seen, labels, layout, max_delta_e: float, min_seen: int) -> None:
    """In place on ``lab`` (R, R, 3): shift each label's unseen texels so that their median lies at
    most ``max_delta_e`` (ΔE76) from the median of its seen texels in ``lab_seen``. Per-channel
    medians move with a constant shift exactly, so the shift is the excess along their difference."""
    unseen = layout & ~seen
    for label in np.unique(labels[unseen]):
        u, s = unseen & (labels == label), seen & (labels == label)
        if s.sum() < min_seen or u.sum() < min_seen:
            continue
        diff = np.median(lab_seen[s], 0) - np.median(lab[u], 0)
        d = float(np.linalg.norm(diff))
        if d > max_delta_e:
            lab[u] += diff * (1.0 - max_delta_e / d)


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
                limits: tuple[float, float] = GAIN_LIMITS, target: str = "seen", pooled: tuple = ()) -> np.ndarray:
    """(L, 3) float32 grey linear-RGB gain per garment label with at least ``min_seen`` seen texels,
    the whole photo's :func:`exposure_gain` (``grey``) for the others. ``target`` "seen": the gain
    that takes the label's seen texels to the network's output on them (:func:`exposure_gain`);
    "unseen": the ratio of the median linear brightness of the network's output on the label's
    unseen texels to that of the photo on its seen ones (where the network invents, it is furthest
    from the photo's light). ``pooled``: pairs of label names (a, b) that share a's gain, computed
    over both (skin and face are one material). labels (R, R) int; the rest as :func:`exposure_gain`."""
    seen = np.asarray(seen, bool) & np.asarray(layout, bool)
    lab = np.asarray(labels)
    table = np.tile(exposure_gain(network_texture, partial_texture, seen, layout, limits, grey=True), (num_labels, 1))
    unseen = np.asarray(layout, bool) & ~seen
    for a, b in pooled:  # one material under two labels: one gain (the union's)
        lab = np.where(lab == GARMENT_LABELS.index(b), GARMENT_LABELS.index(a), lab)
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
    for a, b in pooled:
        table[GARMENT_LABELS.index(b)] = table[GARMENT_LABELS.index(a)]
    return table


def apply_gain(srgb, gain) -> np.ndarray:
    """(..., 3) sRGB in [0, 1] times a linear-RGB gain ((3,) or per texel (..., 3)), back in sRGB, clipped."""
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
                            target="unseen" if cfg.exposure == "label-unseen" else "seen", pooled=cfg.pooled_gains)
    elif cfg.exposure == "none":
        table = np.ones((n, 3), np.float32)
    else:
        table = np.tile(exposure_gain(network_texture, partial_texture, seen, ctx.layout, grey=cfg.exposure == "grey"), (n, 1))
    part = apply_gain(partial_texture, table[seg])
    texture = guided_texture(network_texture, part, seen, seg, ctx, cfg, details)
    if cfg.prior_network:
        return prior_network_completion(texture, seg, table, partial_texture, seen, ctx, cfg)
    return texture, seg, table


def gain_map(table, labels, size: int) -> np.ndarray:
    """(T, T, 3) per-texel gain at the export texture's size T from a per-label table (L, 3) and
    the completed labels (R, R) (nearest: a texel takes its label's gain)."""
    import cv2

    lab = cv2.resize(np.asarray(labels).astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST)
    return np.asarray(table, np.float32)[lab]


def prior_network_completion(texture, labels, table, partial_texture, seen, ctx: UVContext, cfg: GuideConfig,
                             folder=None, model=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:attr:`GuideConfig.prior_network`: the unseen texels from the prior-correcting texture
    generator (:mod:`diffav.completion.prior_generator`) run on the photo's colours and the guided
    labels; the seen texels the photo's, times a per-label gain to the generator's level on the
    unseen ones (as ``exposure`` "label-unseen"). Without ``texture_prior.safetensors`` in
    ``folder`` (default: the shipped models), or at another UV resolution, the guided texture,
    labels and gains as given; ``model``: a loaded generator instead of the folder's.
    -> (texture (R, R, 3), labels (R, R), gains (L, 3))."""
    model = model if model is not None else load_prior_model(folder)
    if model is None or model.uv_res != ctx.resolution:
        return texture, labels, table
    net, _ = prior_network_texture(model, partial_texture, seen, labels, ctx)
    table = label_gains(net, partial_texture, seen, labels, ctx.layout, ctx.num_labels, cfg.min_seen,
                        target="unseen", pooled=cfg.pooled_gains)
    on = np.asarray(seen, bool) & ctx.layout
    net[on] = apply_gain(partial_texture, table[labels])[on]
    return _hold_to_seen(net, on, labels, ctx.layout, cfg), labels, table


def _hold_to_seen(srgb, seen, labels, layout, cfg: GuideConfig) -> np.ndarray:
    """The two last guards of :func:`guided_texture` on an sRGB texture: each label's unseen layout
    texels brought to a median within :attr:`GuideConfig.max_delta_e` of its seen texels'
    (:func:`_hold_medians`) and, with :attr:`GuideConfig.hold_spread`, to no more chroma spread
    (:func:`_hold_spreads`).

    Args:
        srgb: (R, R, 3) float sRGB in [0, 1].
        seen: (R, R) bool texels the photo saw (their colours are the reference).
        labels: (R, R) int. layout: (R, R) bool.

    Returns:
        (R, R, 3) float32: unseen layout texels held, the rest as given.
    """
    srgb = np.clip(np.asarray(srgb, np.float32), 0, 1)
    if cfg.max_delta_e <= 0 and not cfg.hold_spread:
        return srgb
    seen = np.asarray(seen, bool)
    labels = np.asarray(labels)
    lab = srgb_to_lab_np(srgb)
    _hold_lab(lab, lab, seen, labels, layout, cfg)
    held = np.clip(lab_to_srgb_np(lab), 0, 1).astype(np.float32)
    keep = seen | ~np.asarray(layout, bool)
    held[keep] = srgb[keep]
    return held


def _hold_lab(lab, lab_seen, seen, labels, layout, cfg: GuideConfig) -> None:
    """In place on ``lab`` (R, R, 3) CIELAB: the median guard, then the spread hold, each when
    ``cfg`` asks for it, against the seen texels' colours in ``lab_seen``."""
    if cfg.max_delta_e > 0:
        _hold_medians(lab, lab_seen, seen, labels, layout, cfg.max_delta_e, cfg.min_seen)
    if cfg.hold_spread:
        _hold_spreads(lab, lab_seen, seen, labels, layout, cfg.min_seen)


def _hold_spreads(lab, lab_seen, seen, labels, layout, min_seen: int) -> None:
    """In place on ``lab`` (R, R, 3): scale each label's unseen chroma (a*, b*) about the seen
    texels' median so that the 90th percentile of its distance to that median is at most the
    seen texels' own (the consistency score's spread, :mod:`diffav.completion.consistency`, at
    most 1), as :func:`guided_texture` does with the network's colours: a garment's invented
    part no more varied than the part the photo showed. About the seen median, not the unseen
    one: on a solid garment what is left of the median offset would count as spread."""
    unseen = layout & ~seen
    for label in np.unique(labels[unseen]):
        u, s = unseen & (labels == label), seen & (labels == label)
        if s.sum() < min_seen or u.sum() < min_seen:
            continue
        ms = np.median(lab_seen[s], 0)
        lab[u] = _limit_chroma(lab[u], ms, _chroma_spread(lab_seen[s][:, 1:], ms[1:]))


def _chroma_spread(ab: np.ndarray, centre: np.ndarray) -> float:
    """ab (N, 2), centre (2,) -> the :data:`GUIDE_SPREAD_PERCENTILE` of the distances (ΔE76),
    at least :data:`GUIDE_SPREAD_FLOOR`."""
    return max(float(np.percentile(np.linalg.norm(ab - centre, axis=1), GUIDE_SPREAD_PERCENTILE)), GUIDE_SPREAD_FLOOR)


def _limit_chroma(vals: np.ndarray, centre: np.ndarray, limit: float) -> np.ndarray:
    """(N, 3) CIELAB -> the same with a*, b* scaled about ``centre``'s (3,) so that the 90th
    percentile of their distance to it is at most ``limit`` (L* as it is)."""
    out = np.array(vals)
    dev = out[:, 1:] - centre[1:]
    cn = max(float(np.percentile(np.linalg.norm(dev, axis=1), GUIDE_SPREAD_PERCENTILE)), 1e-6)
    out[:, 1:] = centre[1:] + dev * min(1.0, limit / cn)
    return out
