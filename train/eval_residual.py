"""Held-out texture scores of the learned completion (``texture_residual``, issue 26) against the
structural prior it corrects, the shipped texture network and ``--completion guided``:
``python train/eval_residual.py --data DS --model RUN_OR_FILE [--guided] [--max-samples N]
[--out OUT] [--curve CURVE.jsonl]``.

Per sample of a built dataset (exact partial maps, as ``diffav eval completion``), on the texels
of the layout the view did not see ("unseen"), against the ground-truth albedo: PSNR, L1, SSIM
(:mod:`diffav.completion.metrics`) and the mean CIEDE2000 (:mod:`diffav.core.colour`). Methods:
``prior`` (the structural prior on the segmentation network's labels with the seen labels kept,
the model's input), ``learned`` (the model), ``model`` (the shipped texture network) and, with
``--guided``, ``guided``. ``--curve`` appends one line {"steps", "unseen_psnr", ...} per call:
the model card's validation curve. Use held-out subjects of a training seed, never seed 31 (the
validation seed of bench_novel_views) nor its test seed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch


def _delta_e(pred_hwc: np.ndarray, gt_hwc: np.ndarray, mask: np.ndarray) -> float:
    from diffav.core.colour import delta_e_ciede2000, srgb_to_lab

    if not mask.any():
        return float("nan")
    p = torch.from_numpy(np.clip(pred_hwc[mask], 0, 1).astype(np.float64))
    g = torch.from_numpy(gt_hwc[mask].astype(np.float64))
    return float(delta_e_ciede2000(srgb_to_lab(p), srgb_to_lab(g)).mean())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="held-out dataset (diffav dataset build)")
    p.add_argument("--model", required=True, help="texture_residual.safetensors, or a folder holding it")
    p.add_argument("--guided", action="store_true", help="also score --completion guided")
    p.add_argument("--max-samples", type=int, default=0, help="spread this many samples over the dataset (0: all)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="write eval_residual.json here")
    p.add_argument("--curve", default=None, help="append the unseen scores at the model's step count to this .jsonl")
    a = p.parse_args(argv)

    from diffav.completion import metrics as mt
    from diffav.completion.dataset import CompletionDataset
    from diffav.completion.evaluate import mean_tree, sample_indices
    from diffav.completion.model import Completer, StageModel, numpy_hwc
    from diffav.completion.prior_texture import seen_labels
    from diffav.completion.residual import RESIDUAL_FILE, STAGE, learned_texture
    from diffav.errors import InputError

    torch.set_num_threads(a.threads)
    manifest = Path(a.data) / "manifest.jsonl"
    path = Path(a.model)
    file = path / RESIDUAL_FILE if path.is_dir() else path
    if not manifest.is_file() or not file.is_file():
        print(f"error: {manifest if not manifest.is_file() else file}: not found", file=sys.stderr)
        return 2
    try:
        completer = Completer.load()
        model = StageModel.load(file, STAGE)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    ctx = completer.ctx
    ds = CompletionDataset(manifest)
    idx = sample_indices(len(ds), a.max_samples or None)
    scores, secs = [], []
    for i in idx:
        item = ds[i]
        tex, vis, seg = item["partial_texture"], item["visibility"], item["partial_segmentation"]
        net = completer.complete(tex, vis, seg, displacement=False)
        part, seen = numpy_hwc(tex), vis[0].numpy() > 0.5
        labels = seen_labels(net.segmentation.numpy(), seg.numpy(), seen, ctx.layout)
        t = time.perf_counter()
        learned, prior, _ = learned_texture(model, part, seen, labels, ctx)
        secs.append(time.perf_counter() - t)
        maps = {"prior": prior, "learned": learned, "model": numpy_hwc(net.texture)}
        if a.guided:
            from diffav.completion.guided import guided_completion

            maps["guided"] = guided_completion(numpy_hwc(net.texture), net.segmentation.numpy(), part, seg.numpy(), seen, ctx)[0]
        gt = item["gt_texture"].numpy()
        gt_hwc = gt.transpose(1, 2, 0)
        regions = mt.regions(ctx.layout, vis)
        row = {}
        for k, v in maps.items():
            r = mt.texture_metrics(np.where(ctx.layout, v.transpose(2, 0, 1), gt), gt, regions)
            r["invisible"]["delta_e00"] = _delta_e(v, gt_hwc, regions["invisible"])
            row[k] = r
        scores.append(row)
    res = {"dataset": str(a.data), "samples": len(idx), "subjects": len({ds.samples[i].get("subject") for i in idx}),
           "model": str(file), "model_steps": model.meta.get("steps"), "texture": mean_tree(scores),
           "learned_seconds_median": float(np.median(secs)),
           "per_sample_unseen_psnr": {k: [s[k]["invisible"]["psnr"] for s in scores] for k in scores[0]}}
    # Paired per subject (the mean over its views): learned minus each other method, with a
    # percentile bootstrap 95 % interval over subjects.
    from diffav.photo.views import paired_bootstrap

    subj = [ds.samples[i].get("subject") for i in idx]
    per = res["per_sample_unseen_psnr"]
    names = sorted(set(subj), key=subj.index)
    mean_of = lambda k, s: float(np.mean([v for v, t in zip(per[k], subj) if t == s]))  # noqa: E731
    res["paired_unseen_psnr"] = {f"learned-{k}": paired_bootstrap([mean_of("learned", s) - mean_of(k, s) for s in names])
                                 for k in per if k != "learned"}
    print(f"{len(idx)} samples ({res['subjects']} subjects) of {a.data}; {file} at {model.meta.get('steps')} steps; "
          f"learned {res['learned_seconds_median']:.3f} s per subject (median)")
    print(f"{'method':10s} {'region':10s} {'L1':>8s} {'PSNR dB':>8s} {'SSIM':>8s} {'ΔE00':>6s}")
    for m, per in res["texture"].items():
        for region in ("visible", "invisible", "all"):
            r = per[region]
            de = f"{r['delta_e00']:6.2f}" if "delta_e00" in r else ""
            print(f"{m:10s} {region:10s} {r['l1']:8.4f} {r['psnr']:8.2f} {r['ssim']:8.3f} {de}")
    for k, b in res["paired_unseen_psnr"].items():
        print(f"{k}: unseen PSNR {b['mean']:+.2f} dB per subject, 95 % interval [{b['low']:+.2f}, {b['high']:+.2f}] ({b['n']} subjects)")
    if a.out:
        Path(a.out).mkdir(parents=True, exist_ok=True)
        (Path(a.out) / "eval_residual.json").write_text(json.dumps(res, indent=1))
    if a.curve:
        t = res["texture"]
        line = {"steps": model.meta.get("steps"), "wall_time_s": model.meta.get("wall_time_s"), "samples": len(idx),
                **{f"{k}_unseen_psnr": round(t[k]["invisible"]["psnr"], 3) for k in t},
                **{f"{k}_unseen_delta_e00": round(t[k]["invisible"]["delta_e00"], 3) for k in t}}
        with open(a.curve, "a") as f:
            f.write(json.dumps(line) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
