"""How well a length edit cuts: generated subject A edited to subject B's sleeve and trouser
lengths, its arms' and legs' labels against B's ground truth (the issue's target) and against A's
own outfit regenerated at B's lengths (the same body and garments, only the cut moved)."""

from __future__ import annotations

import numpy as np


def length_pair_scores(body, completer, length_model, a, b, a_at_b_truth: np.ndarray | None = None) -> dict:
    """IoUs (:func:`~diffav.edit.length.limb_iou`: arms, legs, mean) of A (a
    :class:`~diffav.edit.synthetic.SyntheticAvatar`) edited to B's lengths.

    Returns {"lengths": B's (sleeve, legs), "vs_b": IoUs against B's truth, "vs_a_at_b": against
    A's outfit at B's lengths (when given), "rule_vs_b": the edited segmentation before the
    network}."""
    from diffav.edit.length import edit_segmentation, limb_iou, limb_texels
    from diffav.edit.ops import length_edit

    limbs = limb_texels(body, a.maps.uv_res)
    sleeve, legs = b.lengths
    seg = length_edit(a.maps, min(sleeve, 1.0), min(legs, 1.0), completer, length_model, body).maps.segmentation
    rule = edit_segmentation(a.maps.segmentation, limbs, min(sleeve, 1.0), min(legs, 1.0))
    out = {"lengths": [round(sleeve, 4), round(legs, 4)], "vs_b": limb_iou(seg, b.truth_segmentation, limbs),
           "rule_vs_b": limb_iou(rule, b.truth_segmentation, limbs)}
    if a_at_b_truth is not None:
        out["vs_a_at_b"] = limb_iou(seg, a_at_b_truth, limbs)
    return out
