"""Dataset-build and Mitsuba-vs-Blender benchmarks for diffav. Appends a dated section to BENCHMARKS.md.

    .venv/bin/python eval/bench_dataset.py [--quick] [--no-blender]

1. Dataset build throughput (``diffav dataset build``, 256² views, 256² UV maps, 64 spp) on
   synthetic subjects from ``diffav synth scans``, with 1 and 2 local workers, and the scaling
   ratio. Each worker's Mitsuba render already uses every core, so on a 2-core machine
   near-linear scaling is not expected.
2. One frontal view of one synthetic subject (the dataset's own frontal camera) path traced by
   Mitsuba (diffav's RenderScene) and by Blender's Cycles on the CPU (eval/blender_render.py, run
   headless), same mesh, texture, camera, resolution, spp, 4 bounces, box filter, and the same
   simple lighting (a constant 0.8 environment that is also the background, no other lights).
   Noise is the RMSE against each renderer's own 1024-spp reference (another seed), over the
   whole image. Render times are after a warm-up (Mitsuba: JIT compile; Blender: 1-spp render,
   persistent data), medians over repeats; Blender's are measured inside Blender around
   bpy.ops.render.render. Cold wall times (process start, import, scene load, one 64-spp render)
   are given for both. Equal-noise throughput: seconds each renderer needs to reach Mitsuba's
   64-spp noise, noise interpolated in log-log between the measured spp (slope -1/2, noise ~
   1/sqrt(spp), outside them) and time fitted linearly in spp.

Blender comes from Debian (``apt-get install -y --no-install-recommends blender``); when the
``blender`` executable is missing or fails, that part is skipped with a row that says so.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BLENDER_SCRIPT = ROOT / "eval" / "blender_render.py"
NOISE_SPP = (16, 64, 256)
REF_SPP = 1024
BOUNCES = 4  # Cycles max_bounces; Mitsuba's max_depth counts path vertices: bounces + 2


from bench_render import append_section, machine, section_text, timed  # noqa: E402  (eval/ scripts share these)


def rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)))


def spp_for_noise(spps, noises, target) -> float:
    """spp at which the noise reaches ``target``: log-log piecewise-linear interpolation between
    the measured points; outside them, noise ~ 1/sqrt(spp) from the nearest point."""
    ls, ln = np.log(np.asarray(spps, float)), np.log(np.asarray(noises, float))
    lt = math.log(target)
    for i in range(len(ls) - 1):
        lo, hi = sorted((ln[i], ln[i + 1]))
        if lo <= lt <= hi and ln[i] != ln[i + 1]:
            return float(math.exp(ls[i] + (lt - ln[i]) * (ls[i + 1] - ls[i]) / (ln[i + 1] - ln[i])))
    k = 0 if lt > ln[0] else len(ls) - 1  # noisier than the fewest spp, or cleaner than the most
    return float(spps[k] * (noises[k] / target) ** 2)


def time_at(spps, times, spp) -> float:
    """Render time at ``spp`` from a least-squares line t = a + b * spp (clamped at >= 0)."""
    b, a = np.polyfit(np.asarray(spps, float), np.asarray(times, float), 1)
    return float(max(a + b * spp, 0.0))


# --------------------------------------------------------------------------------------------
# 1. Dataset build throughput


def bench_dataset(work: Path, quick: bool, row):
    from diffav.cli.dataset_cmd import DatasetBuildConfig, run_dataset_build
    from diffav.cli.synth_cmd import SynthScansConfig, run_synth_scans

    n = 2 if quick else 4
    views = {"frontal": 2, "orbit": 2, "seg_views": 2} if quick else {}
    scans = work / "scans"
    s = run_synth_scans(SynthScansConfig(n=n, seed=0, out=str(scans), uv_res=256, texture_res=512, preview=False, progress=False))
    if s["failed"]:
        raise RuntimeError(f"synth scans failed: {s['failed']} {s.get('errors')}")
    d = DatasetBuildConfig(scans=str(scans), out="", **views)
    vdesc = f"{d.frontal} frontal + {d.orbit} orbit + {d.seg_views} seg views"
    rates = {}
    last = None
    for workers in (1, 2):
        out = work / f"dataset_w{workers}"
        cfg = DatasetBuildConfig(scans=str(scans), out=str(out), res=256, uv_res=256, spp=64, workers=workers,
                                 resume=False, progress=False, contact_sheets=True, **views)
        summ = run_dataset_build(cfg)
        if summ["subjects"]["failed"]:
            raise RuntimeError(f"dataset build with {workers} workers: {summ['failures']}")
        rates[workers] = summ["samples_per_minute"]
        last = out
        row("dataset build throughput", f"{n} synth subjects, 256² views, uv 256², 64 spp, {vdesc}, {workers} worker{'s' if workers > 1 else ''}",
            f"{summ['samples_per_minute']:.1f} samples/min ({summ['samples_built']} samples in {summ['seconds']:.1f} s)")
    ratio = rates[2] / rates[1]
    row("dataset build scaling", "2 workers / 1 worker throughput (each Mitsuba render already uses all cores)", f"{ratio:.2f}x")
    return scans, last


# --------------------------------------------------------------------------------------------
# 2. Mitsuba vs Blender Cycles, one frontal view


def frontal_camera(dataset: Path):
    from diffav.render.camera import Camera

    cams = sorted(dataset.glob("subjects/*/frontal/000/camera.json"))
    if not cams:
        raise RuntimeError(f"{dataset}: no frontal camera.json")
    return cams[0], Camera.load(cams[0]), cams[0].parents[2].name


def mitsuba_side(obj: Path, cam, reps: int):
    from diffav.io.mesh import load_meshes
    from diffav.render.passes import render_rgb
    from diffav.render.scene import RenderScene, RenderSettings, ScenePreset

    meshes = load_meshes(obj)
    preset = ScenePreset(name="flat", lights=[], ambient=0.8, background=(0.8, 0.8, 0.8))
    rs = RenderScene(meshes, cam, preset, RenderSettings(spp=64, max_depth=BOUNCES + 2, sampler="auto", rfilter="box"))
    ref = render_rgb(rs, spp=REF_SPP, seed=12345).rgb
    res = {}
    for spp in NOISE_SPP:
        t = timed(lambda spp=spp: render_rgb(rs, spp=spp, seed=1), reps)
        res[spp] = (t, rmse(render_rgb(rs, spp=spp, seed=1).rgb, ref))
    return res, rs.settings.sampler


MITSUBA_COLD = """
import sys, time
t0 = time.perf_counter()
import diffav
diffav.set_backend()
from diffav.io.mesh import load_meshes
from diffav.render.camera import Camera
from diffav.render.passes import render_rgb
from diffav.render.scene import RenderScene, RenderSettings, ScenePreset
rs = RenderScene(load_meshes(sys.argv[1]), Camera.load(sys.argv[2]),
                 ScenePreset(name="flat", lights=[], ambient=0.8, background=(0.8, 0.8, 0.8)),
                 RenderSettings(spp=64, max_depth=int(sys.argv[3]), rfilter="box"))
