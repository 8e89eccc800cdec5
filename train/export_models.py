"""Copy a training run's three generators into the shipped model folder and write its model card.

    python train/export_models.py --run RUN [--eval OUT/eval_completion.json] [--dest diffav/assets/models]

The card is written from the run's ``<stage>.train.json`` summaries, the dataset's build.json and,
when given, the held-out evaluation: nothing in it is typed by hand.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
STAGES = ("texture", "segmentation", "displacement")


def _fmt(x, nd=3):
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def card(run: Path, summaries: dict, eval_json: dict | None) -> str:
    lines = ["# diffav completion models (shipped)", "",
             ("Three generators (texture, segmentation, displacement) in the UV space of the default body (Anny), "
             "trained separately as in Lazova et al. (3DV 2019): residual-block encoder-decoder generators with a "
             "conditional patch critic, WGAN-GP plus the stage's reconstruction terms. Inputs carry DensePose-like "
             "misalignment (the dataset's --corrupt). Weights are stored in half precision (safetensors)."), ""]
    data = {s["config"]["stage"]: s for s in summaries.values()}
    any_s = next(iter(data.values()))
    build = None
    ds_dir = Path(any_s.get("data") or "")
    for s in data.values():
        p = Path(s.get("data") or "") / "build.json"
        if p.is_file():
            build = json.loads(p.read_text())
    lines += ["## Data", ""]
    lines.append(f"- {any_s['samples']} training samples (texture/segmentation: one per view; displacement: one per subject), "
                 f"UV {any_s['uv_res']}², from generated subjects (`diffav synth scans`) built with `diffav dataset build`.")
    if build:
        lines.append(f"- Build settings: {json.dumps(build.get('config', {}), sort_keys=True)}")
    lines.append(f"- Run folder at training time: `{run}`{' (data ' + str(ds_dir) + ')' if str(ds_dir) else ''}.")
    lines += ["", "## Training", "", "| stage | steps | wall time | batch | generator | losses at the end | perceptual |", "|---|---|---|---|---|---|---|"]
    for st in STAGES:
        s = data.get(st)
        if s is None:
            continue
        c = s["config"]
        gen = f"width {c['width']}, {c['n_down']} down, {c['n_res']} res blocks"
        losses = ", ".join(f"{k} {v:.3g}" for k, v in s["losses"].items())
        stop = " (stopped by the time budget)" if s.get("stopped_by_time") else ""
        lines.append(f"| {st} | {s['steps']}{stop} | {s['wall_time_s'] / 60:.1f} min | {c['batch_size']} | {gen} | {losses} | {s.get('perceptual')} |")
    lines += ["", "Loss weights (lambda): " + "; ".join(f"{st}: {json.dumps(data[st]['config']['weights'])}" for st in STAGES if st in data), ""]
    if eval_json:
        lines += ["## Held-out evaluation (`diffav eval completion`)", "",
                  (f"{eval_json['samples']} samples of {eval_json['subjects']} held-out subjects (`{eval_json['dataset']}`), "
                  f"{eval_json['uv_res']}² UV. Visible / invisible: texels of the layout the input view did / did not see."), "",
                  "| map | method | visible | invisible | all |", "|---|---|---|---|---|"]
        for m, r in eval_json["texture"].items():
            cell = [f"L1 {r[g]['l1']:.4f}, PSNR {r[g]['psnr']:.2f} dB, SSIM {r[g]['ssim']:.3f}" for g in ("visible", "invisible", "all")]
            lines.append(f"| texture | {m} | {' | '.join(cell)} |")
        for m, r in eval_json["segmentation"].items():
            cell = [f"mIoU {r[g]['miou']:.3f}" for g in ("visible", "invisible", "all")]
            lines.append(f"| segmentation | {m} | {' | '.join(cell)} |")
        for fed, rows in eval_json["displacement"].items():
            for m, r in rows.items():
                cell = [f"RMSE {r[g]['rmse_mm']:.2f} mm" for g in ("visible", "invisible", "all")]
                lines.append(f"| displacement ({fed.replace('_', ' ')}) | {m} | {' | '.join(cell)} |")
        t = eval_json["timing"]
        lines += ["", (f"Inference, all three stages: {t['model_seconds_per_subject']:.3f} s per subject (median, "
                  f"{t['torch_threads']} torch thread, {t['device']})."),
                  ("Baselines copy the lit input texels; the ground truth is albedo, so the networks also learn to remove "
                  "the studio lighting, which the baselines cannot."), ""]
    lines += ["", "## Limits", "",
              "- Trained on generated people only (procedural garments on Anny); real photos are out of distribution.",
              "- Small networks and a CPU budget: textures are smooth; fine prints are not hallucinated.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--run", required=True)
    p.add_argument("--eval", default=None)
    p.add_argument("--dest", default=str(REPO / "diffav" / "assets" / "models"))
    p.add_argument("--note", action="append", default=[], help="a line for the card's Limits (what the numbers do not show)")
    a = p.parse_args(argv)
    run, dest = Path(a.run), Path(a.dest)
    summaries = {}
    for st in STAGES:
        f, m = run / f"{st}.train.json", run / f"{st}.safetensors"
        if not (f.is_file() and m.is_file()):
            print(f"error: {run} lacks {f.name} or {m.name}", file=sys.stderr)
            return 2
        summaries[st] = json.loads(f.read_text())
    dest.mkdir(parents=True, exist_ok=True)
    for st in STAGES:
        shutil.copy2(run / f"{st}.safetensors", dest / f".{st}.tmp")
        (dest / f".{st}.tmp").replace(dest / f"{st}.safetensors")
    ev = json.loads(Path(a.eval).read_text()) if a.eval else None
    text = card(run, summaries, ev) + "".join(f"- {n}\n" for n in a.note)
    (dest / "MODEL_CARD.md").write_text(text)
    print(f"exported {', '.join(STAGES)} to {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
