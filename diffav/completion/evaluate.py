"""The completion networks against the baselines on a held-out dataset.

Every sample (one partial view of a subject) is completed by the three-stage model and by every
baseline of :mod:`diffav.completion.baselines`, and scored with :mod:`diffav.completion.metrics`
on the texels the view saw, those it did not, and the whole layout. The displacement stage is
scored twice: fed the ground-truth segmentation (the stage in isolation, as it was trained) and
fed the segmentation the model completed (end to end). The result is a JSON-ready dict of means
over samples; :func:`contact_sheet` shows a few samples side by side.
"""

from __future__ import annotations

import logging
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from diffav.completion import baselines as bl
from diffav.completion import metrics as mt
from diffav.completion.context import UVContext
from diffav.completion.dataset import CompletionDataset
from diffav.completion.model import Completer
from diffav.completion.stages import decode_output, displacement_input
from diffav.errors import InputError
from diffav.io.images import write_png
from diffav.io.manifest import MANIFEST

log = logging.getLogger(__name__)

TEXTURE_METHODS = ("model", "telea", "mirror", "mean_part")
SEGMENTATION_METHODS = ("model", "telea", "mirror", "part_majority")
DISPLACEMENT_METHODS = ("model", "mean", "zero")
REGIONS = ("visible", "invisible", "all")
GT_KEYS = ("gt_texture", "gt_segmentation", "gt_displacement")


# ------------------------------------------------------------------------------ data

def open_dataset(data_dir: str | Path, what: str = "dataset"):
    """The :class:`~diffav.data.dataset.CompletionDataset` of a built dataset folder.

    Raises:
        InputError: no such folder, no manifest, no samples, or samples without ground truth.
    """
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise InputError(f"{data_dir}: {what} folder not found")
    if not (data_dir / MANIFEST).is_file():
        raise InputError(f"{data_dir}: no {MANIFEST}; is this a dataset built with 'diffav dataset build'?")
    ds = CompletionDataset(data_dir / MANIFEST)
    if len(ds) == 0:
        raise InputError(f"{data_dir / MANIFEST}: no samples")
    for s in ds.samples:
        missing = [k for k in ("texture", "segmentation", "displacement") if k not in (s.get("gt") or {})]
        if missing:
            raise InputError(f"{data_dir / MANIFEST}: sample {s['subject']} view {s['view']} has no ground-truth {', '.join(missing)}; evaluation needs all three")
    return ds


def first_view_per_subject(dataset) -> list[int]:
    """Index of one sample per subject: the views of a subject share its ground truth."""
    seen, out = set(), []
    for i, s in enumerate(dataset.samples):
        if s["subject"] not in seen:
            seen.add(s["subject"])
            out.append(i)
    return out


def fit_mean_displacement(train_data_dir: str | Path, ctx: UVContext, progress: bool = False) -> tuple[bl.MeanDisplacement, list[str]]:
    """The mean-displacement baseline fitted on every subject of a training dataset; returns it
    and the subjects' names."""
    from tqdm import tqdm

    ds = open_dataset(train_data_dir, "training dataset")
    index = first_view_per_subject(ds)

    def pairs():
        for i in tqdm(index, desc="fitting mean displacement", disable=not progress, leave=False):
            item = ds[i]
            r = item["gt_segmentation"].shape[-1]
            if r != ctx.resolution:
                raise InputError(f"{train_data_dir}: training maps are {r}² UV but the models work at {ctx.resolution}²")
            yield item["gt_segmentation"], item["gt_displacement"]

    return bl.MeanDisplacement.fit(pairs(), ctx.labels), [ds.samples[i]["subject"] for i in index]


def sample_indices(n: int, max_samples: int | None) -> list[int]:
    """All of range(n), or ``max_samples`` of them spread evenly (consecutive samples are views
    of one subject, so the first N would be few subjects)."""
    if max_samples is not None and max_samples < 1:
        raise InputError(f"--max-samples must be >= 1, got {max_samples}")
    if max_samples is None or max_samples >= n:
        return list(range(n))
    return sorted(set(np.rint(np.linspace(0, n - 1, max_samples)).astype(int).tolist()))


# ------------------------------------------------------------------------------ one sample

def _timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t


