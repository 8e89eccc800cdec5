"""End-to-end demo benchmark: ``diffav demo`` in a fresh process (Python start, imports, model
loading, the synthetic photo, completion, export, turntable, re-render checks), timed from
outside. Appends a dated section to BENCHMARKS.md.

    .venv/bin/python eval/bench_demo.py [--models DIR] [--seed 0] [--benchmarks BENCHMARKS.md]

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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", default=None, help="model folder (default: the shipped models)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--benchmarks", default=str(ROOT / "BENCHMARKS.md"))
    a = ap.parse_args(argv)
    import os

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "demo"
        cmd = [str(Path(sys.executable).parent / "diffav"), "demo", "--out", str(out), "--seed", str(a.seed)]
        if a.models:
            cmd += ["--models", a.models]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            print(r.stderr[-2000:], file=sys.stderr)
            return 1
        rep = json.loads((out / "report.json").read_text())
        inf1 = time_inference(a.models, out, 1)
        infn = time_inference(a.models, out, os.cpu_count() or 1)
    t = rep["timings_s"]
    m = rep["metrics"]
    steps = ", ".join(f"{k} {v['meta'].get('steps', '?')} steps" for k, v in rep["models"].items())
    rows = [
        ("demo end to end", f"fresh process, `diffav demo --seed {a.seed}` defaults ({rep['settings']['res']}² photo, {rep['settings']['views']}-frame turntable, {rep['settings']['spp']} spp), models {a.models or 'shipped'} ({steps})",
         f"{wall:.1f} s wall ({t['total']:.1f} s inside, loading {t['load']:.1f} s)", f"< {DEMO_TARGET_S:.0f} s", "yes" if wall < DEMO_TARGET_S else "no"),
        ("demo stages", "inside the process", ", ".join(f"{k} {v:.2f} s" for k, v in t.items() if k not in ("total",)), "", ""),
        ("completion inference", f"texture + segmentation + displacement, one subject, {rep['input']['uv_res']}² UV, 1 torch thread, median of 10",
         f"{inf1:.3f} s", f"< {INFER_TARGET_S} s", "yes" if inf1 < INFER_TARGET_S else "no"),
        ("completion inference", f"same, {os.cpu_count()} torch threads", f"{infn:.3f} s", f"< {INFER_TARGET_S} s", "yes" if infn < INFER_TARGET_S else "no"),
        ("re-render vs input photo", "avatar rendered with the input camera and light, inside the person mask",
         f"PSNR {m['rerender']['psnr']:.2f} dB, SSIM {m['rerender']['ssim']:.3f}", "", ""),
    ]
    for v in m["novel_views"]:
        rows.append(("novel view vs ground truth", f"camera {v['camera']}", f"PSNR {v['psnr']:.2f} dB, SSIM {v['ssim']:.3f}", "", ""))
    uv = m["uv"]
    rows.append(("demo UV maps vs ground truth", "this subject", f"texture PSNR {uv['texture_psnr']:.2f} dB, segmentation accuracy {uv['segmentation_accuracy']:.3f}, displacement MAE {uv['displacement_mae_mm']:.2f} mm", "", ""))
    text = section_text("bench_demo.py", [f"Machine: {machine()}; Mitsuba llvm_ad_rgb."], rows)
    print(text)
    append_section(a.benchmarks, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
