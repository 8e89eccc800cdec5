"""How well a length edit cuts: generated subject A edited to subject B's sleeve and trouser
lengths, its arms' and legs' labels against B's ground truth (the issue's target) and against A's
own outfit regenerated at B's lengths (the same body and garments, only the cut moved)."""

from __future__ import annotations

import numpy as np

from diffav.edit.length import edit_segmentation, limb_iou, limb_texels


def length_pair_scores(body, completer, length_model, a, b, a_at_b=None) -> dict:
    """IoUs (:func:`~diffav.edit.length.limb_iou`: arms, legs, mean) of A (a
    :class:`~diffav.edit.synthetic.SyntheticAvatar`) edited to B's lengths.

    ``a_at_b``: A's outfit regenerated at B's lengths (a SyntheticAvatar), when known.

    Returns {"lengths": B's (sleeve, legs), "vs_b": IoUs against B's truth, "rule_vs_b": the
    edited segmentation before the network; with ``a_at_b``: "vs_a_at_b" (IoUs against it) and
    "texture_l1" {"colour_matched", "network"}: mean absolute sRGB error of the repainted texels
    against its texture}."""
    from diffav.edit.ops import length_edit

    limbs = limb_texels(body, a.maps.uv_res)
    sleeve, legs = b.lengths
    s, lg = min(sleeve, 1.0), min(legs, 1.0)
    res = length_edit(a.maps, s, lg, completer, length_model, body)
    seg = res.maps.segmentation
    rule = edit_segmentation(a.maps.segmentation, limbs, s, lg)
    out = {"lengths": [round(sleeve, 4), round(legs, 4)], "vs_b": limb_iou(seg, b.truth_segmentation, limbs),
           "rule_vs_b": limb_iou(rule, b.truth_segmentation, limbs)}
    if a_at_b is not None:
        out["vs_a_at_b"] = limb_iou(seg, a_at_b.truth_segmentation, limbs)
        truth = a_at_b.truth_texture.astype(np.float32) / 255
        plain = length_edit(a.maps, s, lg, completer, length_model, body, colour_match=False)
        out["texture_l1"] = {k: float(np.abs(r.maps.texture[r.changed] - truth[r.changed]).mean())
                             for k, r in (("colour_matched", res), ("network", plain))}
    return out