def complete_all(item: dict, completer, ctx: UVContext, mean_disp: bl.MeanDisplacement | None) -> tuple[dict, dict]:
    """Every method's completion of one sample: ({"texture": {method: (3, R, R)}, "segmentation":
    {method: (R, R)}, "displacement": {"gt_segmentation" | "end_to_end": {method: (3, R, R)}}},
    {method: seconds}); the model's seconds are its three stages together."""
    tex, vis = item["partial_texture"], item["visibility"]
    seg, gt_seg = item["partial_segmentation"], item["gt_segmentation"]
    out, seconds = _timed(completer.complete_batch, tex[None], vis[None], seg[None])
    secs = {"model": seconds}
    with torch.no_grad():
        d_gt = decode_output("displacement", completer.models["displacement"].run(displacement_input(gt_seg[None], ctx)), ctx)["displacement"]
    tex_np, vis_np, seg_np = tex.numpy(), vis[0].numpy() > 0.5, seg.numpy()
    maps = {"texture": {"model": out["texture"][0].numpy()}, "segmentation": {"model": out["segmentation"][0].numpy()}}
    for name, fn, args in (
        ("telea", bl.telea_fill, (tex_np, vis_np, ctx.layout)),
        ("mirror", bl.mirror_fill_texture, (tex_np, vis_np, ctx)),
        ("mean_part", bl.mean_part_fill, (tex_np, vis_np, ctx)),
    ):
        maps["texture"][name], secs[f"texture/{name}"] = _timed(fn, *args)
    for name, fn in (("telea", bl.telea_fill_labels), ("mirror", bl.mirror_fill_labels), ("part_majority", bl.part_majority_labels)):
        maps["segmentation"][name], secs[f"segmentation/{name}"] = _timed(fn, seg_np, vis_np, ctx)
    model_seg = maps["segmentation"]["model"]
    zero = np.zeros((3, ctx.resolution, ctx.resolution), np.float32)
    maps["displacement"] = {
        "gt_segmentation": {"model": d_gt[0].numpy(), "zero": zero},
        "end_to_end": {"model": out["displacement"][0].numpy(), "zero": zero},
    }
    if mean_disp is not None:
        maps["displacement"]["gt_segmentation"]["mean"], secs["displacement/mean"] = _timed(mean_disp.predict, gt_seg.numpy())
        maps["displacement"]["end_to_end"]["mean"] = mean_disp.predict(model_seg)
    return maps, secs


def score_sample(maps: dict, item: dict, ctx: UVContext) -> dict:
    """The metrics of every method's maps (from :func:`complete_all`) against the sample's
    ground truth, per region: the same tree as the result's "texture", "segmentation" and
    "displacement" entries, for one sample."""
    regions = mt.regions(ctx.layout, item["visibility"])
    gt_tex = item["gt_texture"].numpy()
    gt_seg = item["gt_segmentation"].numpy()
    gt_disp = item["gt_displacement"].numpy()
    # Off the layout every method shows the ground truth, so SSIM windows at the layout's edge
    # compare the body's texels only (what lies in the gutter is no method's business).
    return {
        "texture": {k: mt.texture_metrics(np.where(ctx.layout, v, gt_tex), gt_tex, regions) for k, v in maps["texture"].items()},
        "segmentation": {k: mt.segmentation_metrics(v, gt_seg, regions, ctx.labels) for k, v in maps["segmentation"].items()},
        "displacement": {
            feed: {k: mt.displacement_metrics(v, gt_disp, regions) for k, v in per.items()}
            for feed, per in maps["displacement"].items()
        },
    }


def mean_tree(trees: list):
    """Element-wise NaN-ignoring mean of equally shaped nested dicts of floats; None where every
    value is NaN (a region or label no sample had)."""
    if isinstance(trees[0], dict):
        return {k: mean_tree([t[k] for t in trees if k in t]) for k in trees[0]}
    vals = np.asarray(trees, np.float64)
    vals = vals[~np.isnan(vals)]
    return float(vals.mean()) if vals.size else None


# ------------------------------------------------------------------------------ picture

def _tile(img: np.ndarray, layout: np.ndarray, scale: int) -> np.ndarray:
    """(3, R, R) [0, 1] -> (R * scale, R * scale, 3) uint8, black off the layout."""
    x = np.where(layout, np.clip(img, 0, 1), 0).transpose(1, 2, 0)
    x = (x * 255 + 0.5).astype(np.uint8)
    return np.repeat(np.repeat(x, scale, 0), scale, 1)


