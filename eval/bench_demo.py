"""End-to-end demo benchmark: ``diffav demo`` in a fresh process (Python start, imports, model
loading, the synthetic photo, the whole photo -> avatar job on it as a user's photo, the
comparison with the ground truth), timed from outside. Appends a dated section to BENCHMARKS.md.

    .venv/bin/python eval/bench_demo.py [--models DIR] [--seed 29] [--oracle] [--benchmarks BENCHMARKS.md]

``--oracle`` also runs ``diffav demo --oracle`` (the ground truth's mask, keypoints, labels and
focal length given to the same job) on the same subject, for the gap between the two.

Also times the three completion stages alone on the demo's own partial maps (median of 10 calls
after a warm-up, with 1 and with all torch threads), the "inference < 0.5 s per subject" target.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "eval"))
from bench_render import append_section, machine, section_text

DEMO_TARGET_S = 120.0
INFER_TARGET_S = 0.5


def time_inference(models: str | None, out: Path, threads: int) -> float:
    import numpy as np
    import torch

    from diffav.completion.model import Completer
    from diffav.io.images import read_image

    torch.set_num_threads(threads)
    c = Completer.load(models)
    r = c.uv_res
    tex = read_image(out / "partial_texture.png")[..., :3] if (out / "partial_texture.png").is_file() else np.random.rand(r, r, 3)
    if tex.shape[0] != r:
        tex = np.random.default_rng(0).random((r, r, 3))
    x = torch.from_numpy(np.ascontiguousarray(tex, np.float32)).permute(2, 0, 1)
    vis = (x.mean(0) > 0).float()
    seg = torch.from_numpy(c.ctx.parts.clip(0, c.ctx.num_labels - 1)).long() * (vis > 0)
    c.complete(x, vis, seg)
    times = []
    for _ in range(10):
        t0 = time.perf_counter()
        c.complete(x, vis, seg)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run_demo_process(out: Path, seed: int, models: str | None, oracle: bool) -> tuple[dict, float] | None:
    """``diffav demo`` in a fresh process: its report and the wall time, or None if it failed."""
    cmd = [str(Path(sys.executable).parent / "diffav"), "demo", "--out", str(out), "--seed", str(seed)]
    if models:
        cmd += ["--models", models]
    if oracle:
        cmd += ["--oracle"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        print(r.stderr[-2000:], file=sys.stderr)
        return None
    return json.loads((out / "report.json").read_text()), wall


def result_rows(rep: dict, wall: float, models: str | None, seed: int) -> list[tuple]:
    t = rep["timings_s"]
    m = rep["metrics"]
    mode = rep["mode"]
    steps = ", ".join(f"{k} {v['meta'].get('steps', '?')} steps" for k, v in models_meta(models).items())
    src = rep["inputs"]
    flag = " --oracle" if mode == "oracle" else ""
    rows = [
        (f"demo end to end ({mode})", (f"fresh process, `diffav demo --seed {seed}{flag}` defaults ({rep['settings']['res']}² photo, "
                                       f"{rep['settings']['views']}-frame turntable, {rep['settings']['spp']} spp photo), models {models or 'shipped'} ({steps})"),
         f"{wall:.1f} s wall ({t['total']:.1f} s inside, loading {t['load']:.1f} s)", f"< {DEMO_TARGET_S:.0f} s",
         "yes" if wall < DEMO_TARGET_S else "no"),
        (f"demo stages ({mode})", "inside the process", ", ".join(f"{k} {v:.2f} s" for k, v in t.items() if k != "total"), "", ""),
        (f"photo job stages ({mode})", "inside the demo's avatar stage",
         ", ".join(f"{k} {v:.2f} s" for k, v in rep["avatar_job"]["timings_s"].items() if k != "total"), "", ""),
        (f"demo inputs ({mode})", "where the photo job's evidence came from",
         f"mask {src['mask']}, keypoints {src['keypoints']}, labels {src['labels']}, focal {src['focal']}", "", ""),
    ]
    pv, tr = m["photo_view"], m["truth"]
    rows.append((f"photo's own view ({mode})", "fitted body and avatar vs the photo, its fitted camera: what the fit (and --refine) optimise",
                 (f"silhouette IoU {pv['fit_silhouette_iou']:.3f}, keypoint error {pv['fit_keypoint_error_px']:.1f} px, "
                  f"re-render PSNR {pv['rerender']['psnr']:.2f} dB, SSIM {pv['rerender']['ssim']:.3f}"), "", ""))
    for v in tr["novel_views"]:
        rows.append((f"novel view vs ground truth ({mode})", f"camera {v['camera']}, each camera turned about its own body's hips",
                     f"PSNR {v['psnr']:.2f} dB, SSIM {v['ssim']:.3f}, silhouette IoU {v['silhouette_iou']:.3f}", "", ""))
    al = tr["alignment"]
    rows.append((f"fitted depth vs truth ({mode})", "hip centre depth from the camera, fitted / true",
                 f"{al['depth_ratio']:.3f} (focal used {al['focal_px']['used']:.0f} px, true {al['focal_px']['true']:.0f} px)", "", ""))
    uv = tr["uv"]
    rows.append((f"demo UV maps vs ground truth ({mode})", "this subject",
                 (f"texture PSNR {uv['texture_psnr']:.2f} dB (avatar's own {uv['avatar_texture_psnr']:.2f} dB), segmentation accuracy "
                  f"{uv['segmentation_accuracy']:.3f}, displacement MAE {uv['displacement_mae_mm']:.2f} mm"), "", ""))
    return rows


def models_meta(models: str | None) -> dict:
    from diffav.completion.model import Completer

    return {name: {"meta": m.meta} for name, m in Completer.load(models).models.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", default=None, help="model folder (default: the shipped models)")
    ap.add_argument("--seed", type=int, default=29, help="the demo's default: held out from training and tuning")
    ap.add_argument("--oracle", action="store_true", help="also run the demo with --oracle")
    ap.add_argument("--benchmarks", default=str(ROOT / "BENCHMARKS.md"))
    a = ap.parse_args(argv)
    import os

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for oracle in (False, True) if a.oracle else (False,):
            out = Path(tmp) / ("oracle" if oracle else "demo")
            done = run_demo_process(out, a.seed, a.models, oracle)
            if done is None:
                return 1
            rows += result_rows(*done, a.models, a.seed)
            if not oracle:
                inf1 = time_inference(a.models, out, 1)
                infn = time_inference(a.models, out, os.cpu_count() or 1)
                uv_res = done[0]["avatar_job"]["metrics"]["partial"]["uv_res"]
                rows += [
                    ("completion inference", f"texture + segmentation + displacement, one subject, {uv_res}² UV, 1 torch thread, median of 10",
                     f"{inf1:.3f} s", f"< {INFER_TARGET_S} s", "yes" if inf1 < INFER_TARGET_S else "no"),
                    ("completion inference", f"same, {os.cpu_count()} torch threads", f"{infn:.3f} s", f"< {INFER_TARGET_S} s",
                     "yes" if infn < INFER_TARGET_S else "no"),
                ]
    text = section_text("bench_demo.py", [f"Machine: {machine()}; Mitsuba llvm_ad_rgb."], rows)
    print(text)
    append_section(a.benchmarks, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