render_rgb(rs, spp=64, seed=1)
print("COLD", time.perf_counter() - t0)
"""


def mitsuba_cold(obj: Path, cam_json: Path) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", MITSUBA_COLD, str(obj), str(cam_json), str(BOUNCES + 2)], check=True, capture_output=True, text=True, timeout=300)
    return time.perf_counter() - t0


def run_blender(blender: str, obj: Path, cam_json: Path, out: Path, spps, ref=0, warmup=True, timeout=900):
    cmd = [blender, "-b", "-noaudio", "--python", str(BLENDER_SCRIPT), "--", "--obj", str(obj), "--camera", str(cam_json),
           "--out", str(out), "--bounces", str(BOUNCES), "--spp", *map(str, spps)]
    if ref:
        cmd += ["--ref", str(ref)]
    if warmup:
        cmd += ["--warmup"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=timeout, cwd=str(out))
    wall = time.perf_counter() - t0
    results = [json.loads(line.split(" ", 1)[1]) for line in p.stdout.splitlines() if line.startswith("BLENDER_RESULT ")]
    if p.returncode != 0 or not results or "BLENDER_ERROR" in p.stdout:
        tail = "\n".join((p.stdout + p.stderr).splitlines()[-15:])
        raise RuntimeError(f"blender failed (rc {p.returncode}):\n{tail}")
    return results, wall


def load_raw(r) -> np.ndarray:
    a = np.fromfile(r["raw"], np.float32).reshape(r["height"], r["width"], r["channels"])
    return a[::-1, :, :3]  # Blender stores the bottom row first


def blender_version(blender: str) -> str:
    try:
        out = subprocess.run([blender, "-b", "--version"], check=False, capture_output=True, text=True, timeout=60).stdout
        return next((line.strip() for line in out.splitlines() if line.startswith("Blender")), "Blender ?")
    except (OSError, subprocess.SubprocessError):
        return "Blender ?"


def bench_renderers(dataset: Path, work: Path, quick: bool, use_blender: bool, row, notes):
    cam_json, cam, subject = frontal_camera(dataset)
    obj = work / "scans" / subject / "scan.obj"
    reps = 1 if quick else 3
    where = f"{subject} frontal_000, {cam.width}x{cam.height}, ambient 0.8 + bg 0.8, {BOUNCES} bounces, box filter"

    m, sampler = mitsuba_side(obj, cam, reps)
    for spp in NOISE_SPP:
        t, e = m[spp]
        row("frontal view: Mitsuba (diffav)", f"{spp} spp {sampler}, {where}", f"{e:.5f} RMSE, {t:.3f} s")
    cold = mitsuba_cold(obj, cam_json)
    row("frontal view cold wall: Mitsuba", "python start + import + mesh load + JIT + one 64-spp render", f"{cold:.2f} s wall (render alone {m[64][0]:.3f} s)")
    target = m[64][1]
    spp_m = spp_for_noise(NOISE_SPP, [m[s][1] for s in NOISE_SPP], target)
    t_m = m[64][0]

    blender = shutil.which("blender")
    if not use_blender:
        row("frontal view: Blender Cycles CPU", "skipped (--no-blender)", "n/a")
        return
    if blender is None:
        row("frontal view: Blender Cycles CPU", "skipped: no blender executable (apt-get install -y --no-install-recommends blender)", "n/a")
        return
    notes.append(blender_version(blender))
    bdir = work / "blender"
    bdir.mkdir(exist_ok=True)
    try:
        spps = [s for s in NOISE_SPP for _ in range(reps)]
        results, _ = run_blender(blender, obj, cam_json, bdir, spps, ref=REF_SPP, warmup=True)
        ref = load_raw(next(r for r in results if r["name"] == "blender_ref"))
        b = {}
        for spp in NOISE_SPP:
            rs_ = [r for r in results if r["name"] == f"blender_{spp}"]
            b[spp] = (statistics.median(r["seconds"] for r in rs_), rmse(load_raw(rs_[-1]), ref))
        for spp in NOISE_SPP:
            t, e = b[spp]
            row("frontal view: Blender Cycles CPU", f"{spp} spp, {where}", f"{e:.5f} RMSE, {t:.3f} s")
        cold_dir = work / "blender_cold"
        cold_dir.mkdir(exist_ok=True)
        res1, wall = run_blender(blender, obj, cam_json, cold_dir, [64], warmup=False)
        row("frontal view cold wall: Blender", "blender -b start + OBJ import + one 64-spp render (no warm-up)",
            f"{wall:.2f} s wall (render call {res1[0]['seconds']:.3f} s cold, {b[64][0]:.3f} s warm)")
        # Images side by side, for a look: Mitsuba left, Blender right (sRGB preview).
        try:
            from PIL import Image

            from diffav.io.mesh import load_meshes
            from diffav.render.passes import render_rgb
            from diffav.render.scene import RenderScene, RenderSettings, ScenePreset

            rs = RenderScene(load_meshes(obj), cam, ScenePreset(name="flat", lights=[], ambient=0.8, background=(0.8,) * 3),
                             RenderSettings(spp=64, max_depth=BOUNCES + 2))
            mi_img = render_rgb(rs, spp=64, seed=1).rgb
            bl_img = load_raw(next(r for r in results if r["name"] == "blender_64"))
            both = np.concatenate([mi_img, bl_img], 1)
            srgb = np.where(both <= 0.0031308, 12.92 * both, 1.055 * np.clip(both, 0, None) ** (1 / 2.4) - 0.055)
            Image.fromarray((np.clip(srgb, 0, 1) * 255 + 0.5).astype(np.uint8)).save(work / "side_by_side.png")
            mean_diff = float(np.abs(mi_img.mean((0, 1)) - bl_img.mean((0, 1))).max())
            row("frontal view: image agreement", "64 spp, Mitsuba vs Blender mean RGB, max channel abs diff", f"{mean_diff:.4f}")
        except Exception as exc:  # noqa: BLE001 -- a preview only
            print(f"side-by-side skipped: {exc}", flush=True)
        spp_b = spp_for_noise(NOISE_SPP, [b[s][1] for s in NOISE_SPP], target)
        t_b = time_at(NOISE_SPP, [b[s][0] for s in NOISE_SPP], spp_b)
        t_m_fit = time_at(NOISE_SPP, [m[s][0] for s in NOISE_SPP], spp_m)
        row("equal noise: Mitsuba", f"to Mitsuba's 64-spp RMSE {target:.5f}", f"{spp_m:.0f} spp, {t_m:.3f} s measured ({t_m_fit:.3f} s fitted)")
        row("equal noise: Blender Cycles CPU", f"to Mitsuba's 64-spp RMSE {target:.5f}", f"{spp_b:.0f} spp, {t_b:.3f} s (interpolated)")
        row("equal noise: time Blender / Mitsuba", f"256², {BOUNCES} bounces, both on all cores", f"{t_b / t_m:.2f}x")
    except (RuntimeError, subprocess.SubprocessError, OSError, StopIteration, ValueError) as exc:
        msg = " ".join(str(exc).split())[:300].replace("|", "/")
        print(f"blender part failed: {exc}", flush=True)
        row("frontal view: Blender Cycles CPU", "failed", msg)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="2 subjects, 2+2+2 views, 1 repeat (smoke run)")
    ap.add_argument("--no-blender", action="store_true", help="skip the Blender comparison")
    ap.add_argument("--out", default=str(ROOT / "BENCHMARKS.md"))
    ap.add_argument("--keep", default=None, help="keep the work folder here (scans, datasets, renders, side_by_side.png)")
    args = ap.parse_args()

    import diffav

    backend = diffav.set_backend()
    rows, notes = [], []

    def row(bench, config, result, target="", ok=""):
        rows.append((bench, config.replace("|", "/"), result, target, ok))
        print(f"{bench:40s} {config:70s} {result} {target} {ok}", flush=True)

    tmp = None
    if args.keep:
        work = Path(args.keep)
        work.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="bench_dataset_")
        work = Path(tmp.name)
    try:
        _, dataset = bench_dataset(work, args.quick, row)
        bench_renderers(dataset, work, args.quick, not args.no_blender, row, notes)
    finally:
        if rows:
            extra = f"; {', '.join(notes)} (Cycles, CPU device)" if notes else ""
            append_section(args.out, section_text(f"bench_dataset.py{' --quick' if args.quick else ''}",
                                                  [f"Machine: {machine()}; Mitsuba {backend.variant}{extra}."], rows))
        if tmp is not None:
            tmp.cleanup()


if __name__ == "__main__":
    sys.exit(main())
