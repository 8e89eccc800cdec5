"""Held-out texture scores of the prior-correcting generator against the shipped texture network:
``python train/eval_texture_prior.py --data DS --prior-model RUN_OR_FILE [--max-samples N] [--out OUT]``.

Per sample of a built dataset (exact partial maps, as ``diffav eval completion``): the shipped
networks' texture ("model"), the structural prior on the segmentation network's labels with the
seen labels kept ("prior", the generator's input), the generator's output ("prior_net"),
``--completion guided``'s texture ("guided") and guided with the generator's hook
("guided_prior_net"); L1, PSNR and SSIM against the ground-truth albedo on the texels the view saw,
did not see, and all (:mod:`diffav.completion.metrics`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="held-out dataset (diffav dataset build)")
    p.add_argument("--prior-model", required=True, help="texture_prior.safetensors, or a folder holding it")
    p.add_argument("--models", default=None, help="folder with the three shipped-style stages (default: the shipped models)")
    p.add_argument("--max-samples", type=int, default=0, help="spread this many samples over the dataset (0: all)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="write eval_texture_prior.json here")
    a = p.parse_args(argv)

    from diffav.completion import metrics as mt
    from diffav.completion.dataset import CompletionDataset
    from diffav.completion.evaluate import mean_tree, sample_indices
    from diffav.completion.guided import (
        GuideConfig,
        guided_completion,
        prior_network_completion,
    )
    from diffav.completion.model import Completer, StageModel, numpy_hwc
    from diffav.completion.prior_texture import (
        PRIOR_FILE,
        prior_network_texture,
        seen_labels,
        texture_prior_maps,
    )
    from diffav.errors import InputError

    torch.set_num_threads(a.threads)
    manifest = Path(a.data) / "manifest.jsonl"
    path = Path(a.prior_model)
    file = path / PRIOR_FILE if path.is_dir() else path
    if not manifest.is_file() or not file.is_file():
        print(f"error: {manifest if not manifest.is_file() else file}: not found", file=sys.stderr)
        return 2
    try:
        completer = Completer.load(a.models)
        prior_model = StageModel.load(file, "texture_prior")
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    ctx = completer.ctx
    ds = CompletionDataset(manifest)
    idx = sample_indices(len(ds), a.max_samples or None)
    scores, secs = [], {"prior_net": []}
    cfg = GuideConfig(prior_network=False)
    for i in idx:
        item = ds[i]
        tex, vis, seg = item["partial_texture"], item["visibility"], item["partial_segmentation"]
        out = completer.complete(tex, vis, seg, displacement=False)
        part, seen = numpy_hwc(tex), vis[0].numpy() > 0.5
        net_tex, net_lab = numpy_hwc(out.texture), out.segmentation.numpy()
        labels = seen_labels(net_lab, seg.numpy(), seen, ctx.layout)
        t = time.perf_counter()
        pn, prior = prior_network_texture(prior_model, part, seen, labels, ctx)
        secs["prior_net"].append(time.perf_counter() - t)
        g_tex, g_lab, g_table = guided_completion(net_tex, net_lab, part, seg.numpy(), seen, ctx, cfg)
        gp_tex, _, _ = prior_network_completion(g_tex, g_lab, g_table, part, seen, ctx, cfg, model=prior_model)
        maps = {"model": net_tex, "prior": texture_prior_maps(part, seen, labels, ctx), "prior_net": pn, "guided": g_tex, "guided_prior_net": gp_tex}
        gt = item["gt_texture"].numpy()
        regions = mt.regions(ctx.layout, vis)
        scores.append({k: mt.texture_metrics(np.where(ctx.layout, v.transpose(2, 0, 1), gt), gt, regions) for k, v in maps.items()})
    res = {"dataset": str(a.data), "samples": len(idx), "prior_model": str(file), "prior_model_steps": prior_model.meta.get("steps"),
           "texture": mean_tree(scores), "prior_net_seconds_median": float(np.median(secs["prior_net"]))}
    print(f"{len(idx)} samples of {a.data}; prior net {file} ({prior_model.meta.get('steps')} steps)")
    print(f"{'method':18s} {'region':10s} {'L1':>8s} {'PSNR dB':>8s} {'SSIM':>8s}")
    for m, per in res["texture"].items():
        for region in ("visible", "invisible", "all"):
            r = per[region]
            print(f"{m:18s} {region:10s} {r['l1']:8.4f} {r['psnr']:8.2f} {r['ssim']:8.3f}")
    if a.out:
        Path(a.out).mkdir(parents=True, exist_ok=True)
        (Path(a.out) / "eval_texture_prior.json").write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