def _label(width: int, text: str, height: int = 18) -> np.ndarray:
    import cv2

    strip = np.full((height, width, 3), 255, np.uint8)
    cv2.putText(strip, text, (3, height - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return strip


def contact_sheet(samples: list[tuple[str, dict, dict]], ctx: UVContext, min_tile: int = 128) -> np.ndarray:
    """A grid of completions: per sample a texture row (partial input, each method, ground truth)
    and a segmentation row, each under a caption.

    samples: (caption, item, maps) with maps from :func:`complete_all`. -> (H, W, 3) uint8.
    """
    scale = max(1, -(-min_tile // ctx.resolution))
    side = ctx.resolution * scale
    gap = np.full((side, 4, 3), 255, np.uint8)
    rows = []
    for caption, item, maps in samples:
        seen = bl.seen_texels(item["visibility"], ctx.layout)
        tex_cols = [("input", item["partial_texture"].numpy() * seen)]
        tex_cols += [(k, v) for k, v in maps["texture"].items()] + [("ground truth", item["gt_texture"].numpy())]
        seg_seen = seen & (item["partial_segmentation"].numpy() > 0)
        seg_cols = [("input", np.where(seg_seen, item["partial_segmentation"].numpy(), 0))]
        seg_cols += [(k, v) for k, v in maps["segmentation"].items()] + [("ground truth", item["gt_segmentation"].numpy())]
        for kind, cols in (("texture", tex_cols), ("segmentation", seg_cols)):
            tiles, heads = [], []
            for name, img in cols:
                if kind == "segmentation":
                    img = ctx.palette[np.asarray(img, np.int64)].transpose(2, 0, 1)
                tiles += [_tile(img, ctx.layout, scale), gap]
                heads += [_label(side, name), np.full((18, 4, 3), 255, np.uint8)]
            body = np.concatenate([np.concatenate(heads, 1), np.concatenate(tiles, 1)], 0)
            rows.append(np.concatenate([_label(body.shape[1], f"{caption}: {kind}", 20), body], 0))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 6), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    return np.concatenate(rows, 0)


# ------------------------------------------------------------------------------ the run

def evaluate_completion(
    data_dir: str | Path,
    model_dir: str | Path,
    train_data_dir: str | Path | None = None,
    max_samples: int | None = None,
    progress: bool = True,
    sheet_path: str | Path | None = None,
    sheet_samples: int = 4,
) -> dict:
    """Evaluate the model in ``model_dir`` and the baselines on the dataset in ``data_dir``.

    Args:
        data_dir: a built held-out dataset (``manifest.jsonl`` with ground truth).
        model_dir: a folder with the three ``<stage>.safetensors``.
        train_data_dir: a built training dataset to fit the mean-displacement baseline on;
            None skips that baseline (noted in the result).
        max_samples: evaluate this many samples, spread over the dataset (None: all).
        progress: show a progress bar.
        sheet_path: write a contact sheet PNG of ``sheet_samples`` samples there.

    Returns:
        JSON-ready dict: "texture" {method: {region: {l1, psnr, ssim}}}, "segmentation"
        {method: {region: {miou, iou: {label: IoU}}}}, "displacement" {"gt_segmentation" |
        "end_to_end": {method: {region: {rmse_mm}}}}, each a mean over samples (None where no
        sample had that region or label); "timing" (model seconds per subject, all three
        stages, and the baselines'); what was evaluated; "notes".

    Raises:
        InputError: a missing or bad dataset or model, or maps of another UV resolution than
            the model's.
    """
    from tqdm import tqdm

    if max_samples is not None and max_samples < 1:
        raise InputError(f"--max-samples must be >= 1, got {max_samples}")
    ds = open_dataset(data_dir)
    completer = Completer.load(model_dir)
    ctx = completer.ctx
    first = ds[0]
    r = first["partial_texture"].shape[-1]
    if r != completer.uv_res:
        raise InputError(f"{data_dir}: the dataset's maps are {r}² UV but the models in {model_dir} work at {completer.uv_res}²")
    notes = []
    mean_disp, train_subjects = None, []
    if train_data_dir is None:
        notes.append("mean-displacement baseline skipped: no training dataset (--train-data DIR)")
        log.warning(notes[-1])
    else:
        mean_disp, train_subjects = fit_mean_displacement(train_data_dir, ctx, progress)
        both = {s["subject"] for s in ds.samples} & set(train_subjects)
        if both:
            notes.append(f"{len(both)} subject name(s) are in both the training and the test dataset")
            log.warning(notes[-1])

    index = sample_indices(len(ds), max_samples)
    picks = np.rint(np.linspace(0, len(index) - 1, min(sheet_samples, len(index)))).astype(int)
    sheet_at = {index[k] for k in picks} if sheet_path else set()
    # Untimed warm-up: the first forward pass allocates and picks kernels.
    completer.complete_batch(first["partial_texture"][None], first["visibility"][None], first["partial_segmentation"][None])

    scores, model_secs, base_secs, sheet = [], [], {}, []
    for i in tqdm(index, desc="evaluating completion", disable=not progress):
        item = first if i == 0 else ds[i]
        maps, secs = complete_all(item, completer, ctx, mean_disp)
        scores.append(score_sample(maps, item, ctx))
        model_secs.append(secs.pop("model"))
        for k, v in secs.items():
            base_secs.setdefault(k, []).append(v)
        if i in sheet_at:
            s = ds.samples[i]
            sheet.append((f"{s['subject']} view {s['view']}", item, maps))

    result = {
        "dataset": str(data_dir),
        "model": str(model_dir),
        "train_data": None if train_data_dir is None else str(train_data_dir),
        "train_subjects": len(train_subjects),
        "uv_res": completer.uv_res,
        "model_training": {k: {f: m.meta.get(f) for f in ("steps", "wall_time_s", "samples")} for k, m in completer.models.items()},
        "samples": len(index),
        "subjects": len({ds.samples[i]["subject"] for i in index}),
        "regions": {"visible": "layout texels the view saw", "invisible": "layout texels it did not", "all": "the whole layout"},
        "methods": {"texture": list(TEXTURE_METHODS), "segmentation": list(SEGMENTATION_METHODS),
                    "displacement": [m for m in DISPLACEMENT_METHODS if m != "mean" or mean_disp is not None]},
    }
    result.update(mean_tree(scores))
    result["timing"] = {
        "model_seconds_per_subject": statistics.median(model_secs),
        "model_seconds_per_subject_mean": statistics.fmean(model_secs),
        "model_seconds_per_subject_max": max(model_secs),
        "model_stages": "texture + segmentation + displacement, one subject per call",
        "baseline_seconds_per_subject": {k: statistics.fmean(v) for k, v in base_secs.items()},
        "torch_threads": torch.get_num_threads(),
        "device": "cpu",
    }
    result["notes"] = notes
    if sheet_path is not None and sheet:
        Path(sheet_path).parent.mkdir(parents=True, exist_ok=True)
        write_png(sheet_path, contact_sheet(sheet, ctx))
        result["contact_sheet"] = str(sheet_path)
    return result


# ------------------------------------------------------------------------------ reading it

def _f(x, spec: str) -> str:
    width = int(spec.split(".")[0] or 0)
    return f"{'-':>{width}s}" if x is None else format(x, spec)


def format_table(result: dict) -> str:
    """The result as a readable plain-text table."""
    lines = [
        f"completion on {result['samples']} samples ({result['subjects']} subjects, {result['uv_res']}² UV) of {result['dataset']}; model {result['model']}",
        "",
        f"{'texture':16s} {'region':10s} {'L1':>8s} {'PSNR dB':>8s} {'SSIM':>8s}",
    ]
    for m, per in result["texture"].items():
        for reg in REGIONS:
            v = per[reg]
            lines.append(f"{m:16s} {reg:10s} {_f(v['l1'], '8.4f')} {_f(v['psnr'], '8.2f')} {_f(v['ssim'], '8.4f')}")
    labels = list(next(iter(result["segmentation"].values()))["all"]["iou"])
    lines += ["", f"{'segmentation':16s} {'region':10s} {'mIoU':>8s} " + " ".join(f"{n[:7]:>7s}" for n in labels)]
    for m, per in result["segmentation"].items():
        for reg in REGIONS:
            v = per[reg]
            lines.append(f"{m:16s} {reg:10s} {_f(v['miou'], '8.4f')} " + " ".join(_f(v["iou"][n], "7.3f") for n in labels))
    lines += ["", f"{'displacement':16s} {'fed':16s} " + " ".join(f"{r + ' mm':>14s}" for r in REGIONS)]
    for feed, per_m in result["displacement"].items():
        for m, per in per_m.items():
            lines.append(f"{m:16s} {feed:16s} " + " ".join(_f(per[r]["rmse_mm"], "14.2f") for r in REGIONS))
    t = result["timing"]
    lines += ["", (f"model inference: {t['model_seconds_per_subject']:.3f} s per subject (median; mean {t['model_seconds_per_subject_mean']:.3f} s), "
                   f"{t['model_stages']}, {t['torch_threads']} torch thread(s) on {t['device']}")]
    lines += [f"note: {n}" for n in result.get("notes", [])]
    return "\n".join(lines)
