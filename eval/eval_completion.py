"""Completion benchmark: the trained networks against the baselines on the held-out dataset.
Appends a dated section to BENCHMARKS.md and keeps eval_completion.json / .png in --out.

    .venv/bin/python eval/eval_completion.py [--data DIR] [--model RUN] [--train-data DIR]
                                             [--max-samples N] [--benchmarks PATH] [--out DIR]

Targets (the completion issue): in the texels the input did not see, the texture network's L1
and SSIM beat every baseline; segmentation mIoU >= 0.85 (checked on the whole layout and on the
unseen texels); the three stages infer in < 0.5 s per subject.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "eval"))
from bench_render import append_section, machine, section_text  # eval/ scripts share them

# Where this project's machines keep the held-out and training sets and the CPU training run;
# the environment variables (or the options) point elsewhere.
DATA = os.environ.get("DIFFAV_EVAL_DATA", "/work/data/ds_test")
TRAIN_DATA = os.environ.get("DIFFAV_EVAL_TRAIN_DATA", "/work/data/ds_train")
MODEL = os.environ.get("DIFFAV_EVAL_MODEL", "/work/data/run_cpu")

MIOU_TARGET = 0.85
SECONDS_TARGET = 0.5


def _v(x, spec=".4f") -> str:
    return "-" if x is None else format(x, spec)


def benchmark_rows(r: dict) -> list[tuple[str, str, str, str, str]]:
    """(benchmark, configuration, result, target, met) rows of an :func:`evaluate_completion`
    result: benchmark is "<map> <metric>, <region>", configuration the method."""
    rows = []
    tex = r["texture"]
    baselines = [m for m in tex if m != "model"]
    for metric, better, unit in (("l1", min, ""), ("ssim", max, ""), ("psnr", max, " dB")):
        for region in ("invisible", "visible"):
            target = ok = ""
            scored = {m: tex[m][region][metric] for m in baselines if tex[m][region][metric] is not None}
            if region == "invisible" and metric in ("l1", "ssim") and scored and tex["model"][region][metric] is not None:
                best = better(scored, key=scored.get)
                sign = "<" if better is min else ">"
                target = f"{sign} every baseline (best {scored[best]:.4f}, {best})"
                model = tex["model"][region][metric]
                ok = "yes" if (model < scored[best] if better is min else model > scored[best]) else "no"
            for m in tex:
                rows.append((f"texture {metric.upper() if metric != 'ssim' else 'SSIM'}, {region}", m,
                             _v(tex[m][region][metric], ".2f" if metric == "psnr" else ".4f") + unit,
                             target if m == "model" else "", ok if m == "model" else ""))
    seg = r["segmentation"]
    for region in ("all", "invisible", "visible"):
        for m in seg:
            v = seg[m][region]["miou"]
            has_target = m == "model" and region in ("all", "invisible")
            rows.append((f"segmentation mIoU, {region}", m, _v(v), f">= {MIOU_TARGET}" if has_target else "",
                         ("yes" if v is not None and v >= MIOU_TARGET else "no") if has_target else ""))
    iou = seg["model"]["all"]["iou"]
    rows.append(("segmentation IoU per label, all", "model", ", ".join(f"{k} {_v(v, '.3f')}" for k, v in iou.items()), "", ""))
    for feed, per in r["displacement"].items():
        for region in ("invisible", "all"):
            for m in per:
                rows.append((f"displacement RMSE, {region}, fed {feed.replace('_', ' ')}", m, _v(per[m][region]["rmse_mm"], ".2f") + " mm", "", ""))
    t = r["timing"]
    s = t["model_seconds_per_subject"]
    rows.append(("inference, three stages", f"model, {r['uv_res']}² UV, one subject per call, {t['torch_threads']} torch thread(s), {t['device']}",
                 f"{s:.3f} s per subject (median; max {t['model_seconds_per_subject_max']:.3f} s)", f"< {SECONDS_TARGET} s",
                 "yes" if s < SECONDS_TARGET else "no"))
    return rows


def section(r: dict, argv_note: str) -> str:
    train = r["model_training"]
    steps = ", ".join(f"{k} {v.get('steps') if v.get('steps') is not None else '?'} steps" for k, v in train.items())
    notes = [
        f"Machine: {machine()}; torch {r['timing']['torch_threads']} thread(s) on {r['timing']['device']}.",
        f"Data: {r['samples']} samples ({r['subjects']} subjects) of {r['dataset']}, {r['uv_res']}² UV; model {r['model']} ({steps}); "
        + (f"mean displacement fitted on {r['train_subjects']} subjects of {r['train_data']}." if r["train_data"] else "no mean-displacement baseline.")
        + "".join(f" Note: {n}." for n in r["notes"]),
    ]
    return section_text(f"eval_completion.py{argv_note}", notes, benchmark_rows(r))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=DATA, help="held-out dataset (default %(default)s)")
    ap.add_argument("--model", default=MODEL, help="folder with the three <stage>.safetensors (default %(default)s)")
    ap.add_argument("--train-data", default=TRAIN_DATA, help="training dataset for the mean-displacement baseline; 'none' skips it (default %(default)s)")
    ap.add_argument("--max-samples", type=int, default=None, help="evaluate this many samples, spread over the dataset (default: all)")
    ap.add_argument("--benchmarks", default=str(ROOT / "BENCHMARKS.md"), help="the Markdown file to append to (default %(default)s)")
    ap.add_argument("--out", default=str(ROOT / "out" / "eval_completion"), help="folder for eval_completion.json and .png (default %(default)s)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    args = ap.parse_args(argv)

    import torch

    from diffav.cli.common import one_line, setup_logging
    from diffav.cli.eval_cmd import EvalCompletionConfig, run_eval_completion
    from diffav.errors import DiffavError

    setup_logging()
    if args.threads:
        torch.set_num_threads(args.threads)
    train = None if args.train_data.lower() == "none" else args.train_data
    if train is not None and not Path(train).is_dir():
        print(f"eval_completion: no training dataset at {train}; the mean-displacement baseline is skipped", file=sys.stderr)
        train = None
    cfg = EvalCompletionConfig(data=args.data, model=args.model, train_data=train, out=args.out, max_samples=args.max_samples)
    try:
        result = run_eval_completion(cfg)
    except DiffavError as exc:
        print(f"eval_completion: error: {one_line(exc)}", file=sys.stderr)
        return 2
    note = f" --max-samples {args.max_samples}" if args.max_samples else ""
    sec = section(result, note)
    print(sec)
    append_section(args.benchmarks, sec)
    print(f"and {result['json']}, {result.get('contact_sheet', 'no contact sheet')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
