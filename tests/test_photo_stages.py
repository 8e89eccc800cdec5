"""Shortcuts in the avatar job's stages that must leave the results as they were."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch


def test_guided_completion_skips_only_the_discarded_displacement(tiny_models):
    """complete(displacement=False) gives the networks' texture and labels without running the
    displacement network; the guided and prior completions, which run it again on their own
    labels, give the very maps they gave when it ran first."""
    from diffav.completion.guided import guided_completion
    from diffav.completion.model import Completer, numpy_hwc
    from diffav.photo.pipeline import complete_maps

    completer = Completer.load(tiny_models)
    r = completer.uv_res
    rng = np.random.default_rng(0)
    vis = np.zeros((r, r), bool)
    vis[: r // 2] = True
    partial = SimpleNamespace(texture=np.where(vis[..., None], rng.uniform(0, 1, (r, r, 3)), 0).astype(np.float32), visibility=vis,
                              segmentation=np.where(vis, rng.integers(1, 7, (r, r)), 0).astype(np.int64))
    tex = torch.from_numpy(partial.texture).permute(2, 0, 1).contiguous()
    args = (tex, torch.from_numpy(vis.astype(np.float32)), torch.from_numpy(partial.segmentation))

    full = completer.complete(*args, source="photo")
    runs = []
    disp = completer.models["displacement"]
    real_run = disp.run
    disp.run = lambda x: runs.append(1) or real_run(x)
    try:
        bare = completer.complete(*args, source="photo", displacement=False)
        assert runs == [] and bare.displacement is None
        assert torch.equal(bare.texture, full.texture) and torch.equal(bare.segmentation, full.segmentation)
        guided = complete_maps(completer, partial, "guided")
        assert len(runs) == 1  # with_maps, on the guided labels
    finally:
        disp.run = real_run
    t, s, gain = guided_completion(numpy_hwc(full.texture), full.segmentation.numpy(), partial.texture, partial.segmentation, vis, completer.ctx)
    before = completer.with_maps(torch.from_numpy(t).permute(2, 0, 1).contiguous(), torch.from_numpy(s), photo_gain=gain)
    for k in ("texture", "segmentation", "displacement"):
        assert torch.equal(getattr(guided, k), getattr(before, k)), k
    np.testing.assert_array_equal(guided.photo_gain, before.photo_gain)
